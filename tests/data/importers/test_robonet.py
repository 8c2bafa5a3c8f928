"""RoboNet hdf5: fixtures in the layout RoboNet's hdf5_loader reads (mp4 and jpg encodings)."""

from __future__ import annotations

import io

import h5py
import numpy as np
import pytest
from PIL import Image

from sampo.data.importers import ImportOptions, import_dataset
from sampo.data.importers.media import resize_frame
from sampo.data.store import EpisodeStore


def smooth_frames(rng, T, h=48, w=64):
    """Low-frequency frames (codecs keep them well) that change every step."""
    y, x = np.mgrid[0:h, 0:w]
    out = []
    for t in range(T):
        p = rng.uniform(0, 2 * np.pi, 3)
        img = np.stack(
            [128 + 100 * np.sin(x / 9 + p[c] + t / 3) * np.cos(y / 11) for c in range(3)], -1
        )
        out.append(img.clip(0, 255).astype(np.uint8))
    return np.stack(out)


def mp4_bytes(frames, fps=10):
    import av

    buf = io.BytesIO()
    with av.open(buf, "w", format="mp4") as c:
        s = c.add_stream("libx264", rate=fps, options={"crf": "10"})
        s.width, s.height, s.pix_fmt = frames.shape[2], frames.shape[1], "yuv420p"
        for f in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return buf.getvalue()


def write_robonet(path, encoding, adim, robot, rng, T=12, n_cams=2, h=48, w=64):
    cams = [smooth_frames(rng, T, h, w) for _ in range(n_cams)]
    state = rng.normal(size=(T, 5)).astype(np.float32)
    actions = rng.normal(size=(T - 1, adim)).astype(np.float32)
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f["file_version"] = "0.1.0"
        env = f.create_group("env")
        env.attrs["n_cams"] = n_cams
        env.attrs["cam_encoding"] = encoding
        env["state"] = state
        f.create_group("policy")["actions"] = actions
        f.create_group("misc")
        meta = f.create_group("metadata")
        meta.attrs["robot"] = robot
        meta.attrs["primitives"] = "autograsp"
        for k, frames in enumerate(cams):
            g = env.create_group(f"cam{k}_video")
            if encoding == "mp4":
                ds = g.create_dataset("frames", data=np.frombuffer(mp4_bytes(frames), np.uint8))
                ds.attrs["shape"] = frames.shape[1:]
                ds.attrs["T"] = T
                ds.attrs["image_format"] = "RGB"
            else:  # the encoding_2_jpg convention: BGR array encoded with OpenCV
                for t, img in enumerate(frames):
                    buf = io.BytesIO()
                    Image.fromarray(img).save(buf, format="JPEG", quality=95)  # = imencode(bgr)
                    ds = g.create_dataset(f"frame{t}", data=np.frombuffer(buf.getvalue(), np.uint8))
                    ds.attrs["shape"] = img.shape
                    ds.attrs["image_format"] = "BGR"
    return cams, state, actions


def psnr(a, b):
    mse = np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2)
    return 10 * np.log10(255**2 / max(mse, 1e-10))


def test_robonet_import_both_encodings_pads_actions(tmp_path):
    rng = np.random.default_rng(0)
    root = tmp_path / "hdf5"
    a = write_robonet(root / "berkeley_sawyer_traj1.hdf5", "mp4", 4, "sawyer", rng)
    b = write_robonet(root / "widowx_traj7.hdf5", "jpg", 5, "widowx", rng)
    (tmp_path / "test.txt").write_text("widowx_traj7.hdf5\n")
    opts = ImportOptions(camera="1", test_list=str(tmp_path / "test.txt"))
    import_dataset("robonet", tmp_path, tmp_path / "out", opts, progress=False)
    store = EpisodeStore.open(tmp_path / "out", verify=True)
    m = store.meta
    assert m.action_dim == 5 and m.image_shape == (48, 64, 3)
    assert m.info["source"]["source_action_dims"] == {"4": 1, "5": 1}
    assert m.info["source"]["robots"] == {"sawyer": 1, "widowx": 1}
    assert store.episode_ids("test") == [1]
    for i, (cams, state, actions) in enumerate((a, b)):
        ep = store.episode(i)
        assert psnr(ep.frames, cams[1]) > 30  # camera 1, colours the right way round
        assert psnr(ep.frames, cams[0]) < psnr(ep.frames, cams[1]) - 5
        np.testing.assert_array_equal(ep.actions[:, : actions.shape[1]], actions)
        np.testing.assert_array_equal(ep.state, state)
    np.testing.assert_array_equal(store.episode(0).actions[:, 4], 0)  # zero-padded


def test_robonet_resize_and_truncate(tmp_path):
    rng = np.random.default_rng(1)
    cams, _, _ = write_robonet(tmp_path / "x.hdf5", "jpg", 5, "r", rng)
    opts = ImportOptions(resize=16, action_dim=4)
    import_dataset("robonet", tmp_path / "x.hdf5", tmp_path / "out", opts, progress=False)
    store = EpisodeStore.open(tmp_path / "out")
    assert store.meta.image_shape == (16, 16, 3) and store.meta.action_dim == 4
    # JPEG decoded at reduced scale (draft mode), then resized: close to a full-size resize
    full = np.stack([resize_frame(f, 16) for f in cams[0]]).astype(float)
    assert np.abs(store.episode(0).frames.astype(float) - full).mean() < 6


def test_robonet_bad_input(tmp_path):
    rng = np.random.default_rng(2)
    p = tmp_path / "a" / "t.hdf5"
    write_robonet(p, "mp4", 4, "r", rng)
    data = p.read_bytes()
    trunc = tmp_path / "b" / "t.hdf5"
    trunc.parent.mkdir()
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(
        ValueError, match=r"b/t.hdf5: (not a readable hdf5 file|field .* unreadable)"
    ):
        import_dataset("robonet", trunc, tmp_path / "o1", progress=False)
    with h5py.File(p, "a") as f:
        del f["policy/actions"]
    with pytest.raises(ValueError, match=r"a/t.hdf5: missing field 'policy/actions'"):
        import_dataset("robonet", p, tmp_path / "o2", progress=False)
    write_robonet(p, "mp4", 4, "r", rng)
    with h5py.File(p, "a") as f:
        del f["env/state"]
        f["env/state"] = np.array([[b"x"] * 5] * 12)
    with pytest.raises(ValueError, match=r"t.hdf5: field 'env/state'"):
        import_dataset("robonet", p, tmp_path / "o3", progress=False)
    write_robonet(p, "mp4", 4, "r", rng)
    with h5py.File(p, "a") as f:
        f["env"].attrs["cam_encoding"] = "png"
    with pytest.raises(ValueError, match=r"t.hdf5: field 'env' attribute 'cam_encoding' is 'png'"):
        import_dataset("robonet", p, tmp_path / "o4", progress=False)
    write_robonet(p, "mp4", 4, "r", rng)
    with h5py.File(p, "a") as f:
        del f["env/cam0_video/frames"]
        f["env/cam0_video/frames"] = np.arange(50, dtype=np.uint8)
    with pytest.raises(ValueError, match=r"t.hdf5: env/cam0_video/frames: not a readable video"):
        import_dataset("robonet", p, tmp_path / "o5", progress=False)
