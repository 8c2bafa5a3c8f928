"""The imagined environment under Gymnasium's registry: ``gym.make("sampo/WorldModel-v0")`` and
``gym.make_vec("sampo/WorldModel-v0", num_envs=N)``, registered when :mod:`sampo.control` is
imported.

Both take ``checkpoint`` (a saved world model, a ``sampo train`` run directory or
``pretrained:NAME``; the shipped PushT model when left out), ``data`` (the episode store resets
start from; by default a ``sampo train`` run's ``data.dir``, and optional for a shipped model,
which carries its dataset's metadata), ``device`` and
any :class:`~sampo.control.world_spec.WorldEnvConfig` field as a keyword. ``gym.make`` wraps the
environment in Gymnasium's order and passive checkers (no time limit unless
``max_episode_steps`` is given: the environment truncates at its own ``max_episode_steps``);
``gym.make_vec`` builds one batched :class:`~sampo.control.vector_env.WorldModelVectorEnv`, not N
copies stepped one by one.
"""

from __future__ import annotations

import gymnasium as gym

ENV_ID = "sampo/WorldModel-v0"


def _load(checkpoint, device: str):
    """``(Pretrained, None)`` for a shipped model, ``(None, (model, tokenizer))`` otherwise."""
    from sampo.control.pretrained import DATASET_FILE, load_shipped, resolve_checkpoint
    from sampo.control.world_spec import load_world

    path = resolve_checkpoint(checkpoint)
    if (path / DATASET_FILE).is_file():
        return load_shipped(path, device), None
    return None, load_world(path, device)


def _store(checkpoint, data):
    """``data``, else the store of the training run (``data.dir`` of its ``config.yaml``)."""
    from sampo.control.pretrained import resolve_checkpoint, training_store

    if data is not None:
        return data
    found = training_store(resolve_checkpoint(checkpoint))
    if found is None:
        raise ValueError(
            f"data: {checkpoint} is not a shipped model and names no store (no run config.yaml "
            "with data.dir), so its environment needs the episode store it was trained on "
            "(data=PATH)"
        )
    return found


def make_env(checkpoint=None, data=None, device: str = "cpu", **kwargs):
    """The :class:`~sampo.control.world_env.WorldModelEnv` of ``checkpoint`` (the entry point
    of ``gym.make(ENV_ID, ...)``)."""
    from sampo.control.world_env import WorldModelEnv

    shipped, loaded = _load(checkpoint, device)
    if shipped is not None:
        return shipped.env(data, **kwargs)
    return WorldModelEnv(*loaded, _store(checkpoint, data), **kwargs)


def make_vector_env(num_envs: int = 1, checkpoint=None, data=None, device: str = "cpu", **kwargs):
    """The :class:`~sampo.control.vector_env.WorldModelVectorEnv` of ``num_envs`` environments of
    ``checkpoint`` (the vector entry point of ``gym.make_vec(ENV_ID, num_envs, ...)``)."""
    from sampo.control.vector_env import WorldModelVectorEnv

    shipped, loaded = _load(checkpoint, device)
    if shipped is not None:
        return shipped.vector_env(num_envs, data, **kwargs)
    return WorldModelVectorEnv(*loaded, _store(checkpoint, data), num_envs, **kwargs)


def register_envs() -> None:
    """Register :data:`ENV_ID` with Gymnasium (once; importing :mod:`sampo.control` does it)."""
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point=make_env,
        vector_entry_point=make_vector_env,
        max_episode_steps=None,
    )
