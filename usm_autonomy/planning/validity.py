"""Collision checking of robot poses and paths (section 14.3, figure 14.8).

The robot's bounding volume ``Ã`` (``BodyModel``) is the vehicle inflated by a safety margin:
a cylinder around the USM's head link (or a capsule), or a box for an ROV-type vehicle, with its
axis along the path tangent. Two checkers answer the same questions:

- ``FieldChecker`` (fast, batched, Numba): the body is replaced by its enclosing capsule (axis
  half-length ``a``, radius ``R``); a pose is valid when every axis sample ``q`` (spacing
  ``δ``) has ``clearance_lb(q) > R + δ/2``, ``clearance_lb`` being the distance field's
  guaranteed lower bound on the distance to the obstacle cubes. Since that bound is
  1-Lipschitz, the whole axis then clears the obstacles by more than ``R``: the check is
  conservative, it never accepts a pose the exact check rejects.
- ``ExactChecker`` (FCL): the exact body primitive against the occupied voxels as an FCL OcTree
  built from OctoMap's binary stream of the same cells.

Motion checks over a polyline return a ``MotionCheck`` with the first collision as the fraction
``t`` in [0, 1] of the path length, its point and the last valid point before it, as
``checkMotion(s1, s2, last_valid)`` does in section 14.3. A swept body follows the path with
its axis along each segment, which is why a segment is checked as the capsule from
``p0 - a u`` to ``p1 + a u``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numba
import numpy as np
import numpy.typing as npt

from usm_autonomy.config.schema import VehicleFile
from usm_autonomy.mapping.distance_field import DistanceField, clearance_lower_bound
from usm_autonomy.mapping.io import octomap_binary_stream
from usm_autonomy.mapping.occupancy import GridSpec

__all__ = [
    "BodyModel",
    "MotionCheck",
    "FieldChecker",
    "ExactChecker",
    "axis_frames",
    "poses_margin",
    "sweep_polyline",
    "segment_free",
    "capsule_free",
    "warm_up",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class BodyModel:
    """Bounding volume Ã of the robot, already inflated by the safety margin."""

    kind: Literal["capsule", "cylinder", "box"]
    radius_m: float  # capsule/cylinder radius
    length_m: float  # capsule axis length, cylinder length or box length (along the path)
    width_m: float = 0.0  # box: across the path, horizontal
    height_m: float = 0.0  # box: across the path, vertical

    def __post_init__(self) -> None:
        if self.kind not in ("capsule", "cylinder", "box"):
            raise ValueError(f"body kind must be capsule, cylinder or box, got {self.kind!r}")
        if self.kind == "box":
            if min(self.length_m, self.width_m, self.height_m) <= 0.0:
                raise ValueError("a box body needs positive length, width and height")
        elif not (self.radius_m > 0.0 and self.length_m >= 0.0):
            raise ValueError("a capsule/cylinder body needs radius > 0 and length >= 0")

    @classmethod
    def usm(
        cls, vehicle: VehicleFile, kind: Literal["capsule", "cylinder"] = "cylinder"
    ) -> BodyModel:
        """The USM's head link inflated by the safety margin (the thesis' cylinder model).

        A snake that follows the path sweeps the tube of this radius around it, so one link
        swept along the path covers the whole body's motion.
        """
        r = vehicle.radius_m + vehicle.safety_margin_m
        return cls(kind, r, vehicle.link_lengths_m[0] + 2.0 * vehicle.safety_margin_m)

    @classmethod
    def rov(
        cls, length_m: float, width_m: float, height_m: float, margin_m: float = 0.3
    ) -> BodyModel:
        """A box-shaped ROV inflated by ``margin_m`` on every side (figure 14.8)."""
        return cls(
            "box", 0.0, length_m + 2 * margin_m, width_m + 2 * margin_m, height_m + 2 * margin_m
        )

    @property
    def capsule_radius_m(self) -> float:
        """Radius of the enclosing capsule used by the fast check."""
        if self.kind == "box":
            return 0.5 * math.hypot(self.width_m, self.height_m)
        return self.radius_m

    @property
    def half_axis_m(self) -> float:
        """Half-length of the enclosing capsule's axis."""
        return 0.5 * self.length_m


@dataclass(frozen=True)
class MotionCheck:
    """Result of checking a motion; ``t`` is the fraction of the path length at the first
    collision (1.0 when valid), ``last_valid_m`` the last valid sample before it."""

    valid: bool
    t: float
    s_m: float
    point_m: FloatArray | None
    last_valid_m: FloatArray | None
    min_clearance_m: float
    length_m: float


def axis_frames(u: npt.ArrayLike, axis: Literal["x", "z"] = "x") -> npt.NDArray[np.float64]:
    """Rotations (N, 3, 3) with zero roll whose ``axis`` column is the unit vector ``u``."""
    uu = np.asarray(u, dtype=np.float64).reshape(-1, 3)
    n = np.linalg.norm(uu, axis=1, keepdims=True)
    x = np.where(n > 1e-12, uu / np.maximum(n, 1e-12), np.array([[1.0, 0.0, 0.0]]))
    ez = np.array([0.0, 0.0, 1.0])
    y = np.cross(ez, x)
    ny = np.linalg.norm(y, axis=1, keepdims=True)
    y = np.where(ny > 1e-9, y / np.maximum(ny, 1e-12), np.array([[0.0, 1.0, 0.0]]))
    z = np.cross(x, y)
    if axis == "x":
        return np.stack([x, y, z], axis=2)
    return np.stack([y, z, x], axis=2)  # local z along u


@numba.njit(cache=True, nogil=True)
def poses_margin(
    dist_m: npt.NDArray[np.float32],
    origin: npt.NDArray[np.float64],
    res: float,
    centres: npt.NDArray[np.float64],
    axes: npt.NDArray[np.float64],
    half_axis: float,
    radius: float,
    step: float,
) -> npt.NDArray[np.float64]:
    """Clearance margin of capsule poses: > 0 means certainly collision-free.

    Pose i is the capsule with centre ``centres[i]``, unit axis ``axes[i]`` (a zero row means a
    ball of ``radius``), half-axis ``half_axis``. Off-grid poses get -1.
    """
    n = centres.shape[0]
    out = np.empty(n, np.float64)
    ox, oy, oz = origin[0], origin[1], origin[2]
    for i in range(n):
        ux, uy, uz = axes[i, 0], axes[i, 1], axes[i, 2]
        un = math.sqrt(ux * ux + uy * uy + uz * uz)
        if un < 1e-12 or half_axis <= 0.0:
            m = clearance_lower_bound(
                dist_m, ox, oy, oz, res, centres[i, 0], centres[i, 1], centres[i, 2]
            )
            out[i] = m - radius if m >= 0.0 else -1.0
            continue
        ux /= un
        uy /= un
        uz /= un
        k = int(math.ceil(2.0 * half_axis / step))
        if k < 1:
            k = 1
        spacing = 2.0 * half_axis / k
        best = 1e300
        for j in range(k + 1):
            s = -half_axis + j * spacing
            m = clearance_lower_bound(
                dist_m,
                ox,
                oy,
                oz,
                res,
                centres[i, 0] + s * ux,
                centres[i, 1] + s * uy,
                centres[i, 2] + s * uz,
            )
            if m < 0.0:
                best = -1.0 - radius
                break
            if m < best:
                best = m
        out[i] = best - radius - 0.5 * spacing
    return out


@numba.njit(cache=True, nogil=True)
def sweep_polyline(
    dist_m: npt.NDArray[np.float32],
    origin: npt.NDArray[np.float64],
    res: float,
    points: npt.NDArray[np.float64],
    ext: float,
    radius: float,
    step: float,
    stop_at_first: bool,
    c_floor: float,
    c_cap: float,
) -> tuple[float, float, float, float, float]:
    """Sweep a capsule of ``radius`` along a polyline (each segment extended by ``ext``).

    Returns (s of the first violating sample or -1, minimum margin, s at the minimum,
    integral of 1/clip(margin + step/2, c_floor, c_cap) ds, polyline length). s is the arc
    length along the polyline (samples on the extensions map to the segment ends).
    """
    ox, oy, oz = origin[0], origin[1], origin[2]
    m_pts = points.shape[0]
    s0 = 0.0
    first = -1.0
    best = 1e300
    s_best = 0.0
    integral = 0.0
    for i in range(m_pts - 1):
        ax, ay, az = points[i, 0], points[i, 1], points[i, 2]
        dx = points[i + 1, 0] - ax
        dy = points[i + 1, 1] - ay
        dz = points[i + 1, 2] - az
        seg = math.sqrt(dx * dx + dy * dy + dz * dz)
        if seg < 1e-12:
            ux, uy, uz = 0.0, 0.0, 0.0
        else:
            ux, uy, uz = dx / seg, dy / seg, dz / seg
        total = seg + 2.0 * ext
        k = int(math.ceil(total / step))
        if k < 1:
            k = 1
        spacing = total / k
        for j in range(k + 1):
            s = -ext + j * spacing
            m = clearance_lower_bound(
                dist_m, ox, oy, oz, res, ax + s * ux, ay + s * uy, az + s * uz
            )
            margin = (m - radius - 0.5 * spacing) if m >= 0.0 else -1e9
            # arc length of the first body centre whose capsule reaches this axis sample
            s_path = max(s0 + s - ext, 0.0)
            if margin < best:
                best = margin
                s_best = s_path
            if margin <= 0.0 and first < 0.0:
                first = s_path
                if stop_at_first:
                    return first, best, s_best, integral, s0 + seg
        if not stop_at_first and seg > 0.0:
            # midpoint rule over exactly [0, seg]: the weights sum to the segment length, so
            # the cost never undercuts (w_l + w_c / c_cap) * length (admissible heuristics)
            kk = max(1, int(math.ceil(seg / step)))
            h = seg / kk
            for j in range(kk):
                s = (j + 0.5) * h
                c = clearance_lower_bound(
                    dist_m, ox, oy, oz, res, ax + s * ux, ay + s * uy, az + s * uz
                )
                c = c - radius if c >= 0.0 else c_floor
                if c < c_floor:
                    c = c_floor
                elif c > c_cap:
                    c = c_cap
                integral += h / c
        s0 += seg
    if m_pts == 1:
        m = clearance_lower_bound(dist_m, ox, oy, oz, res, points[0, 0], points[0, 1], points[0, 2])
        best = (m - radius) if m >= 0.0 else -1e9
        if best <= 0.0:
            first = 0.0
    return first, best, s_best, integral, s0


@numba.njit(cache=True, nogil=True)
def segment_free(
    dist_m: npt.NDArray[np.float32],
    ox: float,
    oy: float,
    oz: float,
    res: float,
    x0: float,
    y0: float,
    z0: float,
    x1: float,
    y1: float,
    z1: float,
    ext: float,
    radius: float,
    step: float,
) -> bool:
    """Scalar fast path of ``sweep_polyline`` for one segment (OMPL motion checks)."""
    dx = x1 - x0
    dy = y1 - y0
    dz = z1 - z0
    seg = math.sqrt(dx * dx + dy * dy + dz * dz)
    if seg < 1e-12:
        m = clearance_lower_bound(dist_m, ox, oy, oz, res, x0, y0, z0)
        return m > radius
    ux = dx / seg
    uy = dy / seg
    uz = dz / seg
    total = seg + 2.0 * ext
    k = int(math.ceil(total / step))
    if k < 1:
        k = 1
    spacing = total / k
    need = radius + 0.5 * spacing
    # check the end points first: most rejected motions end inside an obstacle
    for j in (k, 0):
        s = -ext + j * spacing
        if (
            clearance_lower_bound(dist_m, ox, oy, oz, res, x0 + s * ux, y0 + s * uy, z0 + s * uz)
            <= need
        ):
            return False
    for j in range(1, k):
        s = -ext + j * spacing
        if (
            clearance_lower_bound(dist_m, ox, oy, oz, res, x0 + s * ux, y0 + s * uy, z0 + s * uz)
            <= need
        ):
            return False
    return True


@numba.njit(cache=True, nogil=True)
def capsule_free(
    dist_m: npt.NDArray[np.float32],
    ox: float,
    oy: float,
    oz: float,
    res: float,
    x: float,
    y: float,
    z: float,
    ux: float,
    uy: float,
    uz: float,
    half_axis: float,
    radius: float,
    step: float,
) -> bool:
    """Scalar ``poses_margin(...) > 0`` for one capsule pose (OMPL state checks)."""
    if half_axis <= 0.0:
        return clearance_lower_bound(dist_m, ox, oy, oz, res, x, y, z) > radius
    k = int(math.ceil(2.0 * half_axis / step))
    if k < 1:
        k = 1
    spacing = 2.0 * half_axis / k
    need = radius + 0.5 * spacing
    for j in range(k + 1):
        s = -half_axis + j * spacing
        if (
            clearance_lower_bound(dist_m, ox, oy, oz, res, x + s * ux, y + s * uy, z + s * uz)
            <= need
        ):
            return False
    return True


_WARM = False


def warm_up() -> None:
    """Compile (or load from cache) the kernels once, so no planning slice pays for it."""
    global _WARM
    if _WARM:
        return
    d = np.full((2, 2, 2), 1.0, dtype=np.float32)
    o = np.zeros(3)
    p = np.array([[0.5, 0.5, 0.5], [0.6, 0.5, 0.5]])
    poses_margin(d, o, 1.0, p, p, 0.1, 0.1, 0.1)
    sweep_polyline(d, o, 1.0, p, 0.1, 0.1, 0.1, False, 0.05, 1.0)
    segment_free(d, 0.0, 0.0, 0.0, 1.0, 0.5, 0.5, 0.5, 0.6, 0.5, 0.5, 0.1, 0.1, 0.1)
    capsule_free(d, 0.0, 0.0, 0.0, 1.0, 0.5, 0.5, 0.5, 1.0, 0.0, 0.0, 0.1, 0.1, 0.1)
    _WARM = True


def _as_points(p: npt.ArrayLike) -> FloatArray:
    a = np.ascontiguousarray(np.asarray(p, dtype=np.float64).reshape(-1, 3))
    return a


def _point_at(points: FloatArray, s: float) -> FloatArray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] <= 0.0:
        return points[0].copy()
    s = min(max(s, 0.0), cum[-1])
    i = int(np.searchsorted(cum, s, side="right") - 1)
    i = min(i, len(seg) - 1)
    f = (s - cum[i]) / seg[i] if seg[i] > 0 else 0.0
    return points[i] + f * (points[i + 1] - points[i])


class FieldChecker:
    """Fast conservative checks on the distance field (see the module docstring)."""

    def __init__(self, field: DistanceField, body: BodyModel, step_m: float | None = None) -> None:
        self.field = field
        self.body = body
        self.step_m = float(step_m) if step_m is not None else 0.5 * field.spec.resolution_m
        if not self.step_m > 0.0:
            raise ValueError(f"step_m must be > 0, got {step_m}")
        self.radius_m = body.capsule_radius_m
        self.half_axis_m = body.half_axis_m

    @property
    def spec(self) -> GridSpec:
        return self.field.spec

    def margin(self, centres: npt.ArrayLike, axes: npt.ArrayLike | None = None) -> FloatArray:
        """Clearance margin of poses (> 0: free); ``axes`` None checks balls of radius R."""
        c = _as_points(centres)
        u = np.zeros_like(c) if axes is None else _as_points(axes)
        if u.shape != c.shape:
            raise ValueError(f"axes shape {u.shape} != centres shape {c.shape}")
        return poses_margin(
            self.field.dist_m,
            self.spec.origin,
            self.spec.resolution_m,
            c,
            u,
            self.half_axis_m if axes is not None else 0.0,
            self.radius_m,
            self.step_m,
        )

    def valid(
        self, centres: npt.ArrayLike, axes: npt.ArrayLike | None = None
    ) -> npt.NDArray[np.bool_]:
        """Batched pose validity (conservative)."""
        return self.margin(centres, axes) > 0.0

    def clearance(self, points: npt.ArrayLike) -> FloatArray:
        """Lower bound on the body-surface clearance of balls of radius R at the points."""
        return self.field.clearance(_as_points(points)) - self.radius_m

    def _sweep(
        self, pts: FloatArray, stop_at_first: bool, c_floor_m: float = 0.05, c_cap_m: float = 5.0
    ) -> tuple[float, float, float, float, float]:
        """``sweep_polyline`` of this checker's body over its distance field."""
        return sweep_polyline(
            self.field.dist_m,
            self.spec.origin,
            self.spec.resolution_m,
            pts,
            self.half_axis_m,
            self.radius_m,
            self.step_m,
            stop_at_first,
            c_floor_m,
            c_cap_m,
        )

    def segment_valid(self, p0: npt.ArrayLike, p1: npt.ArrayLike) -> bool:
        pts = np.stack([_as_points(p0)[0], _as_points(p1)[0]])
        first, *_ = self._sweep(pts, True)
        return bool(first < 0.0)

    def check_motion(self, points: npt.ArrayLike) -> MotionCheck:
        """First collision along the polyline ``points`` (M, 3), swept by the body."""
        pts = _as_points(points)
        if pts.shape[0] == 0:
            raise ValueError("a motion needs at least one point")
        first, best, _s_best, _, length = self._sweep(pts, True)
        return self._result(pts, first, best, length)

    def _result(self, pts: FloatArray, first: float, best: float, length: float) -> MotionCheck:
        if first < 0.0:
            return MotionCheck(True, 1.0, length, None, pts[-1].copy(), float(best), length)
        t = first / length if length > 0 else 0.0
        last = None if first <= 0.0 else _point_at(pts, max(first - 2.0 * self.step_m, 0.0))
        return MotionCheck(
            False, float(t), float(first), _point_at(pts, first), last, float(best), length
        )

    def path_clearance(self, points: npt.ArrayLike) -> tuple[float, float]:
        """(minimum clearance margin along the path, its arc-length position)."""
        pts = _as_points(points)
        _, best, s_best, _, _ = self._sweep(pts, False)
        return float(best), float(s_best)

    def inverse_clearance_integral(
        self, points: npt.ArrayLike, c_floor_m: float, c_cap_m: float
    ) -> tuple[float, float]:
        """(∫ 1/clip(clearance, floor, cap) ds, length) along the polyline: eq. (14.6) term."""
        pts = _as_points(points)
        _, _, _, integral, length = self._sweep(pts, False, c_floor_m, c_cap_m)
        return float(integral), float(length)


class ExactChecker:
    """FCL checks of the exact body primitive against the occupied voxels (an FCL OcTree)."""

    def __init__(self, spec: GridSpec, obstacle_idx: npt.ArrayLike, body: BodyModel) -> None:
        import fcl

        self._fcl = fcl
        self.spec = spec
        self.body = body
        idx = np.asarray(obstacle_idx, dtype=np.int64).reshape(-1, 3)
        self.n_obstacles = int(idx.shape[0])
        stream, _ = octomap_binary_stream(idx, spec.shape)
        tree = fcl.OcTree(spec.resolution_m, np.frombuffer(stream, np.int8).tolist())
        self._tree = fcl.CollisionObject(tree, fcl.Transform(spec.origin))
        if body.kind == "box":
            self._geom = fcl.Box(body.length_m, body.width_m, body.height_m)
            self._axis: Literal["x", "z"] = "x"
        elif body.kind == "cylinder":
            self._geom = fcl.Cylinder(body.radius_m, max(body.length_m, 1e-6))
            self._axis = "z"
        else:
            self._geom = fcl.Capsule(body.radius_m, body.length_m)
            self._axis = "z"
        self._obj = fcl.CollisionObject(self._geom, fcl.Transform())

    @classmethod
    def from_field(cls, field: DistanceField, body: BodyModel) -> ExactChecker:
        """Obstacles = the field's zero cells (occupied, and unknown if so configured)."""
        return cls(field.spec, np.argwhere(field.obstacle_mask()), body)

    def poses_collide(self, centres: npt.ArrayLike, axes: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Exact collision of the body at each pose (axis = path tangent)."""
        fcl = self._fcl
        c = _as_points(centres)
        rots = axis_frames(_as_points(axes), self._axis)
        out = np.zeros(c.shape[0], dtype=bool)
        if self.n_obstacles == 0:
            return out
        req = fcl.CollisionRequest()
        for i in range(c.shape[0]):
            self._obj.setTransform(fcl.Transform(rots[i], c[i]))
            out[i] = fcl.collide(self._obj, self._tree, req, fcl.CollisionResult()) > 0
        return out

    def pose_distance(self, centre: npt.ArrayLike, axis: npt.ArrayLike) -> float:
        """Exact distance from the body at one pose to the obstacles (slow, ~1 ms)."""
        fcl = self._fcl
        if self.n_obstacles == 0:
            return math.inf
        rot = axis_frames(_as_points(axis), self._axis)[0]
        self._obj.setTransform(fcl.Transform(rot, _as_points(centre)[0]))
        res = fcl.DistanceResult()
        return float(fcl.distance(self._obj, self._tree, fcl.DistanceRequest(), res))

    def sample_poses(
        self, points: npt.ArrayLike, step_m: float = 0.05
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Poses every ``step_m`` along a polyline with the axis along each segment; vertices
        carry the body along both adjacent segments. Returns (centres, axes, s)."""
        pts = _as_points(points)
        cs: list[FloatArray] = []
        us: list[FloatArray] = []
        ss: list[FloatArray] = []
        s0 = 0.0
        for i in range(pts.shape[0] - 1):
            d = pts[i + 1] - pts[i]
            seg = float(np.linalg.norm(d))
            if seg < 1e-12:
                continue
            k = max(1, int(math.ceil(seg / step_m)))
            t = np.linspace(0.0, 1.0, k + 1)
            cs.append(pts[i] + t[:, None] * d)
            us.append(np.repeat((d / seg)[None, :], k + 1, axis=0))
            ss.append(s0 + t * seg)
            s0 += seg
        if not cs:
            return pts[:1].copy(), np.zeros((1, 3)), np.zeros(1)
        return np.concatenate(cs), np.concatenate(us), np.concatenate(ss)

    def check_path(self, points: npt.ArrayLike, step_m: float = 0.05) -> MotionCheck:
        """First exact collision along a polyline (dense poses, ``step_m`` apart)."""
        pts = _as_points(points)
        c, u, s = self.sample_poses(pts, step_m)
        hit = self.poses_collide(c, u)
        length = float(s[-1]) if s.size else 0.0
        if not np.any(hit):
            return MotionCheck(True, 1.0, length, None, pts[-1].copy(), math.nan, length)
        k = int(np.argmax(hit))
        t = float(s[k] / length) if length > 0 else 0.0
        last = c[k - 1].copy() if k > 0 else None
        return MotionCheck(False, t, float(s[k]), c[k].copy(), last, math.nan, length)
