"""What the evaluation report holds (:mod:`sampo.evaluation.report`): the keys of
``metrics.json`` (the paper's metrics, the extra scalars, the per-scale lists), each metric's
name, unit, better direction and short description for the report's table, and the definitions
written into ``metrics.json`` and ``report.md``.
"""

from __future__ import annotations

METRIC_KEYS = (
    "psnr",
    "ssim",
    "lpips",
    "fvd",
    "aa_cos",
    "action_gain",
    "cf_acc",
    "noop_res",
    "drift_100",
)
PUSHT_KEYS = (
    "agent_gain_1",
    "agent_gain_8",
    "block_gain_1",
    "block_gain_8",
    "agent_lost_1",
    "agent_lost_8",
    "block_lost_1",
    "block_lost_8",
    "agent_noop_gain_1",
    "agent_noop_gain_8",
    "block_noop_gain_1",
    "block_noop_gain_8",
)
EXTRA_SCALARS = ("action_energy", *PUSHT_KEYS)
LIST_KEYS = (
    "aa_cos_per_scale",
    "action_gain_per_scale",
    "action_energy_per_scale",
    "noop_res_per_scale",
    "drift_curve",
)

# name, unit, better, what it is (for the table and the definitions section)
DESCRIPTIONS: dict[str, tuple[str, str, str, str]] = {
    "psnr": ("PSNR", "dB", "↑", "per predicted frame in [0, 1], capped at 100 dB"),
    "ssim": ("SSIM", "", "↑", "per predicted frame, Gaussian 11x11 window"),
    "lpips": ("LPIPS", "", "↓", "per predicted frame"),
    "fvd": ("FVD", "", "↓", "I3D (Kinetics-400) Fréchet distance"),
    "aa_cos": ("AA_cos", "", "↑", "eq. 29, pooled latent displacement cosine"),
    "action_gain": ("Action gain", "", "→ 1", "ours: <Δẑ, Δz> / ‖Δz‖² of AA_cos's pooled motion"),
    "cf_acc": ("CF Acc.", "%", "↑", "eq. 31, factual vs mismatched chunk, ties = 1/2"),
    "noop_res": ("No-op Res.", "%", "↓", "eq. 32, on near-null non-zero steps"),
    "drift_100": ("Drift_100", "", "↓", "eq. 33, pyramid RMS over the rollout"),
    "action_energy": ("E(a)", "", "", "per-scale action energy, mean over scales"),
    "agent_gain_1": ("Agent gain (1 step)", "", "→ 1", "ours: PushT agent displacement gain"),
    "agent_gain_8": ("Agent gain (chunk)", "", "→ 1", "ours: same over gain_chunk steps"),
    "block_gain_1": ("Block gain (1 step)", "", "→ 1", "ours: PushT T-block displacement gain"),
    "block_gain_8": ("Block gain (chunk)", "", "→ 1", "ours: same over gain_chunk steps"),
    "agent_lost_1": ("Agent lost (1 step)", "", "↓", "share of moving windows, agent not found"),
    "agent_lost_8": ("Agent lost (chunk)", "", "↓", "same after gain_chunk steps"),
    "block_lost_1": ("Block lost (1 step)", "", "↓", "share of moving windows, block not found"),
    "block_lost_8": ("Block lost (chunk)", "", "↓", "same after gain_chunk steps"),
    "agent_noop_gain_1": ("Agent gain under a_∅ (1 step)", "", "→ 0.20", "ours: same, a_∅"),
    "agent_noop_gain_8": ("Agent gain under a_∅ (chunk)", "", "→ 0.03", "ours: same, a_∅"),
    "block_noop_gain_1": ("Block gain under a_∅ (1 step)", "", "→ 0.42", "ours: same, a_∅"),
    "block_noop_gain_8": ("Block gain under a_∅ (chunk)", "", "→ 0.06", "ours: same, a_∅"),
}

DEFINITIONS = {
    "latent_distance": "d(a, b) = sqrt(sum_s ||a^s - b^s||^2 / sum_s C H_s W_s): RMS over every "
    "element of the latent pyramid (normalised latents); used by CF Acc (eq. 30) and Drift "
    "(eq. 33)",
    "aa_cos": "mean over (step, scale) with ||Pool_s(z_{t+1}) - Pool_s(z_t)||_2 > aa_min_motion of "
    "cos(Pool_s(z^_{t+1}) - Pool_s(z_t), Pool_s(z_{t+1}) - Pool_s(z_t)); z^_{t+1} sampled from the "
    "real history under the factual action; Pool_s is the model's shared operator of eq. 7",
    "cf_acc": "100 * mean(1[D+ < D-] + 1/2 1[D+ = D-]); D+- = d(z^(a), z) at the last frame of a "
    "cf_chunk-step rollout (or the mean over it, cf_compare) from the same real history, planner "
    "state and sampling noise; ã is a temporally mismatched chunk of the same episode (else of "
    "another), kept only when ||a - ã||_2 > cf_delta_a",
    "action_gain": "ours (the paper has no such metric): mean over the (step, scale) pairs of "
    "AA_cos of <Δẑ, Δz> / ||Δz||^2 with Δẑ = Pool_s(z^_{t+1}) - Pool_s(z_t), Δz = "
    "Pool_s(z_{t+1}) - Pool_s(z_t): 1 = moves as far as reality, 0 = does not move, 0.5 = half "
    "as far; AA_cos gives the direction, the gain the amount",
    "noop_res": "100 * RMS(Delta v^s) / (RMS(v^s(x_tau, tau, a_∅)) + 1e-6) with the control effect "
    "Delta v^s = v^s(x_tau, tau, a) - v^s(x_tau, tau, a_∅) of the whole network (not the ACVF "
    "head's own split, whose drift reads the blocks' control residuals), on near-null steps whose "
    "action is not exactly a_∅ (there the effect is 0 by construction; their share is "
    "noop_exact_zero_share), averaged over scales and the Euler nodes tau_k = k/n of the ODE path "
    "sampled under the step's action",
    "pusht_gains": "ours (PushT only): at gain_clips windows a gain_chunk-step rollout under the "
    "true actions; a colour finder (sampo.data.pusht_detect) reads the agent's and the T block's "
    "centres on the real frames x_t, x_{t+1}, x_{t+K} and on the decoded x^_{t+1}, x^_{t+K} "
    "(start: the tokenizer's reconstruction of x_t); gain = mean of <p^ - p^_t, p - p_t> / "
    "||p - p_t||^2 over windows whose object moved more than gain_min_displacement world units "
    "(of 512); *_lost_k: share of those windows whose predicted object was not found (left out "
    "of the gain); *_noop_gain_k: the same gain of a rollout of the same windows with every "
    "action of the chunk replaced by a_∅ (same history and sampling noise), against the same "
    "real motion: the motion the model makes without the action. The real PushT system scores "
    "0.20 / 0.03 (agent, 1 step / chunk of 8) and 0.42 / 0.06 (block) there, as its agent "
    "follows the PD target with a lag (benchmarks/noop_gain_floor.py, the quickstart's test "
    "episodes); these are the '→' values of the table",
    "action_energy": "E_s(a) = RMS(v^s(x_tau, tau, a) - v^s(x_tau, tau, a_∅)) at the same x_tau, "
    "tau, context and planner state, averaged over the Euler nodes of the sampled path",
    "drift_100": "mean over k = 1..K of d(z^_{t+k}, z_{t+k}) in a self-conditioned rollout with "
    "the true actions from the real context (K = drift_horizon, or less when episodes are shorter)",
    "psnr_ssim_lpips": "on predicted frames only (context excluded), averaged per clip over "
    "frames, reduced over the samples of a clip by `reduce` (mean or best of N), then averaged; "
    "LPIPS v0.1 with the protocol's lpips_net backbone (alex or vgg)",
    "fvd": "fvd_samples samples per clip (null: all samples) against the real clips, context "
    "frames included when fvd_include_context; few videos bias FVD upward: compare only at equal "
    "counts",
    "std": "sample standard deviation (ddof = 1) over seeds",
}
