"""The pictures of an evaluation report: drift over the rollout horizon, per-scale action energy,
the ground truth vs prediction grid (video and PNG strip), and the counterfactual figure of the
paper (Fig. 5: the same history under three action chunks, under the ground truth).

Images are written atomically (PNG bytes rendered in memory, then :mod:`sampo.core.io`); the video
goes through :func:`sampo.core.media.save_video` (mp4 through PyAV, else GIF).
"""

from __future__ import annotations

import io
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from sampo.core.io import atomic_write_bytes
from sampo.core.media import save_video, to_uint8


def _pyplot():
    # deliberately lazy: matplotlib is heavy to import and only the figures need it
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _pyplot().close(fig)
    atomic_write_bytes(Path(path), buf.getvalue())
    return Path(path)


def plot_drift(curves: list[list[float]], path: Path, title: str = "") -> Path:
    """Latent drift (pyramid RMS, eq. 33) against the rollout step k, one line per seed."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    for i, c in enumerate(curves):
        ax.plot(np.arange(1, len(c) + 1), c, lw=1.5, label=f"seed {i}" if len(curves) > 1 else None)
    ax.set_xlabel("rollout step k")
    ax.set_ylabel("latent deviation (pyramid RMS)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.set_title(title or "self-conditioned rollout drift")
    if len(curves) > 1:
        ax.legend(fontsize=8)
    return _save(fig, path)


def plot_action_energy(
    energy: list[float], scales: list[int], path: Path, std: list[float] | None = None
) -> Path:
    """Per-scale action energy E_s(a) as bars (coarsest scale first)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    labels = [f"{s}x{s}" for s in scales]
    ax.bar(labels, energy, yerr=std, color="#3b75af", capsize=3)
    ax.set_xlabel("scale")
    ax.set_ylabel("E_s(a) (per-element RMS)")
    ax.set_title("per-scale action energy")
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def _tile(rows: list[np.ndarray], pad: int = 2) -> np.ndarray:
    """Rows of frames ``[(T, H, W, 3)]`` -> one image ``(R (H+pad), T (W+pad), 3)`` uint8."""
    t, h, w = rows[0].shape[:3]
    img = np.full((len(rows) * (h + pad), t * (w + pad), 3), 255, dtype=np.uint8)
    for r, row in enumerate(rows):
        for j in range(t):
            img[r * (h + pad) : r * (h + pad) + h, j * (w + pad) : j * (w + pad) + w] = row[j]
    return img


def rollout_grid(
    truth: np.ndarray, predicted: np.ndarray, out_dir: Path, fps: float = 10.0
) -> list[Path]:
    """Ground truth vs prediction for a few clips: ``truth``/``predicted`` ``(B, T, 3, H, W)``
    in [0, 1] (context frames included in both). Writes ``rollout_grid.mp4`` (or ``.gif``):
    per clip a column pair [truth | prediction], and ``rollout_strip.png``: per clip a truth row
    above a prediction row, time left to right."""
    gt, pr = to_uint8(truth), to_uint8(predicted)  # (B, T, H, W, 3)
    b, t, h, w = gt.shape[:4]
    frames = np.full((t, b * (h + 2), 2 * w + 2, 3), 255, dtype=np.uint8)
    for i in range(b):
        frames[:, i * (h + 2) : i * (h + 2) + h, :w] = gt[i]
        frames[:, i * (h + 2) : i * (h + 2) + h, w + 2 :] = pr[i]
    video = save_video(frames, Path(out_dir) / "rollout_grid.mp4", fps=fps)
    strip = _tile([row for i in range(b) for row in (gt[i], pr[i])])
    png = Path(out_dir) / "rollout_strip.png"
    atomic_write_bytes(png, iio.imwrite("<bytes>", strip, extension=".png"))
    return [video, png]


def counterfactual_figure(
    truth: np.ndarray,
    branches: np.ndarray,
    labels: list[str],
    context: int,
    path: Path,
) -> Path:
    """Fig. 5 of the paper: ``truth (T, 3, H, W)`` on the first row, then one row per action
    chunk ``branches (N, T, 3, H, W)`` (context frames included, from the same history and
    sampling noise); the first ``context`` columns are the shared real context."""
    plt = _pyplot()
    pad = 2
    rows = [to_uint8(truth)] + [to_uint8(b) for b in branches]
    t, h, w = rows[0].shape[:3]
    img = _tile(rows, pad)
    fig, ax = plt.subplots(figsize=(0.75 * t + 1.6, 0.8 * len(rows) + 0.4))
    ax.imshow(img, interpolation="nearest")
    ax.set_xticks([j * (w + pad) + w / 2 for j in range(t)])
    ax.set_xticklabels(["ctx" if j < context else f"+{j - context + 1}" for j in range(t)],
                       fontsize=7)  # fmt: skip
    ax.xaxis.tick_top()
    ax.set_yticks([r * (h + pad) + h / 2 for r in range(len(rows))])
    ax.set_yticklabels(["ground truth", *labels], fontsize=7)
    ax.axvline(context * (w + pad) - pad / 2, color="#d62728", lw=1)
    ax.tick_params(length=0)
    for side in ax.spines.values():
        side.set_visible(False)
    ax.set_title("same history, different action chunks (cf. paper Fig. 5)", fontsize=9)
    return _save(fig, path)
