"""Inference-held weights: a ``Linear`` cast once to the inference dtype and, on CPU builds that
have the kernels, prepacked in the layout of the matmul library that ``F.linear`` calls anyway
(oneDNN for bfloat16, MKL for float32).

Autocast casts every weight again in every autocast region, and an unpacked weight is reordered
by the matmul library at every call; held and packed weights skip both. The packed call gives
the same bits as ``F.linear`` on the cast weight (the library and its kernel are the same; the
tests check it), so this is a pure restructuring. ``fused_gelu`` asks oneDNN to apply the tanh GELU
to the float32 accumulator before rounding (one pass less over the hidden activations), which
rounds once where ``F.gelu(F.linear(x))`` rounds twice: close, not bit-identical.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


def _mkldnn_ok() -> bool:
    return bool(
        torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")
    )


def _mkl_ok() -> bool:
    return bool(torch.backends.mkl.is_available() and hasattr(torch.ops.mkl, "_mkl_linear"))


class PackedLinear(nn.Module):
    """``y = x W^T + b`` with ``W`` held in ``dtype`` (and packed where possible); ``x`` must
    already be in ``dtype``. Inside ``torch.compile`` it is a plain ``F.linear`` on the held
    weight, which inductor (with ``freezing``) packs and fuses itself."""

    def __init__(
        self,
        lin: nn.Linear,
        dtype: torch.dtype,
        pack: bool = True,
        batch_hint: int = 64,
        rows: slice | None = None,
    ) -> None:
        """``rows`` keeps only those output features (e.g. the value part of a fused qkv)."""
        super().__init__()
        rows = rows or slice(None)
        w = lin.weight.detach()[rows].to(dtype).contiguous()
        b = None if lin.bias is None else lin.bias.detach()[rows].to(dtype).contiguous()
        self.weight = nn.Parameter(w, requires_grad=False)
        self.bias = None if b is None else nn.Parameter(b, requires_grad=False)
        self.dtype = dtype
        self.kind, self.packed = "plain", None
        if not pack or w.device.type != "cpu":
            return
        try:
            if dtype == torch.bfloat16 and _mkldnn_ok():
                self.packed = torch.ops.mkldnn._reorder_linear_weight(w, batch_hint)
                self.kind = "mkldnn"
            elif dtype == torch.float32 and _mkl_ok():
                self.packed = torch.ops.mkl._mkl_reorder_linear_weight(w, batch_hint)
                self.kind, self.hint = "mkl", batch_hint
        except (RuntimeError, AttributeError):  # a build without the kernel: plain F.linear
            self.kind, self.packed = "plain", None

    def forward(self, x: torch.Tensor, fused_gelu: bool = False) -> torch.Tensor:
        if torch.compiler.is_compiling():
            y = F.linear(x, self.weight, self.bias)
            return F.gelu(y, approximate="tanh") if fused_gelu else y
        lead = x.shape[:-1]
        x2 = x.reshape(-1, x.shape[-1]).contiguous()  # 2-d row-major, as the library gets it
        if self.kind == "mkldnn":
            attr, alg = ("gelu", "tanh") if fused_gelu else ("none", "")
            y = torch.ops.mkldnn._linear_pointwise(x2, self.packed, self.bias, attr, [], alg)
            return y.view(*lead, self.weight.shape[0])
        if self.kind == "mkl":
            y = torch.ops.mkl._mkl_linear(x2, self.packed, self.weight, self.bias, self.hint)
            y = y.view(*lead, self.weight.shape[0])
        else:
            y = F.linear(x, self.weight, self.bias)
        return F.gelu(y, approximate="tanh") if fused_gelu else y
