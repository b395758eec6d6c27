"""Trajectory files: TUM text format and the EuRoC ASL ground-truth CSV.

TUM: one pose per line, ``t_s x y z qx qy qz qw`` (seconds, metres, Hamilton quaternion with
the scalar last), ``#`` comments. EuRoC ASL ``state_groundtruth_estimate0/data.csv``:
``t_ns, p_x, p_y, p_z, q_w, q_x, q_y, q_z, ...`` (nanoseconds, scalar first).

In memory a :class:`Trajectory` keeps the house convention: ``q_wb`` as ``(w, x, y, z)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

__all__ = [
    "Trajectory",
    "TrajectoryFormatError",
    "parse_tum",
    "format_tum",
    "read_tum",
    "write_tum",
    "read_euroc_groundtruth",
    "read_trajectory",
]

FloatArray = npt.NDArray[np.float64]


class TrajectoryFormatError(ValueError):
    """A trajectory file or array that is malformed (names the line and the problem)."""


@dataclass(frozen=True)
class Trajectory:
    """Timestamped poses: ``t_s`` (N,), ``p_m`` (N, 3), ``q_wb`` (N, 4) as (w, x, y, z)."""

    t_s: FloatArray
    p_m: FloatArray
    q_wb: FloatArray

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, dtype=np.float64).reshape(-1)
        p = np.asarray(self.p_m, dtype=np.float64)
        q = np.asarray(self.q_wb, dtype=np.float64)
        n = t.shape[0]
        if p.shape != (n, 3) or q.shape != (n, 4):
            raise TrajectoryFormatError(
                f"trajectory shapes disagree: t {t.shape}, p {p.shape}, q {q.shape}"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise TrajectoryFormatError("trajectory holds NaN or infinite values")
        norms = np.linalg.norm(q, axis=1)
        if n and np.min(norms) < 1e-9:
            raise TrajectoryFormatError("trajectory holds a zero quaternion")
        q = q / norms[:, None] if n else q
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "p_m", p)
        object.__setattr__(self, "q_wb", q)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def subset(self, idx: npt.ArrayLike) -> Trajectory:
        """The poses at the given indices."""
        i = np.asarray(idx, dtype=np.int64)
        return Trajectory(self.t_s[i], self.p_m[i], self.q_wb[i])

    def path_length_m(self) -> float:
        """Distance travelled along the positions (sum of segment lengths)."""
        if len(self) < 2:
            return 0.0
        return float(np.sum(np.linalg.norm(np.diff(self.p_m, axis=0), axis=1)))


def parse_tum(text: str, source: str = "<string>") -> Trajectory:
    """Parse TUM text; raises :class:`TrajectoryFormatError` naming the offending line."""
    rows: list[list[float]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        if len(fields) != 8:
            raise TrajectoryFormatError(
                f"{source}:{lineno}: expected 8 fields 't x y z qx qy qz qw', got {len(fields)}"
            )
        try:
            vals = [float(f) for f in fields]
        except ValueError as exc:
            raise TrajectoryFormatError(f"{source}:{lineno}: not a number ({exc})") from None
        if not all(math.isfinite(v) for v in vals):
            raise TrajectoryFormatError(f"{source}:{lineno}: NaN or infinite value")
        if math.sqrt(sum(v * v for v in vals[4:])) < 1e-9:
            raise TrajectoryFormatError(f"{source}:{lineno}: zero quaternion")
        rows.append(vals)
    if not rows:
        raise TrajectoryFormatError(f"{source}: no poses")
    a = np.asarray(rows, dtype=np.float64)
    if np.any(np.diff(a[:, 0]) <= 0.0):
        bad = int(np.argmax(np.diff(a[:, 0]) <= 0.0)) + 2
        raise TrajectoryFormatError(f"{source}: timestamps not strictly increasing (pose {bad})")
    q_wxyz = a[:, [7, 4, 5, 6]]
    return Trajectory(a[:, 0], a[:, 1:4], q_wxyz)


def format_tum(traj: Trajectory) -> str:
    """TUM text of a trajectory (full double precision, scalar-last quaternions)."""
    lines = ["# t_s x y z qx qy qz qw"]
    for t, p, q in zip(traj.t_s, traj.p_m, traj.q_wb, strict=True):
        lines.append(
            f"{t:.9f} {p[0]:.17g} {p[1]:.17g} {p[2]:.17g} "
            f"{q[1]:.17g} {q[2]:.17g} {q[3]:.17g} {q[0]:.17g}"
        )
    return "\n".join(lines) + "\n"


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM trajectory file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TrajectoryFormatError(f"{p}: cannot read ({exc})") from None
    return parse_tum(text, source=str(p))


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """Write a TUM trajectory file (parent directories are created)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(format_tum(traj), encoding="utf-8")


def read_euroc_groundtruth(path: str | Path) -> Trajectory:
    """Read an EuRoC ASL ground-truth CSV (``t_ns, p, q_wxyz, ...``; extra columns ignored)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TrajectoryFormatError(f"{p}: cannot read ({exc})") from None
    t_ns: list[int] = []
    rows: list[list[float]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = [f.strip() for f in line.split(",")]
        if len(fields) < 8:
            raise TrajectoryFormatError(
                f"{p}:{lineno}: expected at least 8 columns 't_ns,px,py,pz,qw,qx,qy,qz', "
                f"got {len(fields)}"
            )
        try:
            t_ns.append(int(fields[0]))
            rows.append([float(f) for f in fields[1:8]])
        except ValueError as exc:
            raise TrajectoryFormatError(f"{p}:{lineno}: not a number ({exc})") from None
    if not rows:
        raise TrajectoryFormatError(f"{p}: no poses")
    t = np.asarray(t_ns, dtype=np.int64)
    if np.any(np.diff(t) <= 0):
        raise TrajectoryFormatError(f"{p}: timestamps not strictly increasing")
    a = np.asarray(rows, dtype=np.float64)
    return Trajectory(t.astype(np.float64) * 1e-9, a[:, 0:3], a[:, 3:7])


def read_trajectory(path: str | Path) -> Trajectory:
    """Read TUM (``.txt``/``.tum``) or EuRoC ground truth (``.csv``), chosen by suffix."""
    p = Path(path)
    if p.is_dir():
        gt = p / "mav0" / "state_groundtruth_estimate0" / "data.csv"
        if not gt.exists():
            gt = p / "state_groundtruth_estimate0" / "data.csv"
        if not gt.exists():
            raise TrajectoryFormatError(f"{p}: directory without EuRoC ground truth")
        return read_euroc_groundtruth(gt)
    if p.suffix.lower() == ".csv":
        return read_euroc_groundtruth(p)
    return read_tum(p)
