"""Mistakes a hurried user makes get a one-line error naming the flag or key, before any work
and without leaving files behind: NaN / infinite settings, negative seeds, a dataset as the
quickstart's output, ODE steps that do not fit the model's scales, an unknown device, an encoder
quality out of range, a context longer than the episode."""

from __future__ import annotations

import math

import pytest

from sampo.cli import main
from sampo.core.config import ConfigError, check_finite, load_config
from sampo.data.pusht import CollectConfig
from sampo.evaluation.context import resolve_device
from sampo.world.config import WorldModelConfig, check_ode_steps
from tests.helpers.cli import one_line_error
from tests.helpers.pusht_world import save_pusht_checkpoint, write_pusht_store


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", ".nan"])
def test_non_finite_settings_are_refused_naming_the_key(value):
    with pytest.raises(ConfigError, match=r"^weights\.random: must be a finite number"):
        load_config(CollectConfig, overrides=[f"weights.random={value}"])
    with pytest.raises(ConfigError, match=r"^max_command: must be a finite number"):
        load_config(CollectConfig, overrides=[f"max_command={value}"])
    load_config(CollectConfig, overrides=["max_command=50.5"])  # a finite float is fine


def test_check_finite_walks_nested_lists_and_dicts():
    from dataclasses import dataclass, field

    @dataclass
    class Inner:
        xs: list[float] = field(default_factory=lambda: [1.0, math.inf])

    @dataclass
    class Outer:
        inner: Inner = field(default_factory=Inner)
        table: dict[str, float] = field(default_factory=lambda: {"a": 0.0})

    with pytest.raises(ConfigError, match=r"^inner\.xs\[1\]: must be a finite number, got inf"):
        check_finite(Outer())
    check_finite(Outer(inner=Inner(xs=[1.0, 2.0])))
    with pytest.raises(ConfigError, match=r"^table\.a:"):
        check_finite(Outer(inner=Inner(xs=[]), table={"a": math.nan}))


def test_train_refuses_nan_before_touching_the_output(tmp_path, capsys):
    out = tmp_path / "run"
    for item in ("model.lambda_roll=inf", "train.weight_decay=nan", "train.grad_clip=nan"):
        msg = one_line_error(capsys, "train", "--data", str(tmp_path / "none"), "--tokenizer",
                              str(tmp_path / "tk"), "--out", str(out), item)  # fmt: skip
        assert msg.endswith("must be a finite number, got " + item.split("=")[1])
        assert item.split("=")[0] in msg
    assert not out.exists()


def test_negative_seed_and_dataset_as_quickstart_output(tmp_path, capsys):
    out = tmp_path / "c1"
    assert "seed: must be >= 0" in one_line_error(
        capsys, "collect", "pusht", "--out", str(out), "--episodes", "2", "--seed", "-1"
    )
    assert not out.exists()  # a later, correct collect into c1 is not blocked
    store = write_pusht_store(tmp_path / "data")
    msg = one_line_error(capsys, "quickstart", "--out", str(store), "--episodes", "3")
    assert "holds meta.json" in msg and str(store) + "-quickstart" in msg
    assert not (store / "quickstart.json").exists() and not (store / "data").exists()


def test_ode_steps_must_give_one_count_per_scale():
    cfg = WorldModelConfig()
    n = cfg.num_scales
    check_ode_steps(None, cfg)
    check_ode_steps([], cfg)
    check_ode_steps([2] * n, cfg)
    with pytest.raises(ConfigError, match=rf"--ode-steps: needs {n} entries"):
        check_ode_steps([1, 2], cfg)
    with pytest.raises(ConfigError, match=rf"--ode-steps: needs {n} entries"):
        check_ode_steps([1] * (n + 2), cfg)
    with pytest.raises(ConfigError, match=r"ode_steps: entries must be integers >= 1"):
        check_ode_steps([0] * n, cfg, "ode_steps")


def test_rollout_flags_are_checked_against_the_model_and_episode(tmp_path, capsys):
    model = save_pusht_checkpoint(tmp_path / "m")
    store = write_pusht_store(tmp_path / "data")
    base = ["rollout", str(model), "--data", str(store), "--out", str(tmp_path / "r.mp4")]
    assert "--ode-steps: needs" in one_line_error(capsys, *base, "--ode-steps", "1", "2")
    with pytest.raises(SystemExit) as exit_:  # a usage error of the parser, as for any flag
        main([*base, "--ode-steps", "0", "0", "0", "0"])
    assert exit_.value.code == 2
    assert "--ode-steps: ODE steps must be >= 1" in capsys.readouterr().err
    for bad_out in (tmp_path / "r.avi", tmp_path):  # another container, or a directory
        line = one_line_error(capsys, *base[:-1], str(bad_out))
        assert "give a file name ending in .mp4" in line and not (tmp_path / "r.mp4").exists()
    for tc in ("0", "500"):
        assert one_line_error(capsys, *base, "--context", tc).startswith(
            "sampo rollout: error: --context: must be in 1 .."
        )
    assert not (tmp_path / "r.mp4").exists()


def test_device_names_are_checked():
    assert resolve_device("cpu").type == "cpu"
    with pytest.raises(ValueError, match="--device: must be cpu, cuda, cuda:N or auto"):
        resolve_device("cdua")
    with pytest.raises(ValueError, match="--device: must be"):
        resolve_device("meta")
    import torch

    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            resolve_device("cuda")


def test_export_refuses_an_encoder_quality_out_of_range(tmp_path, capsys):
    store = write_pusht_store(tmp_path / "data")
    for crf in ("-3", "999"):
        msg = one_line_error(capsys, "export", "lerobot", str(store), "--out",
                              str(tmp_path / "ex"), "--crf", crf)  # fmt: skip
        assert "--crf: must be in 0 .. 63" in msg
    assert not (tmp_path / "ex").exists()


def test_eval_takes_a_shipped_model_by_name(tmp_path, capsys):
    # resolved like train --init / rollout / distill; an unknown name is a one-line error
    msg = one_line_error(capsys, "eval", "pretrained:nosuch", "--data", str(tmp_path / "d"),
                         "--out", str(tmp_path / "ev"))  # fmt: skip
    assert "nosuch" in msg and "checkpoint not found" not in msg


def test_frames_of_another_size_name_the_store_before_any_episode(tmp_path, capsys):
    from sampo.data.pusht import CollectConfig, collect_pusht

    small = tmp_path / "d32"
    cfg = CollectConfig(episodes=2, steps=4, workers=0, image_size=32, val_fraction=0.0,
                        test_fraction=0.5)  # fmt: skip
    collect_pusht(small, cfg, progress=False)
    model = save_pusht_checkpoint(tmp_path / "m")  # its tokenizer takes 64 x 64 frames
    want = f"{small / 'meta.json'}: field 'image_shape'"
    out = tmp_path / "o"
    assert want in one_line_error(capsys, "rollout", str(model), "--data", str(small), "--out",
                                  str(tmp_path / "r.mp4"))  # fmt: skip
    assert want in one_line_error(capsys, "simulate", str(model), "--data", str(small), "--out",
                                  str(out), "--episodes", "1")  # fmt: skip
    assert want in one_line_error(capsys, "plan", str(model), "--data", str(small), "--out",
                                  str(out), "--episodes", "1")  # fmt: skip
    assert not out.exists() and not (tmp_path / "r.mp4").exists()


def test_protocol_typos_fail_before_the_work_that_needs_them(tmp_path, capsys):
    out = tmp_path / "t5"
    msg = one_line_error(capsys, "reproduce", "table5", "--out", str(out), "num_vidoes=3")
    assert "num_vidoes" in msg and "Did you mean" in msg
    assert "unknown protocol 'nosuch'" in one_line_error(
        capsys, "reproduce", "table5", "--out", str(out), "--protocol", "nosuch"
    )
    assert not out.exists()  # nothing collected, nothing trained
    imp = tmp_path / "im"
    assert "unknown protocol 'nosuch'" in one_line_error(
        capsys, "import", "video", str(tmp_path / "src"), "--out", str(imp), "--protocol", "nosuch"
    )
    assert not imp.exists()


@pytest.mark.parametrize(
    "command, flag",
    [("rollout", "--ode-steps"), ("play", "--ode-steps"), ("simulate", "--ode-steps"),
     ("plan", "--plan-ode-steps")],
)  # fmt: skip
def test_every_command_reads_ode_steps_in_both_spellings(command, flag):
    from sampo.cli import build_parser
    from sampo.cli.common import join_ode_steps

    def parse(*tokens, after=()):
        needs = {"rollout": ["--data", "d", "--out", "o.mp4"], "play": []}
        argv = [command, *needs.get(command, ["--out", "o"]), flag, *tokens, *after]
        return build_parser().parse_known_args(join_ode_steps(argv))

    def parsed(*tokens):
        return getattr(parse(*tokens)[0], flag[2:].replace("-", "_"))

    assert parsed("4", "4", "3", "3") == parsed("4,4,3,3") == parsed("4,4", "3,3") == [4, 4, 3, 3]
    assert parsed("model") == []
    for bad in (["2,x"], ["0,2"], [","]):
        with pytest.raises(SystemExit):
            parsed(*bad)
    # what follows the flag stays itself: CHECKPOINT, then model.KEY=VALUE
    args, extra = parse("2", "2", "2", "2", after=("ckpt", "model.action_guidance=2"))
    assert getattr(args, flag[2:].replace("-", "_")) == [2, 2, 2, 2]
    assert args.checkpoint == "ckpt" and extra + list(args.inference or []) == [
        "model.action_guidance=2"
    ]


def test_eval_refuses_repeated_seeds_and_short_runs_say_how_to_warm_up(tmp_path, capsys):
    model = save_pusht_checkpoint(tmp_path / "m")
    store = write_pusht_store(tmp_path / "data")
    line = one_line_error(capsys, "eval", str(model), "--data", str(store), "--out",
                          str(tmp_path / "ev"), "--seeds", "0", "0")  # fmt: skip
    assert "--seeds: need distinct seeds" in line and not (tmp_path / "ev").exists()
    from sampo.world.train_config import load_world_config

    with pytest.raises(ConfigError, match=r"set train.warmup_steps=0"):
        load_world_config(None, ["train.steps=2"])  # the default warm-up is longer


def test_usage_errors_name_the_command_and_what_is_missing(tmp_path, capsys):
    line = one_line_error(capsys, "eval", "--data", str(tmp_path), "--out", str(tmp_path / "ev"))
    assert line.startswith("sampo eval: error: CHECKPOINT: give the world model")
    line = one_line_error(capsys, "eval", "model.x=1", "--data", str(tmp_path), "--out",
                          str(tmp_path / "ev"))  # fmt: skip
    assert "CHECKPOINT: give the world model" in line
    odd = tmp_path / "lr=1e-3"  # a path with '=' is a checkpoint, not an override
    line = one_line_error(capsys, "eval", str(odd), "--data", str(tmp_path), "--out",
                          str(tmp_path / "ev"))  # fmt: skip
    assert "lr=1e-3: checkpoint not found" in line
    with pytest.raises(SystemExit):
        main(["collect", "pusht", "--out", str(tmp_path / "c"), "steps"])
    err = capsys.readouterr().err
    assert "sampo collect: error: unrecognized arguments:" in err, err
    # quickstart takes section.key=value overrides since careless report C14; a stray word is one
    line = one_line_error(capsys, "quickstart", "--out", str(tmp_path / "q"), "steps")
    assert "override 'steps': expected section.key=value" in line
    assert not list(tmp_path.iterdir())


def test_bad_source_values_name_the_flag_file_or_field(tmp_path, capsys):
    """Careless report 18-19: each error names what is wrong, not a later consequence."""
    import json

    import numpy as np

    store = write_pusht_store(tmp_path / "data", episodes=2, steps=4)
    lr = tmp_path / "lr"
    assert main(["export", "lerobot", str(store), "--out", str(lr), "--vcodec", "libx264"]) == 0
    info = json.loads((lr / "meta/info.json").read_text())
    (lr / "meta/info.json").write_text(json.dumps({**info, "fps": "abc"}))
    line = one_line_error(capsys, "import", "lerobot", str(lr), "--out", str(tmp_path / "i1"))
    assert "info.json: field 'fps': must be a positive number, got 'abc'" in line
    fake = tmp_path / "v.mp4"
    fake.write_text("not a video")
    line = one_line_error(capsys, "import", "video", str(fake), "--out", str(tmp_path / "i2"))
    assert "v.mp4: not a readable video" in line
    line = one_line_error(capsys, "import", "video", str(fake), "--out", str(tmp_path / "i3"),
                          "--fps", "nan")  # fmt: skip
    assert "--fps must be a positive number, got nan" in line
    line = one_line_error(capsys, "collect", "pusht", "--out", str(tmp_path / "c"), "--episodes",
                          "1", "max_command=-5")  # fmt: skip
    assert "max_command: must be > 0" in line
    np.save(tmp_path / "a.npy", np.array([["a", "b"]]))
    model = save_pusht_checkpoint(tmp_path / "m")
    out = str(tmp_path / "r.mp4")
    line = one_line_error(capsys, "rollout", str(model), "--data", str(store), "--out", out,
                          "--actions", str(tmp_path / "a.npy"))  # fmt: skip
    assert "a.npy: actions must be numbers" in line
    assert not any((tmp_path / n).exists() for n in ("i1", "i2", "i3", "c", "r.mp4"))


def test_a_file_is_not_a_dataset_directory(tmp_path, capsys):
    path = tmp_path / "afile"
    path.write_text("x")
    assert "afile: is a file, not a dataset directory" in one_line_error(capsys, "info", str(path))


def test_a_protocol_misfit_after_import_says_how_to_reimport(tmp_path, capsys):
    import numpy as np

    from sampo.core.media import save_video

    rng = np.random.default_rng(0)
    video = save_video((rng.random((30, 64, 64, 3)) * 255).astype(np.uint8), tmp_path / "v.mp4")
    line = one_line_error(capsys, "import", "video", str(video), "--out", str(tmp_path / "i"),
                          "--protocol", "pusht", "--quiet")  # fmt: skip
    assert "split 'test' is empty" in line and "with --split test" in line


@pytest.mark.parametrize("reason, status", [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_stopped_training_exits_as_its_signal_says(tmp_path, capsys, monkeypatch, reason, status):
    """train, train-tokenizer: a run stopped by a signal (its checkpoint written) exits 130 / 143,
    not 0, so a scheduler sees that it did not finish."""
    from types import SimpleNamespace

    import sampo.tokenizer.train
    import sampo.world.train
    from sampo.tokenizer.train import TrainingInterrupted

    result = SimpleNamespace(status="interrupted", step=7, stop_reason=reason, final_loss=1.0,
                             eval={}, clips_per_s=1.0)  # fmt: skip

    def stopped_tokenizer(*a, **k):
        raise TrainingInterrupted("stopped at step 7", result)

    monkeypatch.setattr(sampo.tokenizer.train, "train_tokenizer", stopped_tokenizer)
    monkeypatch.setattr(sampo.world.train, "train_world_model", lambda *a, **k: result)
    store = write_pusht_store(tmp_path / "data", episodes=2, steps=4)
    assert main(["train-tokenizer", "--data", str(store), "--out", str(tmp_path / "t")]) == status
    tok = tmp_path / "tok"
    from tests.helpers.tiny_world import tiny_tokenizer

    tiny_tokenizer().save_pretrained(tok)
    argv = ["train", "--data", str(store), "--tokenizer", str(tok), "--out", str(tmp_path / "w")]
    assert main(argv) == status


@pytest.mark.parametrize(
    "flags,want",
    [
        ([], (48, 8, 4)),
        (["--vp2"], (200, 10, 1)),
        (["--vp2", "--samples", "2", "--horizon", "1"], (2, 1, 1)),  # explicit flags win
        (["--horizon", "2"], (48, 2, 2)),  # the default replan stays within H
        (["--replan", "3", "--vp2"], (200, 10, 3)),
    ],
)
def test_plan_flags_win_over_vp2_and_the_defaults(monkeypatch, tmp_path, flags, want):
    """careless report 2026-12-25 B3: --vp2 had replaced explicit --samples / --horizon."""
    import sampo.evaluation.mpc_eval as mpc_eval

    seen = {}

    def fake_plan(checkpoint, data, out, cfg, progress=True):
        seen["cfg"] = cfg
        raise ValueError("stop here")

    monkeypatch.setattr(mpc_eval, "plan", fake_plan)
    assert main(["plan", "ckpt", "--out", str(tmp_path / "p"), *flags]) == 2
    cfg = seen["cfg"]
    assert (cfg.samples, cfg.horizon, cfg.replan_every) == want


def test_plan_refuses_a_method_given_twice(tmp_path, capsys):
    code = main(["plan", "ckpt", "--out", str(tmp_path / "p"), "--methods", "random", "random"])
    assert code == 2 and "--methods: each method once" in capsys.readouterr().err


def test_the_oracle_budget_is_checked_only_where_the_oracle_runs():
    """careless report 2026-12-25: --oracle-samples 0 was refused with --methods random."""
    from sampo.evaluation.mpc_eval import PlanEvalConfig

    PlanEvalConfig(methods=["random"], oracle_samples=0).validate()
    with pytest.raises(ConfigError, match="oracle_samples"):
        PlanEvalConfig(methods=["random", "oracle"], oracle_samples=0).validate()


def test_importing_a_sampo_store_says_it_is_one(tmp_path, capsys):
    """Careless report C15: a sampo store given to `sampo import` is named as one, whatever the
    format asked for, instead of "meta/info.json not found"."""
    store = write_pusht_store(tmp_path / "data", episodes=2, steps=4)
    for fmt in ("lerobot", "video"):
        line = one_line_error(capsys, "import", fmt, str(store), "--out", str(tmp_path / fmt))
        assert "already a sampo episode store" in line and str(store) in line
        assert not (tmp_path / fmt).exists()
