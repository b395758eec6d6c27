"""Temporal filter, PerceptionNode on a real bus, and the detect run/eval CLI."""

from __future__ import annotations

import argparse
import asyncio
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import SimClock
from usm_autonomy.core.messages import StereoFrame
from usm_autonomy.core.node import NodeContext, WorkerPool
from usm_autonomy.core.topics import DETECTIONS, STEREO
from usm_autonomy.perception import cli
from usm_autonomy.perception.detector import DetectionSet
from usm_autonomy.perception.hsv import HsvDetector
from usm_autonomy.perception.node import PerceptionNode
from usm_autonomy.perception.synthetic import draw_pipe_scene
from usm_autonomy.perception.temporal import (
    SlidingWindow,
    TemporalBoxFilter,
    TemporalParams,
    suppress_duplicates,
)


def _dets(*rows: tuple[float, float, float, float, float]) -> DetectionSet:
    a = np.array(rows, float).reshape(-1, 5)
    return DetectionSet(a[:, :4], np.zeros(len(a), np.int64), a[:, 4])


def test_sliding_window() -> None:
    w = SlidingWindow(3)
    for v in (1.0, 2.0, 3.0, 10.0):
        m = w.push([v])
    assert m[0] == pytest.approx(5.0) and w.median()[0] == pytest.approx(3.0) and w.full
    with pytest.raises(ValueError, match="shape"):
        w.push([1.0, 2.0])
    with pytest.raises(ValueError):
        SlidingWindow(0)


def test_duplicates_collapse_to_one_box() -> None:
    d = _dets((100, 100, 300, 200, 0.9), (105, 98, 302, 205, 0.6), (150, 120, 250, 180, 0.4),
              (400, 300, 450, 350, 0.5))
    out = suppress_duplicates(d)
    assert len(out) == 2 and out.scores[0] == 0.9  # nested and overlapping copies removed


def test_temporal_filter_gives_one_stable_track() -> None:
    rng = np.random.default_rng(0)
    f = TemporalBoxFilter(TemporalParams(window=5, min_hits=3))
    ids, boxes = [], []
    for k in range(30):
        jitter = rng.normal(0, 4, 4)
        rows = [tuple(np.r_[np.array([200.0, 150, 400, 330]) + jitter, 0.8])]
        rows.append(tuple(np.r_[np.array([210.0, 160, 380, 320]) + rng.normal(0, 4, 4), 0.5]))
        if k % 7 == 3:  # an isolated false positive, never confirmed
            rows.append((20.0, 20, 60, 60, 0.9))
        if k == 15:  # a dropped frame: the track coasts
            rows = []
        out = f.update(_dets(*rows))
        if k >= 2:
            assert len(out) == 1
            ids.append(int(f.track_ids[0]))
            boxes.append(out.boxes_px[0])
    assert len(set(ids)) == 1  # one pipe, one track
    assert np.std(np.array(boxes), axis=0).max() < 4.0  # smoother than the 4 px jitter
    assert len(f.update(DetectionSet.empty())) == 1
    for _ in range(5):
        out = f.update(DetectionSet.empty())
    assert len(out) == 0 and f.n_tracks == 0


async def test_node_publishes_and_skips_bad_frames() -> None:
    bus = Bus()
    workers = WorkerPool(1)
    ctx = NodeContext(bus=bus, clock=SimClock(), workers=workers)
    node = PerceptionNode(ctx, HsvDetector())
    out = bus.subscribe(DETECTIONS)
    task = asyncio.create_task(node.run())
    await asyncio.sleep(0)
    sc = draw_pipe_scene(np.random.default_rng(0))
    bus.publish(STEREO, StereoFrame(t_ns=1, seq=1, left=sc.image_bgr, right=None))
    bus.publish(STEREO, StereoFrame(t_ns=2, seq=2, left=np.zeros((5, 5, 3), np.float32),
                                    right=None))
    bus.publish(STEREO, StereoFrame(t_ns=3, seq=3, left=sc.image_bgr[:, :, 0], right=None))
    msgs = [await asyncio.wait_for(out.get(), 10.0) for _ in range(2)]
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    workers.shutdown()
    assert [m.frame_seq for m in msgs] == [1, 3]
    assert len(msgs[0].boxes_px) == 1 and msgs[0].detector == "hsv"
    assert len(msgs[1].boxes_px) == 0  # grey image: no colour, but processed
    assert node.stats() == {"frames": 3, "processed": 2, "bad_frames": 1, "errors": 0}


def _write_set(root: Path, n: int) -> tuple[Path, Path]:
    img_dir, lab_dir = root / "images", root / "labels"
    img_dir.mkdir()
    lab_dir.mkdir()
    for k in range(n):
        sc = draw_pipe_scene(np.random.default_rng(100 + k), pipe=k % 4 != 3)
        cv2.imwrite(str(img_dir / f"f{k}.png"), sc.image_bgr)
        h, w = sc.image_bgr.shape[:2]
        lines = [f"0 {(b[0] + b[2]) / 2 / w} {(b[1] + b[3]) / 2 / h} {(b[2] - b[0]) / w} "
                 f"{(b[3] - b[1]) / h}\n" for b in sc.boxes_px]
        (lab_dir / f"f{k}.txt").write_text("".join(lines))
    return img_dir, lab_dir


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser()
    cli.register(ap.add_subparsers(dest="cmd"))
    return ap


def test_cli_run_and_eval(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    img_dir, lab_dir = _write_set(tmp_path, 6)
    ap = _parser()
    args = ap.parse_args(["detect", "run", str(img_dir), "--out", str(tmp_path / "o"),
                          "--annotate"])
    assert args.func(args) == 0
    coco = json.loads((tmp_path / "o" / "detections.json").read_text())
    assert len(coco["images"]) == 6 and len(coco["annotations"]) == 5
    assert all(a["score"] > 0 for a in coco["annotations"])
    assert (tmp_path / "o" / "f0_det.png").is_file()
    args = ap.parse_args(["detect", "eval", str(img_dir), str(lab_dir)])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    row = next(line for line in text.splitlines() if line.startswith("pipe"))
    assert float(row.split()[2]) > 0.9  # HSV on clear-water drawn scenes
    # the same numbers from a COCO ground-truth file
    gt = {"images": [{"id": i + 1, "file_name": c["file_name"]} for i, c in
                     enumerate(coco["images"])], "annotations": [
        dict(a, image_id=a["image_id"]) for a in coco["annotations"]]}
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    args = ap.parse_args(["detect", "eval", str(img_dir), str(tmp_path / "gt.json")])
    assert args.func(args) == 0
    assert "1.000" in capsys.readouterr().out


def test_cli_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ap = _parser()
    args = ap.parse_args(["detect", "run", str(tmp_path / "nope")])
    assert args.func(args) == 2
    args = ap.parse_args(["detect", "run", str(tmp_path), "--detector", "onnx", "--model",
                          str(tmp_path / "missing.onnx")])
    assert args.func(args) == 2
    assert "not found" in capsys.readouterr().err
