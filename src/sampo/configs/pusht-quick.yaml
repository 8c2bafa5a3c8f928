# PushT 64x64 on a 2-core CPU: the whole quickstart pipeline in one preset.
# Sections: collect (sampo collect pusht), tokenizer (sampo train-tokenizer), encode (sampo encode),
# model / train / data (sampo train), eval (sampo eval). Commands read only their own sections.
collect:
  episodes: 60
  steps: 100
  seed: 0
  image_size: 64
  workers: 2
tokenizer:
  model:
    image_size: 64
    latent_channels: 8
    downsample: 8
    channels: [48, 96, 128]
    enc_blocks: [1, 2, 2]
    dec_blocks: [1, 2, 3]
    head_channels: 16
    scales: [1, 2, 4, 8]
  # the engine's settings (sampo train's keys; the tokenizer's defaults: warm-up over 5 % of
  # the steps, cosine to 1 % of lr, AdamW betas 0.9 / 0.99 without weight decay)
  train:
    steps: 6000
    batch_size: 32
    lr: 2.0e-3
    time_budget_minutes: 14.0
    eval_every: 1000
    ckpt_every: 500
  edge_weight: 4.0
  foreground_weight: 10.0  # the agent disc is ~10 of 4096 pixels, and it is what actions move
  # no LPIPS term in the measured quickstart run (README "Results on PushT": 37.99 dB); with
  # lpips_weight=0.1 the same 14-minute budget gave 38.29 dB / SSIM 0.9940 in 16 % fewer steps
  lpips_weight: 0.0
encode:
  batch_size: 256
# ---- world model (sampo train): every Table V mechanism on (the full SAMPO++ row); see
# sampo/world/config.py for the one-flag ablations. Sized to train on a 2-core CPU in <= 20 min,
# which asks for choices of ours beyond the paper's (measured on PushT, see README):
# - renderer_history: 2: the renderer sees the last two frames of its scale, so the agent's
#   velocity is visible locally (its next position is ~0.3 a_t + 0.3 v_t);
# - lr 5e-3 with a short warm-up (the paper's 1e-4 is for 100k-step runs of large models), and
#   acvf_eta_scale: 10 / acvf_basis_init: 0.1, so the zero-initialised ACVF gate opens within a
#   few hundred steps;
# - sample_temperature: 0: PushT's physics is deterministic, so rollouts follow the mean-noise
#   ODE path (training still uses x_0 ~ N(0, I));
# - flow_weights [0.5, 0.5, 1, 2] (w_s of eq. 12, mean 1): the finest scale, which holds the
#   agent's position, has the largest flow error; coarse_noise (conditioning augmentation of
#   the coarse-scale condition, see sampo/world/config.py), first 0.3: measured on the data and tokenizer
#   of the README's quickstart run: with them, a 19-minute run on 1 thread beside another run
#   (1529 steps) reached a test one-step PSNR of 30.66 dB, `sampo eval` CF Acc 87.5 % and AA_cos
#   0.44 (256 pairs); the quickstart model without them (2 threads, 2118 steps) 30.49 dB,
#   83.2 % and 0.37 under the same evaluation. Raised to 1.0: on the quickstart's data and
#   tokenizer at its length (1,590 steps, beta 2) CF Acc 84.4 against 82.0 %, AA_cos 0.403
#   against 0.347, action gain 0.252 against 0.184, the block's 8-step gain 0.41 against 0.24,
#   at FVD 491 against 432 and the block lost in 8.5 % of 8-step windows against 4.2 %; the same
#   direction at 800 steps over 0 / 0.3 / 0.6 / 1.0 (one seed each; docs/results.md).
# - flow_motion_weight: 2 (ours, sampo/world/motion_weight.py): L_Flow weighs each latent cell by
#   how much it really changes, so the few cells of the agent and the T block are not drowned by
#   the static background. Measured on this preset's own quickstart data and tokenizer at its
#   19-minute budget (docs/results.md, "The quickstart with pusht-quick as it is now"), beta
#   0 / 2 / 8: block 8-step gain 0.11 / 0.24 / 0.40, agent 8-step gain 0.16 / 0.40 / 0.55, block
#   lost in 8-step windows 2.8 / 4.2 / 14.8 %, PSNR 26.5 / 25.7 / 24.9 dB, CF Acc 82.0 / 82.0 /
#   81.6 %. Beta 8 moves more but breaks the block up; 2 keeps it findable, though shrunk.
model:
  action_mode: acvf
  planner: multi
  rope: pc
  planner_dim: 128
  planner_depth: 3
  planner_heads: 4
  planner_grid: 4
  max_history: 8
  renderer_dim: 128
  renderer_depth: 3
  renderer_heads: 4
  renderer_history: 2
  mlp_ratio: 2.0
  acvf_eta_scale: 10.0
  acvf_basis_init: 0.1
  flow_target: latent
  flow_weights: [0.5, 0.5, 1.0, 2.0]
  coarse_noise: 1.0  # 0.3 before 2026-12-17 (see the comment at the top)
  flow_motion_weight: 2.0
  ode_solver: euler
  ode_steps: [8, 8, 6, 6]
  sample_temperature: 0.0
  lambda_plan: 0.1
  lambda_cf: 0.1
  lambda_noop: 0.1
  lambda_roll: 0.5
  roll_ode_steps: 2
  # task heads of section III-F, trained on PushT's labels: the coverage reward, success, and the
  # stored agent position (normalised by the train split's statistics); the learned simulator of
  # sampo.control reads them
  reward_head: true
  success_head: true
  proprio_dim: 2
train:
  steps: 3000
  batch_size: 8
  lr: 5.0e-3
  warmup_steps: 100
  weight_decay: 0.01
  grad_clip: 1.0
  ema_decay: 0.99
  precision: auto
  ckpt_every: 250
  keep_last: 2
  log_every: 10
  eval_every: 500
  sample_every: 1000
  # the LR schedule runs to completion within this wall-clock budget (fewer steps on a slower
  # or busier machine)
  time_budget_minutes: 19.0
data:
  context: 2
  horizon: 6
  stride: 1
  split: train
  eval_split: val
  eval_clips: 64
  sample_clips: 2
# the self-forcing schedule of Sec. III-E (eq. 22-23)
rollout:
  enabled: true
  start_step: 1000
  p_roll_start: 0.0
  p_roll_end: 0.3
  anneal_steps: 1000
  rollout_prob: 0.25
  k_start: 1
  k_max: 3
  k_ramp_steps: 1000
  omega_scale: [1.0, 1.0, 0.5, 0.25]
