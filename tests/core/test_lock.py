"""One writer per directory: the lock of ``sampo.core.lock``, held by real processes."""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import pytest

from sampo.core.lock import LOCK_FILE, DirectoryLockedError, dir_entries, locks_dir, run_lock
from tests.helpers.lock_holder import Holder


@pytest.fixture
def holder():
    started: list[Holder] = []

    def start(directory: Path) -> Holder:
        h = Holder(directory)
        started.append(h)
        return h

    yield start
    for h in started:
        if h.proc.poll() is None:
            h.kill()


def test_a_held_directory_is_refused_naming_the_holder_pid(tmp_path, holder):
    run = tmp_path / "run"
    h = holder(run)
    info = json.loads((run / LOCK_FILE).read_text())
    assert info["pid"] == h.pid and info["what"] == "test holder"
    refused = pytest.raises(DirectoryLockedError, match=f"in use by test holder \\(PID {h.pid}")
    with refused as e, run_lock(run, "second"):
        pass
    assert "\n" not in str(e.value)
    h.release()
    # released on exit: the lock file is gone, the next writer gets it at once
    assert not (run / LOCK_FILE).exists()
    with run_lock(run, "second"):
        assert json.loads((run / LOCK_FILE).read_text())["pid"] == os.getpid()


def test_a_crashed_holder_leaves_a_stale_lock_that_is_taken_over(tmp_path, holder):
    run = tmp_path / "run"
    h = holder(run)
    h.kill()  # SIGKILL: no clean-up, the lock file stays with the dead PID in it
    assert json.loads((run / LOCK_FILE).read_text())["pid"] == h.pid
    stale = pytest.warns(RuntimeWarning, match=f"stale lock of test holder \\(PID {h.pid}")
    with stale, run_lock(run, "after the crash"):
        assert json.loads((run / LOCK_FILE).read_text())["pid"] == os.getpid()
    assert not (run / LOCK_FILE).exists()


def test_the_lock_is_reentrant_in_a_process_and_cleans_up_what_it_created(tmp_path):
    run = tmp_path / "a" / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no stale-lock warning for our own nested lock
        with run_lock(run, "outer"), run_lock(run, "inner"):
            assert (run / LOCK_FILE).exists()
            assert dir_entries(run) == []  # the lock file is not content
        assert not run.exists()  # created by the lock and left empty: removed
    with run_lock(run, "writer"):
        (run / "metrics.json").write_text("{}")
    assert sorted(p.name for p in run.iterdir()) == ["metrics.json"]


def test_a_file_is_refused_as_a_directory(tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("x")
    for target in (f, f / "sub"):
        refused = pytest.raises(NotADirectoryError, match="notes.txt: exists and is not a dir")
        with refused, run_lock(target):
            pass
    assert f.read_text() == "x"


def test_only_rank_0_of_a_distributed_launch_takes_the_lock(tmp_path, holder, monkeypatch):
    run = tmp_path / "run"
    holder(run)
    monkeypatch.setenv("RANK", "1")
    with run_lock(run, "rank 1"):  # the other ranks write nothing of their own
        pass
    monkeypatch.setenv("RANK", "0")
    with pytest.raises(DirectoryLockedError), run_lock(run, "rank 0"):
        pass


def test_the_decorator_locks_the_named_argument(tmp_path, holder):
    calls = []

    @locks_dir("out", "writer", check=lambda d: calls.append(("check", d.name)))
    def write(data, out=None):
        calls.append(("write", out))
        return 7

    assert write(1) == 7 and calls == [("write", None)]  # no directory: no lock
    run = tmp_path / "run"
    h = holder(run)
    with pytest.raises(DirectoryLockedError, match=str(h.pid)):
        write(1, out=run)
    assert len(calls) == 1  # neither the check nor the function ran
    h.release()
    assert write(1, run) == 7 and calls[1:] == [("check", "run"), ("write", run)]

    @locks_dir("out", "writer")
    def write_default(out=run):
        return (run / LOCK_FILE).exists()

    assert write_default()  # a default directory is locked too
