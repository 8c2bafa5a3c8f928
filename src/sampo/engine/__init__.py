"""sampo.engine: the generic training engine (distributed, bf16, resumable).

``Trainer(model, loss_fn, dataset, run_dir, TrainConfig(...)).fit()``; see ``trainer`` for the
loop and ``optim`` for the learning-rate schedule. A model's own per-step schedule (the world
model's self-forcing of Sec. III-E) comes in through ``Trainer(schedule_fn=...)``.
"""

from sampo.engine.config import TrainConfig
from sampo.engine.state import NonFiniteLossError, StepState, TrainResult
from sampo.engine.trainer import Trainer

__all__ = ["NonFiniteLossError", "StepState", "TrainConfig", "TrainResult", "Trainer"]
