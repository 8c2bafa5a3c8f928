"""Fine-tuning: a world-model run that starts from a saved model's weights (``sampo train
--init MODEL``) instead of the initialisation, with the loss of eq. (24) as any run.

The saved model must fit the run: the same tokenizer (its fingerprint, as recorded in
``world_model.json``) and every tensor of the same name and shape. A network option whose added
tensors start at zero (listed in ``ZERO_INIT_ADDITIONS``, such as ``coarse_fine_context``'s
projections) may be switched on for the fine-tuning: the run then starts from the saved model's
function exactly. Any other missing or extra tensor is refused, naming the file.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from sampo.core.io import load_checked_state
from sampo.engine.rundir import has_checkpoint, read_config
from sampo.world.persist import CONFIG_FILE, WEIGHTS_FILE, model_dir, read_model_meta

# name prefixes of the tensors that network options add at zero initialisation
ZERO_INIT_ADDITIONS = ("renderer.fine_proj.",)  # coarse_fine_context (sampo.world.renderer)


def load_init(model, init: str | Path, tokenizer_fingerprint: str) -> Path:
    """Load the saved world model ``init`` (a saved model or a ``sampo train`` run directory)
    into ``model``; returns its directory. ValueError naming the file when its tokenizer or its
    tensors do not fit the run."""
    directory = model_dir(init)
    meta = read_model_meta(directory)
    want = (meta.get("tokenizer") or {}).get("fingerprint")
    if want is not None and want != tokenizer_fingerprint:
        raise ValueError(
            f"{directory / CONFIG_FILE}: field 'tokenizer.fingerprint' is {want}, the run's "
            f"tokenizer is {tokenizer_fingerprint}: --init needs the tokenizer it was trained with"
        )
    kept = load_checked_state(
        directory / WEIGHTS_FILE, model, "--init world-model",
        "this run's model config (its preset and model.* overrides)",
        zero_init_missing=ZERO_INIT_ADDITIONS,
    )  # fmt: skip
    if kept:
        warnings.warn(
            f"--init {directory}: {len(kept)} tensors it lacks start at zero "
            f"(a network option it was trained without): {kept[:4]}",
            stacklevel=2,
        )
    return directory


def init_record(init: str | Path | None, out: str | Path, resume: str = "auto") -> str | None:
    """What a run's ``config.yaml`` records as ``init``: the resolved ``--init``, or, for a run
    that continues its own checkpoint without it (``resume=auto``; its weights come from that
    checkpoint), what the run recorded before. None otherwise: a fresh run, ``resume=none``, or
    a checkpoint path given as ``resume`` (whose origin is not traced)."""
    if init is not None:
        return str(Path(init).resolve())
    if resume != "auto" or not has_checkpoint(out):
        return None
    recorded = read_config(out).get("init")
    return recorded if isinstance(recorded, str) else None
