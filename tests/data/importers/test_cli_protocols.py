"""``sampo import`` / ``sampo export`` through the CLI, and the imported stores under the paper
protocols: fit checks for bair, robonet, 1x and cityscapes, and a real ``evaluate`` run of a tiny
world model on imported BAIR data."""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest
import torch

from sampo.cli import main
from sampo.data.importers import ImportOptions, import_dataset
from sampo.data.store import EpisodeStore
from sampo.evaluation.evaluate import EvalOptions, evaluate
from sampo.evaluation.protocol_fit import protocol_fit
from tests.data.importers.test_bair import write_bair
from tests.data.importers.test_robonet import write_robonet
from tests.data.importers.test_video_onex import write_1x_raw, write_cityscapes
from tests.helpers.tiny_world import save_checkpoint


def run(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(argv))
    return rc, out.getvalue(), err.getvalue()


def test_cli_import_bair_fits_protocol_and_evaluates(tmp_path):
    write_bair(tmp_path, n_train=3, n_test=3)
    out = tmp_path / "bair"
    rc, stdout, err = run(
        "import",
        "bair",
        str(tmp_path / "softmotion30_44k"),
        "--out",
        str(out),
        "--protocol",
        "bair",
        "--quiet",
    )
    assert rc == 0, err
    assert "protocol       bair-1-15: fits (3 clips)" in stdout and "frames/s" in stdout
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "ckpt", "action_dim=4")
    m = evaluate(
        ckpt,
        out,
        "bair-1-15-fast",
        tmp_path / "report",
        overrides=["num_videos=2", "samples=1", "drift_horizon=4", "cf_clips=4"],
        options=EvalOptions(perceptual=False, figures=False, progress=False),
    )
    assert m["cf_acc"] is not None and np.isfinite(m["aa_cos"])


def test_cli_errors_are_one_line(tmp_path):
    rc, _, err = run("import", "bair", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o"))
    assert rc == 2 and err.strip().count("\n") == 0 and "nowhere: source not found" in err
    write_cityscapes(tmp_path, np.random.default_rng(0), seqs=1)
    rc, _, err = run(
        "import",
        "video",
        str(tmp_path / "leftImg8bit_sequence"),
        "--out",
        str(tmp_path / "c"),
        "--test-split",
        "val",
        "--protocol",
        "cityscapes",
        "--quiet",
    )
    assert rc == 2 and err.strip().count("\n") == 0
    assert (
        "does not fit protocol cityscapes-2-28: frames are 16x32, not square "
        "(import with --resize 128)" in err
    )
    assert "import again into another --out, or delete" in err  # the store is there now
    rc, _, err = run("import", "video", str(tmp_path / "leftImg8bit_sequence"), "--out",
                     str(tmp_path / "d"), "--protocol", "cityscapes", "--resize", "64")  # fmt: skip
    assert rc == 2 and "--resize 64: protocol cityscapes-2-28 is defined at 128x128" in err
    assert not (tmp_path / "d").exists()  # refused before any work


def test_protocol_fits_of_imported_stores(tmp_path):
    rng = np.random.default_rng(0)
    write_cityscapes(tmp_path / "cs", rng, seqs=1)
    import_dataset(
        "video",
        tmp_path / "cs",
        tmp_path / "cs_out",
        ImportOptions(resize=128, test_split="val"),
        progress=False,
    )
    fit = protocol_fit(EpisodeStore.open(tmp_path / "cs_out"), "cityscapes")
    assert fit.ok and fit.clips == 1 and any("action-free" in n for n in fit.notes)

    for k in range(3):
        write_robonet(tmp_path / "rn" / f"t{k}.hdf5", "jpg", 4, "r", rng, T=13)
    (tmp_path / "test.txt").write_text("t2.hdf5\n")
    import_dataset(
        "robonet",
        tmp_path / "rn",
        tmp_path / "rn_out",
        ImportOptions(resize=64, test_list=str(tmp_path / "test.txt")),
        progress=False,
    )
    fit = protocol_fit(EpisodeStore.open(tmp_path / "rn_out"), "robonet")
    assert fit.ok and fit.clips == 1

    write_1x_raw(tmp_path / "1x", rng, segs=((0, 14), (1, 13)), shards=2, H=32)
    import_dataset(
        "1x", tmp_path / "1x", tmp_path / "1x_out", ImportOptions(resize=256), progress=False
    )
    store = EpisodeStore.open(tmp_path / "1x_out")
    fit = protocol_fit(store, "1x")
    assert fit.ok and fit.clips == len(store.meta.splits["test"]) >= 1
    fit = protocol_fit(store, "bair")  # 256 px against a 64 px protocol
    assert not fit.ok and "import with --resize 64" in fit.problems[0]


def test_cli_export_then_import(tmp_path):
    write_bair(tmp_path, n_train=2, n_test=1)
    run(
        "import",
        "bair",
        str(tmp_path / "softmotion30_44k"),
        "--out",
        str(tmp_path / "b"),
        "--quiet",
    )
    rc, stdout, err = run(
        "export", "lerobot", str(tmp_path / "b"), "--out", str(tmp_path / "lr"), "--quiet"
    )
    assert rc == 0, err
    assert "LeRobotDataset v3.0" in stdout
    rc, _, err = run(
        "import", "lerobot", str(tmp_path / "lr"), "--out", str(tmp_path / "b2"), "--quiet"
    )
    assert rc == 0, err
    a, b = EpisodeStore.open(tmp_path / "b"), EpisodeStore.open(tmp_path / "b2")
    for i in a.indices:
        np.testing.assert_array_equal(a.episode(i).actions, b.episode(i).actions)


@pytest.mark.parametrize(
    "fmt, flag",
    [("lerobot", "--max-length"), ("lerobot", "--action-dim"), ("robonet", "--action-key"),
     ("video", "--test-list"), ("bair", "--tolerance")],
)  # fmt: skip
def test_a_flag_the_format_does_not_read_is_refused(tmp_path, fmt, flag):
    """Careless import report I7: --max-length with lerobot was recorded and ignored."""
    value = {"--test-list": "t.txt", "--tolerance": "0.01", "--action-key": "foo"}.get(flag, "4")
    rc, _, err = run("import", fmt, str(tmp_path), "--out", str(tmp_path / "o"), flag, value)
    assert rc == 2 and f"{flag}: the {fmt} importer does not take it" in err
    assert not (tmp_path / "o").exists()


def test_a_nan_in_a_state_is_refused_when_written(tmp_path):
    """Careless import report I9, I16: a NaN state passed the import (and training without a
    proprioception head); the error names the field and the row."""
    from sampo.data.store import write_episode

    frames = np.zeros((4, 8, 8, 3), np.uint8)
    state = np.zeros((4, 2), np.float32)
    state[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"'state' holds NaN or inf \(row 2\)"):
        write_episode(tmp_path / "s", 0, frames, np.zeros((3, 2), np.float32), state=state)
    with pytest.raises(ValueError, match=r"'rewards' holds NaN or inf \(row 1\)"):
        write_episode(tmp_path / "s", 0, frames, None, rewards=np.array([0, np.inf, 0.0]))
