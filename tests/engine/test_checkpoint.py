"""Checkpoints are complete or absent: verified by manifest, corrupt ones skipped, last K kept."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from sampo.engine import checkpoint as ckpt


class Tied(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.embed = nn.Embedding(5, 3)
        self.head = nn.Linear(3, 5, bias=False)
        self.head.weight = self.embed.weight  # shared tensor: plain safetensors.save refuses it


def _write(root, step, model=None):
    model = model or nn.Linear(2, 2)
    return ckpt.write_checkpoint(
        root / ckpt.step_dir_name(step),
        model,
        {"optimizer": {}, "scheduler": {}},
        [ckpt.capture_rng()],
        {"step": step, "epoch": 0, "samples_in_epoch": 0},
    )


def test_round_trip_with_tied_weights(tmp_path):
    torch.manual_seed(0)
    src = Tied()
    path = _write(tmp_path, 3, src)
    assert ckpt.verify_checkpoint(path) is None
    assert sorted(p.name for p in path.iterdir()) == [
        "manifest.json",
        "model.safetensors",
        "optimizer.pt",
        "rng.pt",
        "state.json",
    ]
    dst = Tied()
    ckpt.load_weights(dst, path)
    assert torch.equal(dst.embed.weight, src.embed.weight)
    assert dst.head.weight is dst.embed.weight
    with pytest.raises(ValueError, match="model.safetensors"):
        ckpt.load_weights(nn.Linear(3, 3), path)


def test_corrupt_and_partial_checkpoints_are_skipped_with_a_warning(tmp_path):
    for step in (1, 2, 3, 4):
        _write(tmp_path, step)
    weights = tmp_path / "step_0000004" / "model.safetensors"
    data = bytearray(weights.read_bytes())
    data[-1] ^= 0xFF  # flip one byte: same size, wrong checksum
    weights.write_bytes(bytes(data))
    (tmp_path / "step_0000003" / "manifest.json").unlink()  # a write that never finished
    assert "checksum" in ckpt.verify_checkpoint(tmp_path / "step_0000004")
    with pytest.warns(RuntimeWarning, match="skipping checkpoint") as record:
        latest = ckpt.find_latest(ckpt.list_checkpoints(tmp_path))
    assert latest == tmp_path / "step_0000002"
    assert len(record) == 2


def test_truncated_file_is_detected(tmp_path):
    path = _write(tmp_path, 7)
    opt = path / "optimizer.pt"
    opt.write_bytes(opt.read_bytes()[:10])
    assert "size" in ckpt.verify_checkpoint(path)


def test_prune_keeps_the_newest_and_clears_temporaries(tmp_path):
    for step in (5, 10, 15, 20):
        _write(tmp_path, step)
    (tmp_path / ".tmp-step_0000025-123").mkdir()
    removed = ckpt.prune_checkpoints(tmp_path, keep_last=2)
    assert [p.name for p in removed] == ["step_0000005", "step_0000010"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step_0000015", "step_0000020"]


def test_rewrite_replaces_a_checkpoint_atomically(tmp_path):
    a = nn.Linear(2, 2)
    _write(tmp_path, 1, a)
    with torch.no_grad():
        a.weight.add_(1.0)
    path = _write(tmp_path, 1, a)
    b = nn.Linear(2, 2)
    ckpt.load_weights(b, path)
    assert torch.equal(b.weight, a.weight)
    assert [p.name for p in tmp_path.iterdir()] == ["step_0000001"]


def test_isolated_rng_leaves_the_streams_untouched():
    torch.manual_seed(1)
    expected = torch.rand(3)
    torch.manual_seed(1)
    with ckpt.isolated_rng(seed=99):
        inner = torch.rand(3)
    assert torch.equal(torch.rand(3), expected)
    with ckpt.isolated_rng(seed=99):
        assert torch.equal(torch.rand(3), inner)  # a seeded block is reproducible
