"""What an output directory may already hold: a command never writes over another kind of output.

Each kind of directory sampo writes is recognised by its files: an episode store (``meta.json``,
``episodes/``), a latent cache (``cache.json``), a saved model (``world_model.json``,
``tokenizer.json``), a training run (``config.yaml``, ``log.jsonl``, ``checkpoints/``,
``final/``, ``model/``, ``tokenizer/``), a quickstart (``quickstart.json``) and an evaluation
report (a ``metrics.json`` with ``protocol`` and ``checkpoint``). ``sampo eval RUN --out RUN``
would replace the run's own ``metrics.json``, and ``sampo train --out DATA`` would scatter a run
through a dataset, so both are refused with a one-line error before anything is loaded; so are
``sampo simulate`` / ``sampo plan`` into any of these, and a quickstart into a dataset, cache or
model.
"""

from __future__ import annotations

import json
from pathlib import Path

from sampo.core.lock import prepare_dir

STORE = ("meta.json", "episodes")
CACHE = ("cache.json",)
SAVED_MODEL = ("world_model.json", "tokenizer.json")
RUN = ("config.yaml", "log.jsonl", "checkpoints", "final", "model", "tokenizer")
QUICKSTART = ("quickstart.json",)


def _found(out: Path, names: tuple[str, ...]) -> str | None:
    return next((n for n in names if (out / n).exists()), None)


def _is_report(metrics: Path) -> bool:
    try:
        data = json.loads(metrics.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(data, dict) and "protocol" in data and "checkpoint" in data


def check_report_dir(out: str | Path) -> None:
    """Refuse (ValueError naming the file) a report directory that holds anything but a report."""
    out = Path(out)
    if not out.is_dir():
        return
    name = _found(out, RUN + SAVED_MODEL + CACHE + STORE + QUICKSTART)
    if name is not None:
        raise ValueError(
            f"{out}: holds {name}, so it is a run, model or dataset directory; an evaluation "
            f"never writes over it: choose another --out (e.g. {out / 'eval'})"
        )
    if (out / "metrics.json").exists() and not _is_report(out / "metrics.json"):
        raise ValueError(
            f"{out / 'metrics.json'}: not an evaluation report (no 'protocol' / 'checkpoint'); "
            f"an evaluation never replaces it: choose another --out (e.g. {out / 'eval'})"
        )


def check_run_dir(out: str | Path) -> None:
    """Refuse (ValueError naming the file) a training-run directory that holds a dataset, a latent
    cache, a saved model or a quickstart."""
    _refuse(
        out,
        STORE + CACHE + SAVED_MODEL + QUICKSTART,
        "a dataset, latent cache or model directory, not a training run",
        "-run",
    )


def _refuse(out: str | Path, names: tuple[str, ...], what: str, example: str) -> None:
    """ValueError ``OUT: holds NAME ...`` when ``out`` is a directory holding any of ``names``;
    ``what`` says what it then is and who refuses it, ``example`` the suggested sibling's suffix."""
    out = Path(out)
    name = _found(out, names) if out.is_dir() else None
    if name is not None:
        raise ValueError(
            f"{out}: holds {name}, so it is {what}: choose another --out (e.g. "
            f"{out.parent / (out.name + example)})"
        )


def check_results_dir(out: str | Path, command: str) -> None:
    """Refuse (ValueError naming the file) an output directory of ``sampo simulate`` / ``sampo
    plan`` (``command``) that holds a dataset, latent cache, saved model, training run or
    quickstart: their result files and ``parts/`` would be scattered through it."""
    prepare_dir(out)  # a file named as --out: one line, not the errno of OUT/parts
    _refuse(out, STORE + CACHE + SAVED_MODEL + RUN + QUICKSTART,
            f"a dataset, cache, model or run directory; {command} never writes into it",
            "-" + command.split()[-1])  # fmt: skip


def check_quickstart_dir(out: str | Path) -> None:
    """Refuse (ValueError naming the file) a quickstart directory that holds a dataset, latent
    cache or saved model (a quickstart's own files, ``quickstart.json`` and its stages' folders,
    are how it resumes)."""
    _refuse(out, STORE + CACHE + SAVED_MODEL,
            "a dataset, latent cache or model directory; the quickstart never writes into it",
            "-quickstart")  # fmt: skip
