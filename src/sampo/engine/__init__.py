"""sampo.engine: the generic training engine (distributed through Accelerate, bf16, resumable).

``Trainer(objective, dataset, run_dir, TrainConfig(...)).fit()``, where ``objective`` is the
model's training loss as a module (``Objective``; ``LossFunction(model, loss_fn)`` wraps a plain
function); see ``trainer`` for the loop and ``optim`` for the learning-rate schedule. A model's
own per-step schedule (the world model's self-forcing of Sec. III-E) comes in through
``Trainer(schedule_fn=...)``.
"""

from sampo.engine.config import TrainConfig
from sampo.engine.objective import LossFunction, Objective
from sampo.engine.state import NonFiniteLossError, StepState, TrainResult
from sampo.engine.trainer import Trainer

__all__ = [
    "LossFunction",
    "NonFiniteLossError",
    "Objective",
    "StepState",
    "TrainConfig",
    "TrainResult",
    "Trainer",
]
