"""Options and checks that every ``sampo`` command shares."""

from __future__ import annotations

import argparse
import re


def add_common(p: argparse.ArgumentParser, data: bool = True, out: bool = True) -> None:
    """The options every data command shares (``--data`` / ``--out`` required where present)."""
    if data:
        p.add_argument("--data", metavar="DIR", required=True, help="episode store to read")
    if out:
        p.add_argument("--out", metavar="DIR", required=True,
                       help="run or dataset directory to write")  # fmt: skip
    p.add_argument("--preset", metavar="NAME", help="shipped YAML preset (or path to a YAML file)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides")


def add_checkpoint(p: argparse.ArgumentParser) -> None:
    """The optional CHECKPOINT of the commands that default to the shipped model."""
    p.add_argument(
        "checkpoint",
        nargs="?",
        metavar="CHECKPOINT",
        help="saved world model or run directory (default: the shipped pusht model)",
    )


def add_inference(p: argparse.ArgumentParser) -> None:
    """Trailing ``model.KEY=VALUE`` inference options of a trained model, as ``sampo eval``
    takes them (read them with :func:`inference_overrides`)."""
    p.add_argument(
        "inference",
        nargs="*",
        metavar="model.KEY=VALUE",
        help="inference options of the model, as for sampo eval (e.g. model.action_guidance=2, "
        "model.sample_temperature=0.5)",
    )


def inference_overrides(args: argparse.Namespace) -> list[str]:
    """``args.inference``, checked; an option that argparse took for the optional CHECKPOINT
    (``sampo rollout model.action_guidance=2 --data D ...``) is moved back and CHECKPOINT
    becomes the default (the shipped model)."""
    from sampo.core.config import ConfigError

    items = list(getattr(args, "inference", None) or [])
    ckpt = getattr(args, "checkpoint", None)
    if isinstance(ckpt, str) and ckpt.startswith("model.") and "=" in ckpt:
        items.insert(0, ckpt)
        args.checkpoint = None
    for item in items:
        if not item.startswith("model.") or "=" not in item:
            raise ConfigError(f"{item!r}: inference options are written model.KEY=VALUE")
    return items


def parse_ode_steps(tokens: list[str], flag: str = "--ode-steps") -> list[int]:
    """ODE steps per scale from ``2 2 2 2``, ``2,2,2,2`` or ``model`` (``[]``: the command's
    default, the model's own steps; ``sampo play``'s is the card's ``play.ode_steps``), the one
    syntax of every command that takes them."""
    if tokens in (["model"], [""]):
        return []
    try:
        out = [int(x) for t in tokens for x in t.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{flag}: expected e.g. 2 2 2 2, 2,2,2,2 or 'model', got {' '.join(tokens)!r}"
        ) from None
    if not out or any(x < 1 for x in out):
        got = " ".join(tokens)
        raise argparse.ArgumentTypeError(f"{flag}: ODE steps must be >= 1, got {got!r}")
    return out


def stopped_by_sigterm(result) -> bool:
    """Whether a training summary (``TrainResult``) says SIGTERM stopped the run."""
    return getattr(result, "stop_reason", None) == "SIGTERM"


def interrupted_status(result) -> int:
    """The exit status of a run stopped early: 143 after SIGTERM, else 130 (Ctrl-C, a request)."""
    return 143 if stopped_by_sigterm(result) else 130


ODE_FLAGS = ("--ode-steps", "--plan-ode-steps")


def join_ode_steps(argv: list[str]) -> list[str]:
    """``--ode-steps 2 2 2 2`` -> ``--ode-steps 2,2,2,2`` (any of :data:`ODE_FLAGS`), so the flag
    takes one token and a CHECKPOINT or ``key=value`` after it stays what it is."""
    out, i = [], 0
    while i < len(argv):
        out.append(argv[i])
        i += 1
        if out[-1] in ODE_FLAGS:
            run = []
            while i < len(argv) and re.fullmatch(r"[\d,]+", argv[i]):
                run.append(argv[i])
                i += 1
            if run:
                out.append(",".join(run))
    return out


class _OdeSteps(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        try:
            setattr(namespace, self.dest, parse_ode_steps([values], option_string or self.dest))
        except argparse.ArgumentTypeError as exc:
            parser.error(str(exc))


def add_ode_steps(p: argparse.ArgumentParser, flag: str = "--ode-steps", default=None,
                  help: str = "ODE steps per scale (default: the model's)") -> None:  # fmt: skip
    """``--ode-steps N [N ...]``: ODE steps per scale, also written ``N,N,..`` (the command line
    joins the spaced form first, :func:`join_ode_steps`); ``model`` is the command's default."""
    p.add_argument(flag, action=_OdeSteps, default=default, metavar="'N N ..'",
                   help=f"{help}; written 2 2 2 2 or 2,2,2,2")  # fmt: skip


def add_tokenizer(p: argparse.ArgumentParser) -> None:
    """``--tokenizer DIR`` (required): the frozen tokenizer of a command."""
    p.add_argument(
        "--tokenizer",
        metavar="DIR",
        required=True,
        help="tokenizer run directory (from train-tokenizer) or saved tokenizer",
    )
