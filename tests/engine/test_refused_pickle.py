"""A checkpoint whose ``optimizer.pt`` a safe load refuses (issue 10, hardening 3): never
unpickled, reported in one line naming the file, and a resume falls back to the previous valid
checkpoint with a warning."""

from __future__ import annotations

import json
import os

import pytest
import torch

from sampo.core.io import file_sha256
from sampo.engine import LossFunction, Trainer
from sampo.engine import checkpoint as ckpt
from tests.engine.train_toy import (
    RegressionData,
    make_model,
    noisy_loss,
    reference_and_stopped_run,
)
from tests.engine.train_toy import train_losses as losses_of


class Payload:
    """Not a tensor or plain container: ``torch.load(weights_only=True)`` must refuse it; if it
    were unpickled, it would create the directory ``marker``."""

    def __init__(self, marker) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (os.makedirs, (self.marker,))


def _plant(step_dir, name: str, obj) -> None:
    """Replace a checkpoint file by ``obj`` and record it in the manifest, as if the writer had
    produced it (so that only the safe load itself can tell)."""
    torch.save(obj, step_dir / name)
    manifest = json.loads((step_dir / ckpt.MANIFEST).read_text())
    manifest["files"][name] = {
        "size": (step_dir / name).stat().st_size,
        "sha256": file_sha256(step_dir / name),
    }
    (step_dir / ckpt.MANIFEST).write_text(json.dumps(manifest))


def test_a_refused_pickle_is_one_line_naming_the_file(tmp_path):
    path = tmp_path / "step_0000001"
    ckpt.write_checkpoint(path, make_model(), {"optimizer": {}}, [ckpt.capture_rng()], {"step": 1})
    marker = tmp_path / "unpickled"
    _plant(path, "optimizer.pt", {"optimizer": Payload(marker)})
    with pytest.raises(ValueError, match="optimizer.pt: refused by torch.load") as e:
        ckpt.load_torch(path, "optimizer.pt")
    assert "\n" not in str(e.value)
    assert "optimizer.pt" in ckpt.verify_checkpoint(path)
    assert not marker.exists()


def test_resume_falls_back_to_the_previous_valid_checkpoint(tmp_path):
    data = RegressionData()
    run, cfg = reference_and_stopped_run(tmp_path, data)
    marker = tmp_path / "unpickled"
    _plant(run / "checkpoints" / "step_0000008", "optimizer.pt", {"optimizer": Payload(marker)})
    with pytest.warns(RuntimeWarning, match="skipping checkpoint .*step_0000008.*optimizer.pt"):
        result = Trainer(LossFunction(make_model(), noisy_loss), data, run, cfg).fit()
    assert result.resumed_from.endswith("step_0000004")
    assert losses_of(run) == losses_of(tmp_path / "ref")  # the resume from step 4 is exact
    assert not marker.exists()
