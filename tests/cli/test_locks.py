"""Two writers, one directory: every command that writes a run or dataset directory locks it
(issue 10, hardening 1). Another real process holds the lock; each entry point refuses at once,
naming the holder's PID, and writes nothing."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from sampo.core.lock import LOCK_FILE, DirectoryLockedError
from tests.helpers.lock_holder import SRC, Holder
from tests.helpers.tiny_world import save_checkpoint, tiny_tokenizer, write_square_store


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("locks")
    data = write_square_store(root / "data", episodes=4, length=12)
    tok = root / "tok"
    tiny_tokenizer().save_pretrained(tok)
    return {"data": data, "tok": tok, "model": save_checkpoint(root / "model")}


def _import(w, out):
    from sampo.data.importers import import_dataset

    import_dataset("video", w["data"], out, progress=False)


def _collect(w, out):
    from sampo.data.pusht import CollectConfig, collect_pusht

    collect_pusht(out, CollectConfig(episodes=1, steps=2, workers=0), progress=False)


def _train_tokenizer(w, out):
    from sampo.tokenizer.train import train_tokenizer

    train_tokenizer(w["data"], out, progress=False)


def _encode(w, out):
    from sampo.data.store import EpisodeStore
    from sampo.tokenizer.autoencoder import Tokenizer
    from sampo.tokenizer.cache import encode_dataset

    encode_dataset(Tokenizer.from_pretrained(w["tok"]), EpisodeStore.open(w["data"]), out)


def _train(w, out):
    from sampo.world.train import train_world_model

    train_world_model(w["data"], out, w["tok"])


def _evaluate(w, out):
    from sampo.evaluation.evaluate import evaluate

    evaluate(w["model"], w["data"], "pusht", out)


def _quickstart(w, out):
    from sampo.apps.quickstart import quickstart

    quickstart(out, episodes=1, progress=False)


@pytest.mark.parametrize(
    "entry", [_collect, _import, _train_tokenizer, _encode, _train, _evaluate, _quickstart]
)
def test_every_writer_refuses_a_directory_another_process_holds(world, tmp_path, entry):
    out = tmp_path / "out"
    holder = Holder(out)
    try:
        with pytest.raises(DirectoryLockedError, match=f"PID {holder.pid}"):
            entry(world, out)
        assert sorted(p.name for p in out.iterdir()) == [LOCK_FILE]  # nothing written
    finally:
        holder.release()


def test_the_command_line_gives_one_line_and_exit_code_2(world, tmp_path):
    out = tmp_path / "run"
    holder = Holder(out)
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    cmd = [sys.executable, "-m", "sampo.cli", "train-tokenizer", "--data", str(world["data"])]
    try:
        proc = subprocess.run(
            [*cmd, "--out", str(out), "train.steps=2"], capture_output=True, text=True, env=env
        )
    finally:
        holder.release()
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sampo train-tokenizer: error: ")
    assert f"PID {holder.pid}" in lines[0] and str(out) in lines[0]
    assert not out.exists()  # the holder created it, and nothing else was written there


def test_sigterm_releases_the_lock_and_the_rerun_resumes(tmp_path):
    """A terminated `sampo collect` says so and leaves no stale lock (careless report 31)."""
    import signal
    import time

    out = tmp_path / "data"
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    cmd = [sys.executable, "-m", "sampo.cli", "collect", "pusht", "--out", str(out),
           "--episodes", "30", "--steps", "10", "--workers", "0", "--quiet"]  # fmt: skip
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.time() + 120
    while not list(out.glob("episodes/*/episode.json")) and time.time() < deadline:
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 143, err
    assert "sampo collect: terminated (SIGTERM)" in err and not (out / LOCK_FILE).exists()
    rerun = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert rerun.returncode == 0 and "stale lock" not in rerun.stderr, rerun.stderr
    assert "collect" not in rerun.stderr  # --quiet: no progress bar
    assert len(list(out.glob("episodes/*/episode.json"))) == 30


def test_ctrl_c_on_the_process_group_stops_a_pooled_collect_in_one_line(tmp_path):
    """Ctrl-C in a terminal reaches every process of the group: the collection workers leave it
    to the main process, so the user sees one line, not a traceback per worker (careless
    report C8), and the rerun completes the store."""
    import signal
    import time

    out = tmp_path / "data"
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "OMP_NUM_THREADS": "1"}  # fmt: skip
    cmd = [sys.executable, "-m", "sampo.cli", "collect", "pusht", "--out", str(out),
           "--episodes", "12", "--steps", "200", "--workers", "2", "--quiet"]  # fmt: skip
    # 200 steps per episode: on a fast machine 12 x 10 steps were all collected within the 0.5 s
    # below, so the signal came after the run and met the interpreter's exit instead
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)  # fmt: skip
    deadline = time.time() + 120
    while not (out / "meta.json").exists() and time.time() < deadline:
        time.sleep(0.02)
    time.sleep(0.5)  # the pool is started, its workers are still starting up: the racy moment
    os.killpg(proc.pid, signal.SIGINT)  # what the terminal does on Ctrl-C
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == [
        "sampo collect: interrupted; rerun the same command to resume"
    ], err
    rerun = subprocess.run(cmd, capture_output=True, text=True, env=env)
    assert rerun.returncode == 0, rerun.stderr
    assert len(list(out.glob("episodes/*/episode.json"))) == 12
