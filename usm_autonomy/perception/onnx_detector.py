"""Runtime ONNX detector: onnxruntime on CPU, letterbox, anchor-free decoding, NMS.

Model contract ("usm-anchor-free-v1", produced by :mod:`usm_autonomy.perception.training`):

* input ``images``: float32 ``(1, 3, H, W)``, static, RGB scaled to [0, 1], the source image
  letterboxed (aspect kept, centred, padded with grey 114) to ``H x W``;
* output ``pred``: float32 ``(1, A, 5 + C)`` with ``A = sum_s (H / s) * (W / s)`` over the
  strides ``s`` (ascending, default 8, 16, 32), cells of each level row-major (``y`` then
  ``x``). The row of the cell ``(gx, gy)`` at stride ``s`` holds raw head values
  ``(tx, ty, tw, th, to, tc_0 .. tc_{C-1})`` decoded as
  ``cx = (gx + 0.5 + tx) s``, ``cy = (gy + 0.5 + ty) s``, ``w = exp(tw) s``,
  ``h = exp(th) s`` (``tw, th`` clipped to [-6, 6]) and class score
  ``score_k = sigmoid(to) * sigmoid(tc_k)``;
* metadata (``metadata_props``): ``usm_layout = usm-anchor-free-v1``, ``usm_strides =
  "8,16,32"``, ``usm_classes = "pipe,junction,dock"``.

After decoding, each cell keeps its best class if its score passes ``conf_threshold``; boxes go
through class-aware NMS (:func:`usm_autonomy.perception.boxes.nms`) and are mapped back to source
pixels. A missing, corrupt or mismatching model file raises :class:`ModelError`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from usm_autonomy.perception.boxes import Letterbox, letterbox, nms
from usm_autonomy.perception.detector import CLASS_NAMES, DetectionSet, validate_image
from usm_autonomy.perception.preprocess import letterbox_blob

__all__ = [
    "LAYOUT",
    "ModelError",
    "OnnxParams",
    "OnnxDetector",
    "decode_head",
    "make_grid",
    "default_model_path",
]

LAYOUT = "usm-anchor-free-v1"
FloatArray = npt.NDArray[np.float64]


class ModelError(ValueError):
    """An ONNX model file that is missing, corrupt or does not follow the model contract."""


@dataclass(frozen=True, slots=True)
class OnnxParams:
    conf_threshold: float = 0.35
    iou_threshold: float = 0.5
    max_det: int = 50
    intra_op_threads: int = 1
    allow_spinning: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.conf_threshold <= 1.0 or not 0.0 <= self.iou_threshold <= 1.0:
            raise ValueError("conf_threshold and iou_threshold must lie in [0, 1]")
        if self.intra_op_threads < 1 or self.max_det < 1:
            raise ValueError("intra_op_threads and max_det must be >= 1")


def default_model_path() -> Path:
    """The model shipped in the package."""
    return Path(__file__).with_name("models") / "pipe_detector.onnx"


def make_grid(input_hw: tuple[int, int], strides: tuple[int, ...]) -> tuple[FloatArray, FloatArray]:
    """Cell offsets ``(A, 2)`` (gx + 0.5, gy + 0.5) and per-cell stride ``(A,)``."""
    cells, strides_a = [], []
    for s in strides:
        gh, gw = input_hw[0] // s, input_hw[1] // s
        gy, gx = np.mgrid[0:gh, 0:gw]
        cells.append(np.stack([gx.ravel() + 0.5, gy.ravel() + 0.5], axis=1))
        strides_a.append(np.full(gh * gw, float(s)))
    return np.concatenate(cells).astype(np.float64), np.concatenate(strides_a)


def _sigmoid(x: FloatArray) -> FloatArray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def decode_head(
    pred: npt.NDArray[np.floating], cells: FloatArray, strides: FloatArray, conf_threshold: float
) -> tuple[FloatArray, npt.NDArray[np.int64], FloatArray]:
    """Decode raw ``(A, 5 + C)`` head values to xyxy boxes (input pixels), classes, scores.

    Only cells whose best class score reaches ``conf_threshold`` are returned.
    """
    p = np.asarray(pred, dtype=np.float64)
    obj = _sigmoid(p[:, 4])
    pre = obj >= conf_threshold  # score <= obj, so this is a cheap exact pre-filter
    p, c, s, obj = p[pre], cells[pre], strides[pre], obj[pre]
    cls_scores = obj[:, None] * _sigmoid(p[:, 5:])
    cls = np.argmax(cls_scores, axis=1)
    score = cls_scores[np.arange(len(cls)), cls]
    keep = score >= conf_threshold
    p, c, s, cls, score = p[keep], c[keep], s[keep], cls[keep], score[keep]
    cxy = (c + p[:, 0:2]) * s[:, None]
    wh = np.exp(np.clip(p[:, 2:4], -6.0, 6.0)) * s[:, None]
    boxes = np.concatenate([cxy - 0.5 * wh, cxy + 0.5 * wh], axis=1)
    return boxes, cls.astype(np.int64), score


class OnnxDetector:
    """A single-stage anchor-free detector exported to ONNX, run with onnxruntime on CPU."""

    name = "onnx"

    def __init__(self, model_path: str | os.PathLike[str] | None = None,
                 params: OnnxParams | None = None) -> None:
        import onnxruntime as ort

        self.params = params or OnnxParams()
        path = Path(model_path) if model_path is not None else default_model_path()
        self.model_path = path
        if not path.is_file():
            raise ModelError(f"ONNX model file not found: {path}")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = self.params.intra_op_threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3
        opts.add_session_config_entry(
            "session.intra_op.allow_spinning", "1" if self.params.allow_spinning else "0")
        try:
            self._session = ort.InferenceSession(path.read_bytes(), opts,
                                                 providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ModelError(f"cannot load ONNX model {path}: {exc}") from exc
        self._check_contract()

    def _check_contract(self) -> None:
        path = self.model_path
        inputs, outputs = self._session.get_inputs(), self._session.get_outputs()
        if len(inputs) != 1 or len(outputs) != 1:
            raise ModelError(f"{path}: expected 1 input and 1 output, got "
                             f"{len(inputs)} and {len(outputs)}")
        ishape, oshape = inputs[0].shape, outputs[0].shape
        if inputs[0].type != "tensor(float)" or len(ishape) != 4:
            raise ModelError(f"{path}: input must be float32 (1, 3, H, W), got "
                             f"{inputs[0].type} {ishape}")
        if not all(isinstance(d, int) for d in ishape) or ishape[0] != 1 or ishape[1] != 3:
            raise ModelError(f"{path}: input shape must be static (1, 3, H, W), got {ishape}")
        meta = self._session.get_modelmeta().custom_metadata_map
        if meta.get("usm_layout") != LAYOUT:
            raise ModelError(f"{path}: metadata usm_layout is {meta.get('usm_layout')!r}, "
                             f"expected {LAYOUT!r}")
        try:
            strides = tuple(int(s) for s in meta.get("usm_strides", "8,16,32").split(","))
        except ValueError as exc:
            raise ModelError(f"{path}: bad usm_strides {meta.get('usm_strides')!r}") from exc
        classes = tuple(c for c in meta.get("usm_classes", ",".join(CLASS_NAMES)).split(",") if c)
        self.input_name = inputs[0].name
        self.input_hw = (int(ishape[2]), int(ishape[3]))
        if any(s <= 0 or self.input_hw[0] % s or self.input_hw[1] % s for s in strides):
            raise ModelError(f"{path}: input {self.input_hw} not divisible by strides {strides}")
        self.strides = strides
        self.class_names = classes
        self.cells, self.cell_strides = make_grid(self.input_hw, strides)
        n_anchor = len(self.cells)
        if len(oshape) != 3 or oshape[2] != 5 + len(classes) or (
                isinstance(oshape[1], int) and oshape[1] != n_anchor):
            raise ModelError(f"{path}: output shape {oshape} does not match the layout "
                             f"(1, {n_anchor}, {5 + len(classes)})")

    def preprocess(self, image_bgr: npt.NDArray[np.uint8]) -> tuple[npt.NDArray[np.float32],
                                                                     object]:
        """Letterbox, BGR -> RGB, HWC -> CHW, scale to [0, 1] (one pass when shrinking:
        :func:`letterbox_blob`, the same values as these steps one by one)."""
        fused = letterbox_blob(image_bgr, self.input_hw)
        if fused is not None:
            blob_f, scale, pad_x, pad_y = fused
            return blob_f, Letterbox(scale, float(pad_x), float(pad_y),
                                     (image_bgr.shape[0], image_bgr.shape[1]), self.input_hw)
        boxed, lb = letterbox(image_bgr, self.input_hw)
        rgb = cv2.cvtColor(boxed, cv2.COLOR_BGR2RGB)
        blob = np.ascontiguousarray(rgb.transpose(2, 0, 1)[None], dtype=np.float32)
        blob *= np.float32(1.0 / 255.0)
        return blob, lb

    def infer(self, blob: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        out = self._session.run(None, {self.input_name: blob})[0]
        if out.shape != (1, len(self.cells), 5 + len(self.class_names)):
            raise ModelError(f"{self.model_path}: model returned shape {out.shape}")
        return np.asarray(out[0])

    def detect(self, image_bgr: npt.NDArray[np.uint8]) -> DetectionSet:
        img = validate_image(image_bgr)
        p = self.params
        blob, lb = self.preprocess(img)
        boxes, cls, score = decode_head(self.infer(blob), self.cells, self.cell_strides,
                                        p.conf_threshold)
        if len(boxes) == 0:
            return DetectionSet.empty()
        keep = nms(boxes, score, p.iou_threshold, cls, p.max_det)
        src = lb.to_source(boxes[keep])  # type: ignore[attr-defined]
        ok = (src[:, 2] > src[:, 0]) & (src[:, 3] > src[:, 1])
        return DetectionSet(src[ok], cls[keep][ok], score[keep][ok])
