"""BAIR robot pushing (``softmotion30_44k``), the TFRecord release of Ebert et al. 2017.

On disk: ``softmotion30_44k/{train,test}/traj_<a>_to_<b>.tfrecords``; each record is one video of
30 frames, a ``tf.train.Example`` whose features are, for frame ``i`` in 0..29:

- ``{i}/image_aux1/encoded`` and ``{i}/image_main/encoded``: one bytes value each, the raw
  64x64x3 uint8 RGB pixels (12288 bytes; not JPEG despite the name);
- ``{i}/action``: 4 floats, the command at frame i (it moves o_i to o_{i+1}; the last is unused);
- ``{i}/endeffector_pos``: 3 floats, the end-effector position.

The test split is ``test/traj_0_to_255.tfrecords`` (the 256 videos of the BAIR protocol). The
camera is ``image_aux1`` by default (the view the video-prediction benchmarks use), or
``--camera image_main``. SRC may be ``softmotion30_44k``, one split folder or one file.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from sampo.data.importers.base import EpisodeRef, Importer, SourceEpisode, SourceInfo
from sampo.data.importers.tfrecord import ExampleReader, read_record, record_offsets

FRAMES = 30
SHAPE = (64, 64, 3)
CAMERAS = ["image_aux1", "image_main"]


def _natural(path: Path) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


class BairImporter(Importer):
    name = "bair"

    def _files(self) -> list[tuple[Path, str | None]]:
        if self.src.is_file():
            split = self.src.parent.name if self.src.parent.name in ("train", "test") else None
            return [(self.src, split)]
        dirs = [d for d in (self.src / "train", self.src / "test") if d.is_dir()]
        if not dirs:
            dirs = [self.src]
        files = []
        for d in dirs:
            split = d.name if d.name in ("train", "test") else None
            files += [(f, split) for f in sorted(d.glob("*.tfrecords"), key=_natural)]
        if not files:
            raise FileNotFoundError(f"{self.src}: no *.tfrecords files (expected BAIR's layout)")
        return files

    def info(self) -> SourceInfo:
        cam = self.pick_camera(CAMERAS, "image_aux1", str(self.src))
        return SourceInfo(
            source="BAIR robot pushing (softmotion30_44k TFRecords)",
            fps=10.0,
            action_dim=4,
            action_names=["a0", "a1", "a2", "a3"],
            state_dims={"endeffector_pos": 3},
            cameras=CAMERAS,
            camera=cam,
            info={"frames_per_video": FRAMES, "fps_note": "not stored in the source; 10 assumed"},
        )

    def refs(self) -> Iterator[EpisodeRef]:
        for path, split in self._files():
            rel = f"{split}/{path.name}" if split else path.name
            for k, off in enumerate(record_offsets(path)):
                yield EpisodeRef(
                    key=f"{rel}#{k}",
                    where=f"{path} (record {k}, byte {off})",
                    split=split,
                    payload=(path, off),
                )

    def load(self, ref: EpisodeRef) -> SourceEpisode:
        path, off = ref.payload
        ex = ExampleReader(path, off, read_record(path, off))
        cam = self.opts.camera or "image_aux1"
        frames, actions, ee = [], [], []
        for i in range(FRAMES):
            key = f"{i}/{cam}/encoded"
            (raw,) = ex.bytes_list(key, count=1)
            if len(raw) != int(np.prod(SHAPE)):
                raise ValueError(
                    f"{ex.where}: feature {key!r} has {len(raw)} bytes, expected "
                    f"{int(np.prod(SHAPE))} (raw 64x64x3 uint8)"
                )
            frames.append(self.resize(np.frombuffer(raw, np.uint8).reshape(SHAPE)))
            actions.append(ex.floats(f"{i}/action", (4,)))
            ee.append(ex.floats(f"{i}/endeffector_pos", (3,)))
        return SourceEpisode(
            frames=np.stack(frames),
            actions=np.stack(actions),
            states={"endeffector_pos": np.stack(ee)},
        )
