"""Stereo camera calibration: pinhole + radial-tangential (k1, k2, p1, p2) with OpenCV.

Thesis section 4.4: the camera model is the pinhole eq. (4.6), (4.14) with radial and
tangential distortion, the stereo pair adds the extrinsic (R, T) and the baseline of
eq. (4.12)-(4.13); table 4.5 reports the reprojection error per camera as mean and standard
deviation in pixels. Here each camera is calibrated on its own views
(``cv2.calibrateCamera``, k3 fixed at 0), then the extrinsic on the views both cameras saw
(``cv2.stereoCalibrate`` with the intrinsics fixed). Boards: ``boards.CheckerboardSpec`` or
``boards.AprilGridSpec`` (AprilTag 36h11 grid through OpenCV's aruco module).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from usm_autonomy.drivers.calibration.boards import (
    BoardSpec,
    CheckerboardSpec,
    Detection,
    detect_board,
)

__all__ = [
    "CalibrationError",
    "CameraCalibration",
    "StereoCalibration",
    "calibrate_camera",
    "calibrate_stereo",
    "calibrate_stereo_images",
    "MIN_VIEWS",
]

F64 = npt.NDArray[np.float64]
MIN_VIEWS = 3
_MIN_POINTS = 6


class CalibrationError(ValueError):
    """Not enough usable views, or views that disagree in size."""


@dataclass(frozen=True, slots=True)
class CameraCalibration:
    """Intrinsics of one camera and its reprojection errors over every board point."""

    k_matrix: F64  # (3, 3): fx, fy, cx, cy, eq. (4.6)
    dist: F64  # (4,): k1, k2, p1, p2
    image_size: tuple[int, int]  # (width, height)
    rms_px: float
    error_mean_px: float
    error_std_px: float
    n_views: int
    n_points: int

    @property
    def fx(self) -> float:
        return float(self.k_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.k_matrix[1, 1])


@dataclass(frozen=True, slots=True)
class StereoCalibration:
    """Both cameras and the right camera's pose in the left frame: P_r = R P_l + T."""

    left: CameraCalibration
    right: CameraCalibration
    r_rl: F64
    t_rl_m: F64
    rms_px: float
    n_pairs: int

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.t_rl_m))

    def table(self) -> str:
        """Reprojection errors in the form of table 4.5, plus the intrinsics and baseline."""
        lines = [f"{'':14s}{'mean':>10s}{'std':>10s}"]
        for name, cam in (("Left camera", self.left), ("Right camera", self.right)):
            lines.append(f"{name:14s}{cam.error_mean_px:8.3f} px{cam.error_std_px:7.3f} px")
        lines.append("")
        for name, cam in (("left", self.left), ("right", self.right)):
            k = cam.k_matrix
            d = ", ".join(f"{v:.5f}" for v in cam.dist)
            lines.append(
                f"{name}: fx {k[0, 0]:.2f} fy {k[1, 1]:.2f} cx {k[0, 2]:.2f} cy {k[1, 2]:.2f} px;"
                f" k1, k2, p1, p2 = {d}; {cam.n_views} views, {cam.n_points} points"
            )
        t = ", ".join(f"{v:.4f}" for v in self.t_rl_m)
        lines.append(
            f"stereo: baseline {self.baseline_m:.4f} m, T = ({t}) m, rms {self.rms_px:.3f} px, "
            f"{self.n_pairs} pairs"
        )
        return "\n".join(lines)

    def to_dict(self) -> dict[str, object]:
        def cam(c: CameraCalibration) -> dict[str, object]:
            return {
                "fx_px": c.fx,
                "fy_px": c.fy,
                "cx_px": float(c.k_matrix[0, 2]),
                "cy_px": float(c.k_matrix[1, 2]),
                "distortion": [float(v) for v in c.dist],
                "width_px": c.image_size[0],
                "height_px": c.image_size[1],
                "reprojection_mean_px": c.error_mean_px,
                "reprojection_std_px": c.error_std_px,
                "views": c.n_views,
            }

        return {
            "left": cam(self.left),
            "right": cam(self.right),
            "R_rl": self.r_rl.tolist(),
            "T_rl_m": self.t_rl_m.tolist(),
            "baseline_m": self.baseline_m,
            "stereo_rms_px": self.rms_px,
            "pairs": self.n_pairs,
        }


def _usable(d: Detection | None) -> bool:
    return d is not None and d.ids.size >= _MIN_POINTS


def calibrate_camera(
    detections: Sequence[Detection | None], image_size: tuple[int, int]
) -> CameraCalibration:
    """Intrinsics from the views where the board was found (None entries are skipped)."""
    import cv2

    views = [d for d in detections if _usable(d)]
    if len(views) < MIN_VIEWS:
        raise CalibrationError(
            f"calibration needs the board in at least {MIN_VIEWS} images, found in {len(views)}"
        )
    obj = [v.object_points.astype(np.float32) for v in views]  # type: ignore[union-attr]
    img = [v.image_points.astype(np.float32).reshape(-1, 1, 2) for v in views]  # type: ignore[union-attr]
    flags = cv2.CALIB_FIX_K3
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(
        obj, img, image_size, None, None, flags=flags, criteria=crit
    )
    errors = []
    for o, i, rv, tv in zip(obj, img, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(o, rv, tv, k, dist)
        errors.append(np.linalg.norm(proj.reshape(-1, 2) - i.reshape(-1, 2), axis=1))
    e = np.concatenate(errors)
    return CameraCalibration(
        k_matrix=np.asarray(k, dtype=np.float64),
        dist=np.asarray(dist, dtype=np.float64).ravel()[:4],
        image_size=(int(image_size[0]), int(image_size[1])),
        rms_px=float(rms),
        error_mean_px=float(e.mean()),
        error_std_px=float(e.std()),
        n_views=len(views),
        n_points=int(e.size),
    )


def _common(left: Detection, right: Detection) -> tuple[F64, F64, F64]:
    ids, il, ir = np.intersect1d(left.ids, right.ids, return_indices=True)
    return left.object_points[il], left.image_points[il], right.image_points[ir]


def calibrate_stereo(
    left: Sequence[Detection | None],
    right: Sequence[Detection | None],
    image_size: tuple[int, int],
) -> StereoCalibration:
    """Calibrate both cameras, then their relative pose on the pairs both saw."""
    import cv2

    if len(left) != len(right):
        raise CalibrationError(f"{len(left)} left views but {len(right)} right views")
    cam_l = calibrate_camera(left, image_size)
    cam_r = calibrate_camera(right, image_size)
    obj, img_l, img_r = [], [], []
    for dl, dr in zip(left, right, strict=True):
        if not (_usable(dl) and _usable(dr)):
            continue
        o, pl, pr = _common(dl, dr)  # type: ignore[arg-type]
        if o.shape[0] < _MIN_POINTS:
            continue
        obj.append(o.astype(np.float32))
        img_l.append(pl.astype(np.float32).reshape(-1, 1, 2))
        img_r.append(pr.astype(np.float32).reshape(-1, 1, 2))
    if len(obj) < MIN_VIEWS:
        raise CalibrationError(
            f"the stereo extrinsic needs at least {MIN_VIEWS} pairs seen by both cameras, "
            f"got {len(obj)}"
        )
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    rms, _, _, _, _, r, t, _, _ = cv2.stereoCalibrate(
        obj,
        img_l,
        img_r,
        cam_l.k_matrix,
        cam_l.dist,
        cam_r.k_matrix,
        cam_r.dist,
        image_size,
        flags=cv2.CALIB_FIX_INTRINSIC,
        criteria=crit,
    )
    return StereoCalibration(
        left=cam_l,
        right=cam_r,
        r_rl=np.asarray(r, dtype=np.float64),
        t_rl_m=np.asarray(t, dtype=np.float64).ravel(),
        rms_px=float(rms),
        n_pairs=len(obj),
    )


def _align_checkerboard(left: Detection, right: Detection) -> Detection:
    """The chessboard detector may number a view's corners from either end; make the right
    view's order follow the left one (same viewing direction: first-to-last vectors agree)."""
    vl = left.image_points[-1] - left.image_points[0]
    vr = right.image_points[-1] - right.image_points[0]
    if float(vl @ vr) >= 0:
        return right
    return Detection(right.ids, right.image_points[::-1].copy(), right.object_points)


def calibrate_stereo_images(
    pairs: Sequence[tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]], board: BoardSpec
) -> tuple[StereoCalibration, list[tuple[bool, bool]]]:
    """Detect the board in every (left, right) image pair and calibrate; also returns which
    images the board was found in."""
    if not pairs:
        raise CalibrationError("no image pairs")
    sizes = {(im.shape[1], im.shape[0]) for pair in pairs for im in pair}
    if len(sizes) != 1:
        raise CalibrationError(f"all images must have the same size, got {sorted(sizes)}")
    size = sizes.pop()
    left: list[Detection | None] = []
    right: list[Detection | None] = []
    found: list[tuple[bool, bool]] = []
    for im_l, im_r in pairs:
        dl, dr = detect_board(im_l, board), detect_board(im_r, board)
        if dl is not None and dr is not None and isinstance(board, CheckerboardSpec):
            dr = _align_checkerboard(dl, dr)
        left.append(dl)
        right.append(dr)
        found.append((dl is not None, dr is not None))
    return calibrate_stereo(left, right, size), found
