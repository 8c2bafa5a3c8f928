"""Loading a saved world model for control: ``(model, tokenizer)``, the model with what its
folder records of its data attached by the loader (:func:`sampo.world.training_data.attach_record`:
a shipped model's ``dataset.json``, a trained one's ``training_data.json``): its action
normalisation (``model.training_meta``) and its proprioception head's state statistics
(``model.proprio_stats``)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path


def load_world(checkpoint: str | Path, device: str = "cpu", inference: Sequence[str] = ()):
    """``(model, tokenizer)`` of a saved world model: its directory (``world_model.json``) or a
    ``sampo train`` run directory holding ``model/``. ``inference``: ``model.KEY=VALUE``
    inference options set on the loaded model, as ``sampo eval`` takes them (e.g.
    ``model.action_guidance=2``). Errors name the file and field."""
    from sampo.world.persist import (
        apply_inference_overrides,
        load_pretrained,
        load_tokenizer,
        model_dir,
    )

    path = model_dir(checkpoint)
    model = load_pretrained(path, device)
    apply_inference_overrides(model, list(inference))
    return model, load_tokenizer(path, device)
