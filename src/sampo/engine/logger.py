"""Run logs: one JSON object per line in ``run_dir/log.jsonl``, the same scalars in TensorBoard.

Only the main process logs. When a run resumes from step s, records after s (written after the
checkpoint, before the interruption) are dropped from the JSON log and TensorBoard is purged from
s + 1, so both tell the story of the run that actually continues.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from sampo.core.io import atomic_write_text


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # "nan" / "inf": JSON has no such numbers
    return value


class RunLogger:
    """JSON-lines + TensorBoard scalars. ``enabled=False`` (non-main ranks) makes it a no-op."""

    def __init__(
        self,
        run_dir: Path,
        resume_step: int | None = None,
        tensorboard: bool = True,
        enabled: bool = True,
    ) -> None:
        self.enabled = enabled
        self.path = Path(run_dir) / "log.jsonl"
        self._tb = None
        if not enabled:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._truncate(resume_step)
        self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 (closed in close())
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            purge = resume_step + 1 if resume_step is not None else None
            self._tb = SummaryWriter(log_dir=str(Path(run_dir) / "tensorboard"), purge_step=purge)

    def _truncate(self, resume_step: int | None) -> None:
        if not self.path.exists():
            return
        if resume_step is None:
            atomic_write_text(self.path, "")
            return
        kept = []
        for line in self.path.read_text(encoding="utf-8").splitlines():
            try:
                if int(json.loads(line).get("step", 0)) <= resume_step:
                    kept.append(line)
            except (json.JSONDecodeError, AttributeError, TypeError, ValueError):
                continue  # a line cut short by a crash
        atomic_write_text(self.path, "".join(f"{line}\n" for line in kept))

    def log(self, step: int, values: dict[str, Any], kind: str = "train") -> None:
        """Append ``{"step", "kind", "time", **values}``; finite numbers go to TB as kind/key."""
        if not self.enabled:
            return
        record = {"step": step, "kind": kind, "time": round(time.time(), 3)}
        record.update({k: _jsonable(v) for k, v in values.items()})
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        if self._tb is not None:
            for k, v in values.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                    self._tb.add_scalar(f"{kind}/{k}", v, step)

    def flush(self) -> None:
        if self.enabled and self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        if not self.enabled:
            return
        self._file.close()
        if self._tb is not None:
            self._tb.close()
            self._tb = None
        self.enabled = False


def read_log(run_dir: Path, kind: str | None = None) -> list[dict[str, Any]]:
    """The records of ``run_dir/log.jsonl`` (only those of ``kind``, if given)."""
    path = Path(run_dir) / "log.jsonl"
    if not path.exists():
        raise FileNotFoundError(f"{path}: training log not found")
    records = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line]
    return [r for r in records if kind is None or r.get("kind") == kind]
