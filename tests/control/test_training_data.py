"""A trained model keeps what it was trained on (``training_data.json``), so an environment on
another store normalises the actions as training did and says so; a store whose frames the
tokenizer cannot take is refused when the environment is made (careless import report I3, I4)."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

from sampo.control import WorldModelEnv
from sampo.control.loading import load_world
from sampo.world.training_data import FILE, read_training_data, write_training_data
from tests.helpers.task_world import tiny_world


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    root = tmp_path_factory.mktemp("trained")
    model, tok, store = tiny_world(root)
    model.save_pretrained(root / "model", tokenizer=tok)
    write_training_data(root / "model", store)
    return root / "model", store


def test_the_record_is_read_back_and_refuses_a_broken_file(saved, tmp_path):
    path, store = saved
    rec = read_training_data(path)
    assert rec.meta.action_high == store.meta.action_high and rec.meta.noop_action == [0.0, 0.0]
    model, _ = load_world(path)
    assert model.training_meta.action_low == store.meta.action_low
    from sampo.world import WorldModel

    plain = WorldModel.from_pretrained(path)  # every loader attaches it, not only load_world
    assert plain.training_meta.action_high == store.meta.action_high
    broken = tmp_path / "broken"
    shutil.copytree(path, broken)
    (broken / FILE).write_text('{"meta": {"format": "nope"}}')
    with pytest.raises(ValueError, match=f"{FILE}: field 'format'"):
        load_world(broken)


def test_another_store_is_normalised_as_training_was_with_a_warning(saved):
    path, store = saved
    model, tok = load_world(path)
    same = WorldModelEnv(model, tok, store, terminate_on_success=False)
    wider = dataclasses.replace(
        store.meta, action_low=[2 * x for x in store.meta.action_low],
        action_high=[2 * x for x in store.meta.action_high],
    )  # fmt: skip
    with pytest.warns(UserWarning, match="actions are normalised as in training"):
        other = WorldModelEnv(model, tok, wider, terminate_on_success=False)
    assert np.array_equal(other.action_space.high, same.action_space.high)
    a = np.array([1.5, -0.5], np.float32)
    assert np.array_equal(other.world.center(a), same.world.center(a))


def test_a_store_of_another_frame_size_is_refused_at_construction(saved):
    path, store = saved
    model, tok = load_world(path)
    big = dataclasses.replace(store.meta, image_shape=(96, 128, 3))
    with pytest.raises(ValueError, match=r"field 'image_shape': frames are \(96, 128, 3\)"):
        WorldModelEnv(model, tok, big)


def test_eval_normalises_actions_as_training_did(saved, tmp_path):
    """The same model on the same store gets the same actions in sampo eval as in the env."""
    from types import SimpleNamespace

    import torch

    from sampo.evaluation.loading import load

    path, store = saved
    other = tmp_path / "model"
    shutil.copytree(path, other)
    wide = dataclasses.replace(store.meta, action_low=[-9.0, -9.0], action_high=[9.0, 9.0])
    write_training_data(other, SimpleNamespace(meta=wide, root=store.root))
    with pytest.warns(UserWarning, match="actions are normalised as in training"):
        got = load(other, store.root, torch.device("cpu"))
    assert got.actions.action_high == [9.0, 9.0]
    assert load(path, store.root, torch.device("cpu")).actions.action_high == store.meta.action_high
