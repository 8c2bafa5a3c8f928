"""Training the tokenizer (on the generic engine): it learns (a tiny one overfits a handful of
frames and keeps the agent where it is), resumes exactly after a crash or a stop, writes its
metrics, completes its schedule within a time budget, and refuses mixed runs."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
import yaml

from sampo.cli import main
from sampo.core.config import ConfigError, load_config
from sampo.engine import checkpoint as ckpt
from sampo.engine.logger import read_log
from sampo.engine.optim import build_scheduler
from sampo.metrics.frames import psnr
from sampo.tokenizer.autoencoder import Tokenizer, to_uint8
from sampo.tokenizer.config import MOVED, TokenizerTrainConfig, load_tokenizer_config
from sampo.tokenizer.train import TrainingInterrupted, train_config, train_tokenizer

from .conftest import tiny_train_config


def agent_position(frame: np.ndarray) -> np.ndarray:
    """(x, y) in pixels of the PushT agent (the royal-blue disc) in a ``(H, W, 3)`` uint8 frame:
    the centroid of the bluest pixels, weighted by how much bluer than red / green they are
    beyond half the frame's maximum (so the grey-blue block does not pull it away)."""
    f = frame.astype(np.float64)
    blue = f[..., 2] - (f[..., 0] + f[..., 1]) / 2
    weight = np.clip(blue - max(50.0, 0.5 * blue.max()), 0.0, None)
    if weight.sum() <= 0:
        raise AssertionError("no agent-coloured pixels in the frame")
    ys, xs = np.mgrid[: frame.shape[0], : frame.shape[1]]
    return np.array([(weight * xs).sum(), (weight * ys).sum()]) / weight.sum()


def test_agent_finder_agrees_with_the_simulator_state(pusht_store):
    ep = pusht_store.episode(pusht_store.episode_ids()[0])
    found = np.stack([agent_position(f) for f in ep.frames])
    truth = ep.state[:, :2] / 512.0 * 64 - 0.5  # workspace units -> pixel centres
    assert np.median(np.abs(found - truth)) < 0.5


@pytest.fixture(scope="module")
def few_frames_store(pusht_store, tmp_path_factory):
    """A store of one 8-frame training episode (plus a held-out one): a handful of frames."""
    from sampo.data.meta import DatasetMeta
    from sampo.data.store import write_episode, write_meta

    root = tmp_path_factory.mktemp("few") / "ds"
    ids = pusht_store.episode_ids()
    meta = pusht_store.meta
    records = []
    for new, old in enumerate(ids[:2]):
        ep = pusht_store.episode(old)
        records.append(
            write_episode(
                root,
                new,
                np.array(ep.frames[::2]),
                np.array(ep.actions[::2]),
                state=np.array(ep.state[::2]),
            )  # fmt: skip
        )
    fields = {**meta.to_json(), "episodes": [r.__dict__ for r in records]}
    fields["splits"] = {"train": [0], "val": [1], "test": []}
    write_meta(root, DatasetMeta.from_json(fields))
    from sampo.data.store import EpisodeStore

    return EpisodeStore.open(root)


@pytest.fixture(scope="module")
def overfit_run(few_frames_store, tmp_path_factory):
    out = tmp_path_factory.mktemp("overfit") / "run"
    cfg = tiny_train_config(
        "train.steps=500", "train.lr=3e-3", "train.batch_size=8", "train.ckpt_every=0",
        "train.log_every=1", "foreground_weight=20",
    )  # fmt: skip
    metrics = train_tokenizer(few_frames_store.root, out, cfg, progress=False)
    return out, metrics


@pytest.mark.slow
def test_tiny_tokenizer_overfits_a_handful_of_frames(overfit_run, few_frames_store):
    out, metrics = overfit_run
    tok = Tokenizer.from_pretrained(out)
    frames = np.asarray(few_frames_store.episode(0).frames)  # the 8 training frames
    x = torch.from_numpy(np.array(frames)).permute(0, 3, 1, 2).float() / 255
    with torch.no_grad():
        recon = tok.decode(tok.encode(frames))
        untrained = Tokenizer(tok.cfg).eval().decode(torch.zeros(8, *tok.latent_shape))
    fitted = psnr(recon, x).mean().item()
    assert fitted > 27.0, fitted
    assert fitted > psnr(untrained, x).mean().item() + 12
    losses = [e["rec"] for e in read_log(out, kind="train")]
    assert len(losses) == 500 and losses[-1] < 0.25 * losses[0]


@pytest.mark.slow
def test_decoded_frames_keep_the_agent_within_one_pixel(overfit_run, few_frames_store):
    """The agent disc (about 10 of 4096 pixels) survives encoding and decoding where it is
    (the foreground-weighted loss sees to it); frames where it touches the border are out of
    this check (they hold a sliver of it)."""
    out, _ = overfit_run
    tok = Tokenizer.from_pretrained(out)
    ep = few_frames_store.episode(0)
    frames = np.asarray(ep.frames)
    truth = np.asarray(ep.state)[:, :2] / 512.0 * 64 - 0.5
    inside = ((truth > 3) & (truth < 60)).all(axis=1)
    assert inside.sum() >= 4
    frames = frames[inside]
    with torch.no_grad():
        decoded = to_uint8(tok.decode(tok.encode(frames)))  # (8, 64, 64, 3)
    for original, rebuilt in zip(frames, decoded):
        err = np.abs(agent_position(rebuilt) - agent_position(original))
        assert err.max() <= 1.0, err


def test_metrics_and_log_are_written(overfit_run, few_frames_store):
    out, metrics = overfit_run
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk == metrics
    for key in ("psnr", "ssim", "train_seconds", "steps", "tokenizer_fingerprint"):
        assert key in metrics
    assert metrics["eval_split"] == "val" and metrics["steps"] == 500
    assert metrics["data_fingerprint"] == few_frames_store.fingerprint()
    assert Tokenizer.from_pretrained(out).fingerprint() == metrics["tokenizer_fingerprint"]
    final = read_log(out, kind="final")
    assert len(final) == 1 and final[0]["psnr"] == metrics["psnr"] and final[0]["step"] == 500
    assert {"loss", "rec", "kl", "lr"} <= set(read_log(out, kind="train")[-1])
    # the tokenizer section of config.yaml reads back as the run's config (a preset)
    again = load_config(TokenizerTrainConfig, preset=str(out / "config.yaml"), section="tokenizer")
    assert again == tiny_train_config(
        "train.steps=500", "train.lr=3e-3", "train.batch_size=8", "train.ckpt_every=0",
        "train.log_every=1", "foreground_weight=20",
    )  # fmt: skip


def test_resume_after_a_crash_and_a_stop_gives_the_same_tokenizer(pusht_store, tmp_path):
    cfg = tiny_train_config("train.steps=8", "train.ckpt_every=4", "train.batch_size=4")
    whole = train_tokenizer(pusht_store.root, tmp_path / "whole", cfg, progress=False)
    run = tmp_path / "split"

    def crash_at_6(trainer, step, record):
        if step == 6:
            raise RuntimeError("killed")  # a crash: steps 5-6 are lost, step 4 is on disk

    with pytest.raises(RuntimeError, match="killed"):
        train_tokenizer(pusht_store.root, run, cfg, progress=False, on_step=crash_at_6)
    assert [p.name for p in ckpt.list_checkpoints(run / "checkpoints")] == ["step_0000004"]

    def stop_at_7(trainer, step, record):
        if step == 7:
            trainer.request_stop()  # as SIGINT: finish the step, write a checkpoint

    with pytest.raises(TrainingInterrupted, match="step 7"):
        train_tokenizer(pusht_store.root, run, cfg, progress=False, on_step=stop_at_7)
    assert not (run / "tokenizer").exists()
    assert json.loads((run / "metrics.json").read_text())["status"] == "interrupted"
    resumed = train_tokenizer(pusht_store.root, run, cfg, progress=False)
    assert resumed["tokenizer_fingerprint"] == whole["tokenizer_fingerprint"]
    assert resumed["psnr"] == whole["psnr"] and resumed["steps"] == 8
    # a finished run is not retrained: its metrics come back as they are
    assert train_tokenizer(pusht_store.root, run, cfg, progress=False) == resumed


def test_another_config_in_the_same_run_directory_is_refused(pusht_store, tmp_path):
    cfg = tiny_train_config("train.steps=2", "train.ckpt_every=1", "train.batch_size=2")
    train_tokenizer(pusht_store.root, tmp_path / "run", cfg, progress=False)
    with pytest.raises(
        ValueError, match=r"another config \(train.ckpt_every: 1 -> 1000; train.steps: 2 -> 3\)"
    ):
        train_tokenizer(
            pusht_store.root,
            tmp_path / "run",
            tiny_train_config("train.steps=3", "train.batch_size=2"),
            progress=False,
        )
    old = tmp_path / "old" / "checkpoints"  # a run of the loop before the engine
    old.mkdir(parents=True)
    (old / "last.pt").write_bytes(b"")
    with pytest.raises(ValueError, match="older sampo"):
        train_tokenizer(pusht_store.root, tmp_path / "old", cfg, progress=False)


def test_time_budget_completes_the_schedule_early(pusht_store, tmp_path):
    cfg = tiny_train_config(
        "train.steps=100000", "train.batch_size=2", "train.time_budget_minutes=0.01"
    )
    with pytest.warns(UserWarning, match="of the planned 100000 steps"):
        m = train_tokenizer(pusht_store.root, tmp_path / "run", cfg, progress=False)
    assert m["time_budget_bound"] and m["steps"] < 100000
    assert read_log(tmp_path / "run", kind="train")[-1]["progress"] == 1.0  # the LR decay is done
    assert (tmp_path / "run" / "tokenizer" / "tokenizer.json").exists()


def test_one_cycle_schedule():
    cfg = load_tokenizer_config(
        None, ["train.steps=1000", "train.lr=1e-3", "train.warmup_frac=0.1"]
    )
    train = train_config(cfg)
    assert (train.betas, train.warmup_updates, train.min_lr_ratio) == ([0.9, 0.99], 100, 0.01)
    opt = torch.optim.AdamW([torch.nn.Parameter(torch.zeros(1))], lr=train.lr)
    schedule = build_scheduler(opt, train)  # what the engine steps
    lrs = []
    for _ in range(1000):
        lrs.append(schedule.get_last_lr()[0])
        opt.step()
        schedule.step()
    assert lrs[0] > 0 and np.all(np.diff(lrs[:100]) > 0)
    assert max(lrs) == pytest.approx(1e-3, rel=1e-2) and np.all(np.diff(lrs[101:]) <= 0)
    assert schedule.get_last_lr()[0] == pytest.approx(1e-5)


def test_missing_lpips_weights_turn_the_term_off_with_a_note(
    pusht_store, tmp_path, capsys, monkeypatch
):
    import sampo.metrics.lpips as lp

    def missing(*a, **k):
        raise FileNotFoundError("lpips_alex.safetensors: weights not installed")

    monkeypatch.setattr(lp, "get_lpips_model", missing)
    cfg = tiny_train_config("train.steps=2", "train.batch_size=2", "lpips_weight=0.5")
    m = train_tokenizer(pusht_store.root, tmp_path / "run", cfg, progress=False)
    assert not m["lpips_term"] and "LPIPS term disabled" in capsys.readouterr().out


def test_shipped_preset_loads_from_its_tokenizer_section():
    cfg = load_tokenizer_config("pusht-quick")
    assert cfg.model.scales == [1, 2, 4, 8] and cfg.train.time_budget_minutes == 14.0
    # the tokenizer's own defaults under the preset's train section: the one-cycle schedule
    assert (cfg.train.steps, cfg.train.ckpt_every, cfg.train.warmup_updates) == (6000, 500, 300)
    assert cfg.train.betas == [0.9, 0.99] and cfg.train.weight_decay == 0.0


def _train_tokenizer_cli(store, out, *args: str) -> int:
    """``sampo train-tokenizer --data STORE --out OUT ARGS...``: its exit code."""
    return main(["train-tokenizer", "--data", str(store.root), "--out", str(out), *args])


def test_train_tokenizer_command_line(pusht_store, tmp_path, capsys):
    out = tmp_path / "run"
    rc = _train_tokenizer_cli(
        pusht_store, out, "--quiet", "model.channels=[16,32,32]", "model.enc_blocks=[0,1,1]",
        "model.dec_blocks=[0,1,1]", "train.steps=2", "train.batch_size=2", "train.eval_every=0",
        "stats_frames=8",
    )  # fmt: skip
    assert rc == 0 and "PSNR" in capsys.readouterr().out
    assert json.loads((out / "metrics.json").read_text())["lpips_term"]  # the default adds LPIPS
    assert (out / "metrics.json").exists() and (out / "tokenizer" / "tokenizer.json").exists()
    shutil.rmtree(out)
    rc = _train_tokenizer_cli(pusht_store, out, "model.downsample=3")
    assert rc == 2 and "downsample" in capsys.readouterr().err


def test_the_old_top_level_training_keys_are_refused_with_their_new_name(
    pusht_store, tmp_path, capsys
):
    out = tmp_path / "run"
    for old, new in (("steps=2", "train.steps=2"), ("checkpoint_every=5", "train.ckpt_every=5"),
                     ("bf16=false", "train.precision=fp32")):  # fmt: skip
        rc = _train_tokenizer_cli(pusht_store, out, old)
        err = capsys.readouterr().err
        assert rc == 2 and new in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()
    preset = tmp_path / "old.yaml"
    preset.write_text("tokenizer:\n  steps: 10\n  lr: 1.0e-3\n")
    with pytest.raises(ConfigError, match=r"old.yaml.*'steps' is now 'train.steps'"):
        load_tokenizer_config(str(preset))


def test_a_run_directory_of_the_old_config_shape_is_recognised(pusht_store, tmp_path):
    """A run written before the tokenizer's config nested ``train`` (steps, lr, bf16, ... at the
    top of its section) is the same run as the same settings in the new shape."""
    cfg = tiny_train_config("train.steps=2", "train.batch_size=2")
    run = tmp_path / "run"
    metrics = train_tokenizer(pusht_store.root, run, cfg, progress=False)
    stored = yaml.safe_load((run / "config.yaml").read_text())
    section = dict(stored["tokenizer"])
    train = section.pop("train")
    for old, new in MOVED.items():
        value = train[new.removeprefix("train.")]
        section[old] = value == "auto" if old == "bf16" else value
    stored["tokenizer"] = section  # no engine-only keys (grad_accum, ema_decay, ...) either
    (run / "config.yaml").write_text(yaml.safe_dump(stored))
    assert train_tokenizer(pusht_store.root, run, cfg, progress=False) == metrics
    other = tiny_train_config("train.steps=2", "train.batch_size=2", "edge_weight=1")
    with pytest.raises(ValueError, match="edge_weight: 4.0 -> 1.0"):
        train_tokenizer(pusht_store.root, run, other, progress=False)
