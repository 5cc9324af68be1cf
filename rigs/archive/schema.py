"""The protobuf messages of a washlab MCAP archive, and their hand-written codecs.

Three messages, declared once as a real protobuf FileDescriptorSet (embedded in every
archive, so Foxglove and any protobuf tool decode the file without washlab):

    syntax = "proto3";
    package washlab;
    message SampleBlock { double start_time = 1; double sample_rate = 2;
                          string unit = 3; repeated double values = 4; }
    message Preview     { double start_time = 1; double duration = 2;
                          double min = 3; double mean = 4; double max = 5; }
    message Speed       { double time = 1; double rad_per_s = 2; double rpm = 3; }

`start_time` and `time` are seconds on the recording's time base (the MCAP log time adds
the recording's time origin). The codecs are written by hand because generated protobuf
classes copy a 1024-sample block element by element: the payload of a SampleBlock is the
raw little-endian float64 bytes, so encoding is a concatenation and decoding a
`np.frombuffer`. The byte layout is the standard protobuf wire format (packed repeated
double), which the tests check against the protobuf runtime.
"""
from __future__ import annotations

import struct

import numpy as np
from google.protobuf import descriptor_pb2

PACKAGE = "washlab"
SAMPLE_BLOCK = f"{PACKAGE}.SampleBlock"
PREVIEW = f"{PACKAGE}.Preview"
SPEED = f"{PACKAGE}.Speed"

_DOUBLE = descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE
_STRING = descriptor_pb2.FieldDescriptorProto.TYPE_STRING
_OPTIONAL = descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL
_REPEATED = descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED

_MESSAGES: dict[str, list[tuple[str, int, int, int]]] = {
    "SampleBlock": [("start_time", 1, _DOUBLE, _OPTIONAL), ("sample_rate", 2, _DOUBLE, _OPTIONAL),
                    ("unit", 3, _STRING, _OPTIONAL), ("values", 4, _DOUBLE, _REPEATED)],
    "Preview": [("start_time", 1, _DOUBLE, _OPTIONAL), ("duration", 2, _DOUBLE, _OPTIONAL),
                ("min", 3, _DOUBLE, _OPTIONAL), ("mean", 4, _DOUBLE, _OPTIONAL),
                ("max", 5, _DOUBLE, _OPTIONAL)],
    "Speed": [("time", 1, _DOUBLE, _OPTIONAL), ("rad_per_s", 2, _DOUBLE, _OPTIONAL),
              ("rpm", 3, _DOUBLE, _OPTIONAL)],
}


def file_descriptor_set() -> bytes:
    """The serialized FileDescriptorSet declaring the washlab messages (MCAP schema data)."""
    proto = descriptor_pb2.FileDescriptorProto(name="washlab/archive.proto", package=PACKAGE,
                                               syntax="proto3")
    for name, fields in _MESSAGES.items():
        message = proto.message_type.add(name=name)
        for field_name, number, kind, label in fields:
            message.field.add(name=field_name, number=number, type=kind, label=label,
                              json_name=field_name)
    return descriptor_pb2.FileDescriptorSet(file=[proto]).SerializeToString()


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def block_fields(unit: bytes, n_values: int) -> list[tuple]:
    """Packed numpy fields laying out one SampleBlock of n values, for vectorised encoding.

    Rows of this layout are byte for byte what `encode_block` produces; fill the tag
    fields with `block_tags(unit, n_values)` and start_time, sample_rate and values.
    """
    if len(unit) > 127:
        raise ValueError("unit strings are limited to 127 bytes")
    fields = [("t1", "u1"), ("start_time", "<f8"), ("t2", "u1"), ("sample_rate", "<f8"),
              ("t3", "u1"), ("unit_len", "u1")]
    if unit:
        fields.append(("unit", f"S{len(unit)}"))
    return fields + [("t4", "u1"), ("values_len", "u1", (len(_varint(8 * n_values)),)),
                     ("values", "<f8", (n_values,))]


def block_head_fields(unit: bytes, n_values: int) -> list[tuple]:
    """`block_fields` without the values: everything of a SampleBlock before its samples."""
    fields = block_fields(unit, n_values)
    assert fields[-1][0] == "values"
    return fields[:-1]


def fill_block_tags(table: np.ndarray, unit: bytes, n_values: int) -> None:
    table["t1"], table["t2"], table["t3"], table["t4"] = 0x09, 0x11, 0x1A, 0x22
    table["unit_len"] = len(unit)
    if unit:
        table["unit"] = unit
    table["values_len"] = np.frombuffer(_varint(8 * n_values), dtype="u1")


def fixed_fields(names: list[str]) -> list[tuple]:
    """Packed numpy fields of a message whose fields 1..n are doubles (Preview, Speed)."""
    out = []
    for i, name in enumerate(names):
        out += [(f"tag_{name}", "u1"), (name, "<f8")]
    return out


def fill_fixed_tags(table: np.ndarray, names: list[str]) -> None:
    for i, name in enumerate(names):
        table[f"tag_{name}"] = ((i + 1) << 3) | 1


def encode_block_header(start_time: float, sample_rate: float, unit: bytes, n_values: int) -> bytes:
    """Everything of a SampleBlock before its values' bytes."""
    return b"".join((b"\x09", struct.pack("<d", start_time), b"\x11", struct.pack("<d", sample_rate),
                     b"\x1a", _varint(len(unit)), unit, b"\x22", _varint(8 * n_values)))


def encode_block(start_time: float, sample_rate: float, unit: str, values: np.ndarray) -> bytes:
    """One SampleBlock message (values as float64)."""
    data = np.ascontiguousarray(values, dtype="<f8")
    return encode_block_header(start_time, sample_rate, unit.encode(), data.size) + data.tobytes()


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(data) or shift > 63:
            raise ValueError("truncated varint")
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7


def decode_block(data: bytes) -> tuple[float, float, str, np.ndarray]:
    """(start_time, sample_rate, unit, values) of one SampleBlock; ValueError if malformed.

    Accepts any valid wire form (fields in any order, packed or unpacked values), so
    blocks written by other protobuf encoders decode too.
    """
    start = rate = 0.0
    unit = ""
    parts: list[np.ndarray] = []
    singles: list[float] = []
    pos, end = 0, len(data)
    while pos < end:
        key, pos = _read_varint(data, pos)
        field, wire = key >> 3, key & 7
        if wire == 1:
            if pos + 8 > end:
                raise ValueError("truncated double field")
            value = struct.unpack_from("<d", data, pos)[0]
            pos += 8
            if field == 1:
                start = value
            elif field == 2:
                rate = value
            elif field == 4:
                singles.append(value)
        elif wire == 2:
            length, pos = _read_varint(data, pos)
            if pos + length > end:
                raise ValueError("truncated length-delimited field")
            if field == 3:
                unit = bytes(data[pos:pos + length]).decode()
            elif field == 4:
                if length % 8:
                    raise ValueError("packed doubles not a multiple of 8 bytes")
                if singles:
                    parts.append(np.array(singles))
                    singles = []
                parts.append(np.frombuffer(data, dtype="<f8", count=length // 8, offset=pos))
            pos += length
        elif wire == 0:
            _, pos = _read_varint(data, pos)
        elif wire == 5:
            pos += 4
        else:
            raise ValueError(f"unsupported wire type {wire}")
    if singles:
        parts.append(np.array(singles))
    values = parts[0] if len(parts) == 1 else (np.concatenate(parts) if parts else np.empty(0))
    return start, rate, unit, values


def _fixed_doubles(n_fields: int) -> np.dtype:
    """A packed record of n (tag byte, double) pairs: fields 1..n of wire type 1."""
    fields = []
    for i in range(n_fields):
        fields += [(f"t{i}", "u1"), (f"v{i}", "<f8")]
    return np.dtype(fields)


def encode_fixed_records(columns: list[np.ndarray]) -> list[bytes]:
    """Messages whose fields 1..n are all doubles (Preview, Speed), one per row, vectorised."""
    dtype = _fixed_doubles(len(columns))
    n = len(columns[0])
    table = np.empty(n, dtype=dtype)
    for i, column in enumerate(columns):
        table[f"t{i}"] = ((i + 1) << 3) | 1
        table[f"v{i}"] = column
    raw = table.tobytes()
    size = dtype.itemsize
    return [raw[k:k + size] for k in range(0, n * size, size)]


def decode_fixed_records(payloads: list[bytes], n_fields: int) -> np.ndarray:
    """Rows of doubles (fields 1..n) from Preview/Speed messages, as an (n_rows, n) array."""
    out = np.zeros((len(payloads), n_fields))
    for row, data in enumerate(payloads):
        pos = 0
        while pos < len(data):
            key, pos = _read_varint(data, pos)
            field, wire = key >> 3, key & 7
            if wire != 1 or pos + 8 > len(data):
                raise ValueError("malformed fixed-double message")
            if 1 <= field <= n_fields:
                out[row, field - 1] = struct.unpack_from("<d", data, pos)[0]
            pos += 8
    return out
