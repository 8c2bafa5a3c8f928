"""Mixed precision: bf16 autocast when the hardware has bf16 units (detected), fp32 otherwise."""

from __future__ import annotations

import pytest
import torch

from sampo.core.precision import (
    _cpu_has_bf16_units,
    autocast,
    bf16_supported,
    resolve_precision,
)

CPU = torch.device("cpu")


def test_fp32_is_always_fp32_and_auto_follows_the_hardware():
    assert resolve_precision("fp32", CPU) == "fp32"
    expected = "bf16" if _cpu_has_bf16_units() else "fp32"
    assert resolve_precision("auto", CPU) == expected
    assert bf16_supported("cpu") == _cpu_has_bf16_units()
    assert not bf16_supported("meta")
    with pytest.raises(ValueError, match="precision"):
        resolve_precision("fp16", CPU)


def test_autocast_runs_matmuls_in_bf16_and_fp32_is_untouched():
    a = torch.randn(32, 32)
    with autocast("bf16", CPU):
        y = a @ a
    assert y.dtype == torch.bfloat16
    with autocast("fp32", CPU):
        y = a @ a
    assert y.dtype == torch.float32 and torch.equal(y, a @ a)


@pytest.mark.skipif(not _cpu_has_bf16_units(), reason="CPU without AMX / AVX512-BF16")
def test_bf16_training_learns_like_fp32(tmp_path):
    from sampo.engine import LossFunction, Trainer
    from tests.engine.train_toy import (
        RegressionData,
        fast_config,
        make_model,
        mse_loss,
        train_losses,
    )

    finals = {}
    for prec in ("bf16", "fp32"):
        cfg = fast_config(steps=60, precision=prec, lr=0.1, grad_clip=0.0)
        result = Trainer(
            LossFunction(make_model(), mse_loss), RegressionData(64), tmp_path / prec, cfg
        ).fit()
        assert result.precision == prec
        losses = train_losses(tmp_path / prec)
        assert losses[60] < 0.05 * losses[1]
        finals[prec] = losses[60]
    assert finals["bf16"] == pytest.approx(finals["fp32"], rel=0.5, abs=0.05)
