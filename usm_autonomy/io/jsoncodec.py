"""Lossless JSON for bus messages (frozen dataclasses with NumPy arrays, enums, NaN).

Used for the JSON channels of recordings (state, health, events and every message without a
standard ROS 2 type) and for JSON telemetry. The encoding is valid JSON (RFC 8259: no bare
NaN) and round-trips exactly:

- finite floats as numbers (Python's shortest repr round-trips float64), non-finite ones as
  ``{"$f": "nan" | "inf" | "-inf"}``;
- NumPy arrays as ``{"$nd": "<dtype.str>", "shape": [...], "data": [...]}`` (small, finite:
  readable in Foxglove's Raw Messages and Plot panels) or ``{"$nd": ..., "shape": ..., "b64":
  "..."}`` (large or non-finite: base64 of the C-order bytes);
- enums by their value (restored from the dataclass's type hints), nested dataclasses with a
  ``"$dc": "module:QualName"`` tag, tuples as ``{"$tuple": [...]}``.

``json_schema(cls)`` gives a JSON Schema (draft 2020-12) for the MCAP ``jsonschema`` encoding.
"""

from __future__ import annotations

import base64
import dataclasses
import enum
import functools
import importlib
import json
import math
import types
import typing
from typing import Any, TypeVar, Union, get_args, get_origin

import numpy as np

__all__ = [
    "JsonCodecError",
    "to_jsonable",
    "from_jsonable",
    "encode_message",
    "decode_message",
    "json_schema",
    "type_ref",
    "resolve_type",
    "INLINE_ARRAY_MAX",
]

T = TypeVar("T")

#: Arrays up to this many elements (and all finite) are written as readable lists.
INLINE_ARRAY_MAX = 64


class JsonCodecError(ValueError):
    """A value that cannot be encoded, or a document that does not decode to the type."""


def type_ref(cls: type) -> str:
    """``module:QualName`` of a class (how recordings name message types)."""
    return f"{cls.__module__}:{cls.__qualname__}"


def resolve_type(ref: str) -> type:
    """Import the class named by ``type_ref``; raises JsonCodecError when it does not exist."""
    mod_name, _, qual = ref.partition(":")
    if not mod_name or not qual:
        raise JsonCodecError(f"not a type reference 'module:QualName': {ref!r}")
    try:
        obj: Any = importlib.import_module(mod_name)
    except ImportError as exc:
        raise JsonCodecError(f"cannot import module {mod_name!r} for type {ref!r}: {exc}") from None
    for part in qual.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise JsonCodecError(f"type {ref!r} not found")
    if not isinstance(obj, type):
        raise JsonCodecError(f"{ref!r} is not a class")
    return obj


def _float(v: float) -> Any:
    if math.isfinite(v):
        return v
    return {"$f": "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")}


def _array(a: np.ndarray) -> dict[str, Any]:
    if a.dtype.hasobject:
        raise JsonCodecError("object arrays cannot be encoded")
    doc: dict[str, Any] = {"$nd": a.dtype.str, "shape": list(a.shape)}
    inline = a.size <= INLINE_ARRAY_MAX and a.dtype.kind in "biuf"
    if inline and a.dtype.kind == "f" and not bool(np.isfinite(a).all()):
        inline = False
    if inline:
        doc["data"] = a.reshape(-1).tolist()
    else:
        doc["b64"] = base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")
    return doc


def to_jsonable(v: Any) -> Any:
    """Turn a message (or any supported value) into JSON-ready Python objects."""
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, enum.Enum):
        return to_jsonable(v.value)
    if isinstance(v, int):
        return int(v)
    if isinstance(v, float):
        return _float(v)
    if isinstance(v, np.ndarray):
        return _array(v)
    if isinstance(v, np.generic):
        return to_jsonable(v.item())
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: to_jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if isinstance(v, tuple):
        return {"$tuple": [to_jsonable(x) for x in v]}
    if isinstance(v, list):
        return [to_jsonable(x) for x in v]
    if isinstance(v, dict):
        out: dict[str, Any] = {}
        for k, x in v.items():
            if not isinstance(k, str) or k.startswith("$"):
                raise JsonCodecError(f"dict keys must be str not starting with '$', got {k!r}")
            out[k] = to_jsonable(x)
        return out
    raise JsonCodecError(f"cannot encode a {type(v).__name__} as JSON")


def _decode_array(doc: dict[str, Any]) -> np.ndarray:
    try:
        dtype = np.dtype(doc["$nd"])
        shape = tuple(int(s) for s in doc["shape"])
        if "b64" in doc:
            raw = base64.b64decode(doc["b64"], validate=True)
            arr = np.frombuffer(raw, dtype=dtype).reshape(shape).copy()
        else:
            arr = np.asarray(doc["data"], dtype=dtype).reshape(shape)
    except (KeyError, TypeError, ValueError) as exc:
        raise JsonCodecError(f"bad array document: {exc}") from None
    return arr


def _generic(v: Any) -> Any:
    if isinstance(v, list):
        return [_generic(x) for x in v]
    if not isinstance(v, dict):
        return v
    if "$f" in v:
        tag = v["$f"]
        if tag not in ("nan", "inf", "-inf"):
            raise JsonCodecError(f"bad non-finite float tag {tag!r}")
        return float(tag)
    if "$nd" in v:
        return _decode_array(v)
    if "$tuple" in v:
        return tuple(_generic(x) for x in v["$tuple"])
    if "$dc" in v:
        cls = resolve_type(str(v["$dc"]))
        return decode_message(cls, {k: x for k, x in v.items() if k != "$dc"})
    return {k: _generic(x) for k, x in v.items()}


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _enum_of(hint: Any) -> type[enum.Enum] | None:
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return hint
    if get_origin(hint) in (Union, types.UnionType):
        for a in get_args(hint):
            if isinstance(a, type) and issubclass(a, enum.Enum):
                return a
    return None


def _dataclass_of(hint: Any) -> type | None:
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return hint
    if get_origin(hint) in (Union, types.UnionType):
        for a in get_args(hint):
            if isinstance(a, type) and dataclasses.is_dataclass(a):
                return a
    return None


def from_jsonable(cls: type[T], doc: Any) -> T:
    """Inverse of ``to_jsonable`` for a dataclass type."""
    return decode_message(cls, doc)


def decode_message(cls: type[T], doc: Any) -> T:
    """Rebuild a dataclass instance of ``cls`` from its JSON document."""
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise JsonCodecError(f"{cls!r} is not a dataclass type")
    if not isinstance(doc, dict):
        raise JsonCodecError(f"{cls.__name__}: expected a JSON object, got {type(doc).__name__}")
    hints = _hints(cls)
    kwargs: dict[str, Any] = {}
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = set(doc) - names
    if unknown:
        raise JsonCodecError(f"{cls.__name__}: unknown fields {sorted(unknown)}")
    for name in names:
        if name not in doc:
            continue
        raw = doc[name]
        hint = hints.get(name)
        en = _enum_of(hint)
        dc = _dataclass_of(hint)
        if en is not None and raw is not None:
            try:
                kwargs[name] = en(raw)
            except ValueError:
                raise JsonCodecError(
                    f"{cls.__name__}.{name}: {raw!r} is not a {en.__name__}"
                ) from None
        elif dc is not None and isinstance(raw, dict) and "$dc" not in raw:
            kwargs[name] = decode_message(dc, raw)
        else:
            kwargs[name] = _generic(raw)
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise JsonCodecError(f"{cls.__name__}: {exc}") from None


def encode_message(msg: Any) -> bytes:
    """UTF-8 JSON bytes of a message (compact separators)."""
    return json.dumps(to_jsonable(msg), separators=(",", ":"), allow_nan=False).encode()


def _schema_of(hint: Any) -> dict[str, Any]:
    if hint is bool:
        return {"type": "boolean"}
    if hint is int:
        return {"type": "integer"}
    if hint is float:
        return {"type": ["number", "object"]}
    if hint is str:
        return {"type": "string"}
    en = _enum_of(hint)
    if en is not None:
        vals = [m.value for m in en]
        return {"enum": vals + ([None] if type(None) in get_args(hint) else [])}
    dc = _dataclass_of(hint)
    if dc is not None:
        return json_schema(dc)
    origin = get_origin(hint)
    if origin is np.ndarray or hint is np.ndarray or "ndarray" in str(hint):
        arr = {
            "type": "object",
            "properties": {"$nd": {"type": "string"}, "shape": {"type": "array"}},
        }
        return {"anyOf": [arr, {"type": "null"}]} if type(None) in get_args(hint) else arr
    if origin in (list, tuple):
        return {"type": ["array", "object"]}
    return {}


def json_schema(cls: type) -> dict[str, Any]:
    """JSON Schema of a message dataclass (field types, all fields listed)."""
    hints = _hints(cls)
    props = {f.name: _schema_of(hints.get(f.name)) for f in dataclasses.fields(cls)}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": type_ref(cls),
        "type": "object",
        "properties": props,
    }
