"""``sampo simulate`` and ``sampo plan`` end to end on a tiny random-weight PushT model and a
real gym-pusht store of a few short episodes: the documented files and keys, the same initial
states in the real runs, resuming, and one-line errors for bad checkpoints and data."""

from __future__ import annotations

import functools
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from sampo.cli import main
from sampo.control.real_sim import coverage, episode_seeds, make_env
from tests.helpers.cli import one_line_error
from tests.helpers.pusht_world import save_pusht_checkpoint, write_pusht_store
from tests.helpers.task_world import task_model, write_task_store
from tests.helpers.tiny_world import tiny_tokenizer


@pytest.fixture(scope="module")
def pusht(tmp_path_factory):
    root = tmp_path_factory.mktemp("pusht")
    store = write_pusht_store(root / "data")
    run = root / "run"  # a `sampo train` run directory: model/ and config.yaml naming the data
    save_pusht_checkpoint(run / "model")
    (run / "config.yaml").write_text(yaml.safe_dump({"data": {"dir": str(store)}}))
    return root, store, run


def test_simulate_writes_the_ranking_of_real_and_imagined_runs(pusht, capsys, monkeypatch):
    root, store, run = pusht
    out = root / "sim"
    args = ["simulate", str(run), "--out", str(out), "--episodes", "2", "--steps", "4",
            "--chunk", "2", "--policies", "pose_pusher", "random", "hold", "--batch", "1",
            "--quiet"]  # fmt: skip
    assert main(args) == 0  # --data comes from the run's config.yaml
    r = json.loads((out / "ranking.json").read_text())
    for key in ("spearman", "kendall", "mean_abs_delta", "max_abs_delta", "policies"):
        assert key in r
    assert list(r["policies"]) == ["pose_pusher", "random", "hold"]
    for p in r["policies"].values():
        for side in ("real", "imagined"):
            s = p[side]
            assert 0.0 <= s["final_coverage"] <= 1.0 and 0.0 <= s["success"] <= 1.0
            assert len(s["per_episode_final_coverage"]) == 2
        assert p["abs_delta"] == pytest.approx(
            100 * abs(p["real"]["final_coverage"] - p["imagined"]["final_coverage"])
        )
        assert len(p["videos"]) == 1 and Path(p["videos"][0]).exists()
    deltas = [p["abs_delta"] for p in r["policies"].values()]
    assert r["mean_abs_delta"] == pytest.approx(np.mean(deltas))
    assert r["max_abs_delta"] == pytest.approx(max(deltas))
    assert r["heads"] == {"reward": True, "success": True, "proprio": True}
    assert (out / "ranking.md").read_text().count("| hold |") == 1
    assert (out / "ranking_scatter.png").stat().st_size > 1000
    # the ranking by horizon: k = 4 (the run's steps) is the final-coverage ranking's figures
    hz = r["by_horizon"]
    assert [h["steps"] for h in hz] == [4]
    assert hz[-1]["mean_abs_delta"] == pytest.approx(r["mean_abs_delta"], abs=1e-3)
    assert (out / "ranking_horizon.png").stat().st_size > 1000
    iv = r["spearman_interval"]  # null bounds where every draw ties (possible on 4 steps)
    assert iv["level"] == 0.9 and (iv["low"] is None or -1 <= iv["low"] <= iv["high"] <= 1)
    assert "| k | Spearman" in (out / "ranking.md").read_text()
    # hold leaves the scene as it is: its real final coverage is gym-pusht's initial coverage
    env = make_env(64)
    for i, fc in enumerate(r["policies"]["hold"]["real"]["per_episode_final_coverage"]):
        env.reset(seed=episode_seeds(0, i)[0])
        assert fc == pytest.approx(coverage(env), abs=2e-3)
    # a rerun reuses every policy's cached episodes
    import sampo.evaluation.policy_ranking as pr

    monkeypatch.setattr(pr, "real_runs", lambda *a, **k: pytest.fail("recomputed"))
    capsys.readouterr()
    assert main(args) == 0
    assert "spearman" in capsys.readouterr().out


def test_plan_writes_the_three_controllers(pusht):
    root, store, run = pusht
    out = root / "plan"
    args = ["plan", str(run / "model"), "--data", str(store), "--out", str(out),
            "--episodes", "1", "--steps", "4", "--samples", "4", "--horizon", "2",
            "--iterations", "1", "--replan", "2", "--oracle-samples", "4",
            "--oracle-iterations", "1", "--quiet"]  # fmt: skip
    assert main(args) == 0
    r = json.loads((out / "mpc.json").read_text())
    for method in ("world_model", "oracle", "random"):
        for key in ("return", "success", "final_coverage"):
            assert np.isfinite(r[method][key]), (method, key)
        assert r[method]["steps"] <= 4
    assert r["episodes"] == 1
    assert r["seconds_per_decision"] > 0 and r["world_model"]["decisions_per_episode"] == 2
    assert r["settings"]["objective"] == "shaped" and r["oracle_budget"].startswith("4 samples")
    assert "| world_model |" in (out / "mpc.md").read_text()


def test_bad_inputs_giveone_line_errors(pusht, tmp_path, capsys):
    root, store, run = pusht

    out = str(tmp_path / "o")
    err = functools.partial(one_line_error, capsys)
    assert "not found" in err("simulate", str(tmp_path / "none"), "--out", out)
    bad = tmp_path / "bad"
    save_pusht_checkpoint(bad)
    (bad / "world_model.json").write_text("{not json")
    assert "world_model.json" in err("plan", str(bad), "--data", str(store), "--out", out)
    task = write_task_store(tmp_path / "task")  # not a gym-pusht store
    assert "not gym-pusht" in err("simulate", str(run), "--data", str(task), "--out", out)
    plain = save_pusht_checkpoint(tmp_path / "plain")  # a saved model, no run config beside it
    assert "--data DIR is required" in err("plan", str(plain), "--out", out)
    # the flag the user typed is named, not the setting behind it (careless report 2026-12-25 C7)
    assert "--policies: unknown" in err("simulate", str(run), "--out", out, "--policies", "x", "y")
    assert "--episodes: must be" in err("simulate", str(run), "--out", out, "--episodes", "0")
    assert "--samples:" in err("plan", str(run), "--out", out, "--samples", "0")
    replan = err("plan", str(run), "--out", out, "--horizon", "2", "--replan", "3")
    assert "--replan:" in replan and "replan_every" not in replan
    # checked before any episode runs, and nothing is left behind
    assert "--seed:" in err("simulate", str(run), "--out", out, "--seed", "-5")
    assert "--seed:" in err("plan", str(run), "--out", out, "--seed", "-1")
    assert "--videos:" in err("simulate", str(run), "--out", out, "--videos", "-1")
    assert "not commas" in err("simulate", str(run), "--out", out, "--policies", "hold,random")
    assert "unknown ['x']" in err("simulate", str(run), "--out", out, "--policies", "x")
    assert "--ode-steps: needs" in err("simulate", str(run), "--out", out, "--ode-steps", "1,2")
    assert not Path(out).exists()
    # a dataset (or a run) is never used as the output directory
    for cmd in ("simulate", "plan"):
        msg = err(cmd, str(run), "--out", str(store))
        assert "holds meta.json" in msg and f"sampo {cmd} never writes into it" in msg
    assert "holds config.yaml" in err("simulate", str(run), "--out", str(run))
    note = tmp_path / "note.txt"  # a file as --out (careless report 2026-12-25 C9: raw errno)
    note.write_text("x")
    for cmd in ("simulate", "plan"):
        assert f"{note}: exists and is not a directory" in err(cmd, str(run), "--out", str(note))
    assert not (store / "parts").exists() and not (store / "ranking.json").exists()
    headless = tmp_path / "headless"
    task_model("reward_head=false").save_pretrained(headless, tokenizer=tiny_tokenizer())
    msg = err("simulate", str(headless), "--data", str(store), "--out", out,
              "--imagined-score", "reward")  # fmt: skip
    assert "reward head" in msg and "model.reward_head=true" in msg


def test_simulate_and_plan_default_to_the_shipped_model(tmp_path, monkeypatch, capsys):
    """Without CHECKPOINT (or with ``pretrained:pusht``) both commands run the shipped model,
    whose ``dataset.json`` replaces the episode store: the imagined environments get its state
    statistics (the proprioception head's agent position in world units); cached episodes are
    keyed by the shipped weights too; a bad name or metadata is a one-line error."""
    import sampo.evaluation.policy_ranking as pr
    from sampo.control.pretrained import shipped_dir
    from sampo.evaluation.pusht_world import open_pusht_world

    norm = json.loads((shipped_dir("pusht") / "dataset.json").read_text())["state_norm"]
    world = open_pusht_world()
    assert world.store is None and world.shipped
    assert world.data == shipped_dir("pusht") / "dataset.json"
    assert "weights" in world.resume_keys()
    seen = []
    real_env = pr.WorldModelVectorEnv

    def spy(*args, **kw):
        seen.append((args[2], kw["state_mean"], kw["state_std"]))
        return real_env(*args, **kw)

    monkeypatch.setattr(pr, "WorldModelVectorEnv", spy)
    sim = tmp_path / "sim"
    assert main(["simulate", "pretrained:pusht", "--out", str(sim), "--episodes", "1", "--steps",
                 "2", "--chunk", "2", "--policies", "hold", "random", "--batch", "1",
                 "--videos", "0", "--quiet"]) == 0  # fmt: skip
    assert len(seen) == 2
    for dataset, mean, std in seen:
        assert dataset is not None and not hasattr(dataset, "episode_ids")  # metadata only
        np.testing.assert_allclose(mean, norm["mean"], rtol=1e-6)
        np.testing.assert_allclose(std, norm["std"], rtol=1e-6)
    r = json.loads((sim / "ranking.json").read_text())
    assert Path(r["checkpoint"]) == shipped_dir("pusht") and r["heads"]["proprio"]
    for p in r["policies"].values():
        assert 0.0 <= p["imagined"]["final_coverage"] <= 1.0
    plan = tmp_path / "plan"
    assert main(["plan", "--out", str(plan), "--episodes", "1", "--steps", "2", "--samples",
                 "4", "--horizon", "2", "--iterations", "1", "--replan", "2",
                 "--methods", "world_model", "random", "--quiet"]) == 0  # fmt: skip
    m = json.loads((plan / "mpc.json").read_text())
    assert np.isfinite(m["world_model"]["return"]) and m["data"].endswith("dataset.json")

    err = functools.partial(one_line_error, capsys)
    assert "no shipped model 'nope'" in err("simulate", "pretrained:nope", "--out", str(sim))
    bad = tmp_path / "shipped"
    shutil.copytree(shipped_dir("pusht"), bad)
    meta = json.loads((bad / "dataset.json").read_text())
    meta["state_norm"] = {"mean": [0.0], "std": [1.0]}
    (bad / "dataset.json").write_text(json.dumps(meta))
    msg = err("plan", str(bad), "--out", str(plan))
    assert "dataset.json" in msg and "state_norm" in msg
