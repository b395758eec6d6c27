"""Training pipeline pieces (needs the optional torch extra): assignment, loss, ONNX export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from usm_autonomy.perception.onnx_detector import OnnxDetector, make_grid  # noqa: E402
from usm_autonomy.perception.training.model import STRIDES, PipeNet  # noqa: E402
from usm_autonomy.perception.training.train import (  # noqa: E402
    INPUT_HW,
    assign_targets,
    detection_loss,
    export_onnx,
)


def test_assignment_picks_level_and_encodes_box() -> None:
    cells, strides = make_grid(INPUT_HW, STRIDES)
    boxes = np.array([[100.0, 100, 140, 130], [0, 50, 320, 200]])
    obj, cls, tbox, gt = assign_targets(boxes, np.array([2, 0]), cells, strides)
    pos = obj > 0
    assert set(strides[pos & (cls == 2)]) == {8.0}  # 40 px box -> stride 8
    assert set(strides[pos & (cls == 0)]) == {32.0}  # 320 px box -> stride 32
    k = np.flatnonzero(pos & (cls == 2))[0]
    s = strides[k]
    cx = (cells[k, 0] + tbox[k, 0]) * s
    assert cx == pytest.approx(120.0) and np.exp(tbox[k, 2]) * s == pytest.approx(40.0)


def test_loss_backprops_and_export_follows_the_contract(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = PipeNet()
    assert 0.5e6 < sum(p.numel() for p in model.parameters()) < 3e6
    cells_np, strides_np = make_grid(INPUT_HW, STRIDES)
    obj, cls, tbox, gt = assign_targets(np.array([[50.0, 60, 200, 120]]), np.array([0]),
                                        cells_np, strides_np)
    x = torch.rand(1, 3, *INPUT_HW)
    pred = model(x)
    assert pred.shape == (1, len(cells_np), 8)
    loss = detection_loss(pred, *(torch.from_numpy(a)[None] for a in (obj, cls, tbox, gt)),
                          torch.from_numpy(cells_np).float()[None],
                          torch.from_numpy(strides_np).float()[None])
    loss.backward()
    assert torch.isfinite(loss) and model.head_out.weight.grad is not None
    path = export_onnx(model, tmp_path / "m.onnx")
    det = OnnxDetector(path)
    assert det.input_hw == INPUT_HW and det.strides == STRIDES
    assert len(det.detect(np.zeros((482, 644, 3), np.uint8))) == 0  # prior objectness 0.01


def test_random_crop_clips_and_drops_boxes() -> None:
    from usm_autonomy.perception.training.train import CROP_HW, random_crop

    rng = np.random.default_rng(0)
    img = np.zeros((*INPUT_HW, 3), np.uint8)
    boxes = np.array([[0.0, 0, 320, 256], [5, 5, 9, 9]])
    for _ in range(20):
        crop, b, c = random_crop(img, boxes, np.array([0, 1]), CROP_HW, rng)
        assert crop.shape[:2] == CROP_HW
        assert np.all(b[:, [0, 2]] <= CROP_HW[1]) and np.all(b >= 0)
        assert 0 not in c  # the whole-frame box keeps < 40 % of its area


def test_warm_start_from_the_shipped_onnx_model_reproduces_it(tmp_path: Path) -> None:
    """init_from_onnx: the folded convolutions go back into PipeNet (BatchNorm as identity)."""
    import onnxruntime as ort

    from usm_autonomy.perception.training.train import INPUT_HW, freeze_batchnorm, init_from_onnx

    path = Path(__file__).parents[2] / "usm_autonomy/perception/models/pipe_detector.onnx"
    model = init_from_onnx(PipeNet(3), path).eval()
    x = np.random.default_rng(0).random((1, 3, *INPUT_HW), dtype=np.float32)
    with torch.no_grad():
        y = model(torch.from_numpy(x)).numpy()
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    y_ref = sess.run(None, {sess.get_inputs()[0].name: x})[0]
    assert np.abs(y - y_ref).max() < 1e-4 * max(1.0, float(np.abs(y_ref).max()))
    model.train()
    freeze_batchnorm(model)
    with torch.no_grad():  # frozen statistics: training mode gives the same function
        assert np.abs(model(torch.from_numpy(x)).numpy() - y_ref).max() < 1e-3
    fresh = PipeNet(3).eval()
    with torch.no_grad():
        assert np.abs(fresh(torch.from_numpy(x)).numpy() - y_ref).max() > 0.1
