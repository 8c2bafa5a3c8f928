"""What a run reports: the record of a logging window and the run's ``TrainResult``."""

from __future__ import annotations

from typing import TYPE_CHECKING

from sampo.engine.state import TrainResult

if TYPE_CHECKING:
    from pathlib import Path

    from sampo.engine.trainer import Trainer

LAST_VALUE_KEYS = ("lr", "epoch", "progress")  # logged as of a window's last step


def log_window(tr: Trainer, window: list[dict[str, float]]) -> dict[str, float]:
    """Means over the window's steps (a term only over the steps that report it), clips/s over
    their time, and the schedule values of the last step; logged as kind ``train``."""
    sums: dict[str, list[float]] = {}
    for r in window:
        for k, v in r.items():
            if k not in LAST_VALUE_KEYS and k != "step_time":
                sums.setdefault(k, []).append(v)
    out = {k: sum(v) / len(v) for k, v in sums.items()}
    out.update({k: window[-1][k] for k in LAST_VALUE_KEYS if k in window[-1]})
    step_time = sum(r["step_time"] for r in window)
    out["clips_per_s"] = tr.global_batch * len(window) / max(1e-9, step_time)
    tr.logger.log(tr.step, out, kind="train")
    return out


def result(
    tr: Trainer,
    status: str,
    last: dict[str, float],
    metrics: dict[str, float],
    resumed: Path | None,
) -> TrainResult:
    skip = {*LAST_VALUE_KEYS, *tr.schedule_keys, "clips_per_s", "grad_norm", "loss"}
    return TrainResult(
        status=status,
        step=tr.step,
        run_dir=str(tr.run_dir),
        precision=tr.precision,
        world_size=tr.world_size,
        global_batch=tr.global_batch,
        stop_reason=tr.stop_reason if status == "interrupted" else None,
        final_loss=last.get("loss"),
        final_terms={k: v for k, v in last.items() if k not in skip},
        eval=metrics,
        clips_per_s=tr.step * tr.global_batch / tr.train_time if tr.train_time else None,
        train_time_s=tr.train_time,
        wall_time_s=tr.budget.now(),
        time_budget_bound=status == "completed" and tr.step < tr.cfg.steps,
        nonfinite_skipped=tr.nonfinite_total,
        resumed_from=str(resumed) if resumed else None,
    )
