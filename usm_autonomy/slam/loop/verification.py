"""Geometric verification of a place-recognition hit: ORB matching + stereo PnP RANSAC.

The candidate keyframe's stereo points (its camera frame) are matched to the query's ORB
keypoints by Hamming distance (nearest neighbour, Lowe ratio, absolute gate), then
``cv2.solvePnPRansac`` (EPnP hypotheses, reprojection gate) gives ``T_qc`` — the candidate's
frame expressed in the query camera. In stereo modes scale is observed, so the transform is
SE(3) (the thesis's Sim(3) of section 8.1.6 is only needed in mono). The RANSAC pose is then
refined by the odometry's motion-only BA (:func:`usm_autonomy.slam.odometry.optimise_pose`)
with the stereo residual ``[u, v, u_r]`` where the query has a right-image match.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from usm_autonomy.slam.loop.keyframe import OrbFeatures, se3
from usm_autonomy.slam.odometry import StereoCamera, optimise_pose

__all__ = ["VerifyConfig", "Verification", "match_descriptors", "match_guided", "verify_pnp"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class VerifyConfig:
    """Matching and RANSAC thresholds."""

    max_hamming: int = 64
    ratio: float = 0.8
    min_matches: int = 20
    min_inliers: int = 30
    ransac_px: float = 3.0
    ransac_iters: int = 200
    confidence: float = 0.99
    prior_radius_px: float = 40.0


@dataclass(frozen=True)
class Verification:
    """Accepted geometric match: ``T_qc`` maps candidate-frame points into the query camera."""

    T_qc: FloatArray
    n_matches: int
    n_inliers: int
    query_idx: npt.NDArray[np.int64]  # inlier keypoints of the query
    cand_idx: npt.NDArray[np.int64]  # the candidate keypoints they matched


def match_descriptors(
    q: npt.NDArray[np.uint8], c: npt.NDArray[np.uint8], max_hamming: int, ratio: float
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Nearest-neighbour matches ``q[i] -> c[j]`` passing the ratio test and Hamming gate."""
    if q.shape[0] == 0 or c.shape[0] < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    bf = cv2.BFMatcher(cv2.NORM_HAMMING)
    qi: list[int] = []
    ci: list[int] = []
    used: dict[int, tuple[int, float]] = {}
    for pair in bf.knnMatch(q, c, k=2):
        if len(pair) < 2:
            continue
        m, n = pair
        if m.distance > max_hamming or m.distance >= ratio * n.distance:
            continue
        prev = used.get(m.trainIdx)
        if prev is not None and prev[1] <= m.distance:
            continue  # keep one query per candidate point (the closer one)
        used[m.trainIdx] = (m.queryIdx, m.distance)
    for j, (i, _) in used.items():
        qi.append(i)
        ci.append(j)
    return np.asarray(qi, dtype=np.int64), np.asarray(ci, dtype=np.int64)


def match_guided(
    query: OrbFeatures,
    cand: OrbFeatures,
    cand_idx: npt.NDArray[np.int64],
    T_qc_prior: FloatArray,
    cam: StereoCamera,
    radius_px: float,
    max_hamming: int,
    ratio: float,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Matches searched only near the candidate points' projections under a prior pose.

    Repetitive texture (pool tiles) defeats a global nearest-neighbour search; with the
    odometry's relative pose the search shrinks to a disc of ``radius_px``, as ORB-SLAM's
    search by projection does after a first estimate.
    """
    p = cand.p_c[cand_idx] @ T_qc_prior[:3, :3].T + T_qc_prior[:3, 3]
    front = p[:, 2] > 0.05
    z = np.where(front, p[:, 2], 1.0)
    proj = np.column_stack([cam.fx * p[:, 0] / z + cam.cx, cam.fy * p[:, 1] / z + cam.cy])
    if query.uv.shape[0] == 0 or not np.any(front):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    from usm_autonomy.slam.loop.vocabulary import hamming_matrix

    d2 = np.sum((proj[:, None, :] - query.uv[None, :, :]) ** 2, axis=2)
    near = (d2 <= radius_px * radius_px) & front[:, None]
    ham = np.where(near, hamming_matrix(cand.desc[cand_idx], query.desc), 10_000)
    best_q = np.argmin(ham, axis=1)
    best = ham[np.arange(ham.shape[0]), best_q]
    ham2 = ham.copy()
    ham2[np.arange(ham.shape[0]), best_q] = 10_000
    second = ham2.min(axis=1)
    ok = (best <= max_hamming) & (best < ratio * second)
    # one candidate point per query keypoint (the closer in descriptor space)
    cj = np.flatnonzero(ok)
    order = cj[np.argsort(best[cj], kind="stable")]
    _, first = np.unique(best_q[order], return_index=True)
    cj = np.sort(order[first])
    return best_q[cj].astype(np.int64), cand_idx[cj].astype(np.int64)


def verify_pnp(
    query: OrbFeatures,
    cand: OrbFeatures,
    cam: StereoCamera,
    cfg: VerifyConfig | None = None,
    seed: int = 0,
    T_qc_prior: FloatArray | None = None,
) -> Verification | None:
    """Stereo PnP RANSAC of the query camera against the candidate's points; None if rejected.

    With ``T_qc_prior`` (the relative pose the current map predicts) matching is guided by
    projection (:func:`match_guided`), otherwise global (:func:`match_descriptors`).
    """
    c = cfg or VerifyConfig()
    depth = np.flatnonzero(cand.has_depth)
    if depth.size < c.min_matches or len(query) < c.min_matches:
        return None
    if T_qc_prior is not None:
        qi, cj = match_guided(
            query, cand, depth, T_qc_prior, cam, c.prior_radius_px, c.max_hamming, c.ratio
        )
        if qi.size < c.min_matches:
            return None
        obj = cand.p_c[cj].astype(np.float64)
        img = query.uv[qi].astype(np.float64)
        return _solve(query, obj, img, qi, cj, cam, c, seed)
    qi, cj = match_descriptors(query.desc, cand.desc[depth], c.max_hamming, c.ratio)
    if qi.size < c.min_matches:
        return None
    cj = depth[cj]
    obj = cand.p_c[cj].astype(np.float64)
    img = query.uv[qi].astype(np.float64)
    return _solve(query, obj, img, qi, cj, cam, c, seed)


def _solve(
    query: OrbFeatures,
    obj: FloatArray,
    img: FloatArray,
    qi: npt.NDArray[np.int64],
    cj: npt.NDArray[np.int64],
    cam: StereoCamera,
    c: VerifyConfig,
    seed: int,
) -> Verification | None:
    """RANSAC PnP, then stereo motion-only refinement; None below the inlier threshold."""
    K = np.array([[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])
    cv2.setRNGSeed(seed)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        obj,
        img,
        K,
        None,
        iterationsCount=c.ransac_iters,
        reprojectionError=c.ransac_px,
        confidence=c.confidence,
        flags=cv2.SOLVEPNP_EPNP,
    )
    if not ok or inl is None or inl.size < c.min_inliers // 2:
        return None
    R, _ = cv2.Rodrigues(rvec)
    ur = query.u_right_px[qi]
    obs = np.column_stack([img, ur])
    R2, t2, mask = optimise_pose(R, tvec.reshape(3), obj, obs, cam)
    n_in = int(mask.sum())
    if n_in < c.min_inliers:
        return None
    return Verification(se3(R2, t2), int(qi.size), n_in, qi[mask], cj[mask])
