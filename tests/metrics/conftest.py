"""Shared fixtures of the evaluation tests: the LPIPS example images, from the project's
``shared/fixtures`` beside (or inside) the checkout, else the copy in ``tests/fixtures`` (the
same files, with the LPIPS repository's licence)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

REPO_ROOT = Path(__file__).resolve().parents[2]
_CANDIDATES = [
    REPO_ROOT.parent / "shared" / "fixtures" / "lpips",
    REPO_ROOT / "shared" / "fixtures" / "lpips",
    REPO_ROOT / "tests" / "fixtures" / "lpips",
]
LPIPS_FIXTURES = next((p for p in _CANDIDATES if (p / "ex_ref.png").exists()), _CANDIDATES[-1])


def _load_image(path: Path) -> torch.Tensor:
    import imageio.v3 as iio

    if not path.exists():
        pytest.fail(
            f"LPIPS fixture {path} is missing: the regression test needs ex_ref.png, ex_p0.png, "
            "ex_p1.png (from the LPIPS repository) in shared/fixtures/lpips or tests/fixtures/lpips"
        )
    image = np.asarray(iio.imread(path))[..., :3]  # (H, W, 3) uint8
    return torch.from_numpy(image.copy()).permute(2, 0, 1).float() / 255.0  # (3, H, W)


@pytest.fixture(scope="session")
def lpips_images() -> dict[str, torch.Tensor]:
    """``ref``, ``p0``, ``p1``: the LPIPS example triplet, ``(3, 64, 64)`` in [0, 1]."""
    return {n: _load_image(LPIPS_FIXTURES / f"ex_{n}.png") for n in ("ref", "p0", "p1")}
