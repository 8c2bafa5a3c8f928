"""A careless user at the command line (issue 10, hardening 2-5): every mistake is one line
``sampo CMD: error: ...`` naming the file or key, exit code 2, nothing half-written; a traceback
only with ``--debug``; summaries that count what is really there."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest

from sampo.cli import main
from tests.data.test_store import make_store
from tests.helpers.tiny_world import (
    TINY_MODEL,
    TINY_TOKENIZER,
    save_checkpoint,
    tiny_tokenizer,
    write_square_store,
)

TOKENIZER_RUN = [f"model.{o}" for o in TINY_TOKENIZER] + [
    "train.steps=2", "train.batch_size=4", "train.eval_every=0", "stats_frames=8",
    "eval_frames=8", "lpips_weight=0", "train.tensorboard=false", "train.precision=fp32",
]  # fmt: skip
WORLD_RUN = [f"model.{o}" for o in TINY_MODEL] + [
    "train.steps=1", "train.warmup_steps=0", "train.batch_size=2", "train.tensorboard=false",
    "data.context=2", "data.horizon=2", "data.eval_clips=0", "data.sample_clips=0",
]  # fmt: skip


def run(capsys, *argv: str) -> tuple[int, str, list[str]]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, [x for x in err.splitlines() if x.strip()]


def one_error(capsys, *argv: str, command: str | None = None) -> str:
    """Run a command that must fail: exit code 2 and exactly one line on stderr."""
    code, _, err = run(capsys, *argv)
    assert code == 2, err
    assert len(err) == 1, err
    assert err[0].startswith(f"sampo {command or argv[0]}: error: "), err
    return err[0]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli-errors")
    tok = root / "tok"
    tiny_tokenizer().save_pretrained(tok)
    return {
        "square": write_square_store(root / "square", episodes=4, length=12),
        "tok": tok,
        "model": save_checkpoint(root / "model"),
        "root": root,
    }


@pytest.fixture
def store(tmp_path):
    """A 16x16 store of 4 episodes (train [1, 2], val [3], test [0])."""
    make_store(tmp_path / "ds")
    return tmp_path / "ds"


def edit_json(path, fn):
    """Rewrite a JSON file with ``fn(data)``: the new document, or None after editing in place."""
    data = json.loads(path.read_text())
    new = fn(data)
    path.write_text(json.dumps(data if new is None else new))


def drop(d: dict, *keys: str) -> None:
    for k in keys[:-1]:
        d = d[k]
    del d[keys[-1]]


# ---------------------------------------------------------------- 3. one line, exit code 2


def test_an_unclosed_override_value_is_one_line(capsys, world, tmp_path):
    out = tmp_path / "tok-run"
    line = one_error(capsys, "train-tokenizer", "--data", world["square"], "--out", out,
                     "model.channels=[8,8")  # fmt: skip
    assert "override 'model.channels=[8,8'" in line and "YAML" in line
    line = one_error(capsys, "train", "--data", world["square"], "--tokenizer", world["tok"],
                     "--out", out, "train.steps={1")  # fmt: skip
    assert "'train.steps={1'" in line
    assert not out.exists()


def test_out_naming_an_existing_file_is_one_line(capsys, world, tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("keep me")
    sq, tok = world["square"], world["tok"]
    commands = [
        ["collect", "pusht", "--episodes", "1", "--steps", "2", "--workers", "0"],
        ["train-tokenizer", "--data", sq, *TOKENIZER_RUN],
        ["encode", "--data", sq, "--tokenizer", tok],
        ["train", "--data", sq, "--tokenizer", tok, *WORLD_RUN],
        ["eval", world["model"], "--data", sq, "--no-perceptual"],
        ["quickstart", "--episodes", "1"],
    ]
    for argv in commands:
        for target in (f, f / "sub"):
            line = one_error(capsys, *argv, "--out", target)
            assert f"{f}: exists and is not a directory" in line
    assert f.read_text() == "keep me"


def test_a_meta_json_of_wrong_types_is_one_line_naming_the_field(capsys, store):
    meta = store / "meta.json"
    good = meta.read_text()
    cases = {
        "must be a JSON object, got a list": lambda d: [1, 2],
        "'episodes[1]': 'length' must be an integer, got '13'": lambda d: d["episodes"][1].update(
            length="13"
        ),
        "'fps': must be a number": lambda d: d.update(fps="10"),
        "'action_low': entry 0 is 'a'": lambda d: d.update(action_low=["a", "b"]),
        "'splits.train': entry 0 is None": lambda d: d["splits"].update(train=[None]),
        "'complete': must be true or false": lambda d: d.update(complete="yes"),
        "'episodes[0].name'": lambda d: d["episodes"][0].update(name="../.."),
    }
    for message, corrupt in cases.items():
        meta.write_text(good)
        edit_json(meta, corrupt)
        line = one_error(capsys, "info", store)
        assert str(meta) in line and message in line, line


def test_a_bad_episode_json_is_one_line_and_skip_bad_skips_it(capsys, store):
    info = store / "episodes" / "000001" / "episode.json"
    good = info.read_text()
    cases = {
        "must be a JSON object, got list": lambda d: [d],
        "'arrays.actions.shape' must be a list of sizes, got None": lambda d: drop(
            d, "arrays", "actions", "shape"
        ),
        "'length' is '13'": lambda d: d.update(length="13"),
        "'arrays' must be an object": lambda d: d.update(arrays=[]),
        "'index' is 7": lambda d: d.update(index=7),
    }
    for message, corrupt in cases.items():
        info.write_text(good)
        edit_json(info, corrupt)
        line = one_error(capsys, "info", store)
        assert str(info) in line and message in line, line
        code, out, err = run(capsys, "info", store, "--skip-bad", "--json")
        assert code == 0, err
        summary = json.loads(out)
        assert summary["episodes"] == 3 and list(summary["skipped"]) == ["1"]
        assert summary["splits"] == {"train": 1, "val": 1, "test": 1}  # episode 1 was in train


def test_debug_shows_the_traceback_anywhere_on_the_line(capsys, store):
    (store / "meta.json").write_text("[]")
    for argv in (["--debug", "info", str(store)], ["info", str(store), "--debug"]):
        capsys.readouterr()
        assert main(argv) == 2  # the same exit status as without --debug
        err = capsys.readouterr().err
        assert err.startswith("Traceback") and "meta.json: must be a JSON object" in err


def test_an_unexpected_exception_is_one_line_with_exit_code_1(capsys, store, monkeypatch):
    import sampo.cli.data

    def broken(store):
        raise KeyError("a bug")

    monkeypatch.setattr(sampo.cli.data, "dataset_summary", broken)
    code, _, err = run(capsys, "info", store)
    assert code == 1 and len(err) == 1
    assert err[0].startswith("sampo info: error: KeyError: ") and "--debug" in err[0]
    with pytest.raises(KeyError):
        main(["--debug", "info", str(store)])


# ---------------------------------------------------------------- 4. check before writing


def test_a_tokenizer_of_another_image_size_is_refused_before_anything_is_written(
    capsys, world, store, tmp_path
):
    tok = world["tok"]  # 64x64; the store holds 16x16 frames
    for argv in (
        ["encode", "--data", store, "--tokenizer", tok],
        ["train", "--data", store, "--tokenizer", tok, *WORLD_RUN],
    ):
        out = tmp_path / argv[0]
        line = one_error(capsys, *argv, "--out", out)
        assert f"{store / 'meta.json'}: field 'image_shape'" in line and "(64, 64, 3)" in line
        assert not out.exists()  # no cache.json, config.yaml or log.jsonl


def test_float32_frames_fail_verification_naming_the_file(capsys, store):
    folder = store / "episodes" / "000002"
    frames = np.load(folder / "frames.npy").astype(np.float32)
    np.save(folder / "frames.npy", frames)
    digest = hashlib.sha256((folder / "frames.npy").read_bytes()).hexdigest()
    # a consistent description: only the format (frames are uint8) can catch it
    edit_json(
        folder / "episode.json",
        lambda d: d["arrays"]["frames"].update(dtype="float32", sha256=digest),
    )
    line = one_error(capsys, "info", store, "--verify")
    assert f"{folder / 'frames.npy'}: dtype float32" in line and "uint8" in line


# ---------------------------------------------------------------- 5. summaries


def test_skip_bad_counts_splits_without_the_skipped_episode_and_says_so_in_one_line(capsys, store):
    shutil.rmtree(store / "episodes" / "000003")  # the only val episode
    code, out, err = run(capsys, "info", store, "--skip-bad")
    assert code == 0
    assert len(err) == 1 and err[0].startswith("sampo info: warning: "), err
    assert "skipped 1 bad episode(s) [3]" in err[0] and "000003" in err[0]
    assert "episodes       3  (train/val/test {'train': 2, 'val': 0, 'test': 1})" in out
    assert "episode 3: " in out


def test_a_split_listing_a_missing_episode_is_refused(capsys, store):
    edit_json(store / "meta.json", lambda d: d["splits"]["train"].append(9))
    line = one_error(capsys, "info", store)
    assert "field 'splits': split 'train' lists episode(s) [9]" in line


@pytest.mark.parametrize("edit", [lambda d: drop(d, "splits"), lambda d: d.update(splits={})])
def test_a_finished_store_without_splits_is_refused_at_open(capsys, store, edit):
    edit_json(store / "meta.json", edit)
    line = one_error(capsys, "info", store)
    assert "meta.json: field 'splits': missing or empty" in line


def test_a_meta_json_without_episodes_names_the_missing_key(capsys, store):
    edit_json(store / "meta.json", lambda d: drop(d, "episodes"))
    assert "missing field(s) ['episodes']" in one_error(capsys, "info", store)


def test_skip_bad_with_every_episode_bad_is_an_error(capsys, store):
    shutil.rmtree(store / "episodes")
    line = one_error(capsys, "info", store, "--skip-bad")
    assert "all 4 episode(s) are bad" in line


# ---------------------------------------------------------------- 2. eval never over a run


@pytest.fixture(scope="module")
def runs(world):
    root = world["root"]
    sq, tok = world["square"], world["tok"]
    world_run = ["train", "--data", sq, "--tokenizer", tok, "--out", root / "wrun", *WORLD_RUN]
    assert main([str(a) for a in world_run]) == 0
    tok_run = ["train-tokenizer", "--data", sq, "--out", root / "trun", *TOKENIZER_RUN]
    assert main([str(a) for a in tok_run]) == 0
    return {"world": root / "wrun", "tokenizer": root / "trun"}


def test_eval_never_replaces_a_training_runs_files(capsys, world, runs, tmp_path):
    capsys.readouterr()
    ev = ["--data", world["square"], "--no-perceptual", "--no-figures", "--quiet",
          "num_videos=2", "cf_clips=2", "drift_videos=1"]  # fmt: skip
    for kind, rdir in runs.items():
        before = {p.name: p.read_bytes() for p in rdir.iterdir() if p.is_file()}
        line = one_error(capsys, "eval", runs["world"], *ev, "--out", rdir)
        assert "holds config.yaml" in line and str(rdir / "eval") in line, kind
        assert {p.name: p.read_bytes() for p in rdir.iterdir() if p.is_file()} == before
    # a saved model directory and a dataset are refused too
    for target in (world["model"], world["square"]):
        one_error(capsys, "eval", runs["world"], *ev, "--out", target)
    # a report directory (also one written before) is fine, inside the run or elsewhere
    for out in (runs["world"] / "eval", runs["world"] / "eval", tmp_path / "report"):
        code, _, err = run(capsys, "eval", runs["world"], *ev, "--out", out)
        assert code == 0, err
        # the default protocol of a store that is not PushT (the square world)
        assert json.loads((out / "metrics.json").read_text())["protocol"]["name"] == "generic"
    # a metrics.json that is not a report is not replaced, whatever else the directory holds
    other = tmp_path / "other"
    other.mkdir()
    (other / "metrics.json").write_text(json.dumps({"psnr": 30.0}))
    assert "not an evaluation report" in one_error(capsys, "eval", runs["world"], *ev,
                                                   "--out", other)  # fmt: skip
    assert json.loads((other / "metrics.json").read_text()) == {"psnr": 30.0}


def test_training_never_writes_into_a_dataset_cache_or_saved_model(capsys, world, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(world["square"], data)
    before = sorted(p.relative_to(data) for p in data.rglob("*"))
    for target in (data, world["tok"], world["model"]):
        for argv in (
            ["train", "--data", data, "--tokenizer", world["tok"], *WORLD_RUN],
            ["train-tokenizer", "--data", data, *TOKENIZER_RUN],
        ):
            line = one_error(capsys, *argv, "--out", target)
            assert f"{target}: holds " in line and "not a training run" in line, line
    assert sorted(p.relative_to(data) for p in data.rglob("*")) == before


@pytest.mark.parametrize(
    "argv, missing",
    [
        (["collect", "pusht"], "--out"),
        (["train-tokenizer"], "--data, --out"),
        (["encode", "--tokenizer", "tk"], "--data, --out"),
        (["train", "--tokenizer", "tk"], "--data, --out"),
    ],
)
def test_required_directories_are_required_in_the_usage_too(capsys, argv, missing):
    """The usage line shows --data / --out unbracketed, and leaving them out is argparse's one
    error line naming them, before any work."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert f"the following arguments are required: {missing}" in err.splitlines()[-1]
    usage = err.split("error:")[0]
    assert "--out DIR" in usage and "[--out DIR]" not in usage


def test_an_action_dim_override_the_data_contradicts_is_refused(capsys, world, tmp_path):
    """Careless import report I13: the data's size silently replaced model.action_dim=2."""
    line = one_error(capsys, "train", "--data", world["square"], "--tokenizer", world["tok"],
                     "--out", tmp_path / "r", *WORLD_RUN, "model.action_dim=5")  # fmt: skip
    assert "model.action_dim=5:" in line and "2-dimensional actions" in line
    assert not (tmp_path / "r").exists()
