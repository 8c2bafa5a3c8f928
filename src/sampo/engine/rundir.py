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


def has_checkpoint(run_dir: str | Path) -> bool:
    """Whether ``run_dir`` holds a checkpoint (``checkpoints/step_*`` or ``final/``): a run that
    was started, whose directory a new run would continue or be refused over."""
    run_dir = Path(run_dir)
    return bool(ckpt.list_checkpoints(run_dir / "checkpoints")) or (run_dir / "final").is_dir()


def find_resume(run_dir: Path, resume: str) -> Path | None:
    """The checkpoint to continue from: ``auto`` the newest valid one under ``checkpoints/`` or
    ``final/`` (None for a new run), ``none`` a fresh run (refused over an existing one), or the
    path of a checkpoint."""
    run_dir = Path(run_dir)
    root, final = run_dir / "checkpoints", run_dir / "final"
    if resume == "none":
        if has_checkpoint(run_dir):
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


# Settings of one invocation, not of the run (the last part of a key): a resume may change them.
PER_INVOCATION = (
    "resume", "progress", "num_threads", "max_minutes", "device", "cpu", "num_workers",
    "tensorboard",
)  # fmt: skip
# Where the inputs lie, not what they hold (the data's fingerprint is checked where recorded):
# a moved dataset or tokenizer resumes.
_WHERE = ("data.dir", "data.cache", "tokenizer", "init")


def read_config(run_dir: str | Path) -> dict[str, Any]:
    """A run directory's ``config.yaml`` as written by :func:`write_config`; ``{}`` when the run
    has none yet. ConfigError (a ValueError) naming the file when it is not a YAML mapping."""
    path = Path(run_dir) / "config.yaml"
    return read_yaml_mapping(path, "run config") if path.exists() else {}


def _flat(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flat(value, name + "."))
        else:
            out[name] = value
    return out


def check_same_config(run_dir: Path, data: dict[str, Any]) -> None:
    """Refuse (ValueError naming config.yaml and each changed key) to continue a run under other
    settings: a run is resumed, not extended or re-purposed (a longer ``train.steps`` would
    stretch the cosine schedule the run was half-way down; another model would not load its
    weights); see :func:`changed_settings`."""
    path = Path(run_dir) / "config.yaml"
    if not path.exists():
        return
    old = read_config(run_dir)
    sections = [k for k, v in data.items() if isinstance(v, dict) and k not in _WHERE]
    missing = [k for k in sections if k not in old]
    if missing:
        kept = ", ".join(sorted(old)) or "none"
        raise ValueError(
            f"{path}: holds a run of another kind (sections: {kept}; this run needs "
            f"{', '.join(missing)}); choose another --out"
        )
    changed = [f"{k}: {a!r} -> {b!r}" for k, a, b in changed_settings(old, data)]
    if changed:
        raise ValueError(
            f"{path}: the run in this directory used other settings ({'; '.join(changed)}); "
            "choose another --out or use the same preset and overrides (a run is resumed, not "
            "extended: to train longer, start a new --out; sampo train --init RUN starts from "
            "this run's weights)"
        )


def changed_settings(old: dict[str, Any], data: dict[str, Any]) -> list[tuple[str, Any, Any]]:
    """(key, recorded, now) for each setting of ``data`` that differs from ``old`` (the run's
    ``config.yaml``); keys a run of an older sampo did not record are not changes; per-invocation
    settings (``PER_INVOCATION``) and input locations (``_WHERE``) may change."""
    before, now = _flat(old), _flat(data)
    return [
        (k, before[k], v)
        for k, v in now.items()
        if k in before and before[k] != v
        and k.rsplit(".", 1)[-1] not in PER_INVOCATION
        and not any(k == w or k.startswith(w + ".") for w in _WHERE)
    ]  # fmt: skip


def write_config(run_dir: Path, data: dict[str, Any], resumed: bool) -> None:
    """``config.yaml``; on a resume (that ``check_same_config`` did not refuse), a warning names
    the settings that changed since the last invocation."""
    path = Path(run_dir) / "config.yaml"
    if resumed and path.exists():
        changed = [k for k, _, _ in changed_settings(read_config(run_dir), data)]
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
