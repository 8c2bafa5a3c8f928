"""PushT object gains (ours): from frames through the colour finder, a prediction that copies the
truth has gain 1, one that stands still 0, one that moves half as far 0.5, and a prediction whose
object vanished is counted as lost; ``sampo eval`` writes the keys on PushT data."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest
import torch

from sampo.cli import main
from sampo.evaluation.gains import KEYS, frame_gains, is_pusht
from sampo.evaluation.report import DESCRIPTIONS
from tests.evaluation.test_eval_command import _awake_checkpoint
from tests.helpers.pusht_frames import render, write_pusht_like_store

torch.set_num_threads(1)

# per window: start, after 1 step, after the chunk (world units; whole pixels = 8 units)
AGENT = [((200, 300), (328, 300), (328, 380)), ((120, 150), (120, 214), (184, 278))]
BLOCK = [((300, 200), (300, 264), (428, 328)), ((380, 400), (316, 400), (252, 336))]


def _frames(f: float) -> tuple[np.ndarray, np.ndarray]:
    """True frames ``(N, 3, 64, 64, 3)`` and predicted ones that move a fraction ``f`` as far."""
    true, pred = [], []
    for a, b in zip(AGENT, BLOCK):
        a, b = np.asarray(a, float), np.asarray(b, float)
        true.append(np.stack([render(a[i], b[i]) for i in range(3)]))
        pa, pb = a[0] + f * (a - a[0]), b[0] + f * (b - b[0])
        pred.append(np.stack([render(pa[i], pb[i]) for i in range(3)]))
    return np.stack(true), np.stack(pred)


@pytest.mark.parametrize("f", [1.0, 0.0, 0.5])
def test_a_prediction_moving_a_fraction_f_as_far_has_gain_f(f):
    true, pred = _frames(f)
    counts: dict[str, int] = {}
    g = frame_gains(true, pred, 4.0, counts)
    for key in ("agent_gain_1", "agent_gain_8", "block_gain_1", "block_gain_8"):
        assert getattr(g, key) == pytest.approx(f, abs=0.02), key
    assert g.agent_lost_8 == 0.0 and g.block_lost_1 == 0.0
    assert counts["agent_gain_8_windows"] == 2 and counts["block_moving_1"] == 2


def test_a_vanished_prediction_is_lost_not_a_gain():
    true, pred = _frames(1.0)
    pred[0, 2] = render(None, np.asarray(BLOCK[0][2], float))  # agent 0 faded by step K
    pred[:, 1] = render(None, None)  # nothing left after one step
    g = frame_gains(true, pred, 4.0, {})
    assert g.agent_gain_1 is None and g.agent_lost_1 == 1.0 and g.block_lost_1 == 1.0
    assert g.agent_gain_8 == pytest.approx(1.0, abs=0.02) and g.agent_lost_8 == 0.5
    with pytest.raises(ValueError, match="N, 3, H, W, 3"):
        frame_gains(true[:, :2], pred[:, :2], 4.0, {})


def _eval(*argv: str) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        rc = main(["eval", *argv])
    return rc, err.getvalue()


def test_sampo_eval_writes_the_gain_keys_on_pusht_data(tmp_path):
    data = write_pusht_like_store(tmp_path / "pusht")
    ckpt = _awake_checkpoint(tmp_path / "ckpt")
    out = tmp_path / "report"
    rc, err = _eval(
        str(ckpt), "--data", str(data), "--protocol", "pusht-fast", "--out", str(out),
        "--no-figures", "--quiet", "num_videos=2", "horizon=2", "samples=1", "cf_clips=6",
        "drift_horizon=2", "gain_chunk=4",
    )  # fmt: skip
    assert rc == 0, err
    m = json.loads((out / "metrics.json").read_text())
    assert isinstance(m["action_gain"], float) and len(m["action_gain_per_scale"]) == 4
    assert m["counts"]["gain_windows"] == 6
    for key in KEYS:
        # the tiny untrained tokenizer decodes no agent or block: then null, with the reason
        assert key in m and (isinstance(m[key], float) or key in m["notes"]), key
    text = (out / "report.md").read_text()
    for key in ("action_gain", *KEYS):
        assert f"| {DESCRIPTIONS[key][0]} |" in text, key
    assert "**pusht_gains**: ours" in text and "**action_gain**: ours" in text


def test_other_data_is_not_pusht():
    from sampo.data.meta import DatasetMeta

    meta = DatasetMeta(fps=10.0, image_shape=(64, 64, 3), action_dim=2)
    assert not is_pusht(meta)
    meta.source = "gym-pusht 0.1.5"
    assert is_pusht(meta)


def _eval_small(tmp_path) -> dict:
    """``sampo eval`` of an untrained model on 6 windows of PushT-like data: its metrics.json."""
    data = write_pusht_like_store(tmp_path / "pusht")
    rc, err = _eval(
        str(_awake_checkpoint(tmp_path / "ckpt")), "--data", str(data), "--protocol",
        "pusht-fast", "--out", str(tmp_path / "r"), "--no-figures", "--quiet", "num_videos=2",
        "horizon=2", "samples=1", "cf_clips=6", "drift_horizon=2", "gain_chunk=4",
    )  # fmt: skip
    assert rc == 0, err
    return json.loads((tmp_path / "r" / "metrics.json").read_text())


def test_the_no_op_gains_roll_the_same_windows_out_under_a_null(tmp_path, monkeypatch):
    """``*_noop_gain_k``: each batch of gain windows is rolled out twice with the same sampling
    seed, under its true actions and under a_∅ (zero centred actions), and the no-op keys hold
    the gains of the second rollout (here frames standing still: 0) beside the first (frames
    that move as far as the truth: 1)."""
    import sampo.evaluation.gains as gains

    calls, shapes = [], []
    real = gains.predict_chunk

    def spy(model, context, context_actions, chunk, seed, **kw):
        calls.append((chunk.clone(), seed))
        return real(model, context, context_actions, chunk, seed, **kw)

    def fake_gains(t, p, min_d, counts):  # the untrained tokenizer decodes no object: stand-ins
        shapes.append(p.shape)
        true, pred = _frames(1.0 if len(shapes) == 1 else 0.0)
        return frame_gains(true, pred, min_d, counts)

    monkeypatch.setattr(gains, "predict_chunk", spy)
    monkeypatch.setattr(gains, "frame_gains", fake_gains)
    m = _eval_small(tmp_path)
    assert len(calls) >= 2 and len(calls) % 2 == 0
    for (acts, seed), (null, seed0) in zip(calls[::2], calls[1::2]):
        assert seed == seed0 and bool(acts.abs().sum() > 0)
        assert torch.equal(null, torch.zeros_like(acts))
    assert len(shapes) == 2 and shapes[0] == shapes[1] == (6, 3, 64, 64, 3)
    for obj in ("agent", "block"):
        for k in ("1", "8"):
            assert m[f"{obj}_gain_{k}"] == pytest.approx(1.0, abs=0.05)
            assert m[f"{obj}_noop_gain_{k}"] == pytest.approx(0.0, abs=0.05)


def test_without_a_null_the_no_op_gains_are_null_with_the_reason(tmp_path, monkeypatch):
    import sampo.evaluation.gains as gains
    from sampo.evaluation.eval_data import EvalData

    calls = []
    real = gains.predict_chunk
    monkeypatch.setattr(gains, "predict_chunk", lambda *a, **k: calls.append(a) or real(*a, **k))
    monkeypatch.setattr(EvalData, "has_noop", property(lambda self: False))
    m = _eval_small(tmp_path)
    assert len(calls) == 1  # one batch of 6 windows, rolled out once
    for key in gains.NOOP_KEYS:
        assert m[key] is None and "no no-op action" in m["notes"][key]
