"""Shared parts of the rollout speed benchmarks: the configuration of issue 13, timing with wall
and CPU clocks, the measured matmul peak, model FLOPs and the machine's load.

The machine these benchmarks were written on is shared (2 cores, several processes), so every
figure is a median over interleaved repeats, reported with the load average at the time and with
the CPU time of the process beside the wall time (on one thread, CPU time is what the run would
take on an idle core, give or take cache and memory contention).
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

from sampo.core.io import atomic_write_json
from sampo.world import WorldModelConfig

# The configuration of issue 13: 64x64 frames, a 16-channel 8x8 latent, scales 1-2-4-8, width
# 256, planner 4 and renderer 6 layers, 4 heads, MLP ratio 4, 10 Euler steps per scale.
ISSUE_CONFIG = dict(
    latent_channels=16,
    scales=[1, 2, 4, 8],
    planner_dim=256,
    planner_depth=4,
    planner_heads=4,
    renderer_dim=256,
    renderer_depth=6,
    renderer_heads=4,
    mlp_ratio=4.0,
    ode_steps=[10, 10, 10, 10],
    ode_solver="euler",
)


def issue_config(**overrides) -> WorldModelConfig:
    return WorldModelConfig(**{**ISSUE_CONFIG, **overrides})


def issue_rollout_inputs(batch: int, horizon: int, seed: int = 0):
    """A random-weight world model of issue 13's configuration, a matching tokenizer and the
    inputs of one rollout: 2 random context frames (1, 2, 64, 64, 3) uint8, the action between
    them (1, 1, A) and ``batch`` action plans (batch, horizon, A), all centred in [-1, 1].
    Returns ``(model, tokenizer, frames, context_actions, plan)``."""
    from sampo.tokenizer.autoencoder import Tokenizer
    from sampo.tokenizer.config import TokenizerConfig
    from sampo.world import WorldModel

    torch.manual_seed(seed)
    cfg = issue_config()
    model = WorldModel(cfg).eval()
    tokenizer = Tokenizer(TokenizerConfig(latent_channels=cfg.latent_channels)).eval()
    g = torch.Generator().manual_seed(seed)
    frames = torch.randint(0, 256, (1, 2, 64, 64, 3), dtype=torch.uint8, generator=g)
    context_actions = torch.rand(1, 1, cfg.action_dim, generator=g) * 2 - 1
    plan = torch.rand(batch, horizon, cfg.action_dim, generator=g) * 2 - 1
    return model, tokenizer, frames, context_actions, plan


def load_average() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def machine() -> dict:
    name = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": name,
        "logical_cpus": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }


def timed(fn: Callable[[], object]) -> tuple[float, float]:
    """(wall seconds, process CPU seconds) of one call."""
    w, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


def median(xs: list[float]) -> float:
    return statistics.median(xs) if xs else float("nan")


def matmul_peak(dtype: torch.dtype, repeats: int = 5) -> dict:
    """Best FLOP/s of large matmuls in ``dtype`` over ``repeats`` tries, by wall and CPU clock:
    ``torch.matmul`` of a square 2048 and an 8192 x 1024 x 1024 product, and the same products
    through the prepacked linear kernel that the fast path uses (which is the faster one for
    bf16 on AMX). The model's FLOP/s are compared with this peak."""
    from sampo.world.packed import PackedLinear

    best_w = best_c = 0.0
    for m, k, n in ((2048, 2048, 2048), (8192, 1024, 1024)):
        a = torch.randn(m, k).to(dtype)
        b = torch.randn(k, n).to(dtype)
        out = torch.empty(m, n, dtype=dtype)
        lin = torch.nn.Linear(k, n, bias=False)
        packed = PackedLinear(lin, dtype, batch_hint=m)
        flops = 2.0 * m * k * n
        reps = 4 if dtype == torch.bfloat16 else 1
        calls = (
            lambda a=a, b=b, out=out, r=reps: [torch.matmul(a, b, out=out) for _ in range(r)],
            lambda a=a, p=packed, r=reps: [p(a) for _ in range(r)],
        )
        with torch.no_grad():
            for fn in calls:
                fn()
                for _ in range(repeats):
                    w, c = timed(fn)
                    best_w = max(best_w, reps * flops / w)
                    best_c = max(best_c, reps * flops / max(c, 1e-9))
    return {"wall_flops": best_w, "cpu_flops": best_c}


def count_flops(fn: Callable[[], object]) -> int:
    """Matmul and convolution FLOPs of one call (torch's FLOP counter)."""
    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return int(counter.get_total_flops())


def tune_malloc() -> bool:
    """Keep freed memory mapped (glibc ``mallopt``): without it, every large temporary of an
    eager forward pass is a fresh ``mmap`` whose pages fault in again, which on a virtual
    machine costs more than the arithmetic. What ``MALLOC_MMAP_THRESHOLD_`` /
    ``MALLOC_TRIM_THRESHOLD_`` do from the environment. False where glibc is not there."""
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_top_pad, m_mmap_threshold = -1, -2, -3
        ok = libc.mallopt(m_mmap_threshold, 32 * 1024 * 1024) == 1
        ok &= libc.mallopt(m_trim_threshold, 2**31 - 1) == 1
        ok &= libc.mallopt(m_top_pad, 64 * 1024 * 1024) == 1
        return bool(ok)
    except (OSError, AttributeError):
        return False


def resumable_rows(path, command: str) -> list[dict]:
    """The finished rows of an interrupted run of the same command at ``path`` (its JSON is
    written after every setting with ``complete: false``), else none."""
    import json
    from pathlib import Path

    p = Path(path)
    if not p.exists():
        return []
    try:
        old = json.loads(p.read_text())
    except (OSError, ValueError):
        return []
    if old.get("complete", True) or old.get("command") != command:
        return []
    return list(old.get("results", []))


def command_line(argv: list[str] | None) -> str:
    """The benchmark's command as typed (``python SCRIPT ARGS``), for its result record."""
    import shlex
    import sys

    return "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *(argv or sys.argv[1:])])


def finish(result: dict, out, started: float) -> dict:
    """Add the seconds since ``started`` (``time.perf_counter()``) and the machine with its load to
    a benchmark's ``result``, write it to ``out`` (:func:`write_result`) and return it."""
    import time

    result["seconds"] = round(time.perf_counter() - started, 1)
    result["machine"] = machine() | {"load_average": load_average()}
    write_result(result, out)
    return result


def write_result(result: dict, out) -> None:
    """Write a benchmark's result JSON atomically to ``out`` (nothing when ``out`` is None)."""
    if out:
        atomic_write_json(out, result)
        print(f"wrote {out}")
