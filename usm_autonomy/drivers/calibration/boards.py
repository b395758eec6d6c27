"""Calibration boards: geometry, textures, detection in images and synthetic rendering.

Three kinds (thesis section 4.4.3, figure 4.9):

- a checkerboard (OpenCV's chessboard detector; the whole board must be visible);
- an AprilGrid-style board: a grid of AprilTag 36h11 tags with a gap of ``spacing`` x tag
  size, built as OpenCV's ``aruco.GridBoard`` with ``DICT_APRILTAG_36h11`` and detected with
  ``aruco.ArucoDetector`` (AprilTag corner refinement). Each tag is unique, so partial views
  count and the pose has no 180-degree ambiguity. Kalibr's AprilGrid also prints small black
  squares at the tag corners; OpenCV's detector cannot find tags that touch them, so this board
  leaves them out and its points are the tags' outer corners (L-junctions, less precise);
- a ChArUco board with AprilTag 36h11 markers: the partial-view property of the AprilGrid with
  chessboard X-junctions as points (the most precise of the three).

``render_board_view`` draws what a pinhole + radial-tangential camera sees of a board at a
known pose (inverse mapping of every pixel to the board plane, supersampled), the ground truth
for the calibration tests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = [
    "BoardError",
    "CheckerboardSpec",
    "AprilGridSpec",
    "CharucoSpec",
    "BoardSpec",
    "BoardTexture",
    "Detection",
    "detect_board",
    "pixel_rays",
    "render_board_view",
]

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]


class BoardError(ValueError):
    """An impossible board definition or an image that cannot be used."""


@dataclass(frozen=True, slots=True)
class BoardTexture:
    """A board image: texture pixel = ``origin_px`` + board coordinate [m] * ``px_per_m``."""

    image: U8
    origin_px: tuple[float, float]
    px_per_m: float


@dataclass(frozen=True, slots=True)
class CheckerboardSpec:
    """``cols`` x ``rows`` inner corners of squares ``square_m`` wide (6 x 4 on the rig)."""

    cols: int
    rows: int
    square_m: float

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2 or not self.square_m > 0:
            raise BoardError(f"checkerboard needs >= 2 x 2 inner corners and a square > 0: {self}")

    @property
    def n_points(self) -> int:
        return self.cols * self.rows

    def object_points(self) -> F64:
        """Inner corners in the board frame (z = 0), row by row, origin at the first corner."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        pts = np.zeros((self.n_points, 3))
        pts[:, 0] = i.ravel() * self.square_m
        pts[:, 1] = j.ravel() * self.square_m
        return pts

    def texture(self, px_per_m: float = 4000.0, margin_squares: float = 1.0) -> BoardTexture:
        """Black and white squares with a white margin; square (0, 0) is black."""
        s = self.square_m * px_per_m
        margin = margin_squares * s
        w = int(round((self.cols + 1) * s + 2 * margin))
        h = int(round((self.rows + 1) * s + 2 * margin))
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
        a = np.floor((xx + 0.5 - margin) / s)
        b = np.floor((yy + 0.5 - margin) / s)
        inside = (a >= 0) & (a <= self.cols) & (b >= 0) & (b <= self.rows)
        black = inside & ((a + b) % 2 == 0)
        img = np.where(black, 0, 255).astype(np.uint8)
        # object origin (first inner corner) is one square in from the board's corner
        return BoardTexture(img, (margin + s, margin + s), px_per_m)


@dataclass(frozen=True, slots=True)
class AprilGridSpec:
    """``tags_x`` x ``tags_y`` AprilTag 36h11 tags of ``tag_m``, gaps of ``spacing`` * tag
    (the rig's board: 5 x 5 tags of 8 cm with a 0.3 ratio)."""

    tags_x: int
    tags_y: int
    tag_m: float
    spacing: float = 0.3
    first_id: int = 0

    def __post_init__(self) -> None:
        if self.tags_x < 1 or self.tags_y < 1 or not self.tag_m > 0 or not self.spacing > 0:
            raise BoardError(f"invalid AprilGrid: {self}")
        if self.first_id + self.tags_x * self.tags_y > 587:
            raise BoardError("the AprilTag 36h11 dictionary has 587 tags")

    def dictionary(self) -> Any:
        import cv2

        return cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)

    def cv_board(self) -> Any:
        import cv2

        ids = np.arange(self.first_id, self.first_id + self.tags_x * self.tags_y, dtype=np.int32)
        return cv2.aruco.GridBoard(
            (self.tags_x, self.tags_y),
            self.tag_m,
            self.tag_m * self.spacing,
            self.dictionary(),
            ids,
        )

    @property
    def n_points(self) -> int:
        return 4 * self.tags_x * self.tags_y

    def object_points(self) -> F64:
        """Four corners per tag (tag order, then corner order), board frame, z = 0."""
        pitch = self.tag_m * (1.0 + self.spacing)
        out = np.zeros((self.n_points, 3))
        corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64) * self.tag_m
        k = 0
        for ty in range(self.tags_y):
            for tx in range(self.tags_x):
                out[k : k + 4, 0] = tx * pitch + corners[:, 0]
                out[k : k + 4, 1] = ty * pitch + corners[:, 1]
                k += 4
        return out

    def texture(self, px_per_m: float = 4000.0, margin_tags: float = 0.5) -> BoardTexture:
        pitch = self.tag_m * (1.0 + self.spacing)
        width_m = self.tags_x * pitch - self.tag_m * self.spacing
        height_m = self.tags_y * pitch - self.tag_m * self.spacing
        margin = int(round(margin_tags * self.tag_m * px_per_m))
        w = int(round(width_m * px_per_m)) + 2 * margin
        h = int(round(height_m * px_per_m)) + 2 * margin
        img = self.cv_board().generateImage((w, h), marginSize=margin, borderBits=1)
        scale = (w - 2 * margin) / width_m
        return BoardTexture(np.ascontiguousarray(img), (float(margin), float(margin)), scale)


@dataclass(frozen=True, slots=True)
class CharucoSpec:
    """A ChArUco board: ``squares_x`` x ``squares_y`` chessboard squares of ``square_m`` with
    AprilTag 36h11 markers of ``marker_m`` in the white squares. Its points are the inner
    chessboard corners (X-junctions, refined to sub-pixel), identified by the markers, so
    partial views count like an AprilGrid's."""

    squares_x: int
    squares_y: int
    square_m: float
    marker_m: float

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3 or not 0 < self.marker_m < self.square_m:
            raise BoardError(f"invalid ChArUco board (>= 3 x 3 squares, marker < square): {self}")

    def cv_board(self) -> Any:
        import cv2

        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        return cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary
        )

    @property
    def n_points(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    def object_points(self) -> F64:
        """Inner chessboard corners by ChArUco id, board frame (origin at the board corner)."""
        return np.asarray(self.cv_board().getChessboardCorners(), dtype=np.float64)

    def texture(self, px_per_m: float = 4000.0, margin_squares: float = 0.5) -> BoardTexture:
        margin = int(round(margin_squares * self.square_m * px_per_m))
        w = int(round(self.squares_x * self.square_m * px_per_m)) + 2 * margin
        h = int(round(self.squares_y * self.square_m * px_per_m)) + 2 * margin
        img = self.cv_board().generateImage((w, h), marginSize=margin, borderBits=1)
        scale = (w - 2 * margin) / (self.squares_x * self.square_m)
        return BoardTexture(np.ascontiguousarray(img), (float(margin), float(margin)), scale)


BoardSpec = CheckerboardSpec | AprilGridSpec | CharucoSpec


@dataclass(frozen=True, slots=True)
class Detection:
    """Board points found in one image: point ids, pixel coordinates, board coordinates."""

    ids: npt.NDArray[np.int64]
    image_points: F64  # (N, 2)
    object_points: F64  # (N, 3)


def _gray(image: npt.NDArray[np.uint8]) -> U8:
    import cv2

    if image.ndim == 3:
        gray: U8 = np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
        return gray
    if image.ndim != 2:
        raise BoardError(f"an image must be 2-D (gray) or 3-D (colour), got shape {image.shape}")
    return image


def detect_board(image: npt.NDArray[np.uint8], board: BoardSpec) -> Detection | None:
    """Find the board in ``image``; None when it is not (fully, for a checkerboard) visible."""
    import cv2

    gray = _gray(image)
    if isinstance(board, CheckerboardSpec):
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        ok, corners = cv2.findChessboardCorners(gray, (board.cols, board.rows), flags=flags)
        if not ok:
            return None
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)
        pts = corners.reshape(-1, 2).astype(np.float64)
        return Detection(np.arange(board.n_points), pts, board.object_points())
    if isinstance(board, CharucoSpec):
        ch_corners, ch_ids, _, _ = cv2.aruco.CharucoDetector(board.cv_board()).detectBoard(gray)
        if ch_ids is None or len(ch_ids) < 4:
            return None
        pid = ch_ids.ravel().astype(np.int64)
        order = np.argsort(pid)
        pts = ch_corners.reshape(-1, 2).astype(np.float64)[order]
        return Detection(pid[order], pts, board.object_points()[pid[order]])
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG
    detector = cv2.aruco.ArucoDetector(board.dictionary(), params)
    tag_corners_all, ids, _ = detector.detectMarkers(gray)
    if ids is None or len(ids) == 0:
        return None
    obj = board.object_points()
    point_ids: list[int] = []
    img_pts: list[F64] = []
    n_tags = board.tags_x * board.tags_y
    for tag_corners, tag_id in zip(tag_corners_all, ids.ravel().tolist(), strict=True):
        k = int(tag_id) - board.first_id
        if not 0 <= k < n_tags:
            continue  # a tag that is not part of this board
        point_ids.extend(range(4 * k, 4 * k + 4))
        img_pts.append(np.asarray(tag_corners, dtype=np.float64).reshape(4, 2))
    if not point_ids:
        return None
    pid = np.asarray(point_ids, dtype=np.int64)
    order = np.argsort(pid)
    return Detection(pid[order], np.concatenate(img_pts)[order], obj[pid[order]])


def pixel_rays(
    k_matrix: F64, dist: npt.ArrayLike, size: tuple[int, int], supersample: int = 3
) -> F64:
    """Normalised undistorted ray (x, y) of every (sub)pixel centre: shape (H*s, W*s, 2).

    Inverts the radial-tangential model (OpenCV's k1, k2, p1, p2) by fixed-point iteration
    until the residual is below 1e-12 (the distortion of a calibrated lens is mild).
    """
    w, h = size
    s = supersample
    k = np.asarray(k_matrix, dtype=np.float64)
    k1, k2, p1, p2 = (list(np.asarray(dist, dtype=np.float64).ravel()) + [0.0] * 4)[:4]
    u = (np.arange(w * s) + 0.5) / s - 0.5
    v = (np.arange(h * s) + 0.5) / s - 0.5
    uu, vv = np.meshgrid(u, v)
    xd = (uu - k[0, 2] - k[0, 1] * (vv - k[1, 2]) / k[1, 1]) / k[0, 0]
    yd = (vv - k[1, 2]) / k[1, 1]
    x, y = xd.copy(), yd.copy()
    for _ in range(100):
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        x_new = (xd - dx) / radial
        y_new = (yd - dy) / radial
        step = max(float(np.abs(x_new - x).max()), float(np.abs(y_new - y).max()))
        x, y = x_new, y_new
        if step < 1e-12:
            break
    return np.stack([x, y], axis=-1)


def render_board_view(
    texture: BoardTexture,
    rays: F64,
    r_cb: F64,
    t_cb: F64,
    size: tuple[int, int],
    background: int = 110,
) -> U8:
    """What the camera with ``rays`` (``pixel_rays``) sees of the board at P_c = R P_b + t."""
    import cv2

    r = np.asarray(r_cb, dtype=np.float64)
    t = np.asarray(t_cb, dtype=np.float64).reshape(3)
    normal = r[:, 2]
    x, y = rays[..., 0], rays[..., 1]
    denom = normal[0] * x + normal[1] * y + normal[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = float(normal @ t) / denom
    pc = np.stack([s * x, s * y, s], axis=-1) - t
    pb = pc @ r  # R^T (P_c - t), row-vector form
    valid = np.isfinite(s) & (s > 0)
    map_x = np.where(valid, texture.origin_px[0] + pb[..., 0] * texture.px_per_m, -1.0)
    map_y = np.where(valid, texture.origin_px[1] + pb[..., 1] * texture.px_per_m, -1.0)
    hi = cv2.remap(
        texture.image,
        map_x.astype(np.float32),
        map_y.astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=background,
    )
    out: U8 = np.asarray(cv2.resize(hi, size, interpolation=cv2.INTER_AREA), dtype=np.uint8)
    return out
