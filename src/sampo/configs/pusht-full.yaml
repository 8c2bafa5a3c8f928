# PushT 64x64 for users who have the time: the quickstart pipeline with more data and longer
# training (the world model's budget is 90 min on a 2-core CPU). Everything not listed here is as
# in pusht-quick.yaml, whose comments explain each choice. Run it with
#   sampo quickstart --out runs/full --preset pusht-full
# Measured once (docs/results.md, "pusht-full, first run"; its data and world model with the
# quickstart's 14-minute tokenizer, 1 thread, 5,079 steps): CF Acc 85.9 %, AA_cos 0.413, action
# gain 0.259, block 8-step gain 0.343, No-op Res 0.22 %, FVD 314, against issue 11's targets
# CF Acc >= 95 %, AA_cos >= 0.8, gain 0.9-1.1, block gain >= 0.8, No-op Res <= 2 %: only the last
# reached. In that run the reward head collapsed to the mean at step ~1,000 (lr 4.7e-3); the
# heads now train at model.head_lr_scale = 0.1 of the rate, which a rerun of its first 1,500
# steps showed keeps the head alive (held-out reward MSE 0.0005 against 0.029 at the full rate).
collect:
  episodes: 200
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
  train:
    steps: 12000
    batch_size: 32
    lr: 2.0e-3
    time_budget_minutes: 40.0
    eval_every: 1000
    ckpt_every: 500
  edge_weight: 4.0
  foreground_weight: 10.0
  lpips_weight: 0.0
encode:
  batch_size: 256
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
  coarse_noise: 0.3
  # beta 8, not pusht-quick's 2: it moves the objects furthest; at 19 minutes it broke the block
  # up in 15 % of 8-step windows (docs/results.md); whether 90 minutes keep the shape is unmeasured
  flow_motion_weight: 8.0
  ode_solver: euler
  ode_steps: [8, 8, 6, 6]
  sample_temperature: 0.0
  lambda_plan: 0.1
  lambda_cf: 0.1
  lambda_noop: 0.1
  lambda_roll: 0.5
  roll_ode_steps: 2
  reward_head: true
  success_head: true
  proprio_dim: 2
train:
  steps: 12000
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
  eval_every: 2000
  sample_every: 1000
  time_budget_minutes: 90.0
data:
  context: 2
  horizon: 6
  stride: 1
  split: train
  eval_split: val
  eval_clips: 64
  sample_clips: 2
rollout:
  enabled: true
  start_step: 4000
  p_roll_start: 0.0
  p_roll_end: 0.3
  anneal_steps: 4000
  rollout_prob: 0.25
  k_start: 1
  k_max: 3
  k_ramp_steps: 4000
  omega_scale: [1.0, 1.0, 0.5, 0.25]
