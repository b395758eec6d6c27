"""Load and validate TOML configuration files; every error names the file and the key path.

``load_config(path)`` reads a daemon file and the vehicle, sensors and mission files it names
(paths relative to it) and returns one immutable ``Config``. ``check_file(path)`` validates a
single file of any kind (inferred from its directory, or given) and, for a daemon file, the
files it references.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from usm_autonomy.config.params import Section, field_range
from usm_autonomy.config.schema import (
    FILE_KINDS,
    DaemonFile,
    MissionFile,
    SensorsFile,
    VehicleFile,
)

__all__ = [
    "Config",
    "ConfigError",
    "load_config",
    "load_file",
    "check_file",
    "infer_kind",
    "register_kind",
    "default_config_path",
]

S = TypeVar("S", bound=Section)

_DIR_KINDS = {"vehicle": "vehicle", "sensors": "sensors", "missions": "mission"}


class ConfigError(ValueError):
    """An invalid configuration; ``problems`` holds one line per problem."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__("\n".join(problems))


def register_kind(kind: str, model: type[Section], directory: str | None = None) -> None:
    """Let another module add a file kind (e.g. simulator scenarios) to validation."""
    FILE_KINDS[kind] = model
    if directory is not None:
        _DIR_KINDS[directory] = kind


def infer_kind(path: Path) -> str:
    """File kind from the parent directory name; anything else is a daemon file."""
    return _DIR_KINDS.get(path.parent.name, "daemon")


@dataclass(frozen=True, slots=True)
class Config:
    """The daemon's validated configuration."""

    path: Path
    daemon: DaemonFile
    vehicle: VehicleFile
    sensors: SensorsFile
    mission: MissionFile


def default_config_path() -> Path:
    """``configs/daemon.toml`` of the source tree the package was installed from."""
    return Path(__file__).resolve().parents[2] / "configs" / "daemon.toml"


def _fmt_loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + part
    return out or "(top level)"


def _field_at(model: type[BaseModel], loc: tuple[int | str, ...]) -> FieldInfo | None:
    """The FieldInfo a validation-error location points at (best effort)."""
    info: FieldInfo | None = None
    cur: Any = model
    for part in loc:
        if isinstance(part, int):
            continue
        if not (isinstance(cur, type) and issubclass(cur, BaseModel)):
            return info
        fields = cur.model_fields
        if part not in fields:
            return None
        info = fields[part]
        ann = info.annotation
        args: tuple[Any, ...] = tuple(getattr(ann, "__args__", ()))
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            cur = ann
        elif len(args) == 1 and isinstance(args[0], type) and issubclass(args[0], BaseModel):
            cur = args[0]
        else:
            cur = None
    return info


def _problems(path: Path, model: type[BaseModel], err: ValidationError) -> list[str]:
    out = []
    for e in err.errors():
        loc = tuple(e["loc"])
        key = _fmt_loc(loc)
        if e["type"] == "extra_forbidden":
            parent = _field_at(model, loc[:-1]) if len(loc) > 1 else None
            allowed_model: Any = model
            if parent is not None:
                ann = parent.annotation
                allowed_model = ann if isinstance(ann, type) else None
            known = (
                ", ".join(allowed_model.model_fields)
                if isinstance(allowed_model, type) and issubclass(allowed_model, BaseModel)
                else ""
            )
            out.append(f"{path}: {key}: unknown key" + (f" (known keys: {known})" if known else ""))
            continue
        got = e.get("input")
        msg = e["msg"]
        info = _field_at(model, loc)
        expected = ""
        if info is not None:
            extra = info.json_schema_extra
            unit = extra.get("unit", "") if isinstance(extra, dict) else ""
            rng = field_range(info)
            bits = [b for b in (rng, f"unit {unit}" if unit and unit != "-" else "") if b]
            if bits:
                expected = f"; expected {', '.join(str(b) for b in bits)}"
            if info.description:
                expected += f" ({info.description})"
        got_s = "" if isinstance(got, dict) else f" (got {got!r})"
        out.append(f"{path}: {key}: {msg}{got_s}{expected}")
    return out


def _read_toml(path: Path) -> dict[str, Any]:
    if not path.exists():
        raise ConfigError([f"{path}: file not found"])
    if not path.is_file():
        raise ConfigError([f"{path}: not a regular file"])
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError([f"{path}: TOML syntax error: {exc}"]) from None
    except OSError as exc:
        raise ConfigError([f"{path}: cannot read: {exc.strerror}"]) from None


def load_file(path: Path, model: type[S]) -> S:
    """Read and validate one TOML file against ``model``."""
    data = _read_toml(path)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_problems(path, model, exc)) from None


def load_config(path: Path | None = None) -> Config:
    """Load a daemon file and every file it references; collect all problems before raising."""
    path = Path(path) if path is not None else default_config_path()
    daemon = load_file(path, DaemonFile)
    base = path.parent
    problems: list[str] = []
    parts: dict[str, Any] = {}
    for kind, rel, model in (
        ("vehicle", daemon.files.vehicle, VehicleFile),
        ("sensors", daemon.files.sensors, SensorsFile),
        ("mission", daemon.files.mission, MissionFile),
    ):
        try:
            parts[kind] = load_file(base / rel, model)
        except ConfigError as exc:
            problems.extend(f"{p} (referenced by {path}: files.{kind})" for p in exc.problems)
    if problems:
        raise ConfigError(problems)
    return Config(path=path, daemon=daemon, **parts)


def check_file(path: Path, kind: str | None = None) -> str:
    """Validate ``path`` (a daemon file with its references, or one file); returns the kind."""
    kind = kind or infer_kind(path)
    if kind not in FILE_KINDS:
        raise ConfigError([f"{path}: unknown file kind {kind!r} (known: {', '.join(FILE_KINDS)})"])
    if kind == "daemon":
        load_config(path)
    else:
        load_file(path, FILE_KINDS[kind])
    return kind
