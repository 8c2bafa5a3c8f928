"""LeRobotDataset v2.1 and v3.0 fixtures in LeRobot's documented layout, imported; export of a
store to v3.0 and its re-import (same actions exactly, same frames up to the codec)."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from sampo.data.export_lerobot import ExportOptions, export_lerobot
from sampo.data.importers import ImportOptions, import_dataset
from sampo.data.meta import DatasetMeta
from sampo.data.splits import make_splits
from sampo.data.store import EpisodeStore, write_episode, write_meta
from tests.data.importers.test_robonet import psnr, smooth_frames

FPS = 10


def encode_mp4(path, frames, codec="libx264", start=0):
    from fractions import Fraction

    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w", format="mp4") as c:
        s = c.add_stream(codec, rate=FPS, options={"crf": "12", "g": "4"})
        s.width, s.height, s.pix_fmt = frames.shape[2], frames.shape[1], "yuv420p"
        s.time_base = Fraction(1, FPS)
        for k, f in enumerate(frames):
            vf = av.VideoFrame.from_ndarray(f, format="rgb24")
            vf.pts, vf.time_base = start + k, Fraction(1, FPS)
            for p in s.encode(vf):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


def features(H, W):
    return {
        "observation.images.top": {
            "dtype": "video",
            "shape": [H, W, 3],
            "names": ["height", "width", "channels"],
            "info": {"video.fps": FPS, "video.codec": "h264", "video.pix_fmt": "yuv420p"},
        },
        "observation.state": {"dtype": "float32", "shape": [2], "names": ["x", "y"]},
        "action": {"dtype": "float32", "shape": [2], "names": ["x", "y"]},
        "next.reward": {"dtype": "float32", "shape": [1], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


def pusht_like_episode(rng, T, ep, start_index):
    """PushT's convention: action = absolute target, observation.state = agent position."""
    pos = np.cumsum(rng.normal(size=(T, 2)), 0).astype(np.float32) + 100
    target = pos + rng.normal(size=(T, 2)).astype(np.float32)
    target[: T // 2] = pos[: T // 2]  # holding still for the first half
    fi = np.arange(T)
    table = pa.table(
        {
            "observation.state": pa.array(list(pos), pa.list_(pa.float32(), 2)),
            "action": pa.array(list(target), pa.list_(pa.float32(), 2)),
            "next.reward": pa.array(rng.uniform(size=T).astype(np.float32)),
            "timestamp": pa.array((fi / FPS).astype(np.float32)),
            "frame_index": pa.array(fi, pa.int64()),
            "episode_index": pa.array(np.full(T, ep), pa.int64()),
            "index": pa.array(start_index + fi, pa.int64()),
            "task_index": pa.array(np.zeros(T, np.int64)),
        }
    )
    return table, pos, target


def write_v21(root, lengths=(8, 11, 9), H=32, W=48, seed=0):
    rng = np.random.default_rng(seed)
    eps, index = [], 0
    for ep, T in enumerate(lengths):
        table, pos, target = pusht_like_episode(rng, T, ep, index)
        index += T
        p = root / f"data/chunk-000/episode_{ep:06d}.parquet"
        p.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, p)
        frames = smooth_frames(rng, T, H, W)
        encode_mp4(root / f"videos/chunk-000/observation.images.top/episode_{ep:06d}.mp4", frames)
        eps.append((frames, pos, target))
    (root / "meta").mkdir(parents=True, exist_ok=True)
    info = {
        "codebase_version": "v2.1",
        "robot_type": "2d pointer",
        "total_episodes": len(lengths),
        "total_frames": index,
        "total_tasks": 1,
        "total_videos": len(lengths),
        "total_chunks": 1,
        "chunks_size": 1000,
        "fps": FPS,
        "splits": {"train": f"0:{len(lengths)}"},
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/"
        "episode_{episode_index:06d}.mp4",
        "features": features(H, W),
    }
    (root / "meta/info.json").write_text(json.dumps(info))
    (root / "meta/episodes.jsonl").write_text(
        "".join(
            json.dumps(
                {
                    "episode_index": e,
                    "tasks": ["Push the T-shaped block onto the T-shaped target."],
                    "length": T,
                }
            )
            + "\n"
            for e, T in enumerate(lengths)
        )
    )
    (root / "meta/tasks.jsonl").write_text(
        json.dumps({"task_index": 0, "task": "Push the T-shaped block onto the T-shaped target."})
        + "\n"
    )
    return eps


def write_v30(root, lengths=(8, 11, 9, 7), per_file=2, H=32, W=48, seed=0):
    """Two episodes per data and video file, episodes metadata in two parquet files."""
    rng = np.random.default_rng(seed)
    eps, rows, index = [], [], 0
    for f0 in range(0, len(lengths), per_file):
        tables, frames_all, ts = [], [], 0.0
        file_index = f0 // per_file
        for ep in range(f0, min(f0 + per_file, len(lengths))):
            T = lengths[ep]
            table, pos, target = pusht_like_episode(rng, T, ep, index)
            frames = smooth_frames(rng, T, H, W)
            tables.append(table)
            frames_all.append(frames)
            eps.append((frames, pos, target))
            rows.append(
                {
                    "episode_index": ep,
                    "tasks": [f"task {ep % 2}"],
                    "length": T,
                    "data/chunk_index": 0,
                    "data/file_index": file_index,
                    "dataset_from_index": index,
                    "dataset_to_index": index + T,
                    "videos/observation.images.top/chunk_index": 0,
                    "videos/observation.images.top/file_index": file_index,
                    "videos/observation.images.top/from_timestamp": ts,
                    "videos/observation.images.top/to_timestamp": ts + T / FPS,
                    "stats/action/mean": [0.0, 0.0],
                }
            )
            index += T
            ts += T / FPS
        p = root / f"data/chunk-000/file-{file_index:03d}.parquet"
        p.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.concat_tables(tables), p)
        encode_mp4(
            root / f"videos/observation.images.top/chunk-000/file-{file_index:03d}.mp4",
            np.concatenate(frames_all),
        )
    half = len(rows) // 2
    for k, part in enumerate((rows[:half], rows[half:])):
        p = root / f"meta/episodes/chunk-000/file-{k:03d}.parquet"
        p.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(part), p)
    info = {
        "codebase_version": "v3.0",
        "robot_type": "2d pointer",
        "total_episodes": len(lengths),
        "total_frames": index,
        "total_tasks": 2,
        "chunks_size": 1000,
        "fps": FPS,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "splits": {"train": f"0:{len(lengths) - 1}", "test": f"{len(lengths) - 1}:{len(lengths)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": features(H, W),
    }
    (root / "meta/info.json").write_text(json.dumps(info))
    return eps


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_lerobot_import_relative_to_state(tmp_path, version):
    eps = (write_v21 if version == "v2.1" else write_v30)(tmp_path / "ds")
    opts = ImportOptions(relative_to="observation.state", camera="top")
    import_dataset("lerobot", tmp_path / "ds", tmp_path / "out", opts, progress=False)
    store = EpisodeStore.open(tmp_path / "out", verify=True)
    m = store.meta
    assert m.fps == FPS and m.action_dim == 2 and len(store) == len(eps)
    assert m.noop_source == "explicit" and m.noop_action == [0.0, 0.0]
    assert m.info["actions"]["relative_to"] == "observation.state"
    for i, (frames, pos, target) in enumerate(eps):
        ep = store.episode(i)
        assert psnr(ep.frames, frames) > 35
        np.testing.assert_array_equal(ep.actions_raw, target[:-1])
        np.testing.assert_array_equal(ep.actions, target[:-1] - pos[:-1])
        np.testing.assert_array_equal(ep.state, pos)
    if version == "v3.0":
        assert store.episode_ids("test") == [3] and store.episode(1).instruction == "task 1"
    # the export keeps the robot type and the state names (careless import report I17)
    export_lerobot(tmp_path / "out", tmp_path / "lr", ExportOptions(vcodec="libx264"),
                   progress=False)  # fmt: skip
    info = json.loads((tmp_path / "lr" / "meta" / "info.json").read_text())
    assert info["robot_type"] == "2d pointer"
    assert info["features"]["observation.state"]["names"] == ["x", "y"]


def test_lerobot_bad_input(tmp_path):
    root = tmp_path / "ds"
    write_v30(root)
    info = json.loads((root / "meta/info.json").read_text())
    (root / "meta/info.json").write_text(json.dumps({**info, "codebase_version": "v1.6"}))
    with pytest.raises(ValueError, match=r"meta/info.json: field 'codebase_version' is 'v1.6'"):
        import_dataset("lerobot", root, tmp_path / "o1", progress=False)
    (root / "meta/info.json").write_text(json.dumps(info))
    t = pq.read_table(root / "data/chunk-000/file-001.parquet").drop_columns(["action"])
    pq.write_table(t, root / "data/chunk-000/file-001.parquet")
    with pytest.raises(
        ValueError, match=r"data/chunk-000/file-001.parquet \(episode 2\): missing column 'action'"
    ):
        import_dataset("lerobot", root, tmp_path / "o2", progress=False)
    write_v30(root)
    t = pq.read_table(root / "data/chunk-000/file-000.parquet")
    t = t.set_column(
        t.column_names.index("timestamp"),
        "timestamp",
        pa.array(t.column("timestamp").to_numpy() + np.float32(0.05)),
    )
    pq.write_table(t, root / "data/chunk-000/file-000.parquet")
    with pytest.raises(
        ValueError,
        match=r"file-000.mp4 \(episode 0\): no video frame within 0.001 s of timestamp "
        r"0.050000 \(field 'timestamp'",
    ):
        import_dataset("lerobot", root, tmp_path / "o3", progress=False)
    write_v30(root)
    v = root / "videos/observation.images.top/chunk-000/file-001.mp4"
    v.write_bytes(v.read_bytes()[:300])
    with pytest.raises(ValueError, match=r"file-001.mp4"):
        import_dataset("lerobot", root, tmp_path / "o4", progress=False)


def make_store(root, n=5, T=12, H=64, W=64, seed=0):
    rng = np.random.default_rng(seed)
    meta = DatasetMeta(
        fps=10.0,
        image_shape=(H, W, 3),
        action_dim=3,
        action_names=["a", "b", "c"],
        action_low=[-3.0] * 3,
        action_high=[3.0] * 3,
        noop_action=[0.0] * 3,
        noop_source="explicit",
    )
    data = []
    for i in range(n):
        frames = smooth_frames(rng, T + i, H, W)
        actions = rng.normal(size=(T + i - 1, 3)).astype(np.float32)
        state = rng.normal(size=(T + i, 2)).astype(np.float32)
        meta.episodes.append(
            write_episode(root, i, frames, actions, instruction=f"task {i % 2}", state=state)
        )
        data.append((frames, actions, state))
    meta.splits = make_splits(list(range(n)))
    write_meta(root, meta)
    return data


@pytest.mark.parametrize("vcodec", ["libsvtav1", "libx264"])
def test_export_then_import_round_trip(tmp_path, vcodec):
    data = make_store(tmp_path / "store")
    opts = ExportOptions(vcodec=vcodec, crf=10, video_file_mb=0.01)  # small files: several mp4s
    s = export_lerobot(tmp_path / "store", tmp_path / "lr", opts, progress=False)
    assert s["episodes"] == 5 and s["frames"] == sum(len(d[0]) for d in data)
    info = json.loads((tmp_path / "lr/meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert (
        info["features"]["observation.image"]["info"]["video.codec"]
        == {"libsvtav1": "av1", "libx264": "h264"}[vcodec]
    )
    n_files = len(list((tmp_path / "lr/videos/observation.image").glob("chunk-000/file-*.mp4")))
    assert n_files > 1 or vcodec == "libsvtav1"  # SVT-AV1's lookahead holds packets back
    tasks = pq.read_table(tmp_path / "lr/meta/tasks.parquet")
    assert tasks.column("task").to_pylist() == ["task 0", "task 1"]
    import_dataset("lerobot", tmp_path / "lr", tmp_path / "back", progress=False)
    back = EpisodeStore.open(tmp_path / "back")
    for i, (frames, actions, state) in enumerate(data):
        ep = back.episode(i)
        np.testing.assert_array_equal(ep.actions, actions)  # exactly
        np.testing.assert_array_equal(ep.state, state)
        assert psnr(ep.frames, frames) > 32  # up to the codec
        assert ep.instruction == f"task {i % 2}"
    # a_∅ keeps its value and provenance (not re-estimated from the decoded frames), and the
    # action bounds (which actions are normalised with) are the store's, not the observed range
    assert info["sampo"] == {"noop_action": [0.0] * 3, "noop_source": "explicit",
                             "action_low": [-3.0] * 3, "action_high": [3.0] * 3}  # fmt: skip
    assert back.meta.noop_action == [0.0] * 3 and back.meta.noop_source == "explicit"
    acts = np.concatenate([d[1] for d in data])
    assert back.meta.action_low == [float(min(-3.0, x)) for x in acts.min(0)]
    assert back.meta.action_high == [float(max(3.0, x)) for x in acts.max(0)]
    assert back.meta.action_high != [float(x) for x in acts.max(0)]  # not the observed range
    with pytest.raises(ValueError, match="already exists"):
        export_lerobot(tmp_path / "store", tmp_path / "lr", opts, progress=False)


def test_a_recorded_noop_of_the_wrong_size_names_the_field(tmp_path):
    make_store(tmp_path / "store", n=2)
    export_lerobot(tmp_path / "store", tmp_path / "lr", ExportOptions(vcodec="libx264"),
                   progress=False)  # fmt: skip
    info_path = tmp_path / "lr/meta/info.json"
    info = json.loads(info_path.read_text())
    info["sampo"]["noop_action"] = [0.0, 0.0]
    info_path.write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"info.json: field 'sampo.noop_action': needs 3"):
        import_dataset("lerobot", tmp_path / "lr", tmp_path / "back", progress=False)
    info["sampo"]["noop_action"] = [0.0] * 3
    info["sampo"]["action_high"] = [3.0, 3.0]
    info_path.write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"info.json: field 'sampo.action_low' / 'action_high'"):
        import_dataset("lerobot", tmp_path / "lr", tmp_path / "back", progress=False)
    # an empty directory is a fine --out; a folder inside the store is not
    (tmp_path / "empty").mkdir()
    export_lerobot(tmp_path / "store", tmp_path / "empty", ExportOptions(vcodec="libx264"),
                   progress=False)  # fmt: skip
    assert (tmp_path / "empty/meta/info.json").is_file()
    with pytest.raises(ValueError, match="lies inside the store"):
        export_lerobot(tmp_path / "store", tmp_path / "store/sub", progress=False)
    # an absent a_∅ stays absent (not estimated again from the decoded frames)
    info["sampo"] = {"noop_action": None, "noop_source": "absent"}
    info_path.write_text(json.dumps(info))
    import_dataset("lerobot", tmp_path / "lr", tmp_path / "b3", progress=False)
    assert EpisodeStore.open(tmp_path / "b3").meta.noop_source == "absent"
    # --noop still wins over what the source records
    info["sampo"] = {"noop_action": [9.0, 9.0, 9.0], "noop_source": "explicit"}
    info_path.write_text(json.dumps(info))
    opts = ImportOptions(noop=[0.5, 0.5, 0.5])
    import_dataset("lerobot", tmp_path / "lr", tmp_path / "b2", opts, progress=False)
    assert EpisodeStore.open(tmp_path / "b2").meta.noop_action == [0.5] * 3


def test_an_fps_that_contradicts_the_timestamps_is_named(tmp_path, recwarn):
    """info.json's fps against the rows' timestamp steps (careless import report I8): a rate
    more than 10 % apart warns once, naming the file and field; the store keeps every row and
    the recorded fps; --fps silences it."""
    root = tmp_path / "ds"
    eps = write_v21(root)
    info = json.loads((root / "meta/info.json").read_text())
    (root / "meta/info.json").write_text(json.dumps({**info, "fps": 2 * FPS}))
    said = r"meta/info.json: field 'fps' is 20, but the timestamps of .*episode_000000.parquet"
    with pytest.warns(UserWarning, match=said + r" \(episode 0\) step at 10 per second") as rec:
        import_dataset("lerobot", root, tmp_path / "o1", progress=False)
    assert sum("field 'fps'" in str(w.message) for w in rec) == 1
    store = EpisodeStore.open(tmp_path / "o1")
    assert store.meta.fps == 2 * FPS and len(store) == len(eps)
    assert [len(store.episode(i).frames) for i in range(len(eps))] == [len(e[0]) for e in eps]
    recwarn.clear()
    import_dataset("lerobot", root, tmp_path / "o2", ImportOptions(fps=FPS), progress=False)
    assert not [w for w in recwarn if "field 'fps'" in str(w.message)]
    (root / "meta/info.json").write_text(json.dumps(info))
    recwarn.clear()
    import_dataset("lerobot", root, tmp_path / "o3", progress=False)
    assert not [w for w in recwarn if "field 'fps'" in str(w.message)]
