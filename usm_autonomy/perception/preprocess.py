"""Network input pre-processing: area resampling and the fused letterbox-to-blob kernel.

A camera frame (644 x 482) is shrunk by ~2.01 to the detector's 320 x 256 input. Area
resampling (each output pixel the mean of the source area it covers, OpenCV's ``INTER_AREA``)
is the right filter for that, but OpenCV's path for non-integer factors took ~2 ms per frame,
a fifth of the latency budget. Area resampling is separable: per output column a few source
columns with their overlap lengths as weights, the same per row. :func:`area_taps` computes
those weights, :func:`area_resize` applies them (uint8 out, the training images) and
:func:`letterbox_blob` applies them and writes the network blob directly: RGB, CHW, scaled
to [0, 1], padded with grey, the values of the rounded uint8 image, so the runtime input is
exactly the letterboxed training image divided by 255.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numba
import numpy as np
import numpy.typing as npt

__all__ = ["letterbox_size", "area_taps", "area_resize", "letterbox_blob"]

def letterbox_size(src_hw: tuple[int, int], dst_hw: tuple[int, int]
                   ) -> tuple[float, int, int, int, int]:
    """Letterbox geometry: scale (aspect kept), resized size (nh, nw) and the centred padding
    (pad_y, pad_x) that fit an image of ``src_hw`` into ``dst_hw``."""
    h, w = src_hw
    dh, dw = dst_hw
    scale = min(dh / h, dw / w)
    nh, nw = max(1, round(h * scale)), max(1, round(w * scale))
    return scale, nh, nw, (dh - nh) // 2, (dw - nw) // 2


MAX_SHRINK = 8.0  # largest shrink factor per axis


@lru_cache(maxsize=16)
def area_taps(n_src: int, n_dst: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]:
    """Source indices and weights, both (n_dst, n_taps), of area resampling from ``n_src`` to
    ``n_dst`` pixels (``n_dst <= n_src``): output pixel k covers the source interval
    [k s, (k + 1) s), s = n_src / n_dst, and source pixel i gets the length of its overlap
    with it, over s. Every row has the same number of taps (unused ones weigh 0 and repeat
    a valid index), so the kernel's loops have fixed lengths."""
    if not 0 < n_dst <= n_src:
        raise ValueError(f"area resampling shrinks: {n_src} -> {n_dst}")
    s = n_src / n_dst
    if s > MAX_SHRINK:
        raise ValueError(f"shrink factor {s:.2f} too large (at most {MAX_SHRINK:g})")
    spans = [(k * s, min((k + 1) * s, float(n_src))) for k in range(n_dst)]
    n_taps = max(int(math.ceil(b)) - int(math.floor(a)) for a, b in spans)
    idx = np.empty((n_dst, n_taps), np.int64)
    w = np.zeros((n_dst, n_taps), np.float32)
    for k, (a, b) in enumerate(spans):
        i0 = int(math.floor(a))
        for j in range(n_taps):
            i = i0 + j
            idx[k, j] = min(i, n_src - 1)
            if i < n_src and i < b:
                w[k, j] = (min(b, i + 1.0) - max(a, float(i))) / s
    idx.setflags(write=False)
    w.setflags(write=False)
    return idx, w


@numba.njit(cache=True, nogil=True, fastmath=True)
def _shrink_rows(
    src: npt.NDArray[np.generic], idx: npt.NDArray[np.int64], w: npt.NDArray[np.float32]
) -> npt.NDArray[np.float32]:
    """Area resampling along the first axis of ``src`` (rows, n): each output row the
    weighted sum of its source rows; whole contiguous rows at a time, so it vectorises."""
    n_out, n_taps = idx.shape
    n = src.shape[1]
    out = np.zeros((n_out, n), np.float32)
    for k in range(n_out):
        row = out[k]
        for j in range(n_taps):
            wj = w[k, j]
            s = src[idx[k, j]]
            for x in range(n):
                row[x] += wj * np.float32(s[x])
    return out


@numba.njit(cache=True, nogil=True)
def _round_u8(x: npt.NDArray[np.float32]) -> npt.NDArray[np.uint8]:
    """Round to the nearest grey level, saturated to [0, 255]."""
    out = np.empty(x.size, np.uint8)
    xf = x.ravel()
    for i in range(xf.shape[0]):
        out[i] = np.uint8(min(max(xf[i] + np.float32(0.5), np.float32(0.0)), np.float32(255.0)))
    return out


def area_resize(img: npt.NDArray[np.uint8], out_hw: tuple[int, int]) -> npt.NDArray[np.uint8]:
    """Area-resample a uint8 image (H, W) or (H, W, C) down to ``out_hw``: OpenCV's
    ``INTER_AREA`` but for rounding (one grey level on a few pixels in a million).

    Rows first, then columns as the rows of the transposed image (OpenCV's SIMD transpose),
    so both passes run over contiguous memory."""
    src = np.ascontiguousarray(img if img.ndim == 3 else img[:, :, None])
    h, w, c = src.shape
    oh, ow = out_hw
    iy, wy = area_taps(h, oh)
    ix, wx = area_taps(w, ow)
    rows = _shrink_rows(src.reshape(h, w * c), iy, wy).reshape(oh, w, c)
    cols_t = np.ascontiguousarray(cv2.transpose(rows if c > 1 else rows[:, :, 0]))
    both_t = _shrink_rows(cols_t.reshape(w, oh * c), ix, wx)
    both = cv2.transpose(both_t.reshape(ow, oh, c) if c > 1 else both_t)
    out = _round_u8(np.ascontiguousarray(both))
    return out.reshape(oh, ow, c) if img.ndim == 3 else out.reshape(oh, ow)


@numba.njit(cache=True, nogil=True)
def _blob(
    small: npt.NDArray[np.uint8], dst_h: int, dst_w: int, pad_y: int, pad_x: int, pad: int,
) -> npt.NDArray[np.float32]:
    """(1, 3, dst_h, dst_w) float32 blob of the BGR image ``small`` placed at (pad_y, pad_x)
    on a ``pad`` grey canvas: RGB, divided by 255."""
    blob = np.empty((1, 3, dst_h, dst_w), np.float32)
    inv = np.float32(1.0 / 255.0)
    blob[:] = np.float32(pad) * inv
    h, w = small.shape[0], small.shape[1]
    for ch in range(3):
        src_ch = 2 - ch  # BGR -> RGB
        for y in range(h):
            for x in range(w):
                blob[0, ch, pad_y + y, pad_x + x] = np.float32(small[y, x, src_ch]) * inv
    return blob


def letterbox_blob(
    image_bgr: npt.NDArray[np.uint8], dst_hw: tuple[int, int], pad_value: int = 114
) -> tuple[npt.NDArray[np.float32], float, int, int] | None:
    """The network blob of a BGR image letterboxed (aspect kept, centred, padded with
    ``pad_value``) to ``dst_hw`` by area resampling, with its scale and padding (x, y); None
    when the image is not shrunk (the caller then enlarges it the usual way)."""
    scale, nh, nw, pad_y, pad_x = letterbox_size(
        (image_bgr.shape[0], image_bgr.shape[1]), dst_hw)
    if scale >= 1.0 or image_bgr.ndim != 3 or image_bgr.shape[2] != 3:
        return None
    small = area_resize(image_bgr, (nh, nw))
    return _blob(small, dst_hw[0], dst_hw[1], pad_y, pad_x, pad_value), scale, pad_x, pad_y
