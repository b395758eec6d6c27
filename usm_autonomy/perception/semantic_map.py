"""Semantic map: class votes of map points from keyframe detections (section 16.2), and the
RANSAC pipe-axis fit that section 16.2 proposes against outlying labels.

Voting (section 16.2): the detections of keyframe ``I_k`` are stored with its pose. Every
map point seen by ``I_k`` is projected into it; a point inside a box gets one vote for the
box's class (once per class per keyframe), a point inside no box a vote for "no class". Each
point keeps the set of keyframes that already voted, so a keyframe votes once per point, and
points created later by ``I_{k+n}`` but visible in ``I_k`` are voted by ``I_k``'s stored boxes
retroactively. Counters exist for every class plus "no class"; the label is the argmax and its
certainty the argmax's share of all votes, in percent. With ``confidence_weighting`` a class
vote counts the box score instead of 1 (one of the remedies section 16.2 lists).

Axis fit: RANSAC of a 3D line (or, with a known radius, of a cylinder shell: inlier when
``| d - r | < tol``) through the pipe-labelled points, refined by PCA of the inliers, then a
polyline of the inliers' means along the axis with per-vertex standard errors, the direction
and its angular standard deviation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from usm_autonomy.core.messages import MapPoints
from usm_autonomy.perception.detector import CLASS_NAMES, NO_CLASS, DetectionSet

__all__ = ["KeyframeRecord", "SemanticMap", "PipeAxis", "fit_pipe_axis", "project_points"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def project_points(p_map: FloatArray, T_map_cam: FloatArray, K: FloatArray
                   ) -> tuple[FloatArray, FloatArray]:
    """Pinhole projection of map points: pixels (N, 2) and camera depth z (N,)."""
    R, t = T_map_cam[:3, :3], T_map_cam[:3, 3]
    p_c = (np.asarray(p_map, np.float64).reshape(-1, 3) - t) @ R  # R^T (p - t), row-wise
    z = p_c[:, 2]
    zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
    u = K[0, 0] * p_c[:, 0] / zs + K[0, 2]
    v = K[1, 1] * p_c[:, 1] / zs + K[1, 2]
    return np.stack([u, v], axis=1), z


@dataclass(frozen=True, slots=True)
class KeyframeRecord:
    """A keyframe's pose (left camera in the map frame), intrinsics, image size, detections."""

    kf_id: int
    T_map_cam: FloatArray
    K: FloatArray
    hw: tuple[int, int]
    detections: DetectionSet


@dataclass
class _Point:
    p_m: FloatArray
    votes: FloatArray
    voted_by: set[int] = field(default_factory=set)


class SemanticMap:
    """Per-map-point class counters fed by keyframe detections (section 16.2)."""

    def __init__(self, n_classes: int = len(CLASS_NAMES), confidence_weighting: bool = False,
                 max_range_m: float = 15.0) -> None:
        if n_classes < 1:
            raise ValueError("n_classes must be >= 1")
        self.n_classes = n_classes
        self.confidence_weighting = confidence_weighting
        self.max_range_m = max_range_m
        self.keyframes: dict[int, KeyframeRecord] = {}
        self._points: dict[int, _Point] = {}

    def __contains__(self, point_id: object) -> bool:
        return point_id in self._points

    def __len__(self) -> int:
        return len(self._points)

    def add_keyframe(self, kf_id: int, T_map_cam: npt.ArrayLike, K: npt.ArrayLike,
                     hw: tuple[int, int], detections: DetectionSet) -> KeyframeRecord:
        """Store a keyframe's detections with its pose (they vote now and retroactively)."""
        T = np.asarray(T_map_cam, np.float64)
        Km = np.asarray(K, np.float64)
        if T.shape != (4, 4) or Km.shape != (3, 3):
            raise ValueError(f"T_map_cam must be (4, 4) and K (3, 3), got {T.shape}, {Km.shape}")
        if len(detections) and (detections.class_ids.min() < 0
                                or detections.class_ids.max() >= self.n_classes):
            raise ValueError(f"keyframe {kf_id}: class id outside 0..{self.n_classes - 1}")
        rec = KeyframeRecord(int(kf_id), T, Km, (int(hw[0]), int(hw[1])), detections)
        self.keyframes[rec.kf_id] = rec
        return rec

    def upsert_points(self, ids: npt.ArrayLike, p_m: npt.ArrayLike) -> None:
        """Add new map points or move existing ones (after bundle adjustment)."""
        ids_a = np.asarray(ids, np.int64).reshape(-1)
        p = np.asarray(p_m, np.float64).reshape(-1, 3)
        if len(ids_a) != len(p):
            raise ValueError(f"{len(ids_a)} point ids but {len(p)} positions")
        for i, pi in zip(ids_a.tolist(), p, strict=True):
            pt = self._points.get(i)
            if pt is None:
                self._points[i] = _Point(pi.copy(), np.zeros(self.n_classes + 1))
            else:
                pt.p_m = pi.copy()

    def vote(self, kf_id: int, point_ids: npt.ArrayLike) -> int:
        """Let keyframe ``kf_id`` vote for the given (observed) points; returns votes cast.

        Points already voted by this keyframe, unknown points and points that do not project
        inside the image with positive depth are skipped.
        """
        rec = self.keyframes.get(int(kf_id))
        if rec is None:
            raise KeyError(f"keyframe {kf_id} has no stored detections")
        ids = [i for i in np.asarray(point_ids, np.int64).reshape(-1).tolist()
               if i in self._points and rec.kf_id not in self._points[i].voted_by]
        if not ids:
            return 0
        p = np.stack([self._points[i].p_m for i in ids])
        uv, z = project_points(p, rec.T_map_cam, rec.K)
        h, w = rec.hw
        ok = (z > 0) & (z <= self.max_range_m) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (
            uv[:, 1] >= 0) & (uv[:, 1] < h)
        d = rec.detections
        b = d.boxes_px
        inside = ((uv[:, None, 0] >= b[None, :, 0]) & (uv[:, None, 0] <= b[None, :, 2])
                  & (uv[:, None, 1] >= b[None, :, 1]) & (uv[:, None, 1] <= b[None, :, 3]))
        weight = d.scores if self.confidence_weighting else np.ones(len(d))
        cast = 0
        for k, i in enumerate(ids):
            if not ok[k]:
                continue
            pt = self._points[i]
            pt.voted_by.add(rec.kf_id)
            hits = np.flatnonzero(inside[k])
            if len(hits) == 0:
                pt.votes[self.n_classes] += 1.0
            else:  # one vote per class per keyframe, the best box of that class
                for c in np.unique(d.class_ids[hits]):
                    pt.votes[c] += float(np.max(weight[hits][d.class_ids[hits] == c]))
            cast += 1
        return cast

    def vote_retroactively(self, point_ids: npt.ArrayLike) -> int:
        """New points voted by every stored keyframe they project into (section 16.2)."""
        return sum(self.vote(k, point_ids) for k in list(self.keyframes))

    def counters(self, point_id: int) -> FloatArray:
        """Vote counters of one point: classes 0..C-1, then "no class"."""
        return self._points[int(point_id)].votes.copy()

    def labelled_points(self, classes: tuple[int, ...], min_certainty_percent: float
                        ) -> tuple[IntArray, FloatArray]:
        """``(ids, p_m)`` of the points labelled one of ``classes`` with at least that
        certainty."""
        ids, p, label, cert = self.labels()
        keep = np.isin(label, classes) & (cert >= min_certainty_percent)
        return ids[keep], p[keep]

    def labels(self) -> tuple[IntArray, FloatArray, IntArray, FloatArray]:
        """``(ids, p_m, label, certainty_percent)``; label -1 = no class (or no votes)."""
        ids = np.fromiter(self._points, np.int64, len(self._points))
        if len(ids) == 0:
            return ids, np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0)
        p = np.stack([self._points[i].p_m for i in ids.tolist()])
        v = np.stack([self._points[i].votes for i in ids.tolist()])
        total = v.sum(axis=1)
        best = np.argmax(v, axis=1)
        cert = np.where(total > 0, v[np.arange(len(v)), best] / np.maximum(total, 1e-12), 0.0)
        label = np.where((best == self.n_classes) | (total == 0), NO_CLASS, best)
        return ids, p, label.astype(np.int64), 100.0 * cert

    def to_message(self, t_ns: int, frame_id: str = "map") -> MapPoints:
        ids, p, label, cert = self.labels()
        return MapPoints(t_ns=t_ns, frame_id=frame_id, ids=ids, p_m=p, labels=label,
                         certainty=cert / 100.0)


@dataclass(frozen=True, slots=True)
class PipeAxis:
    """A fitted pipe axis: polyline vertices (K, 3) with standard errors (K,), the direction
    (unit, 3) and its angular standard deviation, the inlier mask over the input points."""

    polyline_m: FloatArray
    sigma_m: FloatArray
    direction: FloatArray
    direction_sigma_rad: float
    inliers: npt.NDArray[np.bool_]
    radius_m: float
    rmse_m: float


def _line_dist(p: FloatArray, c: FloatArray, d: FloatArray) -> FloatArray:
    r = p - c
    return np.linalg.norm(r - np.outer(r @ d, d), axis=1)


def _circle_centre(q: FloatArray, c: FloatArray, d: FloatArray, r: float) -> FloatArray:
    """Axis point of a shell of radius ``r`` around direction ``d``: Gauss-Newton on the
    cross-section (points projected on the plane normal to ``d``), started at the Kasa fit."""
    e1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    xy = np.column_stack([(q - c) @ e1, (q - c) @ e2])
    A = np.column_stack([xy, np.ones(len(xy))])
    sol = np.linalg.lstsq(A, -(xy**2).sum(axis=1), rcond=None)[0]
    m = -0.5 * sol[:2]
    for _ in range(10):
        diff = xy - m
        rho = np.maximum(np.linalg.norm(diff, axis=1), 1e-9)
        J = -diff / rho[:, None]
        step = np.linalg.lstsq(J, -(rho - r), rcond=None)[0]
        m = m + step
        if np.linalg.norm(step) < 1e-6:
            break
    return c + m[0] * e1 + m[1] * e2


def fit_pipe_axis(
    points_m: npt.ArrayLike,
    rng: np.random.Generator,
    inlier_tol_m: float = 0.3,
    radius_m: float | None = None,
    iterations: int = 300,
    segment_m: float = 2.0,
    min_inliers: int = 10,
) -> PipeAxis:
    """RANSAC line (``radius_m=None``) or cylinder-shell fit of pipe-labelled points."""
    p = np.asarray(points_m, np.float64).reshape(-1, 3)
    if len(p) < max(2, min_inliers):
        raise ValueError(f"need at least {max(2, min_inliers)} points to fit a pipe, got {len(p)}")
    r0 = 0.0 if radius_m is None else float(radius_m)

    def residual(c: FloatArray, d: FloatArray) -> FloatArray:
        return np.abs(_line_dist(p, c, d) - r0) if radius_m is not None else _line_dist(p, c, d)

    # hypotheses: the line through two distinct points; for a shell, inliers lie within
    # r + tol of it. Scored in blocks (all points against a block of lines at once).
    tol_h = inlier_tol_m + 2.0 * r0
    best = np.zeros(len(p), bool)
    n_best = 0
    i_all = rng.integers(0, len(p), iterations)
    j_all = (i_all + rng.integers(1, len(p), iterations)) % len(p)
    block = max(1, 20_000 // len(p))
    for b0 in range(0, iterations, block):
        i, j = i_all[b0:b0 + block], j_all[b0:b0 + block]
        d = p[j] - p[i]
        n = np.linalg.norm(d, axis=1)
        ok = n >= 1e-6
        if not ok.any():
            continue
        i, d = i[ok], d[ok] / n[ok, None]
        r = p[None, :, :] - p[i][:, None, :]  # (H, N, 3)
        along = np.einsum("hnk,hk->hn", r, d)
        dist2 = np.einsum("hnk,hnk->hn", r, r) - along**2
        inl = dist2 < tol_h**2
        counts = inl.sum(axis=1)
        h = int(np.argmax(counts))
        if counts[h] > n_best:
            n_best = int(counts[h])
            best = inl[h]
    if best.sum() < min_inliers:
        raise ValueError(f"RANSAC found only {int(best.sum())} inliers (< {min_inliers})")
    c_axis = p[best].mean(axis=0)
    for _ in range(4):  # refinement: PCA direction, then (cylinder) the circle centre
        c = p[best].mean(axis=0)
        _, _, vt = np.linalg.svd(p[best] - c, full_matrices=False)
        d = vt[0]
        c_axis = c if radius_m is None else _circle_centre(p[best], c, d, r0)
        new = residual(c_axis, d) < inlier_tol_m
        if new.sum() < min_inliers:
            break
        best = new
    q = p[best]
    c = q.mean(axis=0)
    _, s, vt = np.linalg.svd(q - c, full_matrices=False)
    d = vt[0] / np.linalg.norm(vt[0])
    if radius_m is not None:
        c = _circle_centre(q, c, d, r0)
    if d[np.argmax(np.abs(d))] < 0:
        d = -d
    n_in = len(q)
    lam = s**2 / max(n_in - 1, 1)
    dir_sigma = float(np.sqrt(max(lam[1], 1e-12) / (max(lam[0], 1e-12) * n_in)))
    t = (q - c) @ d
    perp = (q - c) - np.outer(t, d)
    dist = np.linalg.norm(perp, axis=1)
    radius = float(np.median(dist)) if radius_m is None else r0
    edges = np.arange(t.min(), t.max() + segment_m, segment_m)
    verts, sig = [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        m = (t >= a) & (t < b) if b < edges[-1] else (t >= a) & (t <= b)
        if m.sum() < 2:
            continue
        # the vertex is the axis point: centroid of the segment's axis-projected feet plus
        # the mean perpendicular offset (points on one side of the shell average off-axis)
        foot = c + np.outer(t[m], d)
        off = perp[m].mean(axis=0) if radius_m is None else np.zeros(3)
        verts.append(foot.mean(axis=0) + off)
        sig.append(float(np.sqrt(np.mean(np.sum((perp[m] - off) ** 2, axis=1)) / m.sum())))
    rmse = float(np.sqrt(np.mean((dist - (0.0 if radius_m is None else r0)) ** 2)))
    return PipeAxis(np.asarray(verts), np.asarray(sig), d, dir_sigma, best, radius, rmse)
