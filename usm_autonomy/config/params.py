"""Self-documenting parameter declarations (DUNE-style: name, unit, default, range, text).

Every configuration key is declared with ``param(...)``; the schema then documents itself
(``usm-autonomy config show``) and a test checks that no key lacks a unit or description.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, get_args, get_origin

from pydantic import BaseModel, ConfigDict, Field
from pydantic.fields import FieldInfo

__all__ = ["Section", "param", "ParamDoc", "iter_params", "field_range"]


class Section(BaseModel):
    """Base of every config section: immutable, unknown keys are errors."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


def param(
    default: Any,
    *,
    unit: str,
    description: str,
    ge: float | None = None,
    le: float | None = None,
    gt: float | None = None,
    lt: float | None = None,
    min_length: int | None = None,
    max_length: int | None = None,
) -> Any:
    """Declare one key. ``unit`` is an SI unit, ``"-"`` for dimensionless or ``"enum"``."""
    return Field(
        default,
        description=description,
        ge=ge,
        le=le,
        gt=gt,
        lt=lt,
        min_length=min_length,
        max_length=max_length,
        json_schema_extra={"unit": unit},
    )


def _unit(info: FieldInfo) -> str:
    extra = info.json_schema_extra
    if isinstance(extra, dict):
        u = extra.get("unit")
        if isinstance(u, str):
            return u
    return ""


def field_range(info: FieldInfo) -> str:
    """Human-readable range of a field from its constraints ('' when unconstrained)."""
    parts = []
    for meta in info.metadata:
        for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
            v = getattr(meta, attr, None)
            if v is not None:
                parts.append(f"{sym} {v}")
        for attr, sym in (("min_length", "len >="), ("max_length", "len <=")):
            v = getattr(meta, attr, None)
            if v is not None:
                parts.append(f"{sym} {v}")
    ann = info.annotation
    args = get_args(ann)
    if args and all(isinstance(a, str) for a in args):  # Literal[...]
        parts.append("one of " + ", ".join(repr(a) for a in args))
    return ", ".join(parts)


def _type_name(ann: Any) -> str:
    origin = get_origin(ann)
    if origin is None:
        return getattr(ann, "__name__", str(ann))
    args = get_args(ann)
    if all(isinstance(a, str) for a in args):
        return "str"
    name = getattr(origin, "__name__", str(origin))
    return f"{name}[{', '.join(_type_name(a) for a in args)}]"


@dataclass(frozen=True, slots=True)
class ParamDoc:
    key: str
    type: str
    default: Any
    unit: str
    range: str
    description: str


def _section_type(ann: Any) -> type[Section] | None:
    if isinstance(ann, type) and issubclass(ann, Section):
        return ann
    return None


def iter_params(model: type[Section], prefix: str = "") -> Iterator[ParamDoc]:
    """Walk a schema depth-first, yielding one ParamDoc per leaf key."""
    for name, info in model.model_fields.items():
        key = f"{prefix}{name}"
        sub = _section_type(info.annotation)
        if sub is not None:
            yield from iter_params(sub, key + ".")
            continue
        args = get_args(info.annotation)
        item = _section_type(args[0]) if len(args) == 1 else None
        if item is not None:  # list of sections: document the element keys
            yield from iter_params(item, key + "[].")
            continue
        default = info.default
        if isinstance(default, BaseModel):
            default = default.model_dump()
        yield ParamDoc(
            key=key,
            type=_type_name(info.annotation),
            default=default,
            unit=_unit(info),
            range=field_range(info),
            description=info.description or "",
        )
