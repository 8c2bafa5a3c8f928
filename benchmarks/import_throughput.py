"""Benchmark: import throughput (frames/s) of every ``sampo import`` format, and of the export.

    OMP_NUM_THREADS=1 PYTHONPATH=src:. .venv/bin/python benchmarks/import_throughput.py

Each format gets a generated fixture of a few thousand frames in its exact on-disk layout (the
writers of tests/data/importers), at the source's real frame size where affordable; the import is
timed end to end (decode, resize, write, finalize with a_∅ estimation) as ``sampo import`` runs
it. Writes benchmarks/results/import_throughput.json.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import tests.data.importers.test_rlds as rlds_fx
from PIL import Image
from tests.data.importers.test_bair import bair_video
from tests.data.importers.test_lerobot import write_v30
from tests.data.importers.test_robonet import smooth_frames, write_robonet
from tests.data.importers.test_video_onex import write_1x_raw
from tests.data.importers.tfexample import example, write_tfrecord

from sampo.core.io import atomic_write_json
from sampo.data.export_lerobot import ExportOptions, export_lerobot
from sampo.data.importers import ImportOptions, import_dataset
from sampo.data.meta import DatasetMeta
from sampo.data.store import write_episode, write_meta


def fixture_bair(root: Path, rng, n: int) -> tuple[Path, ImportOptions, str]:
    per_file = 50
    for f0 in range(0, n, per_file):
        recs = [example(bair_video(rng)[0]) for _ in range(min(per_file, n - f0))]
        write_tfrecord(
            root / "softmotion30_44k/train" / f"traj_{f0}_to_{f0 + per_file - 1}.tfrecords", recs
        )
    return root / "softmotion30_44k", ImportOptions(), f"{n} videos x 30 frames, 64x64 raw RGB"


def fixture_robonet(root: Path, rng, n: int, enc: str) -> tuple[Path, ImportOptions, str]:
    for k in range(n):
        write_robonet(
            root / "hdf5" / f"traj{k}.hdf5",
            enc,
            4 + k % 2,
            "sawyer",
            rng,
            T=30,
            n_cams=1,
            h=240,
            w=320,
        )
    return root, ImportOptions(resize=64), f"{n} files x 30 frames, 240x320 {enc}, --resize 64"


def fixture_rlds(root: Path, rng, n: int) -> tuple[Path, ImportOptions, str]:
    rlds_fx.H, rlds_fx.W = 256, 256
    per = max(1, n // 4)
    rlds_fx.write_rlds(root / "ds", shards=[("train", [100] * per)] * 3 + [("test", [100] * per)])
    return (
        root / "ds",
        ImportOptions(resize=64),
        f"{4 * per} episodes x 100 steps, 256x256 JPEG (+ PNG wrist view), --resize 64",
    )


def fixture_lerobot_h264(root: Path, rng, n: int) -> tuple[Path, ImportOptions, str]:
    write_v30(root / "lr", lengths=[100] * n, per_file=10, H=96, W=96, seed=1)
    return (
        root / "lr",
        ImportOptions(relative_to="observation.state"),
        f"v3.0, {n} episodes x 100 frames, 96x96 h264, 10 episodes per file",
    )


def fixture_store(root: Path, rng, n: int, T: int = 100, size: int = 96) -> Path:
    meta = DatasetMeta(
        fps=10.0,
        image_shape=(size, size, 3),
        action_dim=2,
        action_names=["x", "y"],
        action_low=[-1.0, -1.0],
        action_high=[1.0, 1.0],
    )
    for i in range(n):
        frames = smooth_frames(rng, T, size, size)
        meta.episodes.append(
            write_episode(root, i, frames, rng.normal(size=(T - 1, 2)), instruction="push")
        )
    meta.splits = {"train": list(range(n)), "val": [], "test": []}
    write_meta(root, meta)
    return root


def fixture_cityscapes(root: Path, rng, n: int) -> tuple[Path, ImportOptions, str]:
    for s in range(n):
        split, city = ("train", "aachen") if s % 4 else ("val", "bremen")
        for t, img in enumerate(smooth_frames(rng, 30, 256, 512)):
            p = root / "seq" / split / city / f"{city}_{s:06d}_{t:06d}_leftImg8bit.png"
            p.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(img).save(p, compress_level=1)
    return (
        root / "seq",
        ImportOptions(resize=128, test_split="val"),
        f"{n} sequences x 30 PNG frames, 256x512, --resize 128",
    )


def fixture_1x(root: Path, rng, n: int) -> tuple[Path, ImportOptions, str]:
    write_1x_raw(root / "1x", rng, segs=tuple((k, n // 8) for k in range(4)), shards=2, H=256)
    return (
        root / "1x",
        ImportOptions(resize=128),
        f"raw v2.0, 2 shards x {n // 2} frames, 256x256 h264, --resize 128",
    )


def record(results: dict, name: str, desc: str, frames: int, t0: float, c0: float) -> None:
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    results[name] = {
        "fixture": desc,
        "frames": frames,
        "seconds": round(wall, 2),
        "cpu_seconds": round(cpu, 2),
        "frames_per_s": round(frames / wall),
        "frames_per_cpu_s": round(frames / cpu),
    }
    print(
        f"{name:24s} {frames:6d} frames {wall:7.2f} s {frames / wall:7.0f} frames/s "
        f"{frames / cpu:7.0f} frames/cpu-s   ({desc})",
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=1.0, help="fixture size factor")
    ap.add_argument(
        "--out", default=str(Path(__file__).parent / "results" / "import_throughput.json")
    )
    args = ap.parse_args()
    s = args.scale
    rng = np.random.default_rng(0)
    cases = {
        "bair": lambda r: fixture_bair(r, rng, int(100 * s)),
        "robonet (jpg)": lambda r: fixture_robonet(r, rng, int(100 * s), "jpg"),
        "robonet (mp4)": lambda r: fixture_robonet(r, rng, int(100 * s), "mp4"),
        "rlds": lambda r: fixture_rlds(r, rng, int(32 * s)),
        "lerobot (v3.0, h264)": lambda r: fixture_lerobot_h264(r, rng, int(30 * s)),
        "video (cityscapes png)": lambda r: fixture_cityscapes(r, rng, int(100 * s)),
        "1x (raw video)": lambda r: fixture_1x(r, rng, int(3000 * s)),
    }
    fmt = {
        "bair": "bair",
        "robonet (jpg)": "robonet",
        "robonet (mp4)": "robonet",
        "rlds": "rlds",
        "lerobot (v3.0, h264)": "lerobot",
        "video (cityscapes png)": "video",
        "1x (raw video)": "1x",
    }
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, make in cases.items():
            root = Path(tmp) / name.split()[0] / str(len(results))
            src, opts, desc = make(root)
            t0, c0 = time.perf_counter(), time.process_time()
            summary = import_dataset(fmt[name], src, root / "out", opts, progress=False)
            record(results, name, desc, summary["frames"], t0, c0)
        # export to LeRobot v3.0 (AV1) and re-import: LeRobot's default codec end to end
        store = fixture_store(Path(tmp) / "store", rng, int(30 * s))
        t0, c0 = time.perf_counter(), time.process_time()
        ex = export_lerobot(store, Path(tmp) / "lr_av1", ExportOptions(), progress=False)
        record(
            results,
            "export lerobot (AV1)",
            f"{ex['episodes']} episodes x 100 frames, 96x96",
            ex["frames"],
            t0,
            c0,
        )
        t0, c0 = time.perf_counter(), time.process_time()
        summary = import_dataset(
            "lerobot", Path(tmp) / "lr_av1", Path(tmp) / "back", progress=False
        )
        record(
            results,
            "lerobot (v3.0, AV1)",
            "the export above (libsvtav1 crf 30)",
            summary["frames"],
            t0,
            c0,
        )
    atomic_write_json(
        Path(args.out),
        {
            "machine": {
                "platform": platform.platform(),
                "cpus": os.cpu_count(),
                "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
                "load_average_at_end": os.getloadavg(),
            },
            "command": "OMP_NUM_THREADS=1 PYTHONPATH=src:. python benchmarks/import_throughput.py",
            "results": results,
        },
    )


if __name__ == "__main__":
    main()
