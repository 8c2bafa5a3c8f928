"""RoboNet (Dasari et al. 2019): one hdf5 file per trajectory, as its ``hdf5_loader`` reads them.

Per file (``hdf5/<name>.hdf5``):

- ``env/state`` (T, sdim) float and ``policy/actions`` (T-1, adim) float;
- ``env.attrs['n_cams']`` cameras and ``env.attrs['cam_encoding']``: ``'mp4'`` keeps one
  video per camera as uint8 bytes in ``env/cam{k}_video/frames`` (attrs ``T``, ``shape``,
  ``image_format``), ``'jpg'`` one JPEG per frame in ``env/cam{k}_video/frame{t}`` (attrs
  ``shape``, ``image_format``, written with OpenCV so the JPEG holds the array as BGR);
  ``image_format`` says whether the stored array was RGB or BGR;
- ``metadata.attrs``: robot, primitives, bounds and other facts (kept as recorded).

Like the official loader, an episode has ``min(state_T, img_T, action_T + 1)`` frames. The action
dimension differs by robot (4 or 5): actions are zero-padded to the largest dimension (or to
``--action-dim``; larger ones truncated), RoboNet's own PAD_ZERO / CLEAVE, and the metadata says
how many episodes were padded or cut. Camera 0 by default (``--camera K``); the standard protocol
takes ``--resize 64`` (centre crop, then resize) and ``--test-list FILE``, the fixed list of test
file names, one per line.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from sampo.data.importers.base import EpisodeRef, Importer, SourceEpisode, SourceInfo
from sampo.data.importers.media import decode_image, decode_video


def _text(v) -> str:
    if isinstance(v, bytes | np.bytes_):
        return bytes(v).decode("utf-8", "replace")
    return str(v)


def _open(path: Path):
    import h5py

    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise ValueError(f"{path}: not a readable hdf5 file ({exc})") from None


def _dataset(f, key: str, path: Path):
    import h5py

    if key not in f or not isinstance(f[key], h5py.Dataset):
        raise ValueError(f"{path}: missing field {key!r}")
    return f[key]


def _numeric(f, key: str, path: Path):
    ds = _dataset(f, key, path)
    if ds.dtype.kind not in "fiu" or ds.ndim != 2:
        raise ValueError(
            f"{path}: field {key!r} is {ds.dtype} with shape {ds.shape}, expected a 2-d float array"
        )
    return ds


def _float_array(f, key: str, path: Path) -> np.ndarray:
    ds = _numeric(f, key, path)
    try:
        return np.asarray(ds[()], dtype=np.float32)
    except OSError as exc:
        raise ValueError(f"{path}: field {key!r} unreadable (truncated file?) ({exc})") from None


class RoboNetImporter(Importer):
    name = "robonet"

    def _files(self) -> list[Path]:
        if self.src.is_file():
            return [self.src]
        root = self.src / "hdf5" if (self.src / "hdf5").is_dir() else self.src
        files = sorted(root.glob("*.hdf5"))
        if not files:
            raise FileNotFoundError(f"{root}: no *.hdf5 files (expected RoboNet's layout)")
        return files[: self.opts.limit] if self.opts.limit else files

    def _test_names(self) -> set[str]:
        if not self.opts.test_list:
            return set()
        p = Path(self.opts.test_list)
        if not p.exists():
            raise FileNotFoundError(f"{p}: --test-list file not found")
        return {Path(line.strip()).name for line in p.read_text().splitlines() if line.strip()}

    def info(self) -> SourceInfo:
        adims: Counter = Counter()
        sdims: Counter = Counter()
        n_cams = None
        robots: Counter = Counter()
        for path in self._files():
            with _open(path) as f:
                a, s = (_numeric(f, k, path) for k in ("policy/actions", "env/state"))
                adims[a.shape[1]] += 1
                sdims[s.shape[1]] += 1
                if "metadata" in f and "robot" in f["metadata"].attrs:
                    robots[_text(f["metadata"].attrs["robot"])] += 1
                n = int(f["env"].attrs.get("n_cams", 0))
                n_cams = n if n_cams is None else min(n_cams, n)
        self._adim = self.opts.action_dim or max(adims)
        cams = [str(k) for k in range(n_cams or 0)]
        cam = self.pick_camera(cams, "0", str(self.src))
        self._sdim = max(sdims) if len(sdims) == 1 else None
        return SourceInfo(
            source="RoboNet hdf5",
            fps=10.0,
            action_dim=self._adim,
            action_names=[f"a{k}" for k in range(self._adim)],
            state_dims={"state": self._sdim} if len(sdims) == 1 else {},
            cameras=cams,
            camera=cam,
            info={
                "action_mapping": (
                    f"zero-padded (PAD_ZERO) or truncated (CLEAVE) to {self._adim} dimensions"
                ),
                "source_action_dims": {str(k): v for k, v in sorted(adims.items())},
                "source_state_dims": {str(k): v for k, v in sorted(sdims.items())},
                "robots": dict(sorted(robots.items())),
                "test_list": self.opts.test_list,
                "fps_note": "not stored in the source; 10 assumed",
            },
        )

    def refs(self) -> Iterator[EpisodeRef]:
        test = self._test_names()
        for path in self._files():
            yield EpisodeRef(
                key=path.name,
                where=str(path),
                split="test" if path.name in test else None,
                payload=path,
            )

    def _frames(self, f, path: Path, cam: int) -> list[np.ndarray]:
        env = f["env"]
        enc = _text(env.attrs.get("cam_encoding", ""))
        group = f"env/cam{cam}_video"
        if group not in f:
            raise ValueError(f"{path}: missing field {group!r}")
        if enc == "mp4":
            ds = _dataset(f, f"{group}/frames", path)
            fmt = _text(ds.attrs.get("image_format", "RGB"))
            frames = decode_video(
                np.asarray(ds[()], dtype=np.uint8).tobytes(),
                f"{path}: {group}/frames",
                self.min_side,
            )
            return [fr[..., ::-1] if fmt == "BGR" else fr for fr in frames]
        if enc == "jpg":
            names = sorted(
                (k for k in f[group] if re.fullmatch(r"frame\d+", k)), key=lambda k: int(k[5:])
            )
            out = []
            for t, k in enumerate(names):
                if k != f"frame{t}":
                    raise ValueError(f"{path}: missing field '{group}/frame{t}'")
                ds = f[f"{group}/{k}"]
                fmt = _text(ds.attrs.get("image_format", "BGR"))
                img = decode_image(
                    np.asarray(ds[()], dtype=np.uint8).tobytes(),
                    f"{path}: {group}/{k}",
                    self.min_side,
                )
                # OpenCV wrote the array as if BGR: the JPEG's RGB is the array reversed
                out.append(img if fmt == "BGR" else img[..., ::-1])
            return out
        raise ValueError(f"{path}: field 'env' attribute 'cam_encoding' is {enc!r}, not mp4 or jpg")

    def load(self, ref: EpisodeRef) -> SourceEpisode:
        path: Path = ref.payload
        with _open(path) as f:
            if "env" not in f:
                raise ValueError(f"{path}: missing field 'env'")
            state = _float_array(f, "env/state", path)
            actions = _float_array(f, "policy/actions", path)
            frames = self._frames(f, path, int(self.opts.camera or 0))
        T = min(len(state), len(frames), len(actions) + 1)
        if T < 2:
            raise ValueError(f"{path}: only {T} usable frame(s)")
        adim = actions.shape[1]
        if adim < self._adim:
            actions = np.concatenate(
                [actions, np.zeros((len(actions), self._adim - adim), np.float32)], 1
            )
        actions = actions[: T - 1, : self._adim]
        states = {"state": state[:T]} if state.shape[1] == self._sdim else {}
        return SourceEpisode(
            frames=np.stack([self.resize(np.ascontiguousarray(fr)) for fr in frames[:T]]),
            actions=actions,
            states=states,
            extras={"source_action_dim": np.array([adim], dtype=np.int16)},
        )
