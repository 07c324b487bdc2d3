"""The ROS 2 message types that the swarm is shown with, without ROS 2 installed: their
definitions (as ROS 2 Jazzy has them), their REP-2011 type hashes (``RIHS01_...``), their
``ros2msg`` schema text (what an MCAP bag carries) and a CDR encoder.

Pure: text, dictionaries and bytes; ``ros2.py`` puts the bytes on Zenoh or into a bag.

A message is a dictionary of its fields, nested messages as dictionaries and sequences
as lists; a field left out takes its default (zero, empty, or the definition's default
value: a ``geometry_msgs/msg/Quaternion`` left out is the identity, w = 1).

The CDR is XCDR1 little-endian with its 4-byte encapsulation header ``00 01 00 00``, what
rmw_zenoh and rosbag2 write: every primitive aligned to its size, counted from the end of
the header; a string is its length with the NUL, its bytes and the NUL; a sequence is its
length, then its elements; a fixed array is its elements alone.

References
----------
REP 2011, "Evolving Message Types" (type description and RIHS01);
``rosidl_generator_type_description`` (the hashed JSON);
``type_description_interfaces/msg/FieldType`` (the field type ids).
"""

from __future__ import annotations

import hashlib
import json
import struct
from dataclasses import dataclass
from functools import cache

__all__ = ["DEFINITIONS", "Field", "MessageType", "message_type", "rihs01", "schema_text",
           "dds_type_name", "encode", "CDR_HEADER"]

CDR_HEADER = b"\x00\x01\x00\x00"  # CDR_LE, no options

# The types the swarm is published with, and what they are built from (ROS 2 Jazzy's
# definitions; the hash covers the field names, types and order, not constants or
# comments, which are left out here except for Marker's type and action names).
DEFINITIONS = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec",
    "builtin_interfaces/msg/Duration": "int32 sec\nuint32 nanosec",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/msg/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a",
    "std_msgs/msg/MultiArrayDimension": "string label\nuint32 size\nuint32 stride",
    "std_msgs/msg/MultiArrayLayout": "MultiArrayDimension[] dim\nuint32 data_offset",
    "std_msgs/msg/Float64MultiArray": "MultiArrayLayout layout\nfloat64[] data",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/msg/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/msg/Pose": "Point position\nQuaternion orientation",
    "geometry_msgs/msg/PoseArray": "std_msgs/Header header\nPose[] poses",
    "geometry_msgs/msg/Transform": "Vector3 translation\nQuaternion rotation",
    "geometry_msgs/msg/TransformStamped":
        "std_msgs/Header header\nstring child_frame_id\nTransform transform",
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "sensor_msgs/msg/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "visualization_msgs/msg/UVCoordinate": "float32 u\nfloat32 v",
    "visualization_msgs/msg/MeshFile": "string filename\nuint8[] data",
    "visualization_msgs/msg/Marker": """\
int32 ARROW=0
int32 CUBE=1
int32 SPHERE=2
int32 CYLINDER=3
int32 LINE_STRIP=4
int32 LINE_LIST=5
int32 CUBE_LIST=6
int32 SPHERE_LIST=7
int32 POINTS=8
int32 TEXT_VIEW_FACING=9
int32 MESH_RESOURCE=10
int32 TRIANGLE_LIST=11
int32 ARROW_STRIP=12
int32 ADD=0
int32 MODIFY=0
int32 DELETE=2
int32 DELETEALL=3
std_msgs/Header header
string ns
int32 id
int32 type
int32 action
geometry_msgs/Pose pose
geometry_msgs/Vector3 scale
std_msgs/ColorRGBA color
builtin_interfaces/Duration lifetime
bool frame_locked
geometry_msgs/Point[] points
std_msgs/ColorRGBA[] colors
string texture_resource
sensor_msgs/CompressedImage texture
UVCoordinate[] uv_coordinates
string text
string mesh_resource
MeshFile mesh_file
bool mesh_use_embedded_materials""",
    "visualization_msgs/msg/MarkerArray": "Marker[] markers",
}

# type_description_interfaces/msg/FieldType: the id of each primitive, and the offsets
# that make an id a fixed array's, a bounded sequence's or a sequence's.
TYPE_IDS = {"nested": 1, "int8": 2, "uint8": 3, "int16": 4, "uint16": 5, "int32": 6,
            "uint32": 7, "int64": 8, "uint64": 9, "float32": 10, "float64": 11, "bool": 15,
            "byte": 16, "string": 17, "bounded_string": 21}
ARRAY, BOUNDED_SEQUENCE, SEQUENCE = 48, 96, 144
_PRIMITIVES = {"int8": "b", "uint8": "B", "int16": "h", "uint16": "H", "int32": "i",
               "uint32": "I", "int64": "q", "uint64": "Q", "float32": "f", "float64": "d",
               "bool": "?", "byte": "B"}
_STRUCTS = {name: struct.Struct("<" + code) for name, code in _PRIMITIVES.items()}
_COUNT = struct.Struct("<I")


@dataclass(frozen=True)
class Field:
    """One field of a message definition.

    ``base``: a primitive name, ``"string"``, or a nested type's full name
    (``pkg/msg/Name``); ``array``: ``None``, ``("fixed", N)``, ``("bounded", N)`` or
    ``("sequence", 0)``; ``string_capacity``: N of a ``string<=N``.
    """

    name: str
    base: str
    array: tuple[str, int] | None = None
    string_capacity: int = 0
    default: object = None
    nested: bool = False  # a message type, not a primitive or a string

    def type_id(self) -> int:
        base = ("nested" if self.nested else
                "bounded_string" if self.base == "string" and self.string_capacity else self.base)
        offset = {None: 0, "fixed": ARRAY, "bounded": BOUNDED_SEQUENCE,
                  "sequence": SEQUENCE}[None if self.array is None else self.array[0]]
        return TYPE_IDS[base] + offset

    def text(self) -> str:
        """The field as a line of a ``.msg`` file, with the package-qualified type."""
        base = _short(self.base) if self.nested else (
            f"string<={self.string_capacity}" if self.string_capacity else self.base)
        suffix = "" if self.array is None else {
            "fixed": f"[{self.array[1]}]", "bounded": f"[<={self.array[1]}]",
            "sequence": "[]"}[self.array[0]]
        default = "" if self.default is None else f" {self.default}"
        return f"{base}{suffix} {self.name}{default}"


@dataclass(frozen=True)
class MessageType:
    """A parsed definition: its full name, its constants (as lines) and its fields."""

    name: str
    constants: tuple[str, ...]
    fields: tuple[Field, ...]


def _short(full: str) -> str:
    """``pkg/msg/Name`` as a ``.msg`` file names it: ``pkg/Name``."""
    package, _, name = full.split("/")
    return f"{package}/{name}"


def _full(type_text: str, package: str) -> str:
    """A type as written in a ``.msg`` file (``Name``, ``pkg/Name``), by its full name."""
    if "/" not in type_text:
        return f"{package}/msg/{type_text}"
    parts = type_text.split("/")
    return f"{parts[0]}/msg/{parts[-1]}"


def _parse_field(line: str, package: str) -> Field:
    type_text, name, *rest = line.split(None, 2)
    array = None
    if "[" in type_text:
        type_text, _, bound = type_text.partition("[")
        bound = bound.rstrip("]")
        array = (("sequence", 0) if not bound else
                 ("bounded", int(bound[2:])) if bound.startswith("<=") else ("fixed", int(bound)))
    capacity = 0
    if type_text.startswith("string<="):
        type_text, capacity = "string", int(type_text[len("string<="):])
    base = type_text if type_text in _PRIMITIVES or type_text == "string" \
        else _full(type_text, package)
    default = None
    if rest:
        default = float(rest[0]) if base in ("float32", "float64") else int(rest[0])
    return Field(name, base, array, capacity, default,
                 nested=base not in _PRIMITIVES and base != "string")


@cache
def message_type(name: str) -> MessageType:
    """The parsed definition of ``name`` (``pkg/msg/Name``, a key of ``DEFINITIONS``)."""
    if name not in DEFINITIONS:
        raise KeyError(f"no definition of {name!r} here (known: {', '.join(DEFINITIONS)})")
    package = name.split("/")[0]
    constants, fields = [], []
    for raw in DEFINITIONS[name].splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if "=" in line.split(None, 1)[1]:
            constants.append(line)
        else:
            fields.append(_parse_field(line, package))
    return MessageType(name, tuple(constants), tuple(fields))


def dependencies(name: str) -> list[str]:
    """Every type that ``name`` is built from, transitively, each once, in the order a
    depth-first walk of its fields meets them."""
    seen: list[str] = []

    def walk(t: str) -> None:
        for f in message_type(t).fields:
            if f.nested and f.base not in seen:
                seen.append(f.base)
                walk(f.base)
    walk(name)
    return seen


def _description(name: str) -> dict:
    return {"type_name": name, "fields": [
        {"name": f.name, "type": {"type_id": f.type_id(),
                                  "capacity": f.array[1] if f.array else 0,
                                  "string_capacity": f.string_capacity,
                                  "nested_type_name": f.base if f.nested else ""}}
        for f in message_type(name).fields]}


@cache
def rihs01(name: str) -> str:
    """The REP-2011 type hash of ``name``: ``RIHS01_`` and the SHA-256 of its type
    description and those of every type it refers to (sorted by name), as JSON with
    ``", "`` and ``": "`` separators and no default values.

    >>> rihs01("std_msgs/msg/Header")
    'RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01'
    """
    description = {"type_description": _description(name),
                   "referenced_type_descriptions": [_description(t)
                                                    for t in sorted(dependencies(name))]}
    text = json.dumps(description, ensure_ascii=True, allow_nan=False, separators=(", ", ": "))
    return "RIHS01_" + hashlib.sha256(text.encode("utf-8")).hexdigest()


def _definition_text(name: str) -> str:
    t = message_type(name)
    return "\n".join([*t.constants, *(f.text() for f in t.fields)]) + "\n"


@cache
def schema_text(name: str) -> str:
    """The ``ros2msg`` schema of ``name`` as rosbag2 writes it into an MCAP bag: its
    definition, then each type it is built from under a ``MSG: pkg/Name`` line."""
    parts = [_definition_text(name)]
    for t in dependencies(name):
        parts.append("=" * 80 + f"\nMSG: {_short(t)}\n" + _definition_text(t))
    return "".join(parts)


def dds_type_name(name: str) -> str:
    """The type as rmw_zenoh names it in key expressions: ``pkg::msg::dds_::Name_``.

    >>> dds_type_name("geometry_msgs/msg/PoseArray")
    'geometry_msgs::msg::dds_::PoseArray_'
    """
    package, kind, short = name.split("/")
    return f"{package}::{kind}::dds_::{short}_"


# --- CDR ------------------------------------------------------------------------------

def _pad(out: bytearray, size: int) -> None:
    # The alignment counts from the end of the encapsulation header (4 bytes, aligned).
    out.extend(b"\0" * (-(len(out) - 4) % size))


def _put_string(out: bytearray, value: str) -> None:
    data = value.encode("utf-8")
    _pad(out, 4)
    out += _COUNT.pack(len(data) + 1)
    out += data
    out += b"\0"


def _put_primitives(out: bytearray, base: str, values) -> None:
    if not values:
        return
    code = _PRIMITIVES[base]
    _pad(out, struct.calcsize(code))
    out += struct.pack(f"<{len(values)}{code}", *values)


def _default(f: Field):
    if f.array is not None and f.array[0] != "fixed":
        return []
    if f.nested:
        return {}
    one = "" if f.base == "string" else (f.default if f.default is not None else 0)
    return [one] * f.array[1] if f.array is not None else one


@cache
def _flat(name: str) -> tuple[struct.Struct, tuple[Field, ...]] | None:
    """The layout of a type made of scalars of one size only, nested or not (a Point, a
    Pose, a ColorRGBA, a Time): packed at once after one alignment, as CDR lays it out.
    None for any other type."""
    leaves: list[Field] = []

    def walk(t: str) -> bool:
        for f in message_type(t).fields:
            if f.array is not None or f.base == "string":
                return False
            if f.nested:
                if not walk(f.base):
                    return False
            else:
                leaves.append(f)
        return True
    if not walk(name) or not leaves or len({_STRUCTS[f.base].size for f in leaves}) != 1:
        return None
    return struct.Struct("<" + "".join(_PRIMITIVES[f.base] for f in leaves)), tuple(leaves)


def _flat_values(name: str, message: dict, values: list) -> None:
    for f in message_type(name).fields:
        value = message.get(f.name)
        if f.nested:
            _flat_values(f.base, value or {}, values)
        else:
            values.append(_default(f) if value is None else value)


@cache
def _default_bytes(name: str, phase: int) -> bytes:
    """The CDR of ``name`` left out (every field its default), starting ``phase`` bytes
    past an 8-byte boundary (what its alignment depends on)."""
    out = bytearray(CDR_HEADER + b"\0" * phase)
    _put_fields(out, name, {})
    return bytes(out[4 + phase:])


def _put(out: bytearray, name: str, message: dict) -> None:
    if not message:
        out += _default_bytes(name, (len(out) - 4) % 8)
        return
    flat = _flat(name)
    if flat is not None:
        layout, leaves = flat
        values: list = []
        _flat_values(name, message, values)
        _pad(out, layout.size // len(leaves))
        try:
            out += layout.pack(*values)
        except struct.error as exc:
            raise ValueError(f"{name}: {message!r} does not fit its fields ({exc})") from None
        return
    _put_fields(out, name, message)


def _put_flat_sequence(out: bytearray, name: str, flat, items) -> None:
    """A sequence of one flat type (``_flat``): its elements, packed at once."""
    layout, leaves = flat
    values: list = []
    for item in items:
        _flat_values(name, item, values)
    _pad(out, layout.size // len(leaves))
    try:
        out += struct.pack("<" + layout.format[1:] * len(items), *values)
    except struct.error as exc:
        raise ValueError(f"a sequence of {name}: {exc}") from None


def _put_fields(out: bytearray, name: str, message: dict) -> None:
    for f in message_type(name).fields:
        try:
            _put_field(out, name, f, message.get(f.name))
        except struct.error as exc:
            raise ValueError(f"{name}.{f.name}: {message.get(f.name)!r} is not "
                             f"{f.text().split()[0]} ({exc})") from None


def _put_field(out: bytearray, name: str, f: Field, value) -> None:
    if value is None:
        value = _default(f)
    if f.array is None:
        if f.nested:
            _put(out, f.base, value)
        elif f.base == "string":
            _put_string(out, value)
        else:
            s = _STRUCTS[f.base]
            _pad(out, s.size)
            out += s.pack(value)
        return
    kind, bound = f.array
    if kind == "fixed" and len(value) != bound:
        raise ValueError(f"{name}.{f.name}: {len(value)} elements, the array holds {bound}")
    if kind == "bounded" and len(value) > bound:
        raise ValueError(f"{name}.{f.name}: {len(value)} elements, at most {bound}")
    if kind != "fixed":
        _pad(out, 4)
        out += _COUNT.pack(len(value))
    if f.nested and value and (flat := _flat(f.base)) is not None:
        _put_flat_sequence(out, f.base, flat, value)
    elif f.nested:
        for item in value:
            _put(out, f.base, item)
    elif f.base == "string":
        for item in value:
            _put_string(out, item)
    else:
        _put_primitives(out, f.base, list(value))


def encode(name: str, message: dict) -> bytes:
    """``message`` (a dictionary of ``name``'s fields) as CDR, with its header.

    >>> encode("builtin_interfaces/msg/Time", {"sec": 1, "nanosec": 2}).hex()
    '000100000100000002000000'
    """
    out = bytearray(CDR_HEADER)
    _put(out, name, message)
    return bytes(out)
