"""Importers: datasets in other formats -> sampo's episode store (``sampo import FORMAT SRC``).

One module per format; :data:`FORMATS` is the registry (imported lazily, so h5py, pyarrow and
PyAV load only for the format used). See docs/importers.md for every format and flag.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from sampo.core.lock import locks_dir
from sampo.data.importers.base import Importer, ImportOptions, run_import

# format name -> (module, class, one-line description)
FORMATS: dict[str, tuple[str, str, str]] = {
    "bair": ("bair", "BairImporter", "BAIR robot pushing TFRecords (softmotion30_44k)"),
    "robonet": ("robonet", "RoboNetImporter", "RoboNet hdf5 files"),
    "1x": ("onex", "OneXImporter", "1X world model: raw video v2.0 (frames), v1.1/v2.0 tokens"),
    "rlds": ("rlds", "RldsImporter", "Open X-Embodiment / RLDS TFDS shards"),
    "lerobot": ("lerobot", "LeRobotImporter", "LeRobotDataset v2.1 or v3.0"),
    "video": ("video_folder", "VideoFolderImporter", "folders of PNG/JPEG frames or video files"),
}


# options only some formats read: option -> (its flag, the formats that take it)
FORMAT_ONLY: dict[str, tuple[str, tuple[str, ...]]] = {
    "max_length": ("--max-length", ("1x", "video")),
    "action_key": ("--action-key", ("rlds", "lerobot")),
    "action_dim": ("--action-dim", ("robonet",)),
    "test_list": ("--test-list", ("robonet",)),
    "tolerance": ("--tolerance", ("lerobot",)),
}


def check_options(fmt: str, opts: ImportOptions) -> None:
    """Refuse an option the format ``fmt`` would ignore (given, and not its default)."""
    defaults = ImportOptions()
    for key, (flag, formats) in FORMAT_ONLY.items():
        if getattr(opts, key) != getattr(defaults, key) and fmt not in formats:
            raise ValueError(
                f"{flag}: the {fmt} importer does not take it (only {', '.join(formats)})"
            )


def get_importer(fmt: str, src: str | Path, opts: ImportOptions) -> Importer:
    if fmt not in FORMATS:
        raise ValueError(f"unknown import format {fmt!r}; known: {', '.join(FORMATS)}")
    check_options(fmt, opts)
    module, cls, _ = FORMATS[fmt]
    return getattr(importlib.import_module(f"sampo.data.importers.{module}"), cls)(src, opts)


@locks_dir("out", "sampo import")
def import_dataset(
    fmt: str, src: str | Path, out: str | Path, opts: ImportOptions | None = None, progress=True
) -> dict[str, Any]:
    """Import ``src`` (format ``fmt``) into the episode store ``out``; returns the summary."""
    importer = get_importer(fmt, src, opts or ImportOptions())
    return importer.run(out, progress)


__all__ = ["FORMATS", "ImportOptions", "Importer", "get_importer", "import_dataset", "run_import"]
