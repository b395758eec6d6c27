"""Monocular map initialisation and temporal triangulation (thesis sections 7.2, 8.1.3).

- :func:`two_view_init`: the relative pose of two frames from tracked pixels (essential matrix
  with RANSAC, ``cv2.findEssentialMat`` / ``cv2.recoverPose``), accepted only with enough
  parallax and enough well-triangulated points; the translation has unit norm (mono scale is
  unobservable, section 9.2.3) and the caller chooses the scale.
- :func:`triangulate_views`: linear (DLT) triangulation of points observed from two camera
  poses that may differ per point (first keyframe that saw the feature and the current one),
  with cheirality, parallax-angle and reprojection checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

__all__ = ["TwoView", "two_view_init", "triangulate_views"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TwoView:
    """Relative pose ``T_c1c0`` (unit translation) and points in camera 0 (unit scale)."""

    R_10: FloatArray
    t_10: FloatArray
    p_c0: FloatArray  # (M, 3)
    index: npt.NDArray[np.int64]  # rows of the input that were triangulated
    median_parallax_deg: float


def _bearing(uv: FloatArray, K: FloatArray) -> FloatArray:
    x = (uv[:, 0] - K[0, 2]) / K[0, 0]
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=1)


def triangulate_views(
    R_wc0: FloatArray,
    p_wc0: FloatArray,
    uv0: FloatArray,
    R_wc1: FloatArray,
    p_wc1: FloatArray,
    uv1: FloatArray,
    K: FloatArray,
    min_parallax_deg: float = 1.0,
    max_reproj_px: float = 2.0,
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """World points (N, 3) from two views each (poses may be (3,3)/(3,) or per point (N,...)).

    DLT on ``x ~ K [R_cw | t_cw] X`` for both views; a point is accepted when it lies in front
    of both cameras, the rays meet at more than ``min_parallax_deg`` and both reprojection
    errors are below ``max_reproj_px``.
    """
    n = uv0.shape[0]
    R0 = np.broadcast_to(R_wc0, (n, 3, 3))
    R1 = np.broadcast_to(R_wc1, (n, 3, 3))
    c0 = np.broadcast_to(p_wc0, (n, 3))
    c1 = np.broadcast_to(p_wc1, (n, 3))
    b0 = _bearing(uv0, K)
    b1 = _bearing(uv1, K)
    out = np.full((n, 3), np.nan)
    if n == 0:
        return out, np.zeros(0, dtype=bool)
    A = np.zeros((n, 4, 4))
    for k, (R, c, b) in enumerate(((R0, c0, b0), (R1, c1, b1))):
        Rcw = np.transpose(R, (0, 2, 1))
        tcw = -np.einsum("nij,nj->ni", Rcw, c)
        P = np.concatenate([Rcw, tcw[:, :, None]], axis=2)  # (n, 3, 4), normalised camera
        A[:, 2 * k] = b[:, 0, None] * P[:, 2] - P[:, 0]
        A[:, 2 * k + 1] = b[:, 1, None] * P[:, 2] - P[:, 1]
    _, _, Vt = np.linalg.svd(A)
    X = Vt[:, -1, :]
    w = X[:, 3]
    ok = np.abs(w) > 1e-12
    pw = np.where(ok[:, None], X[:, :3] / np.where(ok, w, 1.0)[:, None], np.nan)
    for R, c, uv in ((R0, c0, uv0), (R1, c1, uv1)):
        pc = np.einsum("nji,nj->ni", R, pw - c)
        z = pc[:, 2]
        ok &= z > 1e-3
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K[0, 0] * pc[:, 0] / z + K[0, 2]
            v = K[1, 1] * pc[:, 1] / z + K[1, 2]
        ok &= (u - uv[:, 0]) ** 2 + (v - uv[:, 1]) ** 2 < max_reproj_px**2
    r0, r1 = pw - c0, pw - c1
    with np.errstate(invalid="ignore"):
        cosang = np.sum(r0 * r1, axis=1) / (
            np.linalg.norm(r0, axis=1) * np.linalg.norm(r1, axis=1) + 1e-12
        )
    ok &= cosang < np.cos(np.deg2rad(min_parallax_deg))
    ok &= np.all(np.isfinite(pw), axis=1)
    out[ok] = pw[ok]
    return out, ok


def two_view_init(
    uv0: FloatArray,
    uv1: FloatArray,
    K: FloatArray,
    min_points: int = 50,
    min_pixel_shift: float = 20.0,
    min_parallax_deg: float = 1.0,
) -> TwoView | str:
    """Relative pose and points from matched pixels, or the reason it is not yet possible."""
    n = uv0.shape[0]
    if n < min_points:
        return f"{n} tracked features (< {min_points})"
    shift = float(np.median(np.linalg.norm(uv1 - uv0, axis=1)))
    if shift < min_pixel_shift:
        return f"median feature shift {shift:.1f} px (< {min_pixel_shift:.0f} px parallax)"
    E, mask = cv2.findEssentialMat(uv0, uv1, K, method=cv2.RANSAC, prob=0.999, threshold=1.0)
    if E is None or E.shape != (3, 3):
        return "no essential matrix"
    n_in, R, t, mask2 = cv2.recoverPose(E, uv0, uv1, K, mask=mask.copy())
    if n_in < min_points:
        return f"{n_in} essential-matrix inliers (< {min_points})"
    inl = mask2.reshape(-1) > 0
    t = t.reshape(3) / max(np.linalg.norm(t), 1e-12)
    # camera 0 at the origin, camera 1 at c1 = -R^T t
    R_wc1 = R.T
    p_wc1 = -R.T @ t
    idx = np.flatnonzero(inl)
    pw, ok = triangulate_views(
        np.eye(3), np.zeros(3), uv0[idx], R_wc1, p_wc1, uv1[idx], K, min_parallax_deg
    )
    if int(ok.sum()) < min_points:
        return f"{int(ok.sum())} points with > {min_parallax_deg:g} deg parallax (< {min_points})"
    r0 = pw[ok]
    r1 = pw[ok] - p_wc1
    cosang = np.sum(r0 * r1, axis=1) / (np.linalg.norm(r0, axis=1) * np.linalg.norm(r1, axis=1))
    par = float(np.degrees(np.median(np.arccos(np.clip(cosang, -1.0, 1.0)))))
    return TwoView(R, t, pw[ok], idx[ok].astype(np.int64), par)
