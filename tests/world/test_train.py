"""``sampo train``: the world model trained by the engine on an episode store with a frozen
tokenizer, from the latent cache or with on-the-fly encoding, with held-out checks and samples."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import pytest
import torch
import yaml

from sampo.cli import main
from sampo.core.config import ConfigError
from sampo.data.store import EpisodeStore
from sampo.tokenizer.cache import encode_dataset
from sampo.world import WorldModel
from sampo.world.finetune import init_record, load_init
from sampo.world.persist import load_tokenizer
from sampo.world.train import load_world_config, train_world_model
from sampo.world.training_data import read_training_data
from tests.helpers.tiny_world import TINY_MODEL, tiny_tokenizer, write_square_store

TINY = [f"model.{o}" for o in TINY_MODEL] + [
    "train.steps=4",
    "train.batch_size=2",
    "train.warmup_steps=1",
    "train.log_every=1",
    "train.eval_every=2",
    "train.sample_every=4",
    "train.tensorboard=false",
    "train.progress=false",
    "train.precision=fp32",
    "data.context=2",
    "data.horizon=3",
    "data.eval_split=test",
    "data.eval_clips=4",
    "data.cf_chunk=2",
]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("world")
    data = write_square_store(root / "data", episodes=5, length=16)
    tok = tiny_tokenizer()
    tok.save_pretrained(root / "tok")
    torch.set_num_threads(1)
    with torch.inference_mode():
        encode_dataset(tok, EpisodeStore.open(data), root / "latents", progress=False)
    return root


def _log(run, kind):
    rows = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    return [r for r in rows if r.get("kind") == kind]


def test_train_command_writes_a_loadable_model_with_its_tokenizer(world, capsys):
    run = world / "run-cache"
    rc = main(["train", "--data", str(world / "data"), "--tokenizer", str(world / "tok"),
               "--cache", str(world / "latents"), "--out", str(run), *TINY])  # fmt: skip
    assert rc == 0
    assert json.loads(capsys.readouterr().out)["status"] == "completed"
    model = WorldModel.from_pretrained(run / "model")
    assert load_tokenizer(run / "model").fingerprint() == tiny_tokenizer().fingerprint()
    assert model.cfg.action_dim == 2 and list(model.cfg.scales) == [1, 2, 4, 8]
    record = read_training_data(run / "model")  # what it was trained on, for the env's actions
    store = EpisodeStore.open(world / "data")
    assert record.meta.action_low == store.meta.action_low and record.meta.episodes == []
    assert record.store == str((world / "data").resolve())
    train = _log(run, "train")
    assert len(train) == 4 and all(r["flow"] > 0 for r in train)
    evals = _log(run, "eval")
    assert [e["step"] for e in evals] == [2, 4]
    keys = {"val_psnr", "val_copy_last_psnr", "val_latent_rmse", "val_copy_last_rmse"}
    assert keys <= set(evals[-1]) and 0 <= evals[-1].get("val_cf_acc", 50) <= 100
    assert list((run / "samples").glob("step_*/rollout.*"))
    saved = json.loads((run / "metrics.json").read_text())
    assert saved["status"] == "completed" and saved["step"] == 4


def test_quiet_turns_the_progress_bar_off(world, capsys):
    tiny = [o for o in TINY if o != "train.progress=false"]
    tiny += ["train.steps=2", "train.eval_every=0", "train.sample_every=0"]
    for quiet in (False, True):
        run = world / ("quiet" if quiet else "bar")
        rc = main(["train", "--data", str(world / "data"), "--tokenizer", str(world / "tok"),
                   "--cache", str(world / "latents"), "--out", str(run), *tiny,
                   *(["--quiet"] if quiet else [])])  # fmt: skip
        assert rc == 0
        assert ("train:" in capsys.readouterr().err) != quiet


def test_a_runs_own_config_yaml_serves_as_the_preset_of_a_new_run(world):
    run = world / "run-cache"  # written by the test above (module-scoped fixture)
    if not (run / "config.yaml").exists():
        main(["train", "--data", str(world / "data"), "--tokenizer", str(world / "tok"),
              "--out", str(run), *TINY])  # fmt: skip
    text = (run / "config.yaml").read_text()
    assert "dir:" in text  # the record names the store it read ...
    again = load_world_config(str(run / "config.yaml"), ["model.flow_motion_weight=2"])
    fresh = load_world_config(None, [*TINY, "model.flow_motion_weight=2"])
    assert again.model == fresh.model and again.data.context == fresh.data.context
    assert again.train.steps == fresh.train.steps  # ... and the record reloads as a preset


def test_a_rerun_of_a_finished_run_keeps_its_trained_model(world):
    cfg = load_world_config(None, [*TINY, "train.eval_every=0", "train.sample_every=0",
                                   "data.eval_clips=0", "train.ema_decay=0.5"])  # fmt: skip
    run = world / "rerun"
    train_world_model(world / "data", run, world / "tok", cfg, cache=world / "latents")
    saved = (run / "model" / "world_model.safetensors").read_bytes()
    trained = WorldModel.from_pretrained(run / "model")
    again = train_world_model(world / "data", run, world / "tok", cfg, cache=world / "latents")
    assert again.status == "completed" and again.step == 4  # nothing trained again
    assert (run / "model" / "world_model.safetensors").read_bytes() == saved
    untrained = WorldModel(trained.cfg).state_dict()
    assert any(not torch.equal(v, untrained[k]) for k, v in trained.state_dict().items())


def test_cache_and_on_the_fly_encoding_train_alike(world):
    cfg = load_world_config(None, [*TINY, "train.eval_every=0", "train.sample_every=0",
                                   "data.eval_clips=0"])  # fmt: skip
    a = train_world_model(world / "data", world / "a", world / "tok", cfg, cache=world / "latents")
    b = train_world_model(world / "data", world / "b", world / "tok", cfg, cache=None)
    # the cache holds the tokenizer's encoding in float16: the same run up to that rounding
    assert a.final_loss == pytest.approx(b.final_loss, rel=1e-2)


def test_rollout_aware_schedule_reaches_the_loss(world):
    over = [*TINY, "train.eval_every=0", "train.sample_every=0", "data.eval_clips=0",
            "rollout.enabled=true", "rollout.rollout_prob=1.0",
            "rollout.p_roll_end=0.5", "rollout.anneal_steps=1",
            "rollout.k_max=2", "rollout.k_ramp_steps=1"]  # fmt: skip
    train_world_model(world / "data", world / "roll", world / "tok", load_world_config(None, over),
                      cache=world / "latents")  # fmt: skip
    last = _log(world / "roll", "train")[-1]
    assert last["p_roll"] == 0.5 and last["K"] == 2 and last["roll"] > 0


def test_config_typos_are_refused_before_any_work(world, capsys):
    out = world / "typo"
    rc = main(["train", "--data", str(world / "data"), "--tokenizer", str(world / "tok"),
               "--out", str(out), "model.planer=multi"])  # fmt: skip
    assert rc == 2 and "planer" in capsys.readouterr().err and not out.exists()
    with pytest.raises(ConfigError, match="keys start with one of"):
        load_world_config(None, ["steps=3"])
    with pytest.raises(ConfigError, match="omega_scale"):
        cfg = load_world_config(None, [*TINY, "rollout.enabled=true",
                                       "rollout.omega_scale=[1.0,1.0]"])  # fmt: skip
        train_world_model(world / "data", world / "omega", world / "tok", cfg)


def test_one_step_checks_split_off_the_windows_in_which_nothing_moves(world):
    """Copy-last is exact (the 100 dB cap) where the next frame repeats the last context frame;
    the *_moving metrics are the same comparison on the other windows, and their share is the
    share of windows whose next frame differs."""
    from sampo.data.windows import WindowDataset
    from sampo.metrics.frames import PSNR_CAP_DB
    from sampo.world.checks import WorldEval
    from tests.helpers.tiny_world import tiny_model

    store = EpisodeStore.open(world / "data")
    windows = WindowDataset(store, "test", 2, 1)
    same = [
        bool((w["frames"][2] == w["frames"][1]).all())
        for w in map(windows.__getitem__, range(len(windows)))
    ]
    assert 0 < sum(same) < len(same)  # the fixture has both kinds
    checks = WorldEval(store, tiny_tokenizer(), "test", 2, 1, clips=len(windows))
    m = checks.eval_fn(tiny_model(), 0)
    assert m["val_moving_frac"] == pytest.approx(1 - sum(same) / len(same))
    static = sum(same) / len(same)
    assert m["val_copy_last_psnr"] == pytest.approx(
        static * PSNR_CAP_DB + (1 - static) * m["val_copy_last_psnr_moving"], rel=1e-5
    )
    assert m["val_copy_last_psnr_moving"] < PSNR_CAP_DB


def test_init_starts_from_a_saved_models_weights_and_refuses_another_network(world):
    """``sampo train --init MODEL``: fine-tuning starts from MODEL's weights (at lr 1e-12 the run
    saves them unchanged up to rounding); a zero-initialised network option switched on for the
    fine-tuning starts at zero beside MODEL's other weights; a model of another network or
    another tokenizer is refused with the file named."""
    quiet = [
        "train.eval_every=0",
        "train.sample_every=0",
        "data.eval_clips=0",
        "train.ckpt_every=2",
    ]
    cfg = load_world_config(None, [*TINY, *quiet])
    base = world / "init-base"
    train_world_model(world / "data", base, world / "tok", cfg, cache=world / "latents")
    src = WorldModel.from_pretrained(base / "model").state_dict()
    tuned = world / "init-tuned"
    rc = main(["train", "--data", str(world / "data"), "--tokenizer", str(world / "tok"),
               "--cache", str(world / "latents"), "--out", str(tuned), "--init", str(base),
               *TINY, *quiet, "train.lr=1e-12", "train.ema_decay=0"])  # fmt: skip
    assert rc == 0
    got = WorldModel.from_pretrained(tuned / "model").state_dict()
    assert all(torch.allclose(v, got[k], rtol=0, atol=1e-9) for k, v in src.items())
    torch.manual_seed(cfg.train.seed)  # the run's own initialisation, which --init replaced
    fresh = WorldModel(WorldModel.from_pretrained(base / "model").cfg).state_dict()
    assert any(not torch.allclose(v, got[k], atol=1e-6) for k, v in fresh.items())
    # coarse_fine_context's projections start at zero, everything else at the saved weights
    fp = load_tokenizer(base / "model").fingerprint()
    model = WorldModel(replace(WorldModel.from_pretrained(base / "model").cfg,
                               coarse_fine_context=True))  # fmt: skip
    with pytest.warns(UserWarning, match="start at zero"):
        load_init(model, base, fp)
    state = model.state_dict()
    added = [k for k in state if k not in src]
    assert added and all(k.startswith("renderer.fine_proj.") and not state[k].any() for k in added)
    assert all(torch.equal(v, state[k]) for k, v in src.items())
    wider = load_world_config(None, [*TINY, *quiet, "model.renderer_dim=48"])
    # the config that needs the other shape is this run's, not the --init model's json
    with pytest.raises(ValueError, match=r"world_model.safetensors: .* this run's model config"):
        train_world_model(world / "data", world / "init-wider", world / "tok", wider,
                          cache=world / "latents", init=base)  # fmt: skip
    meta = json.loads((base / "model" / "world_model.json").read_text())
    meta["tokenizer"]["fingerprint"] = "0" * 16  # as if trained with another tokenizer
    (base / "model" / "world_model.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="world_model.json: field 'tokenizer.fingerprint'"):
        load_init(WorldModel(model.cfg), base, fp)


def test_a_resumed_fine_tuning_keeps_the_record_of_its_init(world, capsys):
    """config.yaml records the model a run was fine-tuned from; continuing the run without
    ``--init`` (its weights come from its own checkpoint) keeps that record, and a run started
    from scratch records none."""
    quiet = [
        "train.eval_every=0",
        "train.sample_every=0",
        "data.eval_clips=0",
        "train.ckpt_every=2",
    ]
    base = world / "record-base"
    cfg = load_world_config(None, [*TINY, *quiet])
    train_world_model(world / "data", base, world / "tok", cfg, cache=world / "latents")
    assert yaml.safe_load((base / "config.yaml").read_text())["init"] is None
    tuned = world / "record-tuned"
    args = ["train", "--data", str(world / "data"), "--tokenizer", str(world / "tok"),
            "--cache", str(world / "latents"), "--out", str(tuned), *TINY, *quiet]  # fmt: skip
    assert main([*args, "--init", str(base)]) == 0
    want = str((base / "model").resolve())  # the saved model inside the run
    assert yaml.safe_load((tuned / "config.yaml").read_text())["init"] == want
    # cut off after step 2 (its later checkpoints gone); rerun without --init, it resumes there
    shutil.rmtree(tuned / "final")
    shutil.rmtree(tuned / "checkpoints" / "step_0000004")
    (tuned / "metrics.json").unlink()
    assert main(args) == 0
    assert json.loads((tuned / "metrics.json").read_text())["step"] == 4
    log = [json.loads(line) for line in (tuned / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r.get("kind", "train") == "train"][-2:] == [3, 4]
    assert yaml.safe_load((tuned / "config.yaml").read_text())["init"] == want
    # a run cut off before its first checkpoint starts afresh: its old record does not carry over
    shutil.rmtree(tuned / "checkpoints", ignore_errors=True)
    shutil.rmtree(tuned / "final")
    (tuned / "metrics.json").unlink()
    assert init_record(None, tuned) is None and init_record(None, base) is None
    assert init_record(base / "model", tuned) == want
    # a directory holding another kind of run (here: its config has no model section, as a
    # tokenizer run's) is refused in one line, before any weights are loaded
    other = world / "record-other"
    shutil.copytree(base, other)
    stored = yaml.safe_load((other / "config.yaml").read_text())
    stored["tokenizer"] = stored.pop("model")
    (other / "config.yaml").write_text(yaml.safe_dump(stored))
    capsys.readouterr()
    assert main([*args[: -len([*TINY, *quiet]) - 1], str(other), *TINY, *quiet]) == 2
    assert "holds a run of another kind" in capsys.readouterr().err


def test_init_from_a_shipped_model_checks_its_card(world, tmp_path, capsys):
    """``--init`` of a shipped-model folder verifies its weights against the card's fingerprint
    before anything trains, as ``sampo.pretrained`` does."""
    from sampo.control.pretrained import shipped_dir

    copy = tmp_path / "pusht"
    shutil.copytree(shipped_dir("pusht"), copy)
    card = json.loads((copy / "card.json").read_text())
    card["fingerprint"]["world_model"] = "0" * 16
    (copy / "card.json").write_text(json.dumps(card))
    rc = main(["train", "--data", str(world / "data"), "--tokenizer", str(world / "tok"),
               "--out", str(tmp_path / "run"), "--init", str(copy), *TINY])  # fmt: skip
    assert rc != 0
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{copy / 'card.json'}: field 'fingerprint.world_model' {'0' * 16}" in err
    assert not (tmp_path / "run").exists()


def test_a_tokenizer_of_other_scales_refits_the_per_scale_settings(world, tmp_path, capsys):
    """Careless import report I2: a config written for 4 scales (the preset's) beside a 3-scale
    tokenizer trains, its per-scale lists refitted (the finest entry kept) with one warning that
    names every key; a list given for the tokenizer's scales together with them is taken."""
    from sampo.core.config import load_config
    from sampo.tokenizer.autoencoder import Tokenizer, TokenizerConfig
    from tests.helpers.tiny_world import TINY_TOKENIZER

    torch.manual_seed(0)
    tok = Tokenizer(load_config(TokenizerConfig, overrides=[*TINY_TOKENIZER, "scales=[2,4,8]"]))
    tok.eval().save_pretrained(tmp_path / "tok3")
    run = tmp_path / "run3"
    argv = ["train", "--data", str(world / "data"), "--tokenizer", str(tmp_path / "tok3"),
            "--out", str(run), *TINY, "train.eval_every=0", "train.sample_every=0"]  # fmt: skip
    assert main([*argv, "model.ode_steps=[3,3,2,1]", "model.flow_weights=[0.5,0.5,1,2]"]) == 0
    err = capsys.readouterr().err
    assert "model.ode_steps: [3, 3, 2, 1] -> [3, 3, 1]" in err
    assert "model.flow_weights: [0.5, 0.5, 1.0, 2.0] -> [0.5, 0.5, 2.0]" in err
    assert "rollout.omega_scale: [1.0, 1.0, 0.5, 0.25] -> [1.0, 1.0, 0.25]" in err
    model = WorldModel.from_pretrained(run / "model")
    assert list(model.cfg.scales) == [2, 4, 8] and list(model.cfg.ode_steps) == [3, 3, 1]
    chosen = ["model.scales=[2,4,8]", "model.ode_steps=[1,2,3]", "rollout.omega_scale=[1,1,1]"]
    assert main([*argv[:6], str(tmp_path / "run3b"), *argv[7:], *chosen]) == 0
    assert "refitted" not in capsys.readouterr().err
    assert list(WorldModel.from_pretrained(tmp_path / "run3b" / "model").cfg.ode_steps) == [1, 2, 3]
