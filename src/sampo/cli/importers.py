"""``sampo import FORMAT SRC --out DIR`` and ``sampo export lerobot DIR --out DST``.

Thin layer over :mod:`sampo.data.importers` and :mod:`sampo.data.export_lerobot`; see
docs/importers.md for every format and flag.
"""

from __future__ import annotations

import argparse
import json

from sampo.data.export_lerobot import ExportOptions, export_lerobot
from sampo.data.importers import FORMATS, ImportOptions, import_dataset
from sampo.data.store import EpisodeStore
from sampo.data.summary import format_summary
from sampo.evaluation.protocol_fit import FAMILY, protocol_fit
from sampo.evaluation.protocols import get_protocol


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def register(sub: argparse._SubParsersAction) -> None:
    formats = "; ".join(f"{k}: {v[2]}" for k, v in FORMATS.items())
    p = sub.add_parser(
        "import",
        help="import a dataset in another format into an episode store",
        description="Turn a dataset into sampo's episode store, streaming one episode at a time. "
        "Rerunning the same command resumes an interrupted import. Formats: " + formats + ". "
        "See docs/importers.md.",
    )
    p.add_argument("format", choices=list(FORMATS), help="source format")
    p.add_argument("src", metavar="SRC", help="source folder or file")
    p.add_argument("--out", metavar="DIR", required=True, help="episode store to write")
    p.add_argument(
        "--resize",
        type=int,
        metavar="N",
        help="centre-crop to a square, resize to NxN (default: keep)",
    )
    p.add_argument("--camera", metavar="KEY", help="camera / view to import (format default)")
    p.add_argument(
        "--limit", type=int, metavar="N", help="import only the first N episodes (default: all)"
    )
    p.add_argument(
        "--relative-to",
        metavar="KEY",
        help="store action - state[KEY] (raw action kept as actions_raw); a_∅ = 0",
    )
    p.add_argument("--noop", type=_floats, metavar="A,B,..", help="explicit no-op action a_∅")
    p.add_argument(
        "--fps", type=float, help="frame rate, for sources that do not record it (no default)"
    )
    p.add_argument(
        "--test-split",
        default="test",
        metavar="NAME",
        help="source split that becomes the test split (default: test)",
    )
    p.add_argument("--test-list", metavar="FILE", help="file naming the test episodes (RoboNet)")
    p.add_argument(
        "--split",
        choices=["train", "val", "test"],
        help="put every episode in this split (e.g. test for a held-out release)",
    )
    p.add_argument("--action-key", metavar="KEY", help="action field (RLDS, LeRobot)")
    p.add_argument(
        "--action-dim",
        type=int,
        metavar="N",
        help="pad/truncate actions to N dimensions (RoboNet; default: the largest)",
    )
    p.add_argument(
        "--max-length",
        type=int,
        metavar="N",
        help="cut episodes into pieces of N frames (1X, video; default: uncut)",
    )
    p.add_argument(
        "--tolerance",
        type=float,
        default=1e-3,
        metavar="S",
        help="seconds between a table timestamp and its video frame (LeRobot; 0.001)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the drawn val/test splits (0)")
    p.add_argument(
        "--protocol",
        metavar="NAME",
        help="check that the store fits this evaluation protocol "
        f"({', '.join(FAMILY)} or a full protocol name)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_import)

    p = sub.add_parser(
        "export",
        help="export an episode store (LeRobotDataset v3.0)",
        description="Write an episode store as a LeRobotDataset v3.0 folder (parquet + AV1 mp4). "
        "Importing it back gives the same actions and the frames up to the video codec.",
    )
    p.add_argument("target", choices=["lerobot"], help="format to write")
    p.add_argument("dir", metavar="DIR", help="episode store")
    p.add_argument("--out", metavar="DST", required=True, help="folder to write (must not exist)")
    p.add_argument("--vcodec", default="libsvtav1", help="video encoder (default libsvtav1: AV1)")
    p.add_argument("--crf", type=int, default=30, help="encoder quality, lower is better (30)")
    p.add_argument("--robot-type", help="robot_type recorded in meta/info.json")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_export)


def cmd_import(args: argparse.Namespace) -> int:
    opts = ImportOptions(
        resize=args.resize,
        camera=args.camera,
        limit=args.limit,
        relative_to=args.relative_to,
        noop=args.noop,
        fps=args.fps,
        test_split=args.test_split,
        test_list=args.test_list,
        split=args.split,
        action_key=args.action_key,
        action_dim=args.action_dim,
        max_length=args.max_length,
        tolerance=args.tolerance,
        seed=args.seed,
    )
    if args.protocol:  # a typo in the name, or a --resize it cannot take, fails before work
        wanted = get_protocol(FAMILY.get(args.protocol, args.protocol))
        if args.resize is not None and args.resize != wanted.resolution:
            raise ValueError(
                f"--resize {args.resize}: protocol {wanted.name} is defined at "
                f"{wanted.resolution}x{wanted.resolution} (use --resize {wanted.resolution})"
            )
    summary = import_dataset(args.format, args.src, args.out, opts, progress=not args.quiet)
    if summary.get("format") == "sampo-1x-tokens":
        print(
            f"1X {summary['variant']}: {len(summary['segments'])} segments of actions/states "
            f"written to {args.out}/segments (tokens.json describes them)."
        )
        print(f"No frames: {summary['note']}. Tokenizer: {summary['tokenizer']}.")
        return 0
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_summary(summary))
        if "frames_per_second" in summary:
            print(
                f"imported in    {summary['import_seconds']:.1f} s "
                f"({summary['frames_per_second']:.0f} frames/s)"
            )
    if args.protocol:
        fit = protocol_fit(EpisodeStore.open(args.out), args.protocol)
        if not fit.ok:
            raise ValueError(
                f"{args.out}: does not fit protocol {fit.protocol}: "
                + "; ".join(fit.problems)
                + f" (the store is kept as imported: import again into another --out, or "
                f"delete {args.out} first)"
            )
        print(
            f"protocol       {fit.protocol}: fits ({fit.clips} clips)"
            + "".join(f"; {n}" for n in fit.notes)
        )
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    opts = ExportOptions(vcodec=args.vcodec, crf=args.crf, robot_type=args.robot_type)
    s = export_lerobot(args.dir, args.out, opts, progress=not args.quiet)
    print(
        f"exported {s['episodes']} episodes, {s['frames']} frames to {s['path']} "
        f"(LeRobotDataset v3.0, {s['video_codec']})"
    )
    return 0
