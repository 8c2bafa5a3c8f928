# GPU preset: 1X World Model humanoid 256x256 (25-d joint actions); Table II protocol 1x-2-10.
# Optimisation follows the paper's implementation details (section IV): AdamW, lr 1e-4, betas
# (0.9, 0.999), weight decay 0.01, 5k-step linear warm-up then cosine decay, bfloat16 mixed
# precision, 8 GPUs (batch_size is per GPU). The paper does not give widths and depths; those
# below are ours, sized for one 80 GB GPU per process. Not meant for a CPU:
#   accelerate launch --num_processes 8 -m sampo.cli train --preset 1x-256 --data DIR \
#       --tokenizer TOK --cache CACHE --out RUN
# Where a model and its optimiser state do not fit one GPU: train.distributed=fsdp (FSDP2; see
# docs/training.md, also for multi-machine launches).
# The action size is read from the dataset (model.action_dim: 25 is the benchmark's).
tokenizer:
  model:
    image_size: 256
    latent_channels: 16
    downsample: 16
    channels: [64, 128, 256, 384]
    enc_blocks: [1, 1, 2, 2]
    dec_blocks: [1, 2, 2, 3]
    head_channels: 32
    scales: [1, 2, 4, 8, 16]
  train:
    steps: 200000
    batch_size: 64
    lr: 4.0e-4
    warmup_frac: 0.01
    eval_every: 5000
    ckpt_every: 5000
  lpips_weight: 0.1
encode:
  batch_size: 256
  device: cuda
model:
  scales: [1, 2, 4, 8, 16]
  latent_channels: 16
  action_dim: 25
  action_mode: acvf
  planner: multi
  rope: pc
  planner_dim: 768
  planner_depth: 16
  planner_heads: 12
  planner_grid: 8
  max_history: 16
  renderer_dim: 768
  renderer_depth: 8
  renderer_heads: 12
  renderer_history: 2
  mlp_ratio: 4.0
  action_embed_dim: 256
  ode_solver: heun
  ode_steps: [16, 12, 10, 8, 8]
  tau_sampling: logit_normal
  lambda_plan: 0.1
  lambda_cf: 0.1
  lambda_noop: 0.1
  lambda_roll: 0.5
  roll_ode_steps: 4
train:
  steps: 200000
  batch_size: 16
  lr: 1.0e-4
  betas: [0.9, 0.999]
  weight_decay: 0.01
  warmup_steps: 5000
  grad_clip: 1.0
  ema_decay: 0.9999
  precision: bf16
  ckpt_every: 2000
  keep_last: 3
  log_every: 50
  eval_every: 5000
  sample_every: 10000
  num_workers: 4
data:
  context: 2
  horizon: 10
  stride: 1
  split: train
  eval_split: val
  eval_clips: 64
  sample_clips: 4
# the self-forcing schedule of Sec. III-E (eq. 22-23)
rollout:
  enabled: true
  start_step: 50000
  p_roll_start: 0.0
  p_roll_end: 0.5
  anneal_steps: 100000
  rollout_prob: 0.25
  k_start: 1
  k_max: 4
  k_ramp_steps: 100000
  omega_scale: [1.0, 1.0, 1.0, 0.5, 0.25]
