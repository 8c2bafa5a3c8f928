"""Typed config of the SAMPO++ world model (paper section III): one flag per row of Table V.

Table V, row by row, as overrides of the defaults (which are the full SAMPO++ row):

- continuous renderer: ``planner=single action_mode=adaln rope=scale_index lambda_noop=0
  lambda_cf=0`` and a teacher-forced schedule (``p_roll = 0``, ``rollout_k = 0``);
- + temporal planner: ``planner=multi``;
- + ACVF: ``action_mode=acvf``;
- + no-op calibration: ``lambda_noop > 0``;
- + counterfactual action: ``lambda_cf > 0``;
- + PC-RoPE: ``rope=pc``;
- SAMPO++: rollout-aware training (``lambda_roll > 0`` and the p_roll / K schedule of the trainer).

Per-scale lists (``flow_weights`` w_s, ``plan_weights`` alpha_s, ``roll_weights`` omega_s,
``ode_steps``) have one entry per scale, coarsest first; an empty list means "the default for
every scale".
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sampo.core.config import ConfigError

ACTION_MODES = ("acvf", "concat", "adaln", "crossattn")
PLANNERS = ("multi", "single")
ROPES = ("pc", "scale_index", "none")
SOLVERS = ("euler", "heun")
NEGATIVES = ("temporal", "in_batch")
TAU_SAMPLINGS = ("uniform", "logit_normal")
DTYPES = ("auto", "float32", "bfloat16")
FLOW_TARGETS = ("latent", "delta")
COARSE_CONDITIONS = ("next", "none")
FLOW_METHODS = ("dis", "farneback")  # sampo.world.optical_flow


@dataclass
class WorldModelConfig:
    # ---- latent space (given by the tokenizer)
    scales: list[int] = field(default_factory=lambda: [1, 2, 4, 8])  # sides, coarsest first
    latent_channels: int = 8  # C of every scale
    # ---- actions
    action_dim: int = 2
    action_conditioned: bool = True  # false: action-free video prediction (no action anywhere)
    action_mode: str = "acvf"  # acvf | concat | adaln | crossattn (passive baselines)
    # ---- multi-scale temporal planner (eq. 5-8)
    planner: str = "multi"  # multi: one state h^s per scale; single: one state shared by all
    planner_dim: int = 128  # D
    planner_depth: int = 3
    planner_heads: int = 4
    max_history: int = 8  # frames the planner attends to (sliding window in long rollouts)
    planner_grid: int = 4  # largest token grid per scale; finer scales are patch-embedded
    # ---- scale-wise flow renderer (eq. 9-12)
    renderer_dim: int = 128
    renderer_depth: int = 3
    renderer_heads: int = 4
    renderer_history: int = 1  # frames z^s_{t-k+1..t} of the same scale given to the renderer
    mlp_ratio: float = 2.0
    # ---- ACVF (eq. 13-15)
    action_embed_dim: int = 64  # width of psi(a)
    # Ours (sampo.world.action_features; 0/false = the paper's network): psi reads K octaves of
    # Fourier features of ā (still psi(0) = 0), and the renderer's tokens get their absolute
    # cell position, so the control atom of eq. (14) can put an effect where the action points.
    action_fourier: int = 0
    renderer_abs_pos: bool = False
    # Ours (1 = the paper's network): psi reads action_scale * ā, a lever on how far into SiLU's
    # curved range psi starts (PushT's centred commands have std ~0.45); psi(0) = 0 still
    action_scale: float = 1.0
    gamma_max: float = 1.0  # bound of the channel gain g
    acvf_in_blocks: bool = True  # ACVF residual in every renderer block (and always in the head)
    acvf_basis_init: float = 0.02  # std of the small random scale basis B_s
    # eta_s enters as acvf_eta_scale * eta (eta initialised at zero, so the residual still starts
    # at exactly zero): under Adam this is a larger learning rate for the control gate alone,
    # which otherwise opens slowly (it multiplies the small basis B_s).
    acvf_eta_scale: float = 1.0
    mask_hidden: int = 32  # hidden width of the spatial-mask MLP
    crossattn_tokens: int = 4  # action tokens of the crossattn baseline
    # ---- PC-RoPE (eq. 19-21)
    rope: str = "pc"  # pc | scale_index (legacy: integer grid + scale index) | none
    rope_time_base: float = 100.0
    rope_scale_base: float = 10.0
    rope_grid_base: float = 100.0  # frequency base of the legacy integer-grid rotation
    # ---- Pool_s (eq. 7)
    pool_side: int = 2  # spatial pooling grid before the projection to D
    # ---- flow target (eq. 9-12): "latent" generates z_{t+1}^s itself (the paper); "delta"
    # generates the change z_{t+1}^s - z_t^s from the last history frame, which is then added
    # back, so a static scene is the zero target (a faster start for small, short runs)
    flow_target: str = "latent"
    # ---- sampling
    ode_solver: str = "euler"  # euler | heun
    ode_steps: list[int] = field(default_factory=lambda: [8, 8, 8, 8])
    inference_dtype: str = "auto"  # auto: bfloat16 where the processor has fast bf16 matmul
    # x_0 ~ N(0, T^2 I) when sampling (T = 1: the flow's own noise). T < 1 trades sample
    # diversity for fidelity; T = 0 gives the deterministic mean-noise path, suited to
    # deterministic simulators such as PushT. Training's flow loss always uses T = 1.
    sample_temperature: float = 1.0
    # Action guidance at inference (ours, off at 1.0; the paper has none): each velocity becomes
    # v(a_null) + w (v(a) - v(a_null)), the no-op velocity plus w times the whole network's
    # control effect, at the same x_tau, tau, context and planner state. w > 1 amplifies an
    # action the model under-plays; it costs a second velocity evaluation per ODE step and
    # applies only in eval mode (rollout-aware training samples unguided).
    action_guidance: float = 1.0
    action_guidance_scales: list[int] = field(default_factory=list)  # scale indices; []: all
    # Optional optical-flow rectification at inference (Sec. III-E; a diagnostic baseline, off by
    # default): sampling is steered toward the previous latent warped by the dense optical flow
    # of the last two frames, v' = (1 - lambda) v + lambda v* (sampo.world.rectification).
    rectification: bool = False
    rectification_strength: float = 0.5  # lambda in [0, 1]
    rectification_flow: str = "dis"  # dis | farneback (OpenCV)
    # ---- objectives (eq. 12, 8, 17, 18, 23, 24)
    tau_sampling: str = "uniform"  # uniform | logit_normal
    # Conditioning augmentation of L_Flow (ours; 0 = off): the coarser scales z_{t+1}^{<s} that
    # condition scale s come from the encoded ground truth in training but are generated at
    # inference; adding N(0, sigma^2) noise, sigma ~ U(0, coarse_noise) per transition, teaches
    # the finer scales not to lean on an exact coarse condition.
    coarse_noise: float = 0.0
    # The paper's "scheduled generated latents" (Sec. III-B): with this probability per
    # transition the coarser scales that condition L_Flow are the model's own stopped-gradient
    # samples of them (sampo.world.coarse_condition); 0 = always the (noised) truth.
    coarse_generated: float = 0.0
    # Which coarser scales condition scale s (ours; "next": the paper's Algorithm 2, z_{t+1}^{<s};
    # "none": zero slots, so every scale is generated from its own history, the planner state
    # and the action alone, and the finest scale cannot copy a motion its coarser scales made up)
    coarse_condition: str = "next"
    # Ours (off by default): each coarser scale's renderer context also holds the last frame's
    # finest scale z_t^S, space-to-depth onto its grid (each cell sees the finer cells inside
    # it), so a coarse scale can tell where in its cells a small object stands
    coarse_fine_context: bool = False
    # Motion-weighted L_Flow (ours; 0 = off, eq. 12 unchanged): cells that change between
    # z_t^s and z_{t+1}^s weigh more, in proportion to the change (sampo.world.motion_weight).
    flow_motion_weight: float = 0.0
    flow_weights: list[float] = field(default_factory=list)  # w_s (default 1)
    plan_weights: list[float] = field(default_factory=list)  # alpha_s (default 1)
    lambda_plan: float = 0.1
    lambda_cf: float = 0.1
    lambda_noop: float = 0.1
    # L_noop (eq. 18) also on synthetic near-null actions: at a random noop_perturb_frac of the
    # transitions, the centred action is replaced by u ~ U(-noop_perturb, noop_perturb)^A (a
    # near-null command around a_null, never exactly zero) in one extra renderer pass at the
    # same x_tau, tau, context and planner state. An exact zero action has a zero ACVF residual
    # by construction, so only non-zero near-null commands teach the branch to stay quiet.
    noop_perturb: float = 0.02  # half-width in centred, normalised action units (0: off)
    noop_perturb_frac: float = 0.125
    lambda_roll: float = 0.5
    cf_scales: list[int] = field(default_factory=list)  # 0-based; default: all but the finest
    cf_negative: str = "temporal"  # temporal (mismatched step, same clip) | in_batch
    cf_delta_a: float = 0.1  # delta_a on ||a - a~||_2 (normalised actions)
    cf_delta_z: float = 0.05  # delta_z on ||Pool(z_{t+1}) - Pool(z_t)||_2
    cf_margin: float = 0.05  # rho (per-element mean squared velocity error)
    # The weights omega_{k,s} of L_roll (eq. 23) belong to the self-forcing schedule
    # (sampo.world.self_forcing.RolloutScheduleConfig, ``rollout.omega_*``), which passes
    # them to the loss; called without them, the loss weighs every (k, s) by 1 / K.
    roll_ode_steps: int = 2  # Euler steps of the differentiable rollout of L_roll / eq. 22
    # ---- heads (section III-F), trained only when labels are given
    reward_head: bool = False
    success_head: bool = False
    proprio_dim: int = 0  # 0: no proprioception head
    lambda_reward: float = 1.0
    lambda_success: float = 1.0
    lambda_proprio: float = 1.0
    head_hidden: int = 128
    # the heads' learning rate is head_lr_scale * train.lr (ours): at the world model's rate
    # (5e-3 in pusht-full) Adam's first large gradient after a long converged stretch killed
    # every SiLU unit of the reward head's encoder (it then predicted the mean coverage); a run
    # started before this option resumes with head_lr_scale=1 (its optimiser groups)
    head_lr_scale: float = 0.1

    # ------------------------------------------------------------------ derived values
    @property
    def num_scales(self) -> int:
        return len(self.scales)

    @property
    def uses_acvf(self) -> bool:
        return self.action_conditioned and self.action_mode == "acvf"

    def per_scale(self, name: str, default: list[float]) -> list[float]:
        value = list(getattr(self, name))
        return value if value else list(default)

    def flow_w(self) -> list[float]:
        return self.per_scale("flow_weights", [1.0] * self.num_scales)

    def plan_w(self) -> list[float]:
        return self.per_scale("plan_weights", [1.0] * self.num_scales)

    def cf_scale_list(self) -> list[int]:
        return list(self.cf_scales) if self.cf_scales else list(range(max(1, self.num_scales - 1)))

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        def need(ok: bool, key: str, msg: str) -> None:
            if not ok:
                raise ConfigError(f"model.{key}: {msg}")

        for key, value, allowed in (
            ("action_mode", self.action_mode, ACTION_MODES),
            ("planner", self.planner, PLANNERS),
            ("rope", self.rope, ROPES),
            ("ode_solver", self.ode_solver, SOLVERS),
            ("cf_negative", self.cf_negative, NEGATIVES),
            ("tau_sampling", self.tau_sampling, TAU_SAMPLINGS),
            ("inference_dtype", self.inference_dtype, DTYPES),
            ("flow_target", self.flow_target, FLOW_TARGETS),
            ("rectification_flow", self.rectification_flow, FLOW_METHODS),
            ("coarse_condition", self.coarse_condition, COARSE_CONDITIONS),
        ):
            need(value in allowed, key, f"must be one of {'|'.join(allowed)}, got {value!r}")
        sides = list(self.scales)
        need(len(sides) >= 1 and all(s > 0 for s in sides), "scales", f"bad sides {sides}")
        need(all(a < b for a, b in zip(sides, sides[1:])), "scales", "must increase strictly")
        need(self.latent_channels > 0, "latent_channels", "must be > 0")
        need(self.action_dim > 0, "action_dim", "must be > 0 (use action_conditioned=false)")
        for w, h in (("planner", self.planner_heads), ("renderer", self.renderer_heads)):
            dim = getattr(self, f"{w}_dim")
            need(dim % h == 0, f"{w}_dim", f"{dim} must be divisible by {w}_heads={h}")
            need((dim // h) % 2 == 0, f"{w}_heads", "head width must be even (rotary pairs)")
        for side in sides:
            need(
                side <= self.planner_grid or side % self.planner_grid == 0,
                "planner_grid",
                f"scale side {side} must be <= planner_grid={self.planner_grid} or a multiple",
            )
        for key in ("planner_depth", "renderer_depth", "max_history", "renderer_history"):
            need(getattr(self, key) >= 1, key, "must be >= 1")
        need(self.gamma_max > 0, "gamma_max", "must be > 0")
        need(self.acvf_eta_scale > 0, "acvf_eta_scale", "must be > 0")
        need(self.sample_temperature >= 0, "sample_temperature", "must be >= 0")
        need(self.head_lr_scale > 0, "head_lr_scale", "must be > 0")
        need(self.action_guidance >= 0, "action_guidance", "must be >= 0 (1 = off)")
        need(
            all(0 <= k < self.num_scales for k in self.action_guidance_scales),
            "action_guidance_scales",
            f"entries must be scale indices 0..{self.num_scales - 1}",
        )
        need(0 <= self.rectification_strength <= 1, "rectification_strength", "must be in [0, 1]")
        n = self.num_scales
        for key in ("ode_steps", "flow_weights", "plan_weights"):
            value = list(getattr(self, key))
            need(not value or len(value) == n, key, f"needs {n} entries (one per scale of "
                 f"scales {sides}; for a tokenizer of other scales set scales too)")  # fmt: skip
            need(all(v >= 0 for v in value), key, "entries must be >= 0")
        need(len(self.ode_steps) == n, "ode_steps", f"needs {n} entries (one per scale of "
             f"scales {sides}; for a tokenizer of other scales set scales too)")  # fmt: skip
        need(all(k >= 1 for k in self.ode_steps), "ode_steps", "entries must be >= 1")
        need(self.roll_ode_steps >= 1, "roll_ode_steps", "must be >= 1")
        need(all(0 <= s < n for s in self.cf_scales), "cf_scales", f"indices must be in [0, {n})")
        need(self.coarse_noise >= 0, "coarse_noise", "must be >= 0")
        need(0 <= self.coarse_generated <= 1, "coarse_generated", "must be in [0, 1]")
        need(
            not self.coarse_fine_context or all(sides[-1] % s == 0 for s in sides),
            "coarse_fine_context",
            "needs every scale to divide the finest",
        )
        need(self.flow_motion_weight >= 0, "flow_motion_weight", "must be >= 0")
        need(0 <= self.action_fourier <= 12, "action_fourier", "must be in [0, 12]")
        need(self.action_scale > 0, "action_scale", "must be > 0 (1 = off)")
        need(self.noop_perturb >= 0, "noop_perturb", "must be >= 0")
        need(0 <= self.noop_perturb_frac <= 1, "noop_perturb_frac", "must be in [0, 1]")
        for key in ("lambda_plan", "lambda_cf", "lambda_noop", "lambda_roll", "cf_margin"):
            need(getattr(self, key) >= 0, key, "must be >= 0")
        need(self.proprio_dim >= 0, "proprio_dim", "must be >= 0")
        for s, side in enumerate(sides):
            k = min(self.pool_side, side)
            need(
                self.latent_channels * k * k <= self.planner_dim,
                "pool_side",
                f"Pool_s of scale {s} has {self.latent_channels}*{k}*{k} features, more than "
                f"planner_dim={self.planner_dim}; lower pool_side",
            )


def check_ode_steps(steps, cfg: WorldModelConfig, flag: str = "--ode-steps") -> None:
    """Refuse an inference ``ode_steps`` override (``ConfigError`` naming ``flag``) that does not
    give one count >= 1 per scale of ``cfg``; an empty or None one means the model's own."""
    if not steps:
        return
    steps = list(steps)
    if len(steps) != cfg.num_scales:
        raise ConfigError(f"{flag}: needs {cfg.num_scales} entries (one per scale), got {steps}")
    if not all(isinstance(k, int) and k >= 1 for k in steps):
        raise ConfigError(f"{flag}: entries must be integers >= 1, got {steps}")
