"""Trajectory evaluation: association, Umeyama alignment, ATE, RPE, drift and end-pose score.

Pure functions on :class:`~usm_autonomy.slam.trajectory_io.Trajectory`. Conventions follow the
common tools (evo, rpg_trajectory_evaluation): timestamps associated by nearest neighbour within
``max_diff_s`` iterating over the shorter trajectory; ATE on positions after an SE(3) or Sim(3)
Umeyama alignment of the estimate onto the reference; RPE as the translation of
``(Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` for pose pairs a fixed number of frames or metres apart.

The thesis's score (section 9.2.1): the reference is moved rigidly so that its first pose equals
the estimate's first pose (the map frame is the first frame), and the score is the distance
between the last estimated and last reference positions; "GT scaled" first fixes the estimate's
scale with a Sim(3) fit over the first poses (those that saw the calibration board).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from usm_autonomy.slam.trajectory_io import Trajectory

__all__ = [
    "EvaluationError",
    "Alignment",
    "ErrorStats",
    "EndPoseScore",
    "Evaluation",
    "quat_to_rot_batch",
    "associate",
    "associate_trajectories",
    "umeyama",
    "align_trajectory",
    "error_stats",
    "ate",
    "rpe",
    "drift_percent",
    "end_pose_score",
    "evaluate",
    "format_table",
]

FloatArray = npt.NDArray[np.float64]
AlignMode = Literal["se3", "sim3", "none"]


class EvaluationError(ValueError):
    """Inputs that cannot be evaluated (no overlap, too few poses, bad parameters)."""


@dataclass(frozen=True)
class Alignment:
    """``p_ref ≈ scale * R @ p_est + t`` (the transform applied to the estimate)."""

    R: FloatArray
    t: FloatArray
    scale: float


@dataclass(frozen=True)
class ErrorStats:
    """Summary of a set of non-negative errors (metres)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    n: int


@dataclass(frozen=True)
class EndPoseScore:
    """Section 9.2.1 score: last-position error after aligning the first poses."""

    error_m: float
    path_length_m: float
    drift_percent: float
    scale: float


@dataclass(frozen=True)
class Evaluation:
    """Everything ``slam eval`` reports for one estimate/reference pair."""

    n_matched: int
    alignment: Alignment
    ate: ErrorStats
    rpe: ErrorStats | None
    end_pose: EndPoseScore
    path_length_m: float
    duration_s: float


def quat_to_rot_batch(q_wxyz: npt.ArrayLike) -> FloatArray:
    """Rotation matrices (N, 3, 3) of unit quaternions (N, 4) given as (w, x, y, z)."""
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1)[:, None]
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def _rot_to_quat_batch(R: FloatArray) -> FloatArray:
    from usm_autonomy.core.geometry import rot_to_quat

    return np.array([rot_to_quat(r) for r in R]).reshape(-1, 4)


def associate(
    t_a_s: npt.ArrayLike, t_b_s: npt.ArrayLike, max_diff_s: float = 0.01, offset_b_s: float = 0.0
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Indices ``(ia, ib)`` of nearest-timestamp pairs within ``max_diff_s``.

    The shorter list is iterated; each of its stamps takes the nearest stamp of the other list
    (``offset_b_s`` is added to list b first). Both inputs must be sorted.
    """
    if max_diff_s < 0.0:
        raise EvaluationError(f"max_diff_s must be >= 0, got {max_diff_s}")
    a = np.asarray(t_a_s, dtype=np.float64).reshape(-1)
    b = np.asarray(t_b_s, dtype=np.float64).reshape(-1) + offset_b_s
    swap = a.shape[0] > b.shape[0]
    short, long_ = (b, a) if swap else (a, b)
    if short.size == 0 or long_.size == 0:
        raise EvaluationError("cannot associate an empty trajectory")
    k = np.searchsorted(long_, short, side="right")
    k = np.clip(k, 0, long_.size - 1)
    diff_ub = np.abs(long_[k] - short)
    km1 = np.clip(k - 1, 0, long_.size - 1)
    diff_lb = np.where(k > 0, np.abs(short - long_[km1]), np.inf)
    take_ub = diff_ub < diff_lb
    j = np.where(take_ub, k, km1)
    d = np.where(take_ub, diff_ub, diff_lb)
    ok = d <= max_diff_s
    i_short = np.nonzero(ok)[0].astype(np.int64)
    i_long = j[ok].astype(np.int64)
    return (i_long, i_short) if swap else (i_short, i_long)


def associate_trajectories(
    est: Trajectory, ref: Trajectory, max_diff_s: float = 0.01, offset_s: float = 0.0
) -> tuple[Trajectory, Trajectory]:
    """The matched sub-trajectories ``(est', ref')`` of equal length; raises if none match."""
    ie, ir = associate(est.t_s, ref.t_s, max_diff_s, offset_s)
    if ie.size == 0:
        raise EvaluationError(
            f"no matching timestamps within {max_diff_s} s (estimate {est.t_s[0]:.3f}-"
            f"{est.t_s[-1]:.3f} s, reference {ref.t_s[0]:.3f}-{ref.t_s[-1]:.3f} s)"
        )
    return est.subset(ie), ref.subset(ir)


def umeyama(
    src: npt.ArrayLike, dst: npt.ArrayLike, with_scale: bool = False
) -> tuple[FloatArray, FloatArray, float]:
    """Least-squares ``(R, t, s)`` with ``dst ≈ s R src + t`` (Umeyama 1991, eqs. 34-42)."""
    x = np.asarray(src, dtype=np.float64)
    y = np.asarray(dst, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise EvaluationError(f"umeyama needs two (N, 3) arrays, got {x.shape} and {y.shape}")
    n = x.shape[0]
    if n < 3:
        raise EvaluationError(f"umeyama needs at least 3 points, got {n}")
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    sigma_x2 = float(np.sum(xc * xc)) / n
    cov = yc.T @ xc / n
    U, d, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0.0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    if with_scale:
        if sigma_x2 < 1e-18:
            raise EvaluationError("Sim(3) alignment of a trajectory that does not move")
        s = float(np.trace(np.diag(d) @ S)) / sigma_x2
    else:
        s = 1.0
    t = my - s * R @ mx
    return R, t, s


def _apply(traj: Trajectory, al: Alignment) -> Trajectory:
    p = al.scale * traj.p_m @ al.R.T + al.t
    R = np.einsum("ij,njk->nik", al.R, quat_to_rot_batch(traj.q_wb))
    return Trajectory(traj.t_s, p, _rot_to_quat_batch(R))


def align_trajectory(
    est: Trajectory, ref: Trajectory, mode: AlignMode = "se3", n_align: int | None = None
) -> tuple[Trajectory, Alignment]:
    """Align associated ``est`` onto ``ref`` (SE(3), Sim(3) or none) using the first ``n_align``."""
    if len(est) != len(ref):
        raise EvaluationError("align_trajectory needs associated trajectories of equal length")
    if mode == "none":
        al = Alignment(np.eye(3), np.zeros(3), 1.0)
        return est, al
    if mode not in ("se3", "sim3"):
        raise EvaluationError(f"unknown alignment {mode!r} (se3, sim3 or none)")
    n = len(est) if n_align is None or n_align <= 0 else min(n_align, len(est))
    R, t, s = umeyama(est.p_m[:n], ref.p_m[:n], with_scale=(mode == "sim3"))
    al = Alignment(R, t, s)
    return _apply(est, al), al


def error_stats(err: npt.ArrayLike) -> ErrorStats:
    """RMSE, mean, median, std, min, max of an error vector."""
    e = np.asarray(err, dtype=np.float64).reshape(-1)
    if e.size == 0:
        raise EvaluationError("no errors to summarise")
    return ErrorStats(
        rmse=float(np.sqrt(np.mean(e * e))),
        mean=float(np.mean(e)),
        median=float(np.median(e)),
        std=float(np.std(e)),
        min=float(np.min(e)),
        max=float(np.max(e)),
        n=int(e.size),
    )


def ate(est_aligned: Trajectory, ref: Trajectory) -> ErrorStats:
    """Absolute trajectory error of positions (associated, already aligned)."""
    if len(est_aligned) != len(ref):
        raise EvaluationError("ate needs associated trajectories of equal length")
    return error_stats(np.linalg.norm(est_aligned.p_m - ref.p_m, axis=1))


def _pairs(ref: Trajectory, delta: float, unit: str, all_pairs: bool) -> list[tuple[int, int]]:
    n = len(ref)
    if unit == "frames":
        d = int(round(delta))
        if d < 1 or d != delta:
            raise EvaluationError(f"RPE delta in frames must be a positive integer, got {delta}")
        if all_pairs:
            return [(i, i + d) for i in range(n - d)]
        ids = list(range(0, n, d))
        return list(zip(ids[:-1], ids[1:], strict=True))
    if unit == "m":
        if delta <= 0.0:
            raise EvaluationError(f"RPE delta in metres must be > 0, got {delta}")
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ref.p_m, axis=0), axis=1))])
        out: list[tuple[int, int]] = []
        i = 0
        while i < n - 1:
            j = int(np.searchsorted(cum, cum[i] + delta, side="left"))
            if j >= n:
                break
            out.append((i, j))
            i = i + 1 if all_pairs else j
        return out
    raise EvaluationError(f"RPE unit must be 'frames' or 'm', got {unit!r}")


def rpe(
    est: Trajectory,
    ref: Trajectory,
    delta: float = 1.0,
    unit: Literal["frames", "m"] = "frames",
    all_pairs: bool = False,
) -> ErrorStats:
    """Relative pose error (translation part, metres) over pairs ``delta`` frames/metres apart."""
    if len(est) != len(ref):
        raise EvaluationError("rpe needs associated trajectories of equal length")
    pairs = _pairs(ref, delta, unit, all_pairs)
    if not pairs:
        raise EvaluationError(f"no pose pairs {delta} {unit} apart")
    i = np.array([p[0] for p in pairs])
    j = np.array([p[1] for p in pairs])
    Re = quat_to_rot_batch(est.q_wb)
    Rr = quat_to_rot_batch(ref.q_wb)
    # relative translations expressed in frame i: R_i^T (p_j - p_i)
    de = np.einsum("nji,nj->ni", Re[i], est.p_m[j] - est.p_m[i])
    dr = np.einsum("nji,nj->ni", Rr[i], ref.p_m[j] - ref.p_m[i])
    # translation of (Q_rel)^-1 P_rel = Rq_rel^T (dp_e - dp_r)
    Rq = np.einsum("nji,njk->nik", Rr[i], Rr[j])
    err = np.einsum("nji,nj->ni", Rq, de - dr)
    return error_stats(np.linalg.norm(err, axis=1))


def drift_percent(error_m: float, path_length_m: float) -> float:
    """Error in per cent of the distance travelled."""
    if path_length_m <= 0.0:
        raise EvaluationError("drift is undefined for a reference that does not move")
    return 100.0 * error_m / path_length_m


def end_pose_score(
    est: Trajectory, ref: Trajectory, scale_frames: int | None = None
) -> EndPoseScore:
    """Section 9.2.1 score of associated trajectories.

    The reference is moved by ``T_est0 T_ref0^-1`` so both start at the same pose; the score is
    ``|p_est_last - p_ref_last|``. With ``scale_frames`` (the "GT scaled" column) the estimate's
    scale is first fitted by Sim(3) over that many initial poses, about its first position.
    """
    if len(est) != len(ref) or len(est) < 2:
        raise EvaluationError("end_pose_score needs >= 2 associated poses")
    p_est = est.p_m
    scale = 1.0
    if scale_frames is not None:
        n = min(max(int(scale_frames), 3), len(est))
        _, _, scale = umeyama(est.p_m[:n], ref.p_m[:n], with_scale=True)
        p_est = est.p_m[0] + scale * (est.p_m - est.p_m[0])
    R_e0 = quat_to_rot_batch(est.q_wb[0])[0]
    R_r0 = quat_to_rot_batch(ref.q_wb[0])[0]
    R_al = R_e0 @ R_r0.T
    p_ref_last = R_al @ (ref.p_m[-1] - ref.p_m[0]) + p_est[0]
    err = float(np.linalg.norm(p_est[-1] - p_ref_last))
    length = ref.path_length_m()
    drift = drift_percent(err, length) if length > 0.0 else float("nan")
    return EndPoseScore(err, length, drift, float(scale))


def evaluate(
    est: Trajectory,
    ref: Trajectory,
    align: AlignMode = "se3",
    max_diff_s: float = 0.01,
    offset_s: float = 0.0,
    rpe_delta: float | None = 1.0,
    rpe_unit: Literal["frames", "m"] = "m",
    scale_frames: int | None = None,
) -> Evaluation:
    """Associate, align and compute ATE, RPE and the end-pose score in one call."""
    e, r = associate_trajectories(est, ref, max_diff_s, offset_s)
    if len(e) < 3:
        raise EvaluationError(f"only {len(e)} matched poses; need at least 3")
    e_al, al = align_trajectory(e, r, align)
    rpe_stats: ErrorStats | None = None
    if rpe_delta is not None:
        try:
            rpe_stats = rpe(e_al, r, rpe_delta, rpe_unit)
        except EvaluationError:
            rpe_stats = None
    return Evaluation(
        n_matched=len(e),
        alignment=al,
        ate=ate(e_al, r),
        rpe=rpe_stats,
        end_pose=end_pose_score(e, r, scale_frames),
        path_length_m=r.path_length_m(),
        duration_s=float(r.t_s[-1] - r.t_s[0]),
    )


def format_table(
    rows: Sequence[str],
    cols: Sequence[str],
    values: Mapping[tuple[str, str], float | None],
    fmt: str = "{:.2f}",
    corner: str = "",
) -> str:
    """A plain-text table shaped like thesis table 9.2 (missing or failed runs print ``X``)."""
    cells = [[corner, *cols]]
    for r in rows:
        line = [r]
        for c in cols:
            v = values.get((r, c))
            line.append("X" if v is None or not np.isfinite(v) else fmt.format(v))
        cells.append(line)
    widths = [max(len(row[k]) for row in cells) for k in range(len(cells[0]))]
    out = []
    for n, row in enumerate(cells):
        out.append(
            "  ".join(
                (row[k].ljust(widths[k]) if k == 0 else row[k].rjust(widths[k]))
                for k in range(len(row))
            ).rstrip()
        )
        if n == 0:
            out.append("  ".join("-" * w for w in widths))
    return "\n".join(out) + "\n"
