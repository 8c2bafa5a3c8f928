"""Evaluation protocols: the presets follow the paper's Tables I-III and the conventions of the
papers it compares with; fast variants keep the protocol and shrink only its size; overrides,
YAML files and bad values; which clips a protocol evaluates."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np
import pytest

from sampo.core.config import ConfigError
from sampo.data.store import EpisodeStore
from sampo.evaluation.eval_data import EvalData
from sampo.evaluation.protocols import PROTOCOLS, Protocol, fast_variant, get_protocol
from sampo.metrics.i3d import MIN_FRAMES
from tests.helpers.tiny_world import tiny_tokenizer, write_store

PAPER = ["bair-1-15", "bair-2-28", "bair-2-48", "robonet-2-10", "cityscapes-2-28", "1x-2-10"]


@pytest.mark.parametrize(
    "name, context, horizon, resolution",
    [
        ("bair-1-15", 1, 15, 64),  # Table I: 1 -> 15
        ("robonet-2-10", 2, 10, 64),  # Table I: 2 -> 10
        ("1x-2-10", 2, 10, 256),  # Table II: 2 -> 10 at 256 x 256
        ("bair-2-28", 2, 28, 64),  # Table III: standard 2 -> 28
        ("bair-2-48", 2, 48, 64),  # Table III: extended 2 -> 48
        ("cityscapes-2-28", 2, 28, 128),  # Table III: 128 x 128
    ],
)
def test_paper_presets_have_the_tables_context_horizon_and_resolution(
    name, context, horizon, resolution
):
    p = get_protocol(name)
    assert (p.context, p.horizon, p.resolution) == (context, horizon, resolution)
    assert p.split == "test" and p.clips == "first"  # the test videos, from their first frame
    # every preset can compute FVD: I3D needs MIN_FRAMES frames in each video
    frames = p.context + p.horizon if p.fvd_include_context else p.horizon
    assert frames >= MIN_FRAMES


def test_bair_and_robonet_follow_the_best_of_100_convention():
    for name in ("bair-1-15", "robonet-2-10"):
        p = get_protocol(name)
        assert (p.num_videos, p.samples, p.reduce) == (256, 100, "best")  # 256 test videos
        # iVideoGPT / SAMPO: all 100 samples of every clip enter FVD, context frames included
        # (BAIR: 1 + 15 = 16 frames per video), LPIPS with the VGG backbone
        assert p.fvd_samples_used == 100 and p.fvd_include_context
        assert p.lpips_net == "vgg"


def test_long_horizon_presets_use_ten_trajectories():
    for name in ("bair-2-28", "bair-2-48", "cityscapes-2-28"):
        p = get_protocol(name)
        assert p.samples == 10 and p.fvd_samples_used == 10 and p.reduce == "best"  # #T = 10


@pytest.mark.parametrize("name", [*PAPER, "pusht"])
def test_fast_variant_keeps_the_protocol_and_shrinks_its_size(name):
    full, fast = get_protocol(name), get_protocol(f"{name}-fast")
    same = ("context", "horizon", "reduce", "resolution", "split", "fvd_include_context")
    same += ("cf_chunk", "cf_compare", "cf_delta_a", "aa_min_motion", "lpips_net", "clips")
    assert {k: getattr(fast, k) for k in same} == {k: getattr(full, k) for k in same}
    assert fast.num_videos <= min(full.num_videos, 8) and fast.samples <= min(full.samples, 2)
    assert fast.drift_horizon <= 20 and fast.cf_clips <= 16 and fast.drift_videos <= 2
    assert 1 <= fast.fvd_samples_used <= fast.samples
    assert fast.name == f"{name}-fast" and name in fast.note


def test_every_shipped_protocol_validates_and_is_registered_under_its_name():
    assert set(PAPER) | {"pusht"} <= set(PROTOCOLS)
    for key, p in PROTOCOLS.items():
        assert p.name == key
        p.validate()
    assert fast_variant(PROTOCOLS["pusht"]) == PROTOCOLS["pusht-fast"]


def test_overrides_replace_fields_and_leave_the_registry_untouched():
    p = get_protocol("bair-1-15", ["num_videos=16", "samples=10", "cf_chunk=4"])
    assert (p.num_videos, p.samples, p.cf_chunk) == (16, 10, 4)
    assert p.fvd_samples_used == 10  # "all samples" follows the overridden count
    assert PROTOCOLS["bair-1-15"].num_videos == 256 and PROTOCOLS["bair-1-15"].samples == 100
    assert get_protocol("pusht", ["fvd_samples=null"]).fvd_samples_used == 4


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["reduce=median"], "reduce"),
        (["fvd_samples=5"], "fvd_samples"),  # pusht has 4 samples
        (["cf_compare=first"], "cf_compare"),
        (["lpips_net=squeeze"], "lpips_net"),
        (["clips=middle"], "clips"),
        (["samples=0"], "samples"),
        (["cf_delta_a=-1"], "cf_delta_a"),
        (["no_such_field=1"], "no_such_field"),
    ],
)
def test_bad_protocol_values_are_refused_with_the_field_named(overrides, match):
    with pytest.raises(ConfigError, match=match):
        get_protocol("pusht", overrides)


def test_unknown_protocol_names_the_shipped_ones(tmp_path):
    with pytest.raises(ConfigError, match="unknown protocol 'bair'.*bair-1-15"):
        get_protocol("bair")
    with pytest.raises(ConfigError, match="not found"):
        get_protocol(str(tmp_path / "missing.yaml"))


def test_a_yaml_file_is_a_protocol(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("name: mine\ncontext: 3\nhorizon: 6\nsamples: 5\nreduce: best\n")
    p = get_protocol(str(path), ["num_videos=7"])
    assert (p.name, p.context, p.horizon, p.samples, p.reduce, p.num_videos) == (
        "mine",
        3,
        6,
        5,
        "best",
        7,
    )
    assert asdict(p).keys() == asdict(Protocol()).keys()


def _store(root, lengths: list[int]) -> EpisodeStore:
    eps = [(np.zeros((n, 64, 64, 3), dtype=np.uint8), np.zeros((n - 1, 2))) for n in lengths]
    write_store(root, eps, {"test": list(range(len(lengths)))}, noop=False)
    return EpisodeStore.open(root)


def test_videos_are_whole_test_episodes_from_their_first_frame(tmp_path):
    # BAIR-style: 30-frame test episodes, 1 -> 15 takes the first 16 frames of each video
    data = EvalData(_store(tmp_path, [30] * 6 + [10]), "test", [1], tiny_tokenizer())
    clips = data.video_windows(context=1, steps=15, n=4)
    assert len(clips) == 4 and len({ep for ep, _ in clips}) == 4
    assert all(t == 0 for _, t in clips) and all(ep != 6 for ep, _ in clips)  # too short
    two = data.video_windows(context=2, steps=8, n=7)  # 7 videos, 7 episodes of >= 10 frames
    assert sorted(ep for ep, _ in two) == list(range(7)) and all(t == 1 for _, t in two)
    # fewer episodes than videos asked: several clips per episode, all inside the episodes
    many = data.video_windows(context=1, steps=15, n=20)
    assert len(many) == 20 and len(set(many)) == 20
    assert all(t >= 0 and t + 15 < data.lengths[ep] for ep, t in many)
