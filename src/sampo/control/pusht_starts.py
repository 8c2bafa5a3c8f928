"""Real context frames for the resets of an imagined PushT environment that has no episode
store: the start of a real ``gym-pusht`` episode.

A reset draws a seed from the environment's ``np_random``, resets the simulator with it and
holds the agent still for ``Tc - 1`` steps (the no-op command, a zero relative command, as the
hold policy of the data collection and ``sampo simulate``'s warm-up do); the ``Tc`` frames, the
zero commands between them and the agent's position of the last frame are the context. So
``sampo.pretrained("pusht").env()`` resets like any Gymnasium environment (and passes its
checker) without a dataset.
"""

from __future__ import annotations

import numpy as np

from sampo.control.reset_context import Context


class PushTStarts:
    """``starts(rng, tc) -> Context``: see the module docstring. The simulator is made on the
    first call, rendering at ``image_size`` (the dataset's frame side)."""

    def __init__(self, image_size: int) -> None:
        self.image_size = int(image_size)
        self._env = None

    def __call__(self, rng: np.random.Generator, tc: int) -> Context:
        from sampo.control.pusht_sim import hold_still, make_env

        if self._env is None:
            self._env = make_env(self.image_size)
        obs, _ = self._env.reset(seed=int(rng.integers(2**31 - 1)))
        frames, obs = hold_still(self._env, obs, tc - 1)
        state = np.asarray(obs["agent_pos"], np.float32)
        return Context(np.stack(frames), np.zeros((tc - 1, 2), np.float32), state, -1, 0)


def pusht_starts_for(meta) -> PushTStarts | None:
    """The starts of a dataset collected from gym-pusht (``meta.source``), else None."""
    if str(meta.source or "").startswith("gym-pusht") and meta.action_dim == 2:
        return PushTStarts(int(meta.image_shape[0]))
    return None
