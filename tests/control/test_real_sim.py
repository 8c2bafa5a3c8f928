"""Real gym-pusht episodes: chunked runs, state cloning, the oracle MPC, graded policies."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from sampo.control.oracle_mpc import ORACLE_DEFAULTS, OracleConfig, OracleMPC, pose_distance
from sampo.control.pusht_policies import PolicyConfig, make_camera_policy
from sampo.control.real_sim import (
    RealSimConfig,
    clone_state,
    coverage,
    episode_seeds,
    evaluate_policies,
    make_env,
    restore_state,
    run_episode,
    set_scene,
)
from sampo.data.pusht_detect import GOAL_POSE


def _obs(env):
    return np.concatenate([np.array(env.agent.position), np.array(env.block.position)])


def test_restored_state_replays_identically_and_into_another_env():
    env, other = make_env(96, "state"), make_env(96, "state")
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    for _ in range(10):
        env.step(np.array(env.block.position) + rng.normal(0, 20, 2))
    state = clone_state(env)
    acts = [np.array(env.block.position) + rng.normal(0, 40, 2) for _ in range(12)]
    runs = []
    for target in (env, env, other):
        restore_state(target, state)
        runs.append([(target.step(a), _obs(target))[1] for a in acts])
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0], runs[2])


def test_a_state_saved_without_contacts_continues_bit_for_bit():
    env = make_env(96, "state")
    env.reset(seed=4)
    for _ in range(5):
        env.step(np.array([40.0, 40.0]))  # away from the block: no contacts
    assert not env.space._get_arbiters()
    state = clone_state(env)
    block = np.array(env.block.position)
    acts = [block + d for d in np.linspace([-90.0, 0.0], [0.0, 40.0], 15)]  # goes and pushes
    ref = [(env.step(a), _obs(env))[1] for a in acts]
    restore_state(env, state)
    np.testing.assert_array_equal(ref, [(env.step(a), _obs(env))[1] for a in acts])
    assert np.linalg.norm(np.array(env.block.position) - block) > 1.0  # it did push


def test_set_scene_puts_the_block_exactly_where_asked():
    env = make_env(64)
    set_scene(env, np.array([100.0, 100.0]), np.array([300.0, 220.0, 1.2]))
    np.testing.assert_allclose(env.block.position, [300.0, 220.0], atol=1e-9)
    assert env.block.angle == pytest.approx(1.2)
    set_scene(env, np.array([100.0, 100.0]), GOAL_POSE)
    assert coverage(env) > 0.99
    with pytest.raises(ValueError, match="block_pose"):
        set_scene(env, np.array([1.0, 2.0]), np.array([1.0, np.nan, 0.0]))


def test_set_scene_renders_the_asked_pose_whatever_came_before():
    # the random reset inside set_scene, and the scene before it, differ from call to call; the
    # rendered frame of the asked scene must not (the renderer draws the shapes' cached geometry)
    env, rng, frames = make_env(96), np.random.default_rng(0), []
    for _ in range(12):
        set_scene(env, np.array([60.0, 450.0]), rng.uniform([120, 120, -np.pi], [390, 390, np.pi]))
        set_scene(env, np.array([60.0, 450.0]), GOAL_POSE + np.array([8.0, -5.0, 0.2]))
        frames.append(env.get_obs()["pixels"])
    env.close()
    assert all(np.array_equal(frames[0], f) for f in frames[1:])


def test_run_episode_records_a_reproducible_chunked_run():
    env = make_env(64)
    pol = make_camera_policy("pose_pusher", PolicyConfig(chunk=3))
    es, ps = episode_seeds(0, 1)
    a = run_episode(pol, env, 10, es, ps)
    b = run_episode(pol, env, 10, es, ps)
    assert a.frames.shape == (11, 64, 64, 3) and a.actions.shape == (10, 2)
    assert a.coverage.shape == a.rewards.shape == (10,)
    np.testing.assert_array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_allclose(a.rewards, np.clip(a.coverage / 0.95, 0, 1))
    # starting on the goal is an immediate success, and the episode ends there
    done = run_episode(pol, env, 10, es, ps, scene=(np.array([60.0, 60.0]), GOAL_POSE))
    assert done.success and len(done.rewards) == 1 and done.final_coverage > 0.95
    bad = lambda obs: np.zeros((3,))  # noqa: E731
    with pytest.raises(ValueError, match=r"\(L, 2\)"):
        run_episode(bad, env, 5, es, ps)


# near the goal, shifted and turned: short episodes can show progress
SCENES = [
    (np.array([120.0, 400.0]), np.array([300.0, 230.0, np.pi / 4 + 0.6])),
    (np.array([400.0, 120.0]), np.array([215.0, 290.0, np.pi / 4 - 0.5])),
]


def test_oracle_mpc_beats_random_on_final_coverage():
    """Measured (lightly loaded machine, 32 samples x 2 iterations, H = 8): oracle 0.69 / 0.94
    final coverage after 24 steps from 0.19 / 0.24, random 0.19 / 0.24."""
    env = make_env(64)
    oracle = OracleMPC(
        OracleConfig(planner=replace(ORACLE_DEFAULTS, samples=32, iterations=2, elites=4))
    )
    rand = make_camera_policy("random")
    t0 = time.time()
    fo = [
        run_episode(oracle, env, 24, 0, i, scene=s, record_frames=False)
        for i, s in enumerate(SCENES)
    ]
    fr = [
        run_episode(rand, env, 24, 0, i, scene=s, record_frames=False) for i, s in enumerate(SCENES)
    ]
    mo = np.mean([r.final_coverage for r in fo])
    mr = np.mean([r.final_coverage for r in fr])
    assert mo > mr + 0.3, (mo, mr)
    for r in fo:  # and the T's pose is closer to the goal's
        assert pose_distance(r.block_pose[-1]) < pose_distance(r.block_pose[0]) - 10
    assert oracle.decisions == int(np.ceil(len(fo[-1].rewards) / 4))
    assert time.time() - t0 < 120


@pytest.mark.slow
def test_graded_policies_are_ordered_on_the_real_simulator():
    """Mean final coverage over 4 episodes of 120 steps from gym-pusht's random initial states."""
    names = ("pose_pusher", "pose_pusher_noise60", "random", "hold")
    pols = {n: make_camera_policy(n) for n in names}
    scores, _ = evaluate_policies(
        pols, RealSimConfig(episodes=4, steps=120, image_size=64, record_frames=False)
    )
    fc = {n: scores[n]["final_coverage"] for n in names}
    assert fc["pose_pusher"] > fc["pose_pusher_noise60"] + 0.1, fc
    assert fc["pose_pusher_noise60"] > max(fc["random"], fc["hold"]), fc
