"""``sampo reproduce table5``: the stepwise construction of Table V, at CPU scale on PushT.

Every row is one configuration of the world model (``TABLE5_ROWS``: the flags of
:mod:`sampo.world.config` and the self-forcing schedule), trained with the same data, the same
frozen tokenizer and latent cache, and the same wall-clock budget, for several seeds; each run is
then scored by ``sampo eval`` on the held-out test episodes. The table reports mean ± std over the
seeds in the paper's layout, and, row after row, whether each metric moved in the direction the
paper reports for that mechanism (:func:`paper_directions`).

Layout of ``OUT``: ``shared/`` (data, tokenizer, latents: built as the quickstart builds them, or
taken from ``--from RUN``), ``runs/ROW/seedK/`` (``world/``, ``eval/``, ``result.json``),
``table5.json`` and ``table5.md``. A run whose ``result.json`` exists is skipped, an interrupted
one resumes from its last checkpoint: rerunning the command continues where it stopped. Runs are
spread over ``workers`` processes of one thread each.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from sampo.core.io import atomic_write_json, atomic_write_text, read_json
from sampo.evaluation.report import aggregate

TEACHER_FORCED = ["rollout.enabled=false"]


@dataclass(frozen=True)
class Row:
    key: str
    label: str
    history: str
    control: str
    coordinates: str
    rollout: str
    objective: str
    overrides: tuple[str, ...]


_PASSIVE = ("model.action_mode=adaln", "model.rope=scale_index", "model.lambda_noop=0.0",
            "model.lambda_cf=0.0", *TEACHER_FORCED)  # fmt: skip
TABLE5_ROWS: list[Row] = [
    Row("continuous_renderer", "Continuous renderer", "single", "passive cond.", "legacy",
        "teacher-forced", "—", ("model.planner=single", *_PASSIVE)),
    Row("temporal_planner", "+ temporal planner", "multi", "passive cond.", "legacy",
        "teacher-forced", "—", _PASSIVE),
    Row("acvf", "+ ACVF", "multi", "ACVF", "legacy", "teacher-forced", "—",
        ("model.rope=scale_index", "model.lambda_noop=0.0", "model.lambda_cf=0.0",
         *TEACHER_FORCED)),
    Row("noop_calibration", "+ no-op calibration", "multi", "ACVF", "legacy", "teacher-forced",
        "L_noop", ("model.rope=scale_index", "model.lambda_cf=0.0", *TEACHER_FORCED)),
    Row("counterfactual", "+ counterfactual action", "multi", "ACVF", "legacy", "teacher-forced",
        "L_noop + L_cf", ("model.rope=scale_index", *TEACHER_FORCED)),
    Row("pc_rope", "+ PC-RoPE", "multi", "ACVF", "PC-RoPE", "teacher-forced", "L_noop + L_cf",
        tuple(TEACHER_FORCED)),
    Row("sampo_pp", "SAMPO++", "multi", "ACVF", "PC-RoPE", "rollout-aware",
        "L_noop + L_cf + L_roll", ()),
]  # fmt: skip
ROWS = {r.key: r for r in TABLE5_ROWS}

# metric key -> (column title, True when higher is better)
METRICS = {
    "fvd": ("FVD", False),
    "psnr": ("PSNR", True),
    "ssim": ("SSIM", True),
    "lpips": ("LPIPS", False),
    "aa_cos": ("AA_cos", True),
    "action_gain": ("action gain", None),  # ours: best at 1, not monotone
    "cf_acc": ("CF Acc (%)", True),
    "noop_res": ("No-op Res (%)", False),
    "drift_100": ("Drift_100", False),
}
# Table V of the paper (FVD_48, AA_cos, CF Acc, No-op Res, Drift_100): the reference directions
PAPER = {
    "continuous_renderer": {"fvd": 92.5, "aa_cos": 0.50, "cf_acc": 71.0, "noop_res": 20.0,
                            "drift_100": 0.74},
    "temporal_planner": {"fvd": 84.0, "aa_cos": 0.57, "cf_acc": 75.0, "noop_res": 17.0,
                         "drift_100": 0.62},
    "acvf": {"fvd": 78.5, "aa_cos": 0.71, "cf_acc": 87.0, "noop_res": 7.0, "drift_100": 0.55},
    "noop_calibration": {"fvd": 76.8, "aa_cos": 0.73, "cf_acc": 88.0, "noop_res": 3.0,
                         "drift_100": 0.53},
    "counterfactual": {"fvd": 74.2, "aa_cos": 0.78, "cf_acc": 93.0, "noop_res": 3.0,
                       "drift_100": 0.50},
    "pc_rope": {"fvd": 69.0, "aa_cos": 0.79, "cf_acc": 93.0, "noop_res": 3.0, "drift_100": 0.39},
    "sampo_pp": {"fvd": 64.8, "aa_cos": 0.81, "cf_acc": 94.0, "noop_res": 2.0, "drift_100": 0.28},
}  # fmt: skip


@dataclass
class Table5Config:
    out: str = "runs/table5"
    source: str | None = None  # a finished quickstart run: its data/, tokenizer/, latents/
    preset: str = "pusht-quick"
    protocol: str = "pusht"  # the evaluation protocol (a name or a YAML file)
    rows: list[str] = field(default_factory=lambda: [r.key for r in TABLE5_ROWS])
    seeds: int = 2
    budget_minutes: float = 10.0  # world-model wall-clock budget of every run
    workers: int = 2  # runs in parallel, one thread each
    eval_overrides: list[str] = field(default_factory=lambda: ["num_videos=32", "drift_videos=2"])
    progress: bool = True

    def validate(self) -> None:
        unknown = [r for r in self.rows if r not in ROWS]
        if unknown:
            raise ValueError(f"rows: unknown {unknown}; choose from {list(ROWS)}")
        if self.seeds < 1 or self.workers < 1 or self.budget_minutes <= 0:
            raise ValueError("seeds and workers must be >= 1 and budget_minutes > 0")


def shared_inputs(cfg: Table5Config) -> dict[str, Path]:
    """The data, tokenizer and latent cache every row shares."""
    if cfg.source:
        src = Path(cfg.source)
        paths = {"data": src / "data", "tokenizer": src / "tokenizer", "latents": src / "latents"}
        for name, p in paths.items():
            if not p.exists():
                raise FileNotFoundError(f"{src}: no {name}/ (a finished `sampo quickstart` run?)")
        return paths
    from sampo.apps.quickstart import build_inputs

    return build_inputs(Path(cfg.out) / "shared", preset=cfg.preset, progress=cfg.progress)


def _run_one(job: dict[str, Any]) -> dict[str, Any]:
    """Train and evaluate one (row, seed); in a worker process of one thread."""
    import torch

    torch.set_num_threads(1)
    from sampo.evaluation.evaluate import EvalOptions, evaluate
    from sampo.world.train import load_world_config, train_world_model

    run, inputs = Path(job["run"]), {k: Path(v) for k, v in job["inputs"].items()}
    t0 = time.time()
    cfg = load_world_config(job["preset"], job["overrides"])
    cfg.train.progress = False
    res = train_world_model(inputs["data"], run / "world", inputs["tokenizer"], cfg,
                            cache=inputs["latents"])  # fmt: skip
    if res.status != "completed":
        raise RuntimeError(f"{run}: training ended as {res.status!r} at step {res.step}")
    metrics = evaluate(run / "world", inputs["data"], job["protocol"], run / "eval",
                       overrides=job["eval_overrides"], latents=inputs["latents"],
                       options=EvalOptions(progress=False, figures=False))  # fmt: skip
    result = {"row": job["row"], "seed": job["seed"], "steps": res.step,
              "train_seconds": res.train_time_s, "seconds": round(time.time() - t0, 1),
              "metrics": {k: metrics.get(k) for k in METRICS}}  # fmt: skip
    atomic_write_json(run / "result.json", result)
    return result


def _map(fn, jobs: list[dict[str, Any]], workers: int):
    """``fn`` over ``jobs``: in this process with one worker, else in spawned processes of one
    thread each (OMP_NUM_THREADS=1 is inherited by them)."""
    if workers == 1:
        yield from map(fn, jobs)
        return
    env = os.environ.copy()
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            yield from pool.map(fn, jobs)
    finally:
        os.environ.clear()
        os.environ.update(env)


def run_table5(cfg: Table5Config) -> dict[str, Any]:
    """Every (row, seed) run, then the table; see the module docstring."""
    cfg.validate()
    out = Path(cfg.out)
    inputs = {k: str(v) for k, v in shared_inputs(cfg).items()}
    jobs, results = [], []
    for key in cfg.rows:
        for seed in range(cfg.seeds):
            run = out / "runs" / key / f"seed{seed}"
            if (run / "result.json").exists():
                results.append(read_json(run / "result.json"))
                continue
            over = [*ROWS[key].overrides, f"train.seed={seed}",
                    f"train.time_budget_minutes={cfg.budget_minutes}"]  # fmt: skip
            jobs.append({"row": key, "seed": seed, "run": str(run), "inputs": inputs,
                         "preset": cfg.preset, "protocol": cfg.protocol, "overrides": over,
                         "eval_overrides": list(cfg.eval_overrides)})  # fmt: skip
    if jobs:
        print(f"[table5] {len(jobs)} runs of {cfg.budget_minutes:g} min on {cfg.workers} workers "
              f"({len(results)} already done)", flush=True)  # fmt: skip
        for r in _map(_run_one, jobs, cfg.workers):
            print(f"[table5] {r['row']} seed {r['seed']}: {r['steps']} steps, "
                  f"CF Acc {r['metrics'].get('cf_acc')}", flush=True)  # fmt: skip
            results.append(r)
    table = build_table(results, cfg)
    atomic_write_json(out / "table5.json", table)
    atomic_write_text(out / "table5.md", render_table(table))
    return table


def build_table(results: list[dict[str, Any]], cfg: Table5Config) -> dict[str, Any]:
    rows = []
    for key in cfg.rows:
        runs = [r for r in results if r["row"] == key]
        stats = {}
        for m in METRICS:
            mean, sd = aggregate([r["metrics"].get(m) for r in runs])
            stats[m] = {"mean": mean, "std": sd}
        steps = [r["steps"] for r in runs]
        rows.append({"row": key, "seeds": len(runs), "steps": steps, "metrics": stats})
    return {"budget_minutes": cfg.budget_minutes, "preset": cfg.preset, "rows": rows,
            "directions": paper_directions(rows)}  # fmt: skip


def paper_directions(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """For each row after the first and each metric that the paper's Table V changes there:
    did ours move the same way? ``within_noise`` when the change is below the seeds' spread."""
    out = []
    for prev, cur in zip(rows, rows[1:]):
        ref_a, ref_b = PAPER.get(prev["row"], {}), PAPER.get(cur["row"], {})
        for m, ref in ref_b.items():
            if m not in ref_a or ref == ref_a[m]:
                continue
            a, b = prev["metrics"][m], cur["metrics"][m]
            if a["mean"] is None or b["mean"] is None:
                continue
            delta = b["mean"] - a["mean"]
            spread = ((a["std"] or 0.0) ** 2 + (b["std"] or 0.0) ** 2) ** 0.5
            out.append({"row": cur["row"], "metric": m, "paper_delta": round(ref - ref_a[m], 4),
                        "delta": delta, "same_direction": (delta > 0) == (ref > ref_a[m]),
                        "within_noise": abs(delta) <= spread})  # fmt: skip
    return out


def _cell(s: dict[str, Any]) -> str:
    if s["mean"] is None:
        return "—"
    mean, sd = s["mean"], s["std"]
    digits = 1 if abs(mean) >= 10 else 3
    return f"{mean:.{digits}f}" + ("" if sd is None else f" ± {sd:.{digits}f}")


def render_table(table: dict[str, Any]) -> str:
    head = ["Configuration", "History", "Action control", "Coordinates", "Rollout training",
            "Objective", "steps", *[METRICS[m][0] for m in METRICS]]  # fmt: skip
    lines = [
        f"Table V at CPU scale on PushT: world model {table['budget_minutes']:g} min per run, "
        f"preset {table['preset']}; mean ± std over seeds.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in table["rows"]:
        row = ROWS[r["row"]]
        steps = "/".join(str(s) for s in r["steps"]) or "—"
        cells = [row.label, row.history, row.control, row.coordinates, row.rollout, row.objective,
                 steps, *[_cell(r["metrics"][m]) for m in METRICS]]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Row by row against the paper's direction (Table V):", ""]
    for d in table["directions"]:
        verdict = "as in the paper" if d["same_direction"] else "against the paper"
        noise = " (within the seeds' spread)" if d["within_noise"] else ""
        name = f"{ROWS[d['row']].label}, {METRICS[d['metric']][0]}"
        lines.append(
            f"- {name}: {d['delta']:+.3g} (paper {d['paper_delta']:+.3g}): {verdict}{noise}"
        )
    return "\n".join(lines) + "\n"


def load_results(out: str | Path) -> list[dict[str, Any]]:
    """Every finished run's ``result.json`` under ``OUT/runs``."""
    return [json.loads(p.read_text()) for p in sorted(Path(out).glob("runs/*/seed*/result.json"))]
