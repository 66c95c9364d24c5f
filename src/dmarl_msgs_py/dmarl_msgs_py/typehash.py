"""REP-2016 type hashes (RIHS01) computed from our IDL classes' own fields.

sha256 over the JSON of {type_description, referenced_type_descriptions (sorted by name)} with the field
type ids of type_description_interfaces/FieldType, as ROS 2 Jazzy's rosidl computes them.
"""

import hashlib
import json
import typing
from functools import cache

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, bounded_str, sequence

_SCALAR_IDS = {
    "int8": 2, "uint8": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7, "int64": 8, "uint64": 9,
    "float32": 10, "float64": 11, "char": 13, "bool": 15, "byte": 16, "string": 17,
}
_NESTED, _BOUNDED_STRING = 1, 21
_ARRAY, _BOUNDED_SEQ, _SEQ = 48, 96, 144


def _element(annotation) -> tuple[int, int, str]:
    """(type id, string capacity, nested type name) of a non-container annotation."""
    if isinstance(annotation, type) and issubclass(annotation, IdlStruct):
        return _NESTED, 0, annotation.ROS_TYPE
    if annotation is str:
        return _SCALAR_IDS["string"], 0, ""
    meta = typing.get_args(annotation)[1:] if typing.get_origin(annotation) is typing.Annotated else ()
    for m in meta:
        if isinstance(m, str) and m in _SCALAR_IDS:
            return _SCALAR_IDS[m], 0, ""
        if isinstance(m, bounded_str):
            return _BOUNDED_STRING, m.max_length, ""
    raise TypeError(f"no ROS 2 field type for annotation {annotation!r}")


def _field(name: str, annotation, ros_scalar: str | None = None) -> dict:
    capacity, offset = 0, 0
    meta = typing.get_args(annotation)[1:] if typing.get_origin(annotation) is typing.Annotated else ()
    inner = annotation
    for m in meta:
        if isinstance(m, sequence):
            offset = _BOUNDED_SEQ if m.max_length else _SEQ
            capacity, inner = m.max_length or 0, m.subtype
        elif isinstance(m, array):
            offset, capacity, inner = _ARRAY, m.length, m.subtype
    type_id, string_capacity, nested = _element(inner)
    if ros_scalar is not None:  # e.g. ROS `char` travels as a DDS octet
        type_id = _SCALAR_IDS[ros_scalar]
    return {
        "name": name,
        "type": {"type_id": offset + type_id, "capacity": capacity, "string_capacity": string_capacity,
                 "nested_type_name": nested},
    }


def _describe(cls: type[IdlStruct], seen: dict[str, dict]) -> dict:
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = []
    for name, annotation in hints.items():
        if name.startswith("_") or name == "ROS_TYPE":
            continue
        fields.append(_field(name, annotation, getattr(cls, "ROS_SCALARS", {}).get(name)))
        for nested in _nested_classes(annotation):
            if nested.ROS_TYPE not in seen:
                seen[nested.ROS_TYPE] = {}
                seen[nested.ROS_TYPE] = _describe(nested, seen)
    return {"type_name": cls.ROS_TYPE, "fields": fields}


def _nested_classes(annotation) -> list[type[IdlStruct]]:
    if isinstance(annotation, type) and issubclass(annotation, IdlStruct):
        return [annotation]
    meta = typing.get_args(annotation)[1:] if typing.get_origin(annotation) is typing.Annotated else ()
    out = []
    for m in meta:
        sub = getattr(m, "subtype", None)
        if isinstance(sub, type) and issubclass(sub, IdlStruct):
            out.append(sub)
    return out


@cache
def type_hash(cls: type[IdlStruct]) -> str:
    """RIHS01_<sha256 hex> of a message class (it must define ROS_TYPE)."""
    seen: dict[str, dict] = {}
    top = _describe(cls, seen)
    refs = [desc for name, desc in sorted(seen.items()) if name != cls.ROS_TYPE]
    text = json.dumps({"type_description": top, "referenced_type_descriptions": refs})
    return "RIHS01_" + hashlib.sha256(text.encode()).hexdigest()


def user_data(cls: type[IdlStruct]) -> bytes:
    """Endpoint USER_DATA as ROS 2 Jazzy writes it."""
    return f"typehash={type_hash(cls)};".encode()
