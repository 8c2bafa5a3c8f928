"""ODE solvers for the probability-flow ODE of equation (11): ``dx/dtau = v(x, tau)``, tau 0 -> 1.

Euler costs one velocity evaluation per step, Heun (explicit trapezoid) two. Besides the end
point the solver returns the flow-time integrals of the drift and control parts of the velocity,
``int v_drift dtau`` and ``int Delta v_ctrl dtau`` under the same quadrature, so that
``x_1 = x_0 + drift + control`` splits the generated displacement into its passive and its
action-induced part (ACVF diagnostics).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

# velocity_fn(x, tau (B,)) -> (velocity, drift or None, control or None), each shaped like x
VelocityFn = Callable[
    [torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]
]


@dataclass
class ODEResult:
    x1: torch.Tensor
    drift: torch.Tensor | None  # int_0^1 v_drift dtau (ACVF only)
    control: torch.Tensor | None  # int_0^1 Delta v_ctrl dtau (ACVF only)
    evaluations: int


def _acc(total: torch.Tensor | None, part: torch.Tensor | None, w: float) -> torch.Tensor | None:
    if part is None:
        return None
    return part * w if total is None else total + part * w


def _check(steps: int, solver: str) -> None:
    if steps < 1:
        raise ValueError(f"ODE steps must be >= 1, got {steps}")
    if solver not in ("euler", "heun"):
        raise ValueError(f"unknown ODE solver {solver!r} (euler | heun)")


def flow_times(steps: int, solver: str = "euler") -> torch.Tensor:
    """The flow times at which :func:`solve` evaluates the velocity, in its order: ``k dt``
    (Euler), ``k dt, (k + 1) dt`` per step (Heun); for callers that precompute per-time inputs."""
    _check(steps, solver)
    dt = 1.0 / steps
    t1 = torch.tensor([k * dt for k in range(steps)], dtype=torch.float32)
    return t1 if solver == "euler" else torch.stack([t1, t1 + dt], 1).flatten()


def solve(
    velocity_fn: VelocityFn, x0: torch.Tensor, steps: int, solver: str = "euler"
) -> ODEResult:
    """Integrate from ``x0`` (noise, tau = 0) to tau = 1 in ``steps`` uniform steps."""
    _check(steps, solver)
    x = x0.float()
    b, dt = x.shape[0], 1.0 / steps
    drift = control = None
    evals = 0
    for k in range(steps):
        tau = torch.full((b,), k * dt, device=x.device)
        v1, d1, c1 = velocity_fn(x, tau)
        evals += 1
        if solver == "euler":
            x = x + dt * v1.float()
            drift, control = _acc(drift, d1, dt), _acc(control, c1, dt)
            continue
        v2, d2, c2 = velocity_fn(x + dt * v1.float(), tau + dt)
        evals += 1
        x = x + 0.5 * dt * (v1.float() + v2.float())
        drift = _acc(_acc(drift, d1, 0.5 * dt), d2, 0.5 * dt)
        control = _acc(_acc(control, c1, 0.5 * dt), c2, 0.5 * dt)
    return ODEResult(x, drift, control, evals)
