"""Property-based test of the episode store (issue 10, hardening 7).

Random corruptions of every file of a small store (truncation, JSON values of the wrong type or
missing keys, arrays of the wrong shape or dtype, flipped bytes, missing files and folders) give
either a one-line error naming the file, or, with ``skip_bad``, exactly the other episodes, with
counts that match; never another exception, never a silently wrong count. The same holds at the
command line (``sampo info --skip-bad``): exit code 0 or 2, at most one line on stderr.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sampo.cli import main
from sampo.data.meta import DatasetMeta
from sampo.data.store import CorruptEpisodeError, EpisodeStore, write_episode, write_meta
from sampo.data.summary import dataset_summary

EPISODES = 3
LENGTHS = (5, 6, 7)
ARRAYS = ("frames", "actions", "rewards", "state")
FIXED_DTYPE = ("frames", "actions")  # the arrays whose dtype the format fixes
KINDS = ("null", "bool", "number", "string", "list", "object")
VALUES = {"null": None, "bool": True, "number": 7, "string": "x", "list": [1], "object": {"a": 1}}
META_REQUIRED = ("format", "version", "fps", "image_shape", "action_dim", "episodes")
EPISODE_REQUIRED = ("index", "length", "arrays")

PROPERTY = settings(
    max_examples=30,
    derandomize=True,  # the same examples on every run: stable in CI
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("store-template") / "ds"
    rng = np.random.default_rng(0)
    meta = DatasetMeta(
        fps=10.0, image_shape=(8, 8, 3), action_dim=2, action_names=["x", "y"],
        action_low=[-1.0, -1.0], action_high=[1.0, 1.0], noop_action=[0.0, 0.0],
        noop_source="explicit", fields=["rewards", "state"],
        splits={"train": [0, 1], "val": [2], "test": []},
    )  # fmt: skip
    for i, T in enumerate(LENGTHS):
        meta.episodes.append(
            write_episode(
                root,
                i,
                rng.integers(0, 255, (T, 8, 8, 3), dtype=np.uint8),
                rng.uniform(-1, 1, (T - 1, 2)).astype(np.float32),
                instruction="push",
                rewards=rng.uniform(0, 1, T - 1).astype(np.float32),
                state=rng.normal(size=(T, 3)).astype(np.float32),
            )  # fmt: skip
        )
    write_meta(root, meta)
    return root


def _kind(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int | float):
        return "number"
    return {str: "string", list: "list", dict: "object"}[type(v)]


def _paths(doc, prefix=()) -> list[tuple]:
    """Every path into a JSON document (the free-form ``info`` of meta.json left out)."""
    out = []
    items = (
        doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else []
    )
    for k, v in items:
        if k == "info" and not prefix:
            out.append((k,))
            continue
        out.append((*prefix, k))
        out += _paths(v, (*prefix, k))
    return out


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def _set(doc, path, value):
    _get(doc, path[:-1])[path[-1]] = value


def _resave(path: Path, arr: np.ndarray, info_path: Path | None, name: str) -> None:
    """Rewrite an array; with ``info_path``, its description too (a consistent rewrite)."""
    np.save(path, arr, allow_pickle=False)
    if info_path is not None:
        info = json.loads(info_path.read_text())
        info["arrays"][name].update(
            shape=list(arr.shape),
            dtype=str(arr.dtype),
            sha256=hashlib.sha256(path.read_bytes()).hexdigest(),
        )
        info_path.write_text(json.dumps(info))


@st.composite
def corruptions(draw, target: str, template: Path):
    """(episode or None, description, function that corrupts a store root, verify)."""
    ep = None if target == "meta.json" else draw(st.integers(0, EPISODES - 1))
    verify = draw(st.booleans())
    if target == "folder":
        return (
            ep,
            "delete the episode folder",
            lambda r: shutil.rmtree(r / "episodes" / f"{ep:06d}"),
            verify,
        )
    rel = "meta.json" if ep is None else f"episodes/{ep:06d}/{target}"
    is_json = target.endswith(".json")
    kinds = ["truncate", "delete"] + (["type", "drop"] if is_json else ["shape", "dtype", "flip"])
    if target == "episode.json":
        kinds.append("value")
    kind = draw(st.sampled_from(kinds))
    cut = draw(st.floats(0, 1))

    if kind == "truncate":

        def f(r):
            p = r / rel
            raw = p.read_bytes()
            keep = len(raw.rstrip()) - 1  # drop at least one character that matters
            p.write_bytes(raw[: int(cut * keep)])

    elif kind == "delete":

        def f(r):
            (r / rel).unlink()

    elif kind in ("type", "drop", "value"):
        doc = json.loads((template / rel).read_text())
        if kind == "type":
            path = draw(st.sampled_from(_paths(doc)))
            old = _get(doc, path)
            banned = {_kind(old)} | ({"null", "string"} if path[-1] == "instruction" else set())
            new_kind = draw(st.sampled_from([k for k in KINDS if k not in banned]))
            value = VALUES[new_kind]
        elif kind == "drop":
            if ep is None:
                path = (draw(st.sampled_from(META_REQUIRED)),)
            else:
                name = draw(st.sampled_from(("frames", "actions")))
                field = draw(st.sampled_from(("shape", "dtype", "sha256")))
                path = draw(st.sampled_from([*[(k,) for k in EPISODE_REQUIRED], ("arrays", name),
                                             ("arrays", name, field)]))  # fmt: skip
        else:
            path = (draw(st.sampled_from(("index", "length"))),)
            value = doc[path[0]] + draw(st.sampled_from((-1, 1, 5)))
        kind = f"{kind} {'.'.join(map(str, path))}"

        def f(r):
            p = r / rel
            d = json.loads(p.read_text())
            if kind.startswith("drop"):
                del _get(d, path[:-1])[path[-1]]
            else:
                _set(d, path, value)
            p.write_text(json.dumps(d))

    elif kind == "flip":
        verify = True  # only the checksum can see a flipped data byte
        where, bit = draw(st.floats(0, 1)), draw(st.integers(0, 7))

        def f(r):
            p = r / rel
            raw = bytearray(p.read_bytes())
            raw[min(int(where * len(raw)), len(raw) - 1)] ^= 1 << bit
            p.write_bytes(bytes(raw))

    else:  # shape / dtype, with or without a matching episode.json
        consistent = draw(st.booleans()) and (kind == "shape" or target[:-4] in FIXED_DTYPE)
        how = draw(st.sampled_from(("longer", "shorter", "extra axis")))
        name = target[:-4]

        def f(r):
            p = r / rel
            arr = np.load(p)
            if kind == "dtype":
                arr = arr.astype(np.float64 if arr.dtype != np.float64 else np.float32)
            elif how == "longer":
                arr = np.concatenate([arr, arr[:1]])
            elif how == "shorter":
                arr = arr[:-1]
            else:
                arr = arr[..., None]
            info = p.parent / "episode.json"
            _resave(p, arr, info if consistent else None, name)

        kind = f"{kind} {how if kind == 'shape' else ''} consistent={consistent}"
    return ep, f"{kind} of {rel}", f, verify


def _check_cli(root: Path) -> tuple[int, dict | None, list[str]]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["info", str(root), "--skip-bad", "--json"])
    lines = [x for x in err.getvalue().splitlines() if x.strip()]
    return code, (json.loads(out.getvalue()) if code == 0 else None), lines


@pytest.mark.parametrize(
    "target", ["meta.json", "episode.json", *(f"{a}.npy" for a in ARRAYS), "folder"]
)
def test_every_corruption_is_one_line_naming_the_file_or_exactly_skipped(template, target):
    @PROPERTY
    @given(corruptions(target, template))
    def check(case):
        ep, what, corrupt, verify = case
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp) / "ds"
            shutil.copytree(template, root)
            corrupt(root)
            named = root / "meta.json" if ep is None else root / "episodes" / f"{ep:06d}"
            # without skip_bad: one line naming the file (or the episode's folder)
            with pytest.raises((ValueError, FileNotFoundError)) as e:
                EpisodeStore.open(root, verify=verify)
            msg = str(e.value)
            assert "\n" not in msg and str(named) in msg, (what, msg)
            if ep is not None:
                assert isinstance(e.value, CorruptEpisodeError), (what, msg)
                # with skip_bad: exactly the other episodes, and counts that say so
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    store = EpisodeStore.open(root, skip_bad=True, verify=verify)
                rest = [i for i in range(EPISODES) if i != ep]
                assert store.indices == rest and sorted(store.skipped) == [ep], what
                assert len(caught) == 1 and "skipped 1 bad episode(s)" in str(caught[0].message)
                s = dataset_summary(store)
                assert s["episodes"] == EPISODES - 1 and s["skipped_episodes"] == 1
                assert s["frames"] == sum(LENGTHS[i] for i in rest), what
                want = {"train": [0, 1], "val": [2], "test": []}
                assert s["splits"] == {k: len([i for i in v if i != ep]) for k, v in want.items()}
            elif not verify:  # meta.json: the command line agrees, in one line
                code, summary, lines = _check_cli(root)
                assert code == 2 and len(lines) == 1 and str(named) in lines[0], (what, lines)
            if ep is not None and not verify:
                code, summary, lines = _check_cli(root)
                assert code == 0 and summary["episodes"] == EPISODES - 1, (what, lines)
                assert len(lines) == 1 and lines[0].startswith("sampo info: warning: "), lines

    check()


def test_the_untouched_template_opens_whole(template):
    store = EpisodeStore.open(template, verify=True)
    assert store.indices == [0, 1, 2] and dataset_summary(store)["frames"] == sum(LENGTHS)
