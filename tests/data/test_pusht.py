"""PushT collection from the real simulator: reproducible bytes, resume, content, CLI."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest

from sampo.cli import main
from sampo.data.actions import ActionNormalizer
from sampo.data.pusht import CollectConfig, collect_pusht
from sampo.data.store import EpisodeStore


def tree_digest(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != "summary.json":
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


CFG = dict(episodes=3, steps=40, seed=5)


@pytest.fixture(scope="module")
def collected(tmp_path_factory):
    out = tmp_path_factory.mktemp("pusht") / "ds"
    summary = collect_pusht(out, CollectConfig(**CFG, workers=2), progress=False)
    return out, summary


def test_same_seed_same_bytes_whatever_the_workers(collected, tmp_path):
    out, _ = collected
    again = tmp_path / "again"
    collect_pusht(again, CollectConfig(**CFG, workers=0), progress=False)
    assert tree_digest(out) == tree_digest(again)
    other = tmp_path / "other"
    collect_pusht(other, CollectConfig(**{**CFG, "seed": 6}, workers=0), progress=False)
    assert tree_digest(out) != tree_digest(other)


def test_interrupted_collection_resumes_to_the_same_bytes(collected, tmp_path):
    out, _ = collected
    broken = tmp_path / "broken"
    shutil.copytree(out, broken)
    shutil.rmtree(broken / "episodes" / "000001")
    (broken / "episodes" / ".tmp-000001-xyz").mkdir()  # a half-written episode
    meta = json.loads((broken / "meta.json").read_text())
    meta["complete"] = False
    (broken / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="incomplete"):
        EpisodeStore.open(broken)
    collect_pusht(broken, CollectConfig(**CFG, workers=0), progress=False)
    assert tree_digest(broken) == tree_digest(out)


def test_other_settings_into_an_existing_store_are_refused(collected):
    out, _ = collected
    with pytest.raises(ValueError, match="other collection settings"):
        collect_pusht(out, CollectConfig(**{**CFG, "steps": 41}), progress=False)


def test_content_follows_the_next_state_convention(collected):
    out, summary = collected
    store = EpisodeStore.open(out, verify=True)
    assert summary["episodes"] == 3 and summary["frames"] == 3 * 41
    assert store.meta.noop_action == [0.0, 0.0] and store.meta.noop_source == "explicit"
    holds, near_null = [], []
    for i in store.indices:
        ep = store.episode(i)
        assert ep.frames.shape == (41, 64, 64, 3) and ep.actions.shape == (40, 2)
        assert ep.rewards.shape == (40,) and ep.success.shape == (40,) and ep.state.shape == (41, 2)
        # a_t = target_t - agent_t: the stored delta plus the position gives the raw command
        np.testing.assert_allclose(ep.actions + ep.state[:-1], ep.actions_raw, atol=1e-3)
        assert np.abs(ep.actions).max() <= 100.0
        hold = np.asarray(ep.extras["policy"]) == 3
        # hold commands are near-null but not exactly zero (a real controller's jitter), so the
        # no-op residual of ACVF is not zero by construction on them
        assert np.all(np.abs(ep.actions[hold]) < 2.5) and np.all(ep.actions[hold] != 0)
        holds.append(hold)
        near_null.append(ActionNormalizer.from_meta(store.meta).noop_mask(ep.actions))
    holds, near_null = np.concatenate(holds), np.concatenate(near_null)
    assert holds.any() and near_null[holds].mean() > 0.9  # inside the near-null tolerance
    share = summary["policy_share"]
    assert set(share) == {"random", "pusher", "noisy_pusher", "hold", "reach"}
    assert share["reach"] == 0.0  # off by default
    assert 0 < summary["noop_share"] < 1 and summary["contact_share"] > 0


def test_cli_info_json_and_config_errors(collected, capsys):
    out, _ = collected
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    for key in (
        "episodes",
        "frames",
        "action_dim",
        "image_shape",
        "fps",
        "noop_action",
        "action_free",
    ):
        assert key in info
    assert info["action_free"] is False and info["image_shape"] == [64, 64, 3]
    assert main(["collect", "pusht", "--out", str(out) + "x", "episodez=3"]) == 2
    assert "episodez" in capsys.readouterr().err
    assert main(["collect", "pusht", "--out", str(out) + "x", "weights.hold=abc"]) == 2
    assert "weights.hold" in capsys.readouterr().err


def test_zero_reach_weight_keeps_the_settings_of_older_datasets(collected):
    out, _ = collected
    weights = EpisodeStore.open(out).meta.info["collect"]["weights"]
    assert set(weights) == {"random", "pusher", "noisy_pusher", "hold"}  # so they still resume


def test_the_reach_policy_starts_moves_from_rest(tmp_path):
    from sampo.data.pusht import PolicyWeights

    w = PolicyWeights(random=0.0, pusher=0.0, noisy_pusher=0.0, hold=0.0, reach=1.0)
    out = tmp_path / "reach"
    collect_pusht(out, CollectConfig(episodes=2, steps=60, seed=3, weights=w, workers=0),
                  progress=False)  # fmt: skip
    store = EpisodeStore.open(out)
    assert store.meta.info["collect"]["weights"]["reach"] == 1.0
    starts, cos = 0, []
    for i in store.episode_ids():
        ep = store.episode(i)
        p, a = np.asarray(ep.state, np.float64), np.asarray(ep.actions, np.float64)
        assert (np.abs(a) > 0).all(), "standing commands carry the hold jitter, never exact 0"
        for t in range(1, len(a)):
            if np.linalg.norm(p[t] - p[t - 1]) < 1.0 and np.linalg.norm(a[t]) > 30.0:
                starts += 1
                step = p[t + 1] - p[t]
                cos.append(step @ a[t] / (np.linalg.norm(step) * np.linalg.norm(a[t]) + 1e-9))
    # one standing start per stand-and-go cycle (about 5 to 12 steps): the other policies
    # give about one in 150 transitions of the quickstart's data
    assert starts >= 8, starts
    assert np.median(cos) > 0.9, cos  # and the agent sets off along its command
