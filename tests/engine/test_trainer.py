"""The training loop: it learns, it resumes exactly, it survives NaNs, it logs and checkpoints."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from sampo.core.media import save_video
from sampo.engine import LossFunction, NonFiniteLossError, Trainer
from sampo.engine import checkpoint as ckpt
from sampo.engine.logger import read_log
from sampo.engine.optim import lr_factor
from tests.engine.train_toy import (
    TRUE_W,
    RegressionData,
    fast_config,
    make_model,
    mse_loss,
    noisy_loss,
    reference_and_stopped_run,
    resumable_config,
    toy_schedule,
    train_losses,
    weights,
)


def test_it_learns_and_writes_the_run_directory(tmp_path):
    cfg = fast_config(steps=150, lr=0.2, grad_clip=0.0, weight_decay=0.0, tensorboard=True)
    cfg.log_every = 10
    model = make_model()
    result = Trainer(LossFunction(model, mse_loss), RegressionData(64), tmp_path, cfg).fit()
    assert result.status == "completed" and result.step == 150
    assert torch.allclose(model.weight.detach()[0], TRUE_W, atol=0.03)
    losses = train_losses(tmp_path)
    assert sorted(losses) == list(range(10, 151, 10))
    assert losses[150] < 1e-3 * losses[10]
    for name in ("config.yaml", "log.jsonl", "metrics.json", "final/model.safetensors"):
        assert (tmp_path / name).exists(), name
    assert list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))
    summary = json.loads((tmp_path / "metrics.json").read_text())
    assert summary["status"] == "completed" and summary["final_loss"] == pytest.approx(losses[150])
    rec = read_log(tmp_path, kind="train")[-1]
    assert {"loss", "mse", "lr", "grad_norm", "clips_per_s", "epoch"} <= set(rec)


def test_learning_rate_follows_warmup_and_cosine(tmp_path):
    cfg = fast_config(steps=20, warmup_steps=5, lr=0.01, min_lr_ratio=0.1)
    Trainer(LossFunction(make_model(), mse_loss), RegressionData(), tmp_path, cfg).fit()
    lrs = [r["lr"] for r in read_log(tmp_path, kind="train")]
    assert lrs == pytest.approx([0.01 * lr_factor(i, 5, 20, 0.1) for i in range(20)])


def test_loss_fn_receives_the_schedule_of_each_step(tmp_path):
    seen = []

    def loss_fn(model, batch, state):
        seen.append((state.step, state.micro_step, state.schedule))
        return mse_loss(model, batch, state)

    cfg = fast_config(steps=8, grad_accum=2, seed=11, log_every=4)
    Trainer(
        LossFunction(make_model(), loss_fn),
        RegressionData(),
        tmp_path,
        cfg,
        schedule_fn=toy_schedule,
    ).fit()
    assert [(s, m) for s, m, _ in seen] == [(s, m) for s in range(8) for m in range(2)]
    for step, _, sched in seen:
        assert sched == toy_schedule(step)
    # the schedule's logged values are averaged over each logging window
    logged = [r["flag_frac"] for r in read_log(tmp_path, kind="train")]
    assert logged == pytest.approx([2 / 4, 1 / 4])


def test_resumed_run_reproduces_the_uninterrupted_losses_exactly(tmp_path):
    data = RegressionData()
    ref = Trainer(
        LossFunction(make_model(), noisy_loss), data, tmp_path / "ref", resumable_config()
    ).fit()
    ref_losses = train_losses(tmp_path / "ref")

    def stop_at_5(trainer, step, record):
        if step == 5:
            trainer.request_stop()

    run = tmp_path / "run"
    cfg = resumable_config(ckpt_every=4)
    first = Trainer(LossFunction(make_model(), noisy_loss), data, run, cfg, on_step=stop_at_5).fit()
    assert first.status == "interrupted" and first.step == 5
    assert [p.name for p in ckpt.list_checkpoints(run / "checkpoints")] == [
        "step_0000004",
        "step_0000005",
    ]
    # A different init and different global RNG state before the resume must not matter.
    torch.manual_seed(999)
    np.random.seed(999)
    model = make_model(seed=7)
    second = Trainer(LossFunction(model, noisy_loss), data, run, cfg).fit()
    assert second.status == "completed" and second.resumed_from.endswith("step_0000005")
    losses = train_losses(run)
    assert sorted(losses) == list(range(1, 13))  # one record per step, none duplicated
    assert losses == ref_losses  # exactly, not approximately
    final_ref, final = ckpt.read_state(tmp_path / "ref" / "final"), ckpt.read_state(run / "final")
    assert final["step"] == final_ref["step"] == 12
    reference = make_model()
    ckpt.load_weights(reference, tmp_path / "ref" / "final", ema=True)
    resumed = make_model()
    ckpt.load_weights(resumed, run / "final", ema=True)
    assert all(torch.equal(a, b) for a, b in zip(reference.parameters(), resumed.parameters()))
    assert ref.final_loss == second.final_loss


def test_auto_resume_skips_a_corrupt_newest_checkpoint(tmp_path):
    data = RegressionData()
    run, cfg = reference_and_stopped_run(tmp_path, data)
    newest = run / "checkpoints" / "step_0000008" / "optimizer.pt"
    newest.write_bytes(newest.read_bytes()[:-7])  # a torn write
    with pytest.warns(RuntimeWarning, match="skipping checkpoint .*step_0000008"):
        result = Trainer(LossFunction(make_model(), noisy_loss), data, run, cfg).fit()
    assert result.resumed_from.endswith("step_0000004")
    # the log records of steps 5..8 written before the interruption were replaced, not doubled
    assert [r["step"] for r in read_log(run, kind="train")] == list(range(1, 13))
    assert train_losses(run) == train_losses(tmp_path / "ref")


def test_a_finished_run_is_not_retrained_but_can_be_extended(tmp_path):
    data = RegressionData()
    Trainer(LossFunction(make_model(), mse_loss), data, tmp_path, fast_config(steps=6)).fit()
    log_before = (tmp_path / "log.jsonl").read_text()
    again = Trainer(
        LossFunction(make_model(), mse_loss), data, tmp_path, fast_config(steps=6)
    ).fit()
    assert again.status == "completed" and again.step == 6
    assert (tmp_path / "log.jsonl").read_text() == log_before
    with pytest.warns(RuntimeWarning, match="train.steps"):
        longer = Trainer(
            LossFunction(make_model(), mse_loss), data, tmp_path, fast_config(steps=9)
        ).fit()
    assert longer.step == 9 and longer.resumed_from.endswith("final")
    assert sorted(train_losses(tmp_path)) == list(range(1, 10))


def test_time_budget_stops_like_a_signal(tmp_path):
    cfg = fast_config(steps=1000, max_minutes=1e-9)
    result = Trainer(LossFunction(make_model(), mse_loss), RegressionData(), tmp_path, cfg).fit()
    assert result.status == "interrupted" and result.stop_reason == "time budget"
    assert result.step == 1
    assert ckpt.verify_checkpoint(tmp_path / "checkpoints" / "step_0000001") is None


def test_schedule_time_budget_completes_the_lr_decay_within_the_budget(tmp_path):
    """time_budget_minutes: the LR schedule sits at max(step, steps * elapsed / budget) and the
    run completes when the elapsed time reaches the budget, counted over resumed invocations."""
    now = [0.0]

    def one_second_steps(model, batch, state):
        now[0] += 1.0  # a slow machine: every step takes a second of the (fake) clock
        return mse_loss(model, batch, state)

    def trainer(run, **kw):
        cfg = fast_config(steps=3000, warmup_steps=300, lr=0.01, min_lr_ratio=0.1,
                          time_budget_minutes=0.5)  # fmt: skip
        tr = Trainer(LossFunction(make_model(), one_second_steps), RegressionData(), run, cfg, **kw)
        tr.clock = lambda: now[0]
        return tr

    def stop_at_7(tr, step, record):
        if step == 7:
            tr.request_stop()

    first = trainer(tmp_path, on_step=stop_at_7).fit()
    assert first.status == "interrupted" and first.step == 7 and not first.time_budget_bound
    second = trainer(tmp_path)
    with pytest.warns(UserWarning, match="about 30 of the planned 3000 steps"):
        result = second.fit()
    assert result.status == "completed" and result.time_budget_bound
    assert result.step == 30 and result.wall_time_s == pytest.approx(30.0)  # budget: 30 s
    log = read_log(tmp_path, kind="train")
    # after i one-second steps the schedule is at max(i, 3000 * i / 30) = 100 i: warm-up over the
    # first 3 s, then the whole cosine down to the floor, lr * min_lr_ratio
    expected = [0.01 * lr_factor(100 * i, 300, 3000, 0.1) for i in range(30)]
    assert [r["lr"] for r in log] == pytest.approx(expected)
    assert log[-1]["progress"] == 1.0
    assert second.scheduler.get_last_lr()[0] == pytest.approx(0.01 * 0.1)
    # the run is complete: a rerun does not train again
    assert trainer(tmp_path).fit().step == 30 and now[0] == 30.0


def test_resume_none_refuses_to_overwrite_a_run(tmp_path):
    Trainer(
        LossFunction(make_model(), mse_loss), RegressionData(), tmp_path, fast_config(steps=2)
    ).fit()
    with pytest.raises(ValueError, match="already holds checkpoints"):
        Trainer(
            LossFunction(make_model(), mse_loss),
            RegressionData(),
            tmp_path,
            fast_config(resume="none"),
        ).fit()


def test_sigterm_stops_at_the_step_boundary_with_a_checkpoint(tmp_path):
    def hook(trainer, step, record):
        if step == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    previous = signal.getsignal(signal.SIGTERM)
    result = Trainer(
        LossFunction(make_model(), mse_loss),
        RegressionData(),
        tmp_path,
        fast_config(),
        on_step=hook,
    ).fit()
    assert result.status == "interrupted" and result.step == 3
    assert ckpt.find_latest(ckpt.list_checkpoints(tmp_path / "checkpoints")).name == "step_0000003"
    assert signal.getsignal(signal.SIGTERM) is previous  # the handler is put back


def _nan_at(bad_steps=(), bad_calls=()):
    """NaN loss at some steps (a skipped step is retried at the same index) or some calls."""
    calls = []

    def loss_fn(model, batch, state):
        calls.append(state.step)
        loss, parts = mse_loss(model, batch, state)
        if state.step in bad_steps or len(calls) - 1 in bad_calls:
            loss = loss * float("nan")
        return loss, parts

    return loss_fn


def test_isolated_nonfinite_step_is_skipped_and_the_run_goes_on(tmp_path):
    snapshots = {}
    model = make_model()
    cfg = fast_config(steps=10)
    hook = lambda tr, step, rec: snapshots.__setitem__(step, weights(tr.model))  # noqa: E731
    with pytest.warns(RuntimeWarning, match="non-finite"):
        result = Trainer(
            LossFunction(model, _nan_at(bad_calls={4})),
            RegressionData(),
            tmp_path,
            cfg,
            on_step=hook,
        ).fit()
    assert result.status == "completed" and result.step == 10 and result.nonfinite_skipped == 1
    assert all(torch.isfinite(p).all() for p in model.parameters())
    events = read_log(tmp_path, kind="nonfinite")
    assert len(events) == 1 and events[0]["step"] == 5 and events[0]["loss"] == "nan"


def test_repeated_nonfinite_losses_stop_the_run_and_keep_the_last_good_checkpoint(tmp_path):
    snapshots = {}
    model = make_model()
    cfg = fast_config(steps=20, ckpt_every=3, max_nonfinite=3)
    hook = lambda tr, step, rec: snapshots.__setitem__(step, weights(tr.model))  # noqa: E731
    trainer = Trainer(
        LossFunction(model, _nan_at(bad_steps=set(range(7, 100)))),
        RegressionData(),
        tmp_path,
        cfg,
        on_step=hook,
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(NonFiniteLossError, match="3 consecutive non-finite steps"):
            trainer.fit()
    assert sum("non-finite" in str(w.message) for w in caught) == 3
    assert max(snapshots) == 7  # steps 8, 9, 10 were attempted and skipped
    # skipped updates leave the model alone
    assert all(torch.equal(v, weights(model)[k]) for k, v in snapshots[7].items())
    good = ckpt.find_latest(ckpt.list_checkpoints(tmp_path / "checkpoints"))
    assert good is not None and good.name == "step_0000006"
    restored = make_model(seed=5)
    ckpt.load_weights(restored, good)
    assert all(torch.equal(v, weights(restored)[k]) for k, v in snapshots[6].items())
    assert not (tmp_path / "final").exists()
    summary = json.loads((tmp_path / "metrics.json").read_text())
    assert summary["status"] == "nonfinite" and "consecutive" in summary["error"]


def test_gradient_accumulation_equals_the_larger_batch(tmp_path):
    big, small = make_model(), make_model()
    data = RegressionData(64)
    Trainer(
        LossFunction(big, mse_loss), data, tmp_path / "a", fast_config(steps=6, batch_size=8)
    ).fit()
    cfg = fast_config(steps=6, batch_size=4, grad_accum=2)
    Trainer(LossFunction(small, mse_loss), data, tmp_path / "b", cfg).fit()
    for a, b in zip(big.parameters(), small.parameters()):
        assert torch.allclose(a, b, atol=1e-6)


def test_ema_weights_follow_the_recurrence_and_are_what_evaluation_sees(tmp_path):
    trajectory = {0: weights(make_model())}
    hook = lambda tr, step, rec: trajectory.__setitem__(step, weights(tr.model))  # noqa: E731
    evaluated = {}

    def eval_fn(model, step):
        evaluated[step] = weights(model)
        return {"w0": float(model.weight[0, 0])}

    cfg = fast_config(steps=6, ema_decay=0.8)
    trainer = Trainer(
        LossFunction(make_model(), mse_loss),
        RegressionData(),
        tmp_path,
        cfg,
        eval_fn=eval_fn,
        on_step=hook,
    )
    result = trainer.fit()
    ema = {k: v.clone() for k, v in trajectory[0].items()}
    for n in range(6):
        d = min(0.8, (1 + n) / (10 + n))
        ema = {k: d * ema[k] + (1 - d) * trajectory[n + 1][k] for k in ema}
    assert all(torch.allclose(evaluated[6][k], ema[k], atol=1e-6) for k in ema)
    assert not torch.equal(evaluated[6]["weight"], trajectory[6]["weight"])
    assert result.eval["w0"] == pytest.approx(float(ema["weight"][0, 0]))
    assert read_log(tmp_path, kind="eval")[0]["step"] == 6


def test_evaluation_and_sampling_do_not_disturb_training(tmp_path):
    data = RegressionData()
    Trainer(LossFunction(make_model(), noisy_loss), data, tmp_path / "plain", fast_config()).fit()

    def eval_fn(model, step):
        return {"noise": float(torch.randn(()).item() + np.random.rand())}  # consumes the RNGs

    def sample_fn(model, step, out_dir):
        frames = (torch.rand(4, 16, 16, 3) * 255).to(torch.uint8).numpy()
        save_video(frames, out_dir / "rollout.mp4", fps=4)

    cfg = fast_config(eval_every=3, sample_every=4)
    run = tmp_path / "hooks"
    Trainer(
        LossFunction(make_model(), noisy_loss), data, run, cfg, eval_fn=eval_fn, sample_fn=sample_fn
    ).fit()
    assert train_losses(run) == train_losses(tmp_path / "plain")
    assert [r["step"] for r in read_log(run, kind="eval")] == [3, 6, 9, 12]
    videos = sorted(p.relative_to(run).as_posix() for p in (run / "samples").rglob("rollout.*"))
    assert [v.split("/")[1] for v in videos] == ["step_0000004", "step_0000008", "step_0000012"]


def test_sigint_writes_a_checkpoint_and_the_resumed_run_is_exact(tmp_path):
    steps = 40
    data = RegressionData()
    Trainer(
        LossFunction(make_model(), noisy_loss),
        data,
        tmp_path / "ref",
        resumable_config(steps=steps),
    ).fit()
    run = tmp_path / "run"
    root = Path(__file__).resolve().parents[2]
    child = subprocess.Popen(
        [sys.executable, "-m", "tests.engine.sigint_child", str(run), str(steps)],
        cwd=root,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and child.poll() is None:
            if (run / "log.jsonl").exists() and len(read_log(run, kind="train")) >= 3:
                break
            time.sleep(0.02)
        child.send_signal(signal.SIGINT)
        out, _ = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 130, out.decode()
    assert b"SIGINT" in out
    summary = json.loads((run / "metrics.json").read_text())
    assert summary["status"] == "interrupted" and 3 <= summary["step"] < steps
    saved = ckpt.list_checkpoints(run / "checkpoints")
    assert [p.name for p in saved] == [ckpt.step_dir_name(summary["step"])]
    result = Trainer(
        LossFunction(make_model(seed=3), noisy_loss), data, run, resumable_config(steps=steps)
    ).fit()
    assert result.status == "completed"
    assert train_losses(run) == train_losses(tmp_path / "ref")


def test_run_config_reads_back_and_a_broken_one_is_named(tmp_path):
    """``rundir.read_config``: a run's config.yaml as written, ``{}`` before the first one, and a
    one-line error naming the file for a config.yaml that is not a YAML mapping."""
    from sampo.engine import rundir

    assert rundir.read_config(tmp_path) == {}
    rundir.write_config(tmp_path, {"train": {"steps": 3}, "init": "/a/model"}, resumed=False)
    assert rundir.read_config(tmp_path) == {"train": {"steps": 3}, "init": "/a/model"}
    for text in ("[1, 2]", "train: [unclosed"):
        (tmp_path / "config.yaml").write_text(text)
        with pytest.raises(ValueError, match=f"{tmp_path / 'config.yaml'}: "):
            rundir.read_config(tmp_path)
