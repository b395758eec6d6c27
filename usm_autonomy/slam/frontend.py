"""Stereo front end: grid-distributed FAST, pyramidal KLT tracking, row stereo matching.

Per frame (thesis section 8.1.4, with optical-flow tracking instead of per-frame ORB):

1. track the previous left features into the new left image with pyramidal Lucas-Kanade
   (seeded by a predicted position when the caller has one, e.g. from the IMU);
2. when fewer than ``refill_ratio * n_features`` survive, detect FAST corners (threshold
   ``fast_min``; the score prefers corners above ``fast_init``) and fill the grid cells that
   are below their quota (section 8.1.4 distribution). The thesis's thresholds were 15/25
   (section 9.1.3); ``fast_min`` is 7 (ORB-SLAM's minimum) because on the turbid pipe_field
   seabed 15 leaves ~30 stereo points and the track is lost in 145 of 750 survey frames
   (31 with 7); three pool sequences re-run stay within the table's spread (RESULTS.md);
3. match every left feature along its rectified row in the right image by ZNCC with parabolic
   sub-pixel peak (one Numba kernel), then refine with a one-level Lucas-Kanade step seeded by
   that match (removes the parabola's pixel-locking bias), giving disparity and ``Z = f b / d``.

ORB descriptors are computed only for keyframes (:func:`orb_descriptors`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numba
import numpy as np
import numpy.typing as npt

__all__ = [
    "FrontendConfig",
    "FrontendError",
    "StereoFeatures",
    "StereoFrontend",
    "StereoRectifier",
    "stereo_match_rows",
    "select_grid",
    "triangulate_rectified",
    "orb_descriptors",
]

FloatArray = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]


class FrontendError(ValueError):
    """Bad images or parameters for the front end."""


@dataclass(frozen=True)
class FrontendConfig:
    """Front-end parameters (feature budget, grid, FAST thresholds, KLT and stereo search)."""

    n_features: int = 200
    grid_cols: int = 8
    grid_rows: int = 6
    fast_init: int = 25
    fast_min: int = 7
    min_distance_px: int = 12
    refill_ratio: float = 0.8
    klt_window_px: int = 15
    klt_levels: int = 3
    klt_max_error: float = 30.0
    stereo_patch_radius: int = 3
    min_disparity_px: float = 1.0
    max_disparity_px: float = 120.0
    min_zncc: float = 0.8
    stereo_klt_refine: bool = True
    border_px: int = 8


@numba.njit(cache=True, nogil=True)
def _stereo_kernel(
    left: np.ndarray,
    right: np.ndarray,
    uv: np.ndarray,
    r: int,
    d_min: int,
    d_max: int,
    min_score: float,
    disp: np.ndarray,
    score: np.ndarray,
) -> None:
    """ZNCC search along the row of each left feature; parabolic sub-pixel peak."""
    h, w = left.shape
    n = uv.shape[0]
    npx = (2 * r + 1) * (2 * r + 1)
    costs = np.empty(d_max + 2)
    for i in range(n):
        disp[i] = np.nan
        score[i] = -1.0
        uc = int(np.floor(uv[i, 0] + 0.5))
        vc = int(np.floor(uv[i, 1] + 0.5))
        if vc - r < 0 or vc + r >= h or uc - r < 0 or uc + r >= w:
            continue
        ml = 0.0
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                ml += left[vc + dy, uc + dx]
        ml /= npx
        vl = 0.0
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                t = left[vc + dy, uc + dx] - ml
                vl += t * t
        if vl < npx * 4.0:  # textureless patch
            continue
        best = -2.0
        best_d = -1
        hi = min(d_max, uc - r)
        for d in range(d_max + 2):
            costs[d] = -2.0
        for d in range(d_min, hi + 1):
            ur = uc - d
            mr = 0.0
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    mr += right[vc + dy, ur + dx]
            mr /= npx
            cr = 0.0
            vr = 0.0
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    a = left[vc + dy, uc + dx] - ml
                    b = right[vc + dy, ur + dx] - mr
                    cr += a * b
                    vr += b * b
            s = cr / np.sqrt(vl * vr + 1e-9)
            costs[d] = s
            if s > best:
                best = s
                best_d = d
        if best_d < 0 or best < min_score:
            continue
        second = -2.0
        for d in range(d_min, hi + 1):
            if abs(d - best_d) > 2 and costs[d] > second:
                second = costs[d]
        if second > best - 0.02:  # ambiguous (repetitive texture)
            continue
        sub = 0.0
        if best_d > d_min and best_d < hi:
            c0 = costs[best_d - 1]
            c1 = costs[best_d]
            c2 = costs[best_d + 1]
            den = c0 - 2.0 * c1 + c2
            if den < 0.0:
                sub = 0.5 * (c0 - c2) / den
        disp[i] = best_d + sub
        score[i] = best


def stereo_match_rows(
    left: U8, right: U8, uv: npt.ArrayLike, cfg: FrontendConfig | None = None
) -> tuple[FloatArray, FloatArray]:
    """Disparity (NaN where unmatched) and ZNCC score of left features in a rectified pair."""
    c = cfg or FrontendConfig()
    pts = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 2)
    disp = np.empty(pts.shape[0])
    score = np.empty(pts.shape[0])
    _stereo_kernel(
        left.astype(np.float32), right.astype(np.float32), pts, c.stereo_patch_radius,
        int(max(0, np.floor(c.min_disparity_px))), int(np.ceil(c.max_disparity_px)),
        c.min_zncc, disp, score,
    )  # fmt: skip
    ok = np.isfinite(disp)
    if c.stereo_klt_refine and np.any(ok):
        # unbiased sub-pixel refinement: Lucas-Kanade left -> right seeded by the ZNCC match
        p0 = pts[ok].astype(np.float32).reshape(-1, 1, 2)
        p1 = p0.copy()
        p1[:, 0, 0] -= disp[ok].astype(np.float32)
        win = 2 * c.stereo_patch_radius + 5
        p1, st, _ = cv2.calcOpticalFlowPyrLK(
            left, right, p0, p1, winSize=(win, win), maxLevel=0,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 10, 0.01),
        )  # fmt: skip
        d_ref = p0[:, 0, 0] - p1[:, 0, 0]
        good = (st.reshape(-1) == 1) & (np.abs(p1[:, 0, 1] - p0[:, 0, 1]) < 0.7)
        good &= np.abs(d_ref - disp[ok]) < 1.5
        d_new = np.where(good, d_ref, np.nan)
        disp[ok] = d_new
    disp[~(disp >= c.min_disparity_px)] = np.nan
    return disp, score


def select_grid(
    cand_xy: npt.ArrayLike,
    cand_score: npt.ArrayLike,
    existing_xy: npt.ArrayLike,
    shape_hw: tuple[int, int],
    cfg: FrontendConfig,
) -> npt.NDArray[np.int64]:
    """Indices of candidates that fill under-quota grid cells, strongest first (section 8.1.4).

    A candidate closer than ``min_distance_px`` (on a coarse occupancy grid) to an existing or
    already chosen feature is skipped.
    """
    xy = np.asarray(cand_xy, dtype=np.float64).reshape(-1, 2)
    sc = np.asarray(cand_score, dtype=np.float64).reshape(-1)
    ex = np.asarray(existing_xy, dtype=np.float64).reshape(-1, 2)
    h, w = shape_hw
    gc, gr = cfg.grid_cols, cfg.grid_rows
    quota = int(np.ceil(cfg.n_features / (gc * gr)))
    md = max(1, cfg.min_distance_px)
    occ = np.zeros((h // md + 3, w // md + 3), dtype=bool)
    count = np.zeros((gr, gc), dtype=np.int64)

    def cell(p: np.ndarray) -> tuple[int, int]:
        return min(int(p[1] * gr / h), gr - 1), min(int(p[0] * gc / w), gc - 1)

    for p in ex:
        if 0 <= p[0] < w and 0 <= p[1] < h:
            count[cell(p)] += 1
            oy, ox = int(p[1] // md) + 1, int(p[0] // md) + 1
            occ[oy - 1 : oy + 2, ox - 1 : ox + 2] = True
    budget = cfg.n_features - int(count.sum())
    chosen: list[int] = []
    for i in np.argsort(-sc, kind="stable"):
        if budget <= 0:
            break
        p = xy[i]
        cy, cx = cell(p)
        if count[cy, cx] >= quota:
            continue
        oy, ox = int(p[1] // md) + 1, int(p[0] // md) + 1
        if occ[oy, ox]:
            continue
        occ[oy - 1 : oy + 2, ox - 1 : ox + 2] = True
        count[cy, cx] += 1
        chosen.append(int(i))
        budget -= 1
    return np.asarray(chosen, dtype=np.int64)


def triangulate_rectified(
    uv: npt.ArrayLike,
    disparity_px: npt.ArrayLike,
    fx: float,
    cx: float,
    cy: float,
    baseline_m: float,
    fy: float | None = None,
) -> FloatArray:
    """Points (N, 3) in the rectified left camera frame: ``Z = f b / d`` (thesis eq. 4.x)."""
    p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(disparity_px, dtype=np.float64).reshape(-1)
    if baseline_m <= 0.0 or fx <= 0.0:
        raise FrontendError("baseline and focal length must be positive")
    f_y = fx if fy is None else fy
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(d > 0, fx * baseline_m / d, np.nan)
    return np.stack([(p[:, 0] - cx) * z / fx, (p[:, 1] - cy) * z / f_y, z], axis=1)


def orb_descriptors(
    image: U8, uv: npt.ArrayLike, size_px: float = 31.0
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.uint8]]:
    """ORB descriptors (M, 32) at given points (keyframes only); returns the kept indices."""
    pts = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    kps = [cv2.KeyPoint(float(x), float(y), size_px, -1, 0, 0, i) for i, (x, y) in enumerate(pts)]
    orb = cv2.ORB_create(edgeThreshold=19, patchSize=31)
    kps2, desc = orb.compute(image, kps)
    if desc is None or not kps2:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 32), dtype=np.uint8)
    return np.array([k.class_id for k in kps2], dtype=np.int64), desc


@dataclass
class StereoFeatures:
    """Features of one stereo frame: ids, left pixels, disparity (NaN = no stereo match)."""

    t_ns: int
    ids: npt.NDArray[np.int64]
    uv: FloatArray
    disparity_px: FloatArray
    n_new: int = 0
    timing_ms: dict[str, float] = field(default_factory=dict)


class StereoRectifier:
    """Undistort-and-rectify maps from a stereo calibration (``cv2.stereoRectify``)."""

    def __init__(
        self,
        K0: npt.ArrayLike,
        D0: npt.ArrayLike,
        K1: npt.ArrayLike,
        D1: npt.ArrayLike,
        R_10: npt.ArrayLike,
        t_10_m: npt.ArrayLike,
        size_wh: tuple[int, int],
    ) -> None:
        k0, k1 = np.asarray(K0, np.float64), np.asarray(K1, np.float64)
        d0, d1 = np.asarray(D0, np.float64), np.asarray(D1, np.float64)
        R, t = np.asarray(R_10, np.float64), np.asarray(t_10_m, np.float64).reshape(3, 1)
        R0, R1, P0, P1, _, _, _ = cv2.stereoRectify(
            k0, d0, k1, d1, size_wh, R, t, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0
        )
        self.map0 = cv2.initUndistortRectifyMap(k0, d0, R0, P0, size_wh, cv2.CV_16SC2)
        self.map1 = cv2.initUndistortRectifyMap(k1, d1, R1, P1, size_wh, cv2.CV_16SC2)
        self.R_rect0 = R0
        self.fx, self.fy = float(P0[0, 0]), float(P0[1, 1])
        self.cx, self.cy = float(P0[0, 2]), float(P0[1, 2])
        self.baseline_m = float(-P1[0, 3] / P1[0, 0])
        # already rectified input (e.g. the simulator's pinhole pair): skip the remap
        self.identity = bool(
            not np.any(d0)
            and not np.any(d1)
            and np.allclose(R0, np.eye(3), atol=1e-9)
            and np.allclose(R1, np.eye(3), atol=1e-9)
            and np.allclose(P0[:3, :3], k0, atol=1e-6)
            and np.allclose(P1[:3, :3], k1, atol=1e-6)
        )

    def rectify(self, left: U8, right: U8) -> tuple[U8, U8]:
        """Rectified left and right images (bilinear; unchanged when already rectified)."""
        if self.identity:
            return left, right
        return (
            cv2.remap(left, *self.map0, cv2.INTER_LINEAR),
            cv2.remap(right, *self.map1, cv2.INTER_LINEAR),
        )


class StereoFrontend:
    """Frame-to-frame KLT tracker with grid refill and per-frame row stereo matching."""

    def __init__(self, cfg: FrontendConfig | None = None) -> None:
        self.cfg = cfg or FrontendConfig()
        c = self.cfg
        if c.fast_min > c.fast_init or c.fast_min < 1:
            raise FrontendError("need 1 <= fast_min <= fast_init")
        if c.n_features < 1 or c.grid_cols < 1 or c.grid_rows < 1:
            raise FrontendError("feature budget and grid must be positive")
        self._fast = cv2.FastFeatureDetector_create(c.fast_min, True)
        self._prev_img: U8 | None = None
        self._uv = np.zeros((0, 2), dtype=np.float32)
        self._ids = np.zeros(0, dtype=np.int64)
        self._next_id = 0

    def reset(self) -> None:
        """Drop all tracks (e.g. after a lost state)."""
        self._prev_img = None
        self._uv = np.zeros((0, 2), dtype=np.float32)
        self._ids = np.zeros(0, dtype=np.int64)

    def _detect(self, img: U8) -> int:
        c = self.cfg
        kps = self._fast.detect(img)
        if not kps:
            return 0
        xy = np.array([k.pt for k in kps], dtype=np.float64)
        sc = np.array([k.response for k in kps], dtype=np.float64)
        h, w = img.shape
        b = c.border_px
        ok = (xy[:, 0] >= b) & (xy[:, 0] < w - b) & (xy[:, 1] >= b) & (xy[:, 1] < h - b)
        xy, sc = xy[ok], sc[ok]
        # corners above the thesis's initial threshold first, then the rest (15/25 rule)
        sc = sc + np.where(sc >= c.fast_init, 1e6, 0.0)
        idx = select_grid(xy, sc, self._uv, (h, w), c)
        if idx.size == 0:
            return 0
        new_ids = np.arange(self._next_id, self._next_id + idx.size, dtype=np.int64)
        self._next_id += int(idx.size)
        self._uv = np.vstack([self._uv, xy[idx].astype(np.float32)])
        self._ids = np.concatenate([self._ids, new_ids])
        return int(idx.size)

    def process(
        self,
        t_ns: int,
        left: U8,
        right: U8 | None,
        predicted_uv: dict[int, npt.ArrayLike] | None = None,
    ) -> StereoFeatures:
        """Track, refill and stereo-match one rectified frame (``right`` may be None)."""
        import time

        c = self.cfg
        if left.ndim != 2 or left.dtype != np.uint8:
            raise FrontendError(f"left image must be 2-D uint8, got {left.shape} {left.dtype}")
        if right is not None and right.shape != left.shape:
            raise FrontendError(f"right image {right.shape} differs from left {left.shape}")
        timing: dict[str, float] = {}
        t0 = time.perf_counter()
        t1 = t0
        if self._prev_img is not None and self._uv.shape[0] > 0:
            p0 = self._uv.reshape(-1, 1, 2)
            flags = 0
            p1_init = None
            if predicted_uv:
                p1_init = p0.copy()
                for k, fid in enumerate(self._ids):
                    if int(fid) in predicted_uv:
                        p1_init[k, 0] = np.asarray(predicted_uv[int(fid)], np.float32)
                flags = cv2.OPTFLOW_USE_INITIAL_FLOW
            p1, st, err = cv2.calcOpticalFlowPyrLK(
                self._prev_img,
                left,
                p0,
                p1_init,
                winSize=(c.klt_window_px, c.klt_window_px),
                maxLevel=c.klt_levels,
                flags=flags,
                criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 0.03),
            )
            p1 = p1.reshape(-1, 2)
            h, w = left.shape
            ok = (st.reshape(-1) == 1) & (err.reshape(-1) < c.klt_max_error)
            ok &= (p1[:, 0] >= c.border_px) & (p1[:, 0] < w - c.border_px)
            ok &= (p1[:, 1] >= c.border_px) & (p1[:, 1] < h - c.border_px)
            self._uv, self._ids = p1[ok], self._ids[ok]
        t2 = time.perf_counter()
        timing["klt"] = 1e3 * (t2 - t1)
        n_new = 0
        if self._uv.shape[0] < c.refill_ratio * c.n_features:
            n_new = self._detect(left)
        t3 = time.perf_counter()
        timing["detect"] = 1e3 * (t3 - t2)
        if right is not None and self._uv.shape[0] > 0:
            disp, _ = stereo_match_rows(left, right, self._uv, c)
        else:
            disp = np.full(self._uv.shape[0], np.nan)
        timing["stereo"] = 1e3 * (time.perf_counter() - t3)
        self._prev_img = left
        return StereoFeatures(
            t_ns, self._ids.copy(), self._uv.astype(np.float64), disp, n_new, timing
        )

    def drop(self, ids: npt.ArrayLike) -> None:
        """Stop tracking the given feature ids (outliers found by the pose solver)."""
        bad = np.isin(self._ids, np.asarray(ids, dtype=np.int64))
        self._uv, self._ids = self._uv[~bad], self._ids[~bad]
