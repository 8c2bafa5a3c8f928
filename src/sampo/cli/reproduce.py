"""``sampo reproduce table5``: the paper's Table V, stepwise, at CPU scale on PushT
(:func:`sampo.apps.table5.run_table5`)."""

from __future__ import annotations

import argparse

from sampo.apps.table5 import ROWS, Table5Config, run_table5


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="reproduce a table of the paper at CPU scale")
    which = p.add_subparsers(dest="table", metavar="TABLE")
    t = which.add_parser(
        "table5",
        help="Table V: the stepwise construction of SAMPO++, every row on the same data, "
        "tokenizer and budget",
        description="Trains every row of Table V (same data, tokenizer, latent cache and "
        "wall-clock budget) for several seeds, evaluates each on the held-out test episodes "
        "and writes OUT/table5.md and OUT/table5.json (mean ± std). The first row is the "
        "conference model SAMPO on its own VQ tokenizer (trained once with the continuous "
        "tokenizer's budget; --no-sampo leaves both out). Rerunning resumes.",
    )
    t.add_argument("--out", required=True, metavar="DIR", help="output directory")
    t.add_argument("--from", dest="source", metavar="RUN",
                   help="a finished quickstart run whose data/, tokenizer/ and latents/ are used "
                   "(default: build them in OUT/shared as the quickstart does)")  # fmt: skip
    t.add_argument("--budget-minutes", type=float, default=10.0,
                   help="world-model training budget of every run (default 10)")  # fmt: skip
    t.add_argument("--seeds", type=int, default=2, help="seeds per row (default 2)")
    t.add_argument("--workers", type=int, default=2,
                   help="runs in parallel, one thread each (default 2)")  # fmt: skip
    t.add_argument("--rows", default=",".join(ROWS),
                   help=f"comma-separated rows (default all: {','.join(ROWS)})")  # fmt: skip
    t.add_argument("--sampo", action=argparse.BooleanOptionalAction, default=True,
                   help="the SAMPO (conference) row and its VQ tokenizer: one more tokenizer "
                   "budget, and one more row of runs (default on)")  # fmt: skip
    t.add_argument("--preset", default="pusht-quick", help="preset (default pusht-quick)")
    t.add_argument("--protocol", default="pusht", help="evaluation protocol (default pusht)")
    t.add_argument("--quiet", action="store_true", help="no progress bars")
    t.add_argument("overrides", nargs="*", metavar="key=value",
                   help="evaluation protocol overrides (default: num_videos=32 "
                   "drift_videos=2)")  # fmt: skip
    t.set_defaults(func=_cmd_table5)
    p.set_defaults(func=lambda a: p.print_help() or 2)


def _cmd_table5(a: argparse.Namespace) -> int:
    cfg = Table5Config(out=a.out, source=a.source, preset=a.preset, protocol=a.protocol,
                       rows=[r for r in a.rows.split(",") if r], seeds=a.seeds,
                       budget_minutes=a.budget_minutes, workers=a.workers,
                       progress=not a.quiet, sampo=a.sampo)  # fmt: skip
    if a.overrides:
        cfg.eval_overrides = list(a.overrides)
    table = run_table5(cfg)
    print(f"table: {a.out}/table5.md ({len(table['rows'])} rows)")
    return 0
