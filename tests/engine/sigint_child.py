"""Child of the SIGINT test: trains slowly until interrupted. Run with -m from the repo root."""

from __future__ import annotations

import sys
import time

from sampo.engine import LossFunction, Trainer
from tests.engine.train_toy import RegressionData, make_model, noisy_loss, resumable_config


def slow_loss(model, batch, state):
    time.sleep(0.05)
    return noisy_loss(model, batch, state)


if __name__ == "__main__":
    cfg = resumable_config(steps=int(sys.argv[2]), ckpt_every=0)
    result = Trainer(
        LossFunction(make_model(), slow_loss), RegressionData(), sys.argv[1], cfg
    ).fit()
    sys.exit(130 if result.status == "interrupted" else 0)
