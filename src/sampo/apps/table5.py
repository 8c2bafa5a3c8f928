"""``sampo reproduce table5``: the stepwise construction of Table V, at CPU scale on PushT.

Every row is one configuration of the world model (``TABLE5_ROWS``: the flags of
:mod:`sampo.world.config` and the self-forcing schedule), trained with the same data, the same
frozen tokenizer and latent cache, and the same wall-clock budget, for several seeds; each run is
then scored by ``sampo eval`` on the held-out test episodes. The first row is the conference
model SAMPO (``model.family=sampo``, :mod:`sampo.apps.sampo_baseline`; ``Table5Config.sampo``,
``--no-sampo`` leaves it out): it needs discrete tokens, so it gets its own VQ tokenizer, trained
once on the same data with the continuous tokenizer's budget (steps, batch, wall clock) and
shared by its seeds, then the same world-model budget and evaluation as the other rows; a metric
that cannot apply to it (No-op Res.: no control residual) is null with the reason. The table
reports mean ± std over the seeds in the paper's layout, and, row after row, whether each metric
moved in the direction the paper reports for that mechanism (:func:`paper_directions`).

Layout of ``OUT``: ``shared/`` (data, tokenizer, latents: built as the quickstart builds them, or
taken from ``--from RUN``; ``shared/vq_tokenizer/`` for the SAMPO row), ``runs/ROW/seedK/``
(``world/``, ``eval/``, ``result.json``),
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

from sampo.apps.table5_rows import METRICS, PAPER, ROWS, TABLE5_ROWS, Row  # noqa: F401
from sampo.core.io import atomic_write_json, atomic_write_text, read_json
from sampo.evaluation.report import aggregate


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
    sampo: bool = True  # False: leave the SAMPO row (and its VQ tokenizer) out

    def selected(self) -> list[str]:
        """The rows to run, in the order given (without SAMPO's when ``sampo`` is off)."""
        return [r for r in self.rows if self.sampo or ROWS[r].family != "sampo"]

    def validate(self) -> None:
        unknown = [r for r in self.rows if r not in ROWS]
        if unknown:
            raise ValueError(f"rows: unknown {unknown}; choose from {list(ROWS)}")
        if self.seeds < 1 or self.workers < 1 or self.budget_minutes <= 0:
            raise ValueError("seeds and workers must be >= 1 and budget_minutes > 0")
        if not self.selected():
            raise ValueError("rows: nothing to run (only SAMPO's row was chosen, with sampo off)")
        # the evaluation's protocol and its key=value options, checked before hours of training
        from sampo.evaluation.protocols import get_protocol

        get_protocol(self.protocol, list(self.eval_overrides))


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
    if job["family"] == "sampo":
        from sampo.apps.sampo_baseline import run_sampo_baseline

        return run_sampo_baseline(
            inputs["data"], inputs["vq_tokenizer"], run, preset=job["preset"],
            budget_minutes=job["budget_minutes"], seed=job["seed"], protocol=job["protocol"],
            eval_overrides=job["eval_overrides"], world_overrides=job["overrides"],
            metric_keys=tuple(METRICS),
        )  # fmt: skip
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
              "metrics": {k: metrics.get(k) for k in METRICS},
              "notes": {k: v for k, v in metrics.get("notes", {}).items()
                        if k in METRICS}}  # fmt: skip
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
    for key in cfg.selected():
        row = ROWS[key]
        for seed in range(cfg.seeds):
            run = out / "runs" / key / f"seed{seed}"
            if (run / "result.json").exists():
                results.append(read_json(run / "result.json"))
                continue
            over = list(row.overrides)
            if row.family != "sampo":  # run_sampo_baseline sets its seed and budget itself
                over += [f"train.seed={seed}", f"train.time_budget_minutes={cfg.budget_minutes}"]
            jobs.append({"row": key, "family": row.family, "seed": seed, "run": str(run),
                         "inputs": inputs, "preset": cfg.preset, "protocol": cfg.protocol,
                         "overrides": over, "budget_minutes": cfg.budget_minutes,
                         "eval_overrides": list(cfg.eval_overrides)})  # fmt: skip
    if any(j["family"] == "sampo" for j in jobs):  # every job holds this same ``inputs`` dict
        inputs["vq_tokenizer"] = str(sampo_tokenizer(cfg, inputs))
    if jobs:
        print(f"[table5] {len(jobs)} runs of {cfg.budget_minutes:g} min on {cfg.workers} workers "
              f"({len(results)} already done)", flush=True)  # fmt: skip
        for r in _map(_run_one, jobs, cfg.workers):
            print(f"[table5] {r['row']} seed {r['seed']}: {r['steps']} steps, "
                  f"CF Acc {r['metrics'].get('cf_acc')}", flush=True)  # fmt: skip
            results.append(r)
    table = build_table(results, cfg)
    if any(ROWS[k].family == "sampo" for k in cfg.selected()):
        vq = Path(inputs.get("vq_tokenizer") or out / "shared" / "vq_tokenizer")
        table["tokenizers"] = {"continuous": _tokenizer_run(Path(inputs["tokenizer"])),
                               "vq": _tokenizer_run(vq)}  # fmt: skip
    atomic_write_json(out / "table5.json", table)
    atomic_write_text(out / "table5.md", render_table(table))
    return table


def sampo_tokenizer(cfg: Table5Config, inputs: dict[str, str]) -> Path:
    """The SAMPO row's VQ tokenizer in ``OUT/shared/vq_tokenizer``: trained once (or resumed, or
    found finished) on the shared data with the preset's tokenizer architecture and the budget
    the continuous tokenizer was trained with."""
    from sampo.apps.sampo_baseline import tokenizer_budget, train_vq_tokenizer

    print("[table5] the SAMPO row's VQ tokenizer (the continuous tokenizer's budget)", flush=True)
    return train_vq_tokenizer(inputs["data"], Path(cfg.out) / "shared" / "vq_tokenizer",
                              preset=cfg.preset, overrides=tokenizer_budget(inputs["tokenizer"]),
                              progress=cfg.progress)  # fmt: skip


def _tokenizer_run(run: Path) -> dict[str, Any]:
    """Steps, training seconds and held-out PSNR of a tokenizer run (its ``metrics.json``; empty
    where it is gone)."""
    if not (run / "metrics.json").exists():
        return {}
    m = read_json(run / "metrics.json", "tokenizer metrics")
    return {"steps": m.get("steps"), "train_seconds": m.get("train_seconds"),
            "psnr": m.get("psnr"), "time_budget_bound": m.get("time_budget_bound")}  # fmt: skip


def build_table(results: list[dict[str, Any]], cfg: Table5Config) -> dict[str, Any]:
    rows = []
    for key in cfg.selected():
        runs = [r for r in results if r["row"] == key]
        stats, notes = {}, {}
        for m in METRICS:
            mean, sd = aggregate([r["metrics"].get(m) for r in runs])
            stats[m] = {"mean": mean, "std": sd}
            why = sorted({r["notes"][m] for r in runs if m in r.get("notes", {})})
            if mean is None and why:
                notes[m] = "; ".join(why)
        steps = [r["steps"] for r in runs]
        rows.append({"row": key, "seeds": len(runs), "steps": steps, "metrics": stats,
                     "notes": notes})  # fmt: skip
    return {"budget_minutes": cfg.budget_minutes, "preset": cfg.preset, "rows": rows,
            "directions": paper_directions(rows)}  # fmt: skip


def paper_directions(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """For each row after the first and each metric that the paper's Table V changes there:
    did ours move the same way? ``within_noise`` when the change is below the seeds' spread.
    (SAMPO has no entry in ``PAPER``, so nothing is compared across it.)"""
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
    nulls = [(ROWS[r["row"]].label, m, why) for r in table["rows"]
             for m, why in r.get("notes", {}).items()]  # fmt: skip
    if nulls:
        lines += ["", "Empty cells (—) with a reason:", ""]
        lines += [f"- {label}, {METRICS[m][0]}: {why}" for label, m, why in nulls]
    if any(ROWS[r["row"]].family == "sampo" for r in table["rows"]):
        lines += ["", "SAMPO (conference): its own VQ tokenizer, trained with the continuous "
                  "tokenizer's budget; its latent-space metrics (AA_cos, action gain, CF Acc, "
                  "Drift_100) are measured in that tokenizer's latent space."]  # fmt: skip
        for kind, t in table.get("tokenizers", {}).items():
            psnr = "—" if t.get("psnr") is None else f"{t['psnr']:.2f} dB"
            lines.append(f"- {kind} tokenizer: {t.get('steps')} steps in "
                         f"{t.get('train_seconds')} s, held-out PSNR {psnr}")  # fmt: skip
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
