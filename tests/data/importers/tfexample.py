"""``tf.train.Example`` messages built with the protobuf library itself (not with sampo's decoder),
from the field numbers of tensorflow/core/example/{example,feature}.proto, so the fixtures the
tests write are real Examples, serialized by protobuf's own encoder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from sampo.data.importers.tfrecord import frame_record

_F = descriptor_pb2.FieldDescriptorProto


def _build():
    fdp = descriptor_pb2.FileDescriptorProto(
        name="sampo_test/example.proto", package="tensorflow", syntax="proto3"
    )

    def msg(name, fields, oneof=None):
        m = fdp.message_type.add(name=name)
        if oneof:
            m.oneof_decl.add(name=oneof)
        for fname, num, ftype, label, tname in fields:
            f = m.field.add(name=fname, number=num, type=ftype, label=label)
            if tname:
                f.type_name = tname
            if oneof:
                f.oneof_index = 0
        return m

    rep, opt = _F.LABEL_REPEATED, _F.LABEL_OPTIONAL
    msg("BytesList", [("value", 1, _F.TYPE_BYTES, rep, None)])
    msg("FloatList", [("value", 1, _F.TYPE_FLOAT, rep, None)])
    msg("Int64List", [("value", 1, _F.TYPE_INT64, rep, None)])
    msg(
        "Feature",
        [
            ("bytes_list", 1, _F.TYPE_MESSAGE, opt, ".tensorflow.BytesList"),
            ("float_list", 2, _F.TYPE_MESSAGE, opt, ".tensorflow.FloatList"),
            ("int64_list", 3, _F.TYPE_MESSAGE, opt, ".tensorflow.Int64List"),
        ],
        oneof="kind",
    )
    feats = msg(
        "Features", [("feature", 1, _F.TYPE_MESSAGE, rep, ".tensorflow.Features.FeatureEntry")]
    )
    entry = feats.nested_type.add(name="FeatureEntry")
    entry.options.map_entry = True
    entry.field.add(name="key", number=1, type=_F.TYPE_STRING, label=opt)
    entry.field.add(
        name="value", number=2, type=_F.TYPE_MESSAGE, label=opt, type_name=".tensorflow.Feature"
    )
    msg("Example", [("features", 1, _F.TYPE_MESSAGE, opt, ".tensorflow.Features")])
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("tensorflow.Example"))


Example = _build()


def example(features: dict[str, object]) -> bytes:
    """Serialize {key: value}: bytes / list of bytes -> bytes_list, float arrays -> float_list,
    int / bool arrays -> int64_list."""
    ex = Example()
    for key, value in features.items():
        feat = ex.features.feature[key]
        if isinstance(value, bytes | str):
            value = [value]
        if isinstance(value, list) and value and isinstance(value[0], bytes | str):
            feat.bytes_list.value.extend(v.encode() if isinstance(v, str) else v for v in value)
            continue
        arr = np.asarray(value)
        if arr.dtype.kind == "f":
            feat.float_list.value.extend(arr.astype(np.float32).ravel().tolist())
        else:
            feat.int64_list.value.extend(arr.astype(np.int64).ravel().tolist())
    return ex.SerializeToString()


def write_tfrecord(path: Path, records: list[bytes]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"".join(frame_record(r) for r in records))
    return path
