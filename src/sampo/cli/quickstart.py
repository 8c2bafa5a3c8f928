"""``sampo quickstart``: the main job on PushT (:func:`sampo.apps.quickstart.quickstart`)."""

from __future__ import annotations

import argparse

from sampo.apps.quickstart import PRESET, quickstart


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "quickstart",
        help="the main job on PushT: collect, train tokenizer and world model, evaluate",
        description="The whole pipeline on the built-in PushT default: collect episodes from the "
        "real gym-pusht simulator, train the tokenizer, encode the latent cache, train the "
        "world model, evaluate it on held-out episodes. Overrides take section.key=value on the "
        "preset's sections: collect.*, tokenizer.*, encode.*, and the world model's model.*, "
        "train.*, data.*, rollout.* (train.steps=500 tokenizer.train.steps=300 "
        "collect.steps=100). Rerunning resumes (rerun with the same overrides). Results: "
        "OUT/quickstart.json, the report OUT/eval/report.md.",
    )
    p.add_argument(
        "--out", default="runs/quickstart", help="run directory (default runs/quickstart)"
    )
    p.add_argument("--preset", default=PRESET, help=f"pipeline preset (default {PRESET})")
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes to collect (default: the preset's collect.episodes)",
    )
    p.add_argument("--seed", type=int, default=None, help="collection seed")
    p.add_argument("--protocol", default="pusht", help="evaluation protocol (default pusht)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument(
        "overrides", nargs="*", metavar="section.key=value", help="overrides on the preset"
    )
    p.set_defaults(func=_cmd)


def _cmd(a: argparse.Namespace) -> int:
    quickstart(
        a.out, a.episodes, a.seed, a.preset, a.protocol, progress=not a.quiet,
        overrides=a.overrides,
    )  # fmt: skip
    return 0
