"""Model-predictive control over action sequences: CEM and MPPI with receding-horizon execution
(the planner of the VP² benchmark, paper Table IV).

The optimisers are generic: :func:`optimize` maximises any batched ``score_fn(actions (N, H, A))
-> (N,)`` over sequences inside the action bounds, so the same code plans with the world model
(:class:`~sampo.control.latent_score.WorldModelScorer`: all N candidates of an iteration in ONE
batched latent rollout, nothing decoded) or with a real simulator used as an oracle.

- CEM: sample N sequences around a mean (Gaussian, in [-1, 1]-normalised action units, clipped to
  the bounds), keep the ``elites`` best, refit mean and std (with ``momentum`` smoothing), for
  ``iterations`` rounds; the plan is the final mean.
- MPPI: sample N perturbations (optionally smoothed in time by ``beta``), weight each candidate by
  ``exp((score - max) / temperature)``, the plan is the weighted mean; ``iterations`` rounds.

In both, candidate 0 of every iteration is the current mean itself (``keep_mean``), so a
warm-started plan is scored as it is, and the best candidate seen over all iterations is kept
(``PlanResult.best``): with a deterministic score (the true simulator, or a world model under
common random numbers) it is the best sequence found, which ``execute="best"`` runs instead of
the mean. This is the one sampling optimiser of the package: the world-model planner and the
oracle planner on the true simulator (:mod:`sampo.control.oracle_mpc`) both use it.

:class:`MPCController` is a closed-loop policy (:mod:`sampo.control.policies`): it keeps the
recent frames and executed actions, plans from them each decision, executes the first
``replan_every`` actions and warm-starts the next decision from the shifted plan.

Settings (:class:`PlannerConfig`): VP²'s are ``samples=200, horizon=10, replan_every=1``
(:data:`VP2_DEFAULTS`). :data:`CPU_DEFAULTS` are for a 2-core CPU: 48 samples, horizon 8,
2 iterations, replanning every 4 steps; see docs/control.md for what each costs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sampo.control.policies import pixels_of
from sampo.core.config import ConfigError

PLANNERS = ("cem", "mppi")
EXECUTE = ("mean", "best")


@dataclass
class PlannerConfig:
    planner: str = "cem"  # cem | mppi
    samples: int = 200  # N candidate sequences per iteration
    horizon: int = 10  # H actions per sequence
    iterations: int = 3
    elites: int = 20  # CEM: the best sequences the distribution is refitted to
    init_std: float = 0.5  # initial std in normalised units (the bounds span [-1, 1])
    min_std: float = 0.05  # CEM: floor of the std
    momentum: float = 0.1  # CEM: weight of the old mean / std in each refit
    temperature: float = 0.1  # MPPI: lambda of the exponential weights (score units)
    noise_std: float = 0.5  # MPPI: std of the perturbations (normalised units)
    beta: float = 0.0  # MPPI: temporal smoothing of the perturbations (0: white noise)
    replan_every: int = 1  # actions executed per decision (receding horizon)
    keep_mean: bool = True  # candidate 0 of each iteration is the current mean
    execute: str = "mean"  # what MPCController executes: the final mean | the best candidate

    def validate(self) -> None:
        def need(ok: bool, key: str, msg: str) -> None:
            if not ok:
                raise ConfigError(f"planner.{key}: {msg}")

        need(
            self.planner in PLANNERS,
            "planner",
            f"must be one of {'|'.join(PLANNERS)}, got {self.planner!r}",
        )
        for key in ("samples", "horizon", "iterations", "elites", "replan_every"):
            need(getattr(self, key) >= 1, key, "must be >= 1")
        if self.planner == "cem":  # elites and min_std are CEM's alone
            need(self.elites <= self.samples, "elites", f"must be <= samples={self.samples}")
            need(self.min_std <= self.init_std, "min_std", f"must be <= init_std={self.init_std}")
        need(
            self.replan_every <= self.horizon, "replan_every", f"must be <= horizon={self.horizon}"
        )
        for key in ("init_std", "min_std", "temperature", "noise_std"):
            need(getattr(self, key) > 0, key, "must be > 0")
        need(
            0 <= self.momentum < 1 and 0 <= self.beta < 1, "momentum", "momentum and beta in [0, 1)"
        )
        need(self.execute in EXECUTE, "execute", f"must be mean|best, got {self.execute!r}")


VP2_DEFAULTS = PlannerConfig(samples=200, horizon=10, replan_every=1)
CPU_DEFAULTS = PlannerConfig(samples=48, horizon=8, iterations=2, elites=8, replan_every=4)


@dataclass
class PlanResult:
    actions: np.ndarray  # (H, A) the plan, raw units
    score: float  # score of the best candidate seen (over all iterations)
    best: np.ndarray  # (H, A) that candidate, raw units
    history: list[float]  # best score of each iteration
    evaluations: int  # candidates scored


ScoreFn = Callable[[np.ndarray], np.ndarray]


def _scores(score_fn: ScoreFn, raw: np.ndarray) -> np.ndarray:
    s = np.asarray(score_fn(raw), dtype=np.float64).reshape(-1)
    if s.shape[0] != raw.shape[0]:
        raise ValueError(f"score_fn: returned {s.shape[0]} scores for {raw.shape[0]} candidates")
    return np.where(np.isfinite(s), s, -np.inf)


def optimize(score_fn: ScoreFn, low, high, cfg: PlannerConfig | None = None,
             rng: np.random.Generator | int | None = None, init=None) -> PlanResult:  # fmt: skip
    """Maximise ``score_fn`` over action sequences ``(H, A)`` within ``[low, high]`` by CEM or
    MPPI (``cfg.planner``). ``init`` (H, A) raw: the starting mean (default: mid-range)."""
    cfg = cfg or PlannerConfig()
    cfg.validate()
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng or 0)
    lo, hi = np.asarray(low, np.float64), np.asarray(high, np.float64)
    if lo.shape != hi.shape or lo.ndim != 1 or np.any(lo >= hi):
        raise ValueError(f"bounds: need low < high of shape (A,), got {lo} / {hi}")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError(
            f"bounds: must be finite, got {lo} / {hi} (the planner samples within them; give "
            "the range the actions really take)"
        )
    h, a = cfg.horizon, lo.shape[0]
    to_raw = lambda x: (lo + (np.clip(x, -1, 1) + 1) * 0.5 * (hi - lo)).astype(np.float32)  # noqa: E731
    mean = np.zeros((h, a))
    if init is not None:
        init = np.asarray(init, np.float64)
        if init.shape != (h, a):
            raise ValueError(f"init: expected shape {(h, a)}, got {init.shape}")
        mean = np.clip(2 * (init - lo) / (hi - lo) - 1, -1, 1)
    std = np.full((h, a), cfg.init_std)
    history, best, best_score = [], mean, -np.inf
    for _ in range(cfg.iterations):
        if cfg.planner == "cem":
            x = np.clip(mean + std * rng.standard_normal((cfg.samples, h, a)), -1, 1)
        else:
            eps = rng.standard_normal((cfg.samples, h, a)) * cfg.noise_std
            for t in range(1, h):
                eps[:, t] = cfg.beta * eps[:, t - 1] + (1 - cfg.beta) * eps[:, t]
            x = np.clip(mean + eps, -1, 1)
        if cfg.keep_mean:
            x[0] = mean
        s = _scores(score_fn, to_raw(x))
        if not np.isfinite(s).any():
            raise ValueError("score_fn: every candidate scored NaN or -inf")
        order = np.argsort(-s, kind="stable")
        history.append(float(s[order[0]]))
        if s[order[0]] > best_score:
            best, best_score = x[order[0]].copy(), float(s[order[0]])
        if cfg.planner == "cem":
            elite = x[order[: cfg.elites]]
            m = cfg.momentum
            mean = m * mean + (1 - m) * elite.mean(0)
            std = np.maximum(m * std + (1 - m) * elite.std(0), cfg.min_std)
        else:
            finite = np.isfinite(s)
            w = np.where(finite, np.exp((s - s[finite].max()) / cfg.temperature), 0.0)
            mean = np.tensordot(w / w.sum(), x, axes=1)
    return PlanResult(to_raw(mean), best_score, to_raw(best), history, cfg.iterations * cfg.samples)


class MPCController:
    """Receding-horizon MPC as a closed-loop policy.

    ``scorer`` has ``set_context(frames uint8 (T, H, W, 3), actions (T-1, A))`` and
    ``__call__(actions (N, H, A)) -> (N,)`` (higher is better), e.g. a
    :class:`~sampo.control.latent_score.WorldModelScorer`; ``context``: the frames it is given.
    """

    def __init__(self, scorer, low, high, cfg: PlannerConfig | None = None, context: int = 2,
                 seed: int = 0, warm_start: bool = True) -> None:  # fmt: skip
        self.cfg = cfg or PlannerConfig()
        self.cfg.validate()
        self.scorer, self.context, self.seed, self.warm_start = scorer, context, seed, warm_start
        self.low, self.high = np.asarray(low, np.float32), np.asarray(high, np.float32)
        self.last: PlanResult | None = None
        self.reset()

    def reset(self) -> None:
        self._frames: list[np.ndarray] = []
        self._actions: list[np.ndarray] = []
        self._plan: np.ndarray | None = None
        self._rng = np.random.default_rng(self.seed)
        self.decisions = 0

    def observe(self, action, observation) -> None:
        """Called by the closed loop after every executed step."""
        self._actions.append(np.clip(np.asarray(action, np.float32), self.low, self.high))
        self._frames.append(pixels_of(observation).copy())

    def act(self, observation) -> np.ndarray:
        frame = pixels_of(observation)
        if not self._frames or not np.array_equal(self._frames[-1], frame):
            self._frames, self._actions = [frame.copy()], []  # no history: start from this frame
        k = min(self.context, len(self._frames))
        self._frames = self._frames[-k:]  # the frames and the k - 1 actions between them
        self._actions = self._actions[len(self._actions) - (k - 1) :] if k > 1 else []
        acts = np.zeros((0, self.low.shape[0]), np.float32)
        if self._actions:
            acts = np.stack(self._actions)
        self.scorer.set_context(np.stack(self._frames), acts)
        init = None
        if self.warm_start and self._plan is not None:
            r = self.cfg.replan_every
            init = np.concatenate([self._plan[r:], np.repeat(self._plan[-1:], r, axis=0)])
        self.last = optimize(self.scorer, self.low, self.high, self.cfg, self._rng, init)
        self._plan = self.last.best if self.cfg.execute == "best" else self.last.actions
        self.decisions += 1
        return self._plan[: self.cfg.replan_every].copy()
