"""Loading a saved world model for control: ``(model, tokenizer)`` with what it was trained on
attached (a shipped model's ``dataset.json``, a trained one's ``training_data.json``): its action
normalisation (``model.training_meta``) and its proprioception head's state statistics
(``model.proprio_stats``)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from sampo.world.training_data import read_training_data


def load_world(checkpoint: str | Path, device: str = "cpu", inference: Sequence[str] = ()):
    """``(model, tokenizer)`` of a saved world model: its directory (``world_model.json``) or a
    ``sampo train`` run directory holding ``model/``. ``inference``: ``model.KEY=VALUE``
    inference options set on the loaded model, as ``sampo eval`` takes them (e.g.
    ``model.action_guidance=2``). Errors name the file and field."""
    from sampo.control.pretrained import read_dataset_info
    from sampo.world.persist import (
        apply_inference_overrides,
        load_pretrained,
        load_tokenizer,
        model_dir,
    )

    path = model_dir(checkpoint)
    model = load_pretrained(path, device)
    apply_inference_overrides(model, list(inference))
    info = read_dataset_info(path)  # a shipped model's folder: its head's state statistics
    trained = read_training_data(path)  # a trained model's record of its data
    if info is not None:
        model.training_meta = info[0]
        if len(info[1]):
            model.proprio_stats = (info[1], info[2])
    elif trained is not None:
        model.training_meta = trained.meta
        if len(trained.state_mean):
            model.proprio_stats = (trained.state_mean, trained.state_std)
    return model, load_tokenizer(path, device)
