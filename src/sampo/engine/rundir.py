"""The run directory: which checkpoint a run continues from, its config file, its summary.

config.yaml  log.jsonl  tensorboard/  checkpoints/step_XXXXXXX/  samples/step_XXXXXXX/
final/  metrics.json
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import yaml

from sampo.core.config import read_yaml_mapping
from sampo.core.io import atomic_write_text, read_json
from sampo.engine import checkpoint as ckpt


def find_resume(run_dir: Path, resume: str) -> Path | None:
    """The checkpoint to continue from: ``auto`` the newest valid one under ``checkpoints/`` or
    ``final/`` (None for a new run), ``none`` a fresh run (refused over an existing one), or the
    path of a checkpoint."""
    run_dir = Path(run_dir)
    root, final = run_dir / "checkpoints", run_dir / "final"
    if resume == "none":
        if ckpt.list_checkpoints(root) or final.exists():
            raise ValueError(
                f"{run_dir}: already holds checkpoints; use resume=auto to continue that run, "
                "or another run directory"
            )
        return None
    if resume == "auto":
        return ckpt.find_latest(ckpt.list_checkpoints(root) + ([final] if final.is_dir() else []))
    path = Path(resume)
    problem = ckpt.verify_checkpoint(path)
    if problem is not None:
        raise ValueError(f"resume={resume}: {problem}")
    return path


# Settings of one invocation, which a resume may change without a warning.
_PER_INVOCATION = ("resume", "progress", "num_threads")


def read_config(run_dir: str | Path) -> dict[str, Any]:
    """A run directory's ``config.yaml`` as written by :func:`write_config`; ``{}`` when the run
    has none yet. ConfigError (a ValueError) naming the file when it is not a YAML mapping."""
    path = Path(run_dir) / "config.yaml"
    return read_yaml_mapping(path, "run config") if path.exists() else {}


def write_config(run_dir: Path, data: dict[str, Any], resumed: bool) -> None:
    """``config.yaml``; on a resume, warn about the settings that changed since the last one."""
    path = Path(run_dir) / "config.yaml"
    if resumed and path.exists():
        old = read_config(run_dir)
        changed = sorted(
            f"{section}.{key}"
            for section, values in data.items()
            if isinstance(values, dict)
            for key, value in values.items()
            if key not in _PER_INVOCATION and (old.get(section) or {}).get(key, value) != value
        )
        if changed:
            warnings.warn(
                f"{path}: resuming with changed settings: {', '.join(changed)}",
                RuntimeWarning,
                stacklevel=3,
            )
    atomic_write_text(path, yaml.safe_dump(data, sort_keys=False))


def completed_summary(
    run_dir: Path, steps: int, time_budget_minutes: float = 0.0
) -> dict[str, Any] | None:
    """``metrics.json`` of a run that already completed: at least ``steps`` steps, or (with a
    time budget) a schedule whose wall-clock time reached the budget; else None."""
    path, final = Path(run_dir) / "metrics.json", Path(run_dir) / "final"
    if not (path.exists() and final.is_dir()):
        return None
    data = read_json(path, "run summary")
    if data.get("status") != "completed":
        return None
    state = ckpt.read_state(final)
    budget_spent = time_budget_minutes > 0 and (
        float(state.get("wall_time_s", 0.0)) >= 60.0 * time_budget_minutes
    )
    if state["step"] < steps and not budget_spent:
        return None
    return data
