"""The coverage read from a frame (detector pose, scored by gym-pusht) matches the coverage that
gym-pusht reports for the state it rendered; a frame without the block scores 0, not found."""

from __future__ import annotations

import numpy as np
import pytest

from sampo.control.frame_coverage import FrameCoverage
from sampo.control.real_sim import coverage, make_env, set_scene
from sampo.data.pusht_detect import GOAL_POSE

# |coverage from the frame - gym-pusht's|: at most TOLERANCE, median at most MEDIAN (measured on
# 200 states around the goal: median 0.005 / 0.008, 95th percentile 0.021 / 0.043, max 0.048 /
# 0.045 at 96 / 64 px; the detector's pose error, module doc of sampo.control.frame_coverage)
TOLERANCE, MEDIAN = 0.06, 0.015


@pytest.fixture(scope="module")
def scorer():
    fc = FrameCoverage()
    yield fc
    fc.close()


@pytest.mark.parametrize("size", [96, 64])
def test_frame_coverage_matches_gym_pusht_at_known_states(scorer, size):
    env, rng = make_env(size), np.random.default_rng(0)
    frames, truth = [], []
    for k in range(24):  # around the goal (coverage from ~0 to 1) and far from it (0)
        spread = np.array([25.0, 25.0, 0.35]) * (k % 4)
        pose = GOAL_POSE + rng.normal(0, 1, 3) * spread if k % 6 else rng.uniform(
            [120, 120, -np.pi], [390, 390, np.pi]
        )  # fmt: skip
        set_scene(env, np.array([60.0, 450.0]), pose)
        frames.append(env.get_obs()["pixels"])
        truth.append(coverage(env))
    env.close()
    truth = np.array(truth)
    assert truth.min() < 0.05 and truth.max() > 0.95 and np.sum((truth > 0.2) & (truth < 0.8)) >= 5
    got, found = scorer(np.stack(frames))
    assert got.shape == (24,) and found.all()
    np.testing.assert_allclose(got, truth, atol=TOLERANCE)
    assert np.median(np.abs(got - truth)) <= MEDIAN
    # gym-pusht's success rule on the same numbers: coverage above its threshold
    assert scorer.threshold == pytest.approx(0.95)
    np.testing.assert_array_equal(scorer.success(got), got > 0.95)
    # one frame at a time gives the same as the batch
    one, ok = scorer(frames[3])
    assert one.shape == () and bool(ok) and float(one) == pytest.approx(got[3])


def test_a_frame_without_the_block_scores_zero_and_is_flagged(scorer):
    env = make_env(64)
    set_scene(env, np.array([60.0, 450.0]), GOAL_POSE)  # a full cover, then the block erased
    frame = env.get_obs()["pixels"]
    env.close()
    blank = np.full_like(frame, 255)
    got, found = scorer(np.stack([frame, blank]))
    assert found.tolist() == [True, False]
    assert got[0] > 0.95 and got[1] == 0.0
    # masked frames are not scored
    from sampo.data.pusht_detect import detect

    cov, found = scorer.of_detection(detect(np.stack([frame, frame])), np.array([False, True]))
    assert cov[0] == 0.0 and cov[1] > 0.95 and found.all()
