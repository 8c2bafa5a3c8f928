"""Another real process that holds a directory's lock (``sampo.core.lock``) until released."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src"
HOLDER = """
import sys
from sampo.core.lock import run_lock
with run_lock(sys.argv[1], what="test holder"):
    print("locked", flush=True)
    sys.stdin.read()  # until the test closes stdin (or kills us)
"""


class Holder:
    """Another process that holds the lock of ``directory`` until :meth:`release` or kill."""

    def __init__(self, directory: Path) -> None:
        env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
        self.proc = subprocess.Popen(
            [sys.executable, "-c", HOLDER, str(directory)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        assert self.proc.stdout.readline().strip() == "locked"
        self.pid = self.proc.pid

    def release(self) -> None:
        self.proc.stdin.close()
        assert self.proc.wait(timeout=30) == 0

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=30)
        self.proc.stdin.close()
