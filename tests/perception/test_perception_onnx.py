"""Runtime ONNX detector: loading, letterbox, decoding, NMS, bad model files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import build_colour_model

from usm_autonomy.perception.boxes import iou_matrix, letterbox, nms
from usm_autonomy.perception.detector import Detector, ImageError
from usm_autonomy.perception.onnx_detector import (
    ModelError,
    OnnxDetector,
    OnnxParams,
    decode_head,
    make_grid,
)
from usm_autonomy.perception.synthetic import PIPE_BGR


def _square_image(hw: tuple[int, int], box: tuple[int, int, int, int]) -> np.ndarray:
    img = np.full(hw + (3,), 90, np.uint8)
    x0, y0, x1, y1 = box
    img[y0:y1, x0:x1] = PIPE_BGR
    return img


def test_nms_suppresses_duplicates_per_class() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [0, 0, 10, 10], [50, 50, 60, 60.0]])
    scores = np.array([0.9, 0.8, 0.7, 0.6])
    classes = np.array([0, 0, 1, 0])
    assert list(nms(boxes, scores, 0.5)) == [0, 3]
    assert list(nms(boxes, scores, 0.5, classes)) == [0, 2, 3]
    assert list(nms(boxes, scores, 0.5, classes, max_det=2)) == [0, 2]
    assert len(nms(np.zeros((0, 4)), np.zeros(0))) == 0
    with pytest.raises(ValueError, match="scores"):
        nms(boxes, scores[:2])


def test_letterbox_round_trip() -> None:
    img = np.zeros((482, 644, 3), np.uint8)
    out, lb = letterbox(img, (320, 320))
    assert out.shape == (320, 320, 3)
    assert lb.scale == pytest.approx(320 / 644)
    assert lb.pad_x == 0 and lb.pad_y == (320 - round(482 * 320 / 644)) // 2
    b = np.array([[10.0, 20, 300, 400]])
    assert np.allclose(lb.to_source(lb.to_network(b)), b)


def test_decode_head_formula() -> None:
    cells, strides = make_grid((64, 64), (32,))
    assert cells.shape == (4, 2) and np.all(strides == 32)
    pred = np.full((4, 6), -10.0)
    pred[3] = [0.25, -0.5, np.log(2.0), 0.0, 10.0, 10.0]  # cell (1, 1)
    boxes, cls, score = decode_head(pred, cells, strides, 0.5)
    assert len(boxes) == 1 and cls[0] == 0 and score[0] > 0.99
    cx, cy = (1.5 + 0.25) * 32, (1.5 - 0.5) * 32
    assert np.allclose(boxes[0], [cx - 32, cy - 16, cx + 32, cy + 16])


def test_onnx_detector_finds_the_painted_square(colour_model: Path) -> None:
    det = OnnxDetector(colour_model)
    assert isinstance(det, Detector)
    assert det.input_hw == (320, 320) and det.strides == (16, 32)
    assert det.class_names == ("pipe", "junction", "dock")
    square = (200, 150, 400, 330)  # source pixels of a 644 x 482 image
    dets = det.detect(_square_image((482, 644), square))
    assert len(dets) > 0 and np.all(dets.class_ids == 0)
    assert np.all(dets.scores >= det.params.conf_threshold)
    centres = 0.5 * (dets.boxes_px[:, :2] + dets.boxes_px[:, 2:])
    assert np.all((centres[:, 0] > 190) & (centres[:, 0] < 410))
    assert np.all((centres[:, 1] > 140) & (centres[:, 1] < 340))
    union = np.array([dets.boxes_px[:, 0].min(), dets.boxes_px[:, 1].min(),
                      dets.boxes_px[:, 2].max(), dets.boxes_px[:, 3].max()])
    assert iou_matrix(union, np.array(square, float))[0, 0] > 0.7
    # grey image: nothing; a high threshold: nothing
    assert len(det.detect(np.full((482, 644, 3), 90, np.uint8))) == 0
    strict = OnnxDetector(colour_model, OnnxParams(conf_threshold=0.9999))
    assert len(strict.detect(_square_image((482, 644), square))) == 0


def test_onnx_nms_removes_overlapping_boxes(tmp_path: Path) -> None:
    # boxes of 3 strides wide overlap their neighbours (IoU 0.5): NMS must thin them out
    model = build_colour_model(tmp_path / "wide.onnx", strides=(32,), box_scale=3.0)
    img = _square_image((320, 320), (64, 64, 256, 256))
    loose = OnnxDetector(model, OnnxParams(iou_threshold=1.0)).detect(img)
    tight = OnnxDetector(model, OnnxParams(iou_threshold=0.3)).detect(img)
    assert len(loose) == 36
    assert 0 < len(tight) < len(loose)
    iou = iou_matrix(tight.boxes_px, tight.boxes_px)
    assert np.all(iou[~np.eye(len(tight), dtype=bool)] <= 0.3 + 1e-9)


def test_onnx_bad_images(colour_model: Path) -> None:
    det = OnnxDetector(colour_model)
    with pytest.raises(ImageError):
        det.detect(np.zeros((482, 644), np.uint8))
    with pytest.raises(ImageError):
        det.detect(np.zeros((482, 644, 3), np.float64))


def test_bad_model_files(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="not found"):
        OnnxDetector(tmp_path / "missing.onnx")
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(b"\x08\x07garbage" * 50)
    with pytest.raises(ModelError, match="cannot load"):
        OnnxDetector(corrupt)
    good = build_colour_model(tmp_path / "g.onnx")
    truncated = tmp_path / "truncated.onnx"
    truncated.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    with pytest.raises(ModelError):
        OnnxDetector(truncated)
    with pytest.raises(ModelError, match="usm_layout"):
        OnnxDetector(build_colour_model(tmp_path / "l.onnx", layout="yolov8"))
    with pytest.raises(ModelError, match="does not match"):
        OnnxDetector(build_colour_model(tmp_path / "c.onnx", classes_meta="pipe,junction"))
    with pytest.raises(ModelError, match="static"):
        OnnxDetector(build_colour_model(tmp_path / "d.onnx", dynamic_input=True))
    assert issubclass(ModelError, ValueError)


def test_onnx_params_validated() -> None:
    with pytest.raises(ValueError):
        OnnxParams(conf_threshold=1.5)
    with pytest.raises(ValueError):
        OnnxParams(intra_op_threads=0)


def test_shipped_model_loads_and_finds_a_drawn_pipe() -> None:
    from usm_autonomy.perception.onnx_detector import default_model_path
    from usm_autonomy.perception.synthetic import draw_pipe_scene

    if not default_model_path().is_file():
        pytest.skip("no shipped model")
    det = OnnxDetector()
    assert det.input_hw == (256, 320) and det.class_names == ("pipe", "junction", "dock")
    sc = draw_pipe_scene(np.random.default_rng(10_000))
    dets = det.detect(sc.image_bgr)
    # the model is trained on simulator frames (5 % drawn scenes): its boxes on a drawn pipe
    # overlap the pipe but are loose (IoU ~0.4-0.5), see docs/perception/model_card.md
    assert len(dets) >= 1 and iou_matrix(dets.boxes_px, sc.boxes_px).max() > 0.3
