# `sampo distill`: a few-step student of a trained world model's sampler (sampo.world.distill;
# ours, off unless a user runs it). Sized for a 2-core CPU: at most 2,000 steps within a
# 10-minute budget (about 500-850 steps of the PushT quickstart model there; the run in
# docs/speed.md, "A distilled one-step sampler", took 600 fixed steps).
distill:
  steps: 1            # the student's Euler steps per scale (the teacher's: its model.ode_steps)
  teacher_steps: []   # per scale; []: the teacher's own ode_steps
  swap: 0.5           # share of rows whose action is another row's of the batch
train:
  steps: 2000
  batch_size: 8       # windows; each gives context + horizon - 1 transitions
  lr: 1.0e-3
  warmup_steps: 50
  weight_decay: 0.0
  grad_clip: 1.0
  ema_decay: 0.99
  precision: auto
  ckpt_every: 250
  keep_last: 2
  log_every: 10
  eval_every: 500
  time_budget_minutes: 10.0
data:
  context: 2
  horizon: 4
  stride: 1
  split: train
  eval_split: val
  eval_clips: 64
  sample_clips: 0
