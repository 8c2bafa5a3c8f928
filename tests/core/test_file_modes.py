"""Files written through a temporary file (mkstemp) or by safetensors get the mode open() would
give, not 0600, so that others sharing a run directory can read checkpoints and videos (careless
report 2026-12-25, C12)."""

from __future__ import annotations

import os
import stat

import numpy as np
import torch.nn as nn

from sampo.core.io import atomic_write_json
from sampo.core.media import save_video
from sampo.engine.checkpoint import write_checkpoint


def _expected() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_videos_json_and_checkpoint_weights_get_the_open_mode(tmp_path):
    want = _expected()
    assert want != 0o600  # under this umask the check can fail
    video = save_video(np.zeros((3, 8, 8, 3), np.uint8), tmp_path / "v.mp4", fps=5)
    atomic_write_json(tmp_path / "a.json", {"x": 1})
    model = nn.Linear(2, 2)
    write_checkpoint(tmp_path / "ck", model, ema_model=nn.Linear(2, 2), optimizer_state={},
                     rng_states=[], state={"step": 1})  # fmt: skip
    for path in [video, tmp_path / "a.json", tmp_path / "ck/model.safetensors",
                 tmp_path / "ck/ema.safetensors"]:  # fmt: skip
        assert _mode(path) == want, (path, oct(_mode(path)))
