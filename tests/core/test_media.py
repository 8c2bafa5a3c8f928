"""Sample rollouts are saved as mp4 (H.264 through PyAV) or, without it, as GIF."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np
import pytest

from sampo.core import media as video


def _frames(t=6, h=20, w=24):
    rng = np.random.default_rng(0)
    return (rng.random((t, h, w, 3)) * 255).astype(np.uint8)


@pytest.mark.skipif(not video.mp4_available(), reason="PyAV without an H.264 encoder")
@pytest.mark.parametrize("size", [(20, 24), (21, 23)])  # odd sides are padded by one pixel
def test_mp4_keeps_every_frame_and_the_size(tmp_path, size):
    frames = np.zeros((6, *size, 3), np.uint8)
    frames[:, :, : size[1] // 2] = np.arange(6)[:, None, None, None] * 40  # a picture per frame
    path = video.save_video(frames, tmp_path / "rollout.gif", fps=5)
    assert path.suffix == ".mp4" and not list(tmp_path.glob(".*"))  # no temporary left
    back = np.stack(list(iio.imiter(path, plugin="pyav")))
    assert back.shape == (6, size[0] + size[0] % 2, size[1] + size[1] % 2, 3)
    # near-lossless: each frame comes back as itself, in order (its painted half's level)
    level = back[:, : size[0], : size[1] // 2].reshape(6, -1).mean(1)
    assert np.allclose(level, np.arange(6) * 40, atol=3), level


def test_mp4_is_written_from_a_worker_thread(tmp_path):
    """Encoding runs in this process (no ffmpeg subprocess forked from a thread)."""
    import threading

    if not video.mp4_available():
        pytest.skip("PyAV without an H.264 encoder")
    out = []
    t = threading.Thread(target=lambda: out.append(video.save_video(_frames(), tmp_path / "w")))
    t.start()
    t.join(timeout=60)
    assert not t.is_alive() and out[0].stat().st_size > 0


def test_gif_fallback_is_exact(tmp_path, monkeypatch):
    monkeypatch.setattr(video, "mp4_available", lambda: False)
    frames = _frames()
    frames[:] = frames[:, :1, :1]  # few colours: GIF quantisation is lossless here
    path = video.save_video(frames, tmp_path / "rollout.mp4", fps=5)
    assert path.suffix == ".gif" and not list(tmp_path.glob(".*"))  # no temporary left
    back = np.stack(list(iio.imiter(path)))[..., :3]
    assert back.shape == frames.shape and np.array_equal(back, frames)


def test_float_frames_and_bad_input(tmp_path, monkeypatch):
    monkeypatch.setattr(video, "mp4_available", lambda: False)
    path = video.save_video(np.full((3, 8, 8, 3), 0.5), tmp_path / "grey")
    assert np.stack(list(iio.imiter(path)))[0, 0, 0, 0] == 128
    with pytest.raises(ValueError, match="NaN"):
        video.save_video(np.full((3, 8, 8, 3), np.nan), tmp_path / "bad")
    with pytest.raises(ValueError, match="frames must be"):
        video.save_video(np.zeros((8, 8, 3, 2)), tmp_path / "bad")
    with pytest.raises(ValueError, match="fps must be"):
        video.save_video(_frames(), tmp_path / "bad", fps=0)


def test_to_uint8_has_one_rounding_rule_for_numpy_and_torch():
    import torch

    # (1, 3, 1, 4): levels just below / at / above a half, and values outside [0, 1]
    x = np.array([[[[-0.2, 0.5 / 255, 1.49 / 255, 1.2]]]], dtype=np.float32).repeat(3, axis=1)
    out = video.to_uint8(x)
    assert out.shape == (1, 1, 4, 3) and out.dtype == np.uint8
    assert out[0, 0, :, 0].tolist() == [0, 1, 1, 255]  # halves round up, clipped to [0, 255]
    assert np.array_equal(video.to_uint8(torch.from_numpy(x)), out)
    # uint8 frames survive the round trip through [0, 1] exactly
    frames = _frames(2, 5, 7)
    floats = np.moveaxis(frames, -1, -3).astype(np.float32) / 255.0
    assert np.array_equal(video.to_uint8(floats), frames)


def test_file_sha256_is_the_digest_of_the_bytes(tmp_path):
    import hashlib

    from sampo.core.io import file_sha256

    path = tmp_path / "blob"
    data = bytes(range(256)) * 5000  # more than one 1 MiB block
    path.write_bytes(data)
    assert file_sha256(path) == hashlib.sha256(data).hexdigest()
