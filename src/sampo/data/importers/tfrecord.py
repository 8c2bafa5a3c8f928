"""TFRecord files and ``tf.train.Example`` protos, read without TensorFlow.

A TFRecord file is a sequence of records, each framed as::

    uint64 length (little endian)
    uint32 masked crc32c of the 8 length bytes
    byte   data[length]
    uint32 masked crc32c of data

with ``masked(c) = ((c >> 15) | (c << 17)) + 0xa282ead8 (mod 2**32)``. The data of the datasets
read here (BAIR, TFDS/RLDS shards) is a serialized ``tf.train.Example``::

    Example   { Features features = 1; }
    Features  { map<string, Feature> feature = 1; }
    Feature   { oneof { BytesList bytes_list = 1; FloatList float_list = 2;
                        Int64List int64_list = 3; } }
    BytesList { repeated bytes value = 1; }  FloatList { repeated float value = 1 [packed]; }
    Int64List { repeated int64 value = 1 [packed]; }

(``tf.train.SequenceExample`` keeps the same ``Features`` message in its field 1, ``context``, so
BAIR's records read the same either way.) This module decodes exactly that protobuf wire format;
errors name the file, the record's byte offset and, for missing or mistyped features, the key.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import google_crc32c
import numpy as np

_MASK_DELTA = 0xA282EAD8


def masked_crc32c(data: bytes) -> int:
    crc = google_crc32c.value(data)
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & 0xFFFFFFFF


def frame_record(data: bytes) -> bytes:
    """One record in TFRecord framing (used to write fixtures and by writers)."""
    header = struct.pack("<Q", len(data))
    return (
        header
        + struct.pack("<I", masked_crc32c(header))
        + data
        + struct.pack("<I", masked_crc32c(data))
    )


def record_offsets(path: str | Path) -> list[int]:
    """Byte offsets of every record of a TFRecord file, found by reading only the 12-byte headers
    (lengths are checked against their CRC and against the file size)."""
    path = Path(path)
    size = path.stat().st_size
    offsets = []
    with open(path, "rb") as f:
        pos = 0
        while pos < size:
            header = f.read(12)
            length = _check_header(path, pos, header)
            end = pos + 12 + length + 4
            if end > size:
                raise ValueError(
                    f"{path}: truncated record at byte {pos} (field 'data': needs {length} bytes, "
                    f"file ends {size - pos - 12} bytes later)"
                )
            offsets.append(pos)
            pos = end
            f.seek(pos)
    return offsets


def _check_header(path: Path, pos: int, header: bytes) -> int:
    if len(header) < 12:
        raise ValueError(f"{path}: truncated record at byte {pos} (field 'length')")
    (length,) = struct.unpack("<Q", header[:8])
    (crc,) = struct.unpack("<I", header[8:12])
    if crc != masked_crc32c(header[:8]):
        raise ValueError(f"{path}: corrupt record at byte {pos} (field 'length': CRC mismatch)")
    return length


def read_record(path: str | Path, offset: int, verify: bool = True) -> bytes:
    """The data of the record at ``offset`` (its CRC checked when ``verify``)."""
    path = Path(path)
    with open(path, "rb") as f:
        f.seek(offset)
        length = _check_header(path, offset, f.read(12))
        data = f.read(length)
        footer = f.read(4)
    if len(data) < length or len(footer) < 4:
        raise ValueError(f"{path}: truncated record at byte {offset} (field 'data')")
    if verify and struct.unpack("<I", footer)[0] != masked_crc32c(data):
        raise ValueError(f"{path}: corrupt record at byte {offset} (field 'data': CRC mismatch)")
    return data


def iter_records(path: str | Path, verify: bool = True) -> Iterator[tuple[int, bytes]]:
    """(offset, data) of every record, streamed."""
    for off in record_offsets(path):
        yield off, read_record(path, off, verify)


# ------------------------------------------------------------------------- protobuf wire format


def _varint(buf: memoryview, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf):
            raise IndexError("varint runs past the end")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7


def _fields(buf: memoryview) -> Iterator[tuple[int, int, object]]:
    """(field number, wire type, value) of a message: ints for varints, memoryviews otherwise."""
    pos, n = 0, len(buf)
    while pos < n:
        key, pos = _varint(buf, pos)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(buf, pos)
        elif wire == 2:
            length, pos = _varint(buf, pos)
            if pos + length > n:
                raise IndexError("length-delimited field runs past the end")
            value = buf[pos : pos + length]
            pos += length
        elif wire == 5:
            value = buf[pos : pos + 4]
            pos += 4
        elif wire == 1:
            value = buf[pos : pos + 8]
            pos += 8
        else:
            raise ValueError(f"unsupported wire type {wire}")
        if pos > n:
            raise IndexError("field runs past the end")
        yield field, wire, value


@dataclass
class Feature:
    """One feature of an Example: ``kind`` is "bytes", "float" or "int64"."""

    kind: str
    raw: memoryview

    @property
    def bytes_list(self) -> list[bytes]:
        return [bytes(v) for f, w, v in _fields(self.raw) if f == 1 and w == 2]

    @property
    def float_list(self) -> np.ndarray:
        parts = []
        for f, w, v in _fields(self.raw):
            if f == 1 and w == 2 or f == 1 and w == 5:  # packed
                parts.append(np.frombuffer(v, dtype="<f4"))
        return np.concatenate(parts) if parts else np.zeros(0, np.float32)

    @property
    def int64_list(self) -> np.ndarray:
        out: list[int] = []
        for f, w, v in _fields(self.raw):
            if f == 1 and w == 2:  # packed varints
                pos = 0
                while pos < len(v):
                    x, pos = _varint(v, pos)
                    out.append(x)
            elif f == 1 and w == 0:
                out.append(v)
        arr = np.array(out, dtype=np.uint64)
        return arr.view(np.int64)  # two's complement: negative values come back negative


_KINDS = {1: "bytes", 2: "float", 3: "int64"}


def parse_example(data: bytes) -> dict[str, Feature]:
    """The feature map of a serialized ``tf.train.Example``; raises ValueError when malformed."""
    buf = memoryview(data)
    out: dict[str, Feature] = {}
    try:
        for f, w, features in _fields(buf):
            if f != 1 or w != 2:
                continue
            for f2, w2, entry in _fields(features):
                if f2 != 1 or w2 != 2:
                    continue
                key, value = None, None
                for f3, _w3, v in _fields(entry):
                    if f3 == 1:
                        key = bytes(v).decode("utf-8")
                    elif f3 == 2:
                        value = v
                if key is None:
                    raise ValueError("feature map entry without a key")
                kind, raw = "empty", memoryview(b"")
                if value is not None:
                    for f4, w4, v in _fields(value):
                        if f4 in _KINDS and w4 == 2:
                            kind, raw = _KINDS[f4], v
                out[key] = Feature(kind, raw)
    except (IndexError, UnicodeDecodeError) as exc:
        raise ValueError(f"not a tf.train.Example ({exc})") from None
    return out


class ExampleReader:
    """Typed access to the features of one record; every error names the file, record and key."""

    def __init__(self, path: Path, offset: int, data: bytes):
        self.where = f"{path} (record at byte {offset})"
        try:
            self.features = parse_example(data)
        except ValueError as exc:
            raise ValueError(f"{self.where}: {exc}") from None

    def _get(self, key: str, kind: str) -> Feature:
        feat = self.features.get(key)
        if feat is None:
            raise ValueError(f"{self.where}: missing feature {key!r}")
        if feat.kind not in (kind, "empty"):
            raise ValueError(
                f"{self.where}: feature {key!r} is a {feat.kind} list, expected {kind}"
            )
        return feat

    def has(self, key: str) -> bool:
        return key in self.features

    def bytes_list(self, key: str, count: int | None = None) -> list[bytes]:
        values = self._get(key, "bytes").bytes_list
        if count is not None and len(values) != count:
            raise ValueError(
                f"{self.where}: feature {key!r} has {len(values)} values, expected {count}"
            )
        return values

    def floats(self, key: str, shape: tuple[int, ...]) -> np.ndarray:
        values = self._get(key, "float").float_list
        return self._shaped(key, values, shape).astype(np.float32)

    def ints(self, key: str, shape: tuple[int, ...]) -> np.ndarray:
        return self._shaped(key, self._get(key, "int64").int64_list, shape)

    def _shaped(self, key: str, values: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
        known = int(np.prod([s for s in shape if s != -1]))
        free = -1 in shape
        want = values.size if free and known and values.size % known == 0 else known
        if values.size != want:
            raise ValueError(
                f"{self.where}: feature {key!r} has {values.size} values, expected {want} "
                f"(shape {tuple(shape)})"
            )
        return values.reshape(shape)
