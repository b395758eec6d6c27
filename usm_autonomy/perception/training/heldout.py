"""Held-out evaluation table: every detector on a simgen test set and its hard subsets.

Reads the folders written by :mod:`.simgen` (``<scene>/mav0/cam0/data/*.png``,
``truth/yolo`` visibility labels, ``truth/yolo_raw`` geometric labels, ``scene.json`` tags),
runs each detector once per image and reports COCO mAP@0.5 / mAP@0.5:0.95
(:func:`usm_autonomy.perception.evaluation.coco_map`) on the whole set and on the hard
subsets of the issue:

* ``green``: green shift >= 0.3 or the green ``harbour`` / ``7C`` / ``9C`` waters;
* ``distant``: frames whose farthest labelled object is more than 4 m away (median range of
  its visible pixels);
* ``fouled``: scenes whose pipes have biofouling >= 0.5;
* ``buried``: scenes whose pipes are buried >= 40 % of the diameter;
* ``negatives``: frames without any labelled object (false positives only; mAP undefined,
  the table gives the number of boxes per frame instead).

``--flatten DIR`` also writes one image folder and one label folder per subset (symbolic
links) so that ``usm-autonomy detect eval DIR/<subset>/images DIR/<subset>/labels`` reproduces
a row. Command: ``python -m usm_autonomy.perception.training.heldout TEST_DIR [--model M]``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from usm_autonomy.perception.detector import DetectionSet
from usm_autonomy.perception.evaluation import coco_map
from usm_autonomy.perception.training.data import yolo_to_xyxy

__all__ = ["Frame", "load_frames", "subsets", "evaluate", "duplicates", "temporal_check",
           "main"]

GREEN_WATERS = ("harbour", "7C", "9C")


@dataclass(frozen=True, slots=True)
class Frame:
    image_path: Path
    label_path: Path
    raw_label_path: Path
    tags: frozenset[str]


def _labels(path: Path, hw: tuple[int, int]) -> DetectionSet:
    if not path.is_file() or path.stat().st_size == 0:
        return DetectionSet.empty()
    rows = np.loadtxt(path, ndmin=2)
    return DetectionSet(yolo_to_xyxy(rows[:, 1:5], hw), rows[:, 0].astype(np.int64),
                        np.ones(len(rows)))


def load_frames(root: str | Path) -> list[Frame]:
    """All frames of every scene folder under ``root`` with their subset tags."""
    frames: list[Frame] = []
    for meta_path in sorted(Path(root).rglob("scene.json")):
        scene = meta_path.parent
        meta = json.loads(meta_path.read_text())
        w = meta["water"]
        scene_tags = set()
        if w["green_shift"] >= 0.3 or w["preset"] in GREEN_WATERS:
            scene_tags.add("green")
        pipes = meta["pipes"]
        if pipes and max(p["biofouling"] for p in pipes) >= 0.5:
            scene_tags.add("fouled")
        if pipes and max(p["burial"] for p in pipes) >= 0.4:
            scene_tags.add("buried")
        truth = scene / "mav0" / "truth"
        for f in meta["frames"]:
            tags = set(scene_tags)
            if f["n_visible"] == 0:
                tags = {"negatives"}
            elif f["max_range_m"] is not None and f["max_range_m"] > 4.0:
                tags.add("distant")
            frames.append(Frame(scene / "mav0" / "cam0" / "data" / f"{f['stem']}.png",
                                truth / "yolo" / f"{f['stem']}.txt",
                                truth / "yolo_raw" / f"{f['stem']}.txt", frozenset(tags)))
    if not frames:
        raise FileNotFoundError(f"no simgen scene.json under {root}")
    return frames


def subsets(frames: list[Frame]) -> dict[str, list[int]]:
    """Frame indices of ``all`` and of every hard subset."""
    out = {"all": list(range(len(frames)))}
    for tag in ("green", "distant", "fouled", "buried", "negatives"):
        out[tag] = [i for i, f in enumerate(frames) if tag in f.tags]
    return out


def evaluate(frames: list[Frame], detectors: dict[str, Callable[[np.ndarray], DetectionSet]],
             raw_labels: bool = False) -> list[tuple[str, str, int, int, str, float, float]]:
    """Rows (detector, subset, images, boxes, class, mAP@0.5, mAP@0.5:0.95)."""
    imgs = [cv2.imread(str(f.image_path), cv2.IMREAD_COLOR) for f in frames]
    hws = [(im.shape[0], im.shape[1]) for im in imgs]
    gts = [_labels(f.raw_label_path if raw_labels else f.label_path, hw)
           for f, hw in zip(frames, hws, strict=True)]
    rows = []
    for name, fn in detectors.items():
        dets = [fn(im) for im in imgs]
        for sub, idx in subsets(frames).items():
            if not idx:
                continue
            if sub == "negatives":
                n_fp = sum(len(dets[i]) for i in idx)
                rows.append((name, sub, len(idx), 0, "fp/frame", n_fp / len(idx), float("nan")))
                continue
            res = coco_map([gts[i] for i in idx], [dets[i] for i in idx], [hws[i] for i in idx])
            for r in res:
                if r.n_gt:
                    rows.append((name, sub, len(idx), r.n_gt, r.name, r.map50, r.map50_95))
    return rows


def duplicates(d: DetectionSet, iou: float = 0.3) -> int:
    """Same-class box pairs overlapping by more than ``iou`` (the "trigger happy" boxes)."""
    from usm_autonomy.perception.boxes import iou_matrix

    n = 0
    for c in np.unique(d.class_ids):
        b = d.boxes_px[d.class_ids == c]
        m = iou_matrix(b, b)
        n += int(np.sum(np.triu(m > iou, 1)))
    return n


def temporal_check(frames: list[Frame], detect: Callable[[np.ndarray], DetectionSet]
                   ) -> dict[str, float]:
    """Per-frame detector vs the same followed by the temporal filter on a sequence.

    Returns mAP@0.5 of both, duplicate pairs per frame, boxes per frame and labelled boxes
    per frame, and the number of distinct confirmed tracks.
    """
    from usm_autonomy.perception.temporal import TemporalBoxFilter

    filt = TemporalBoxFilter()
    imgs = [cv2.imread(str(f.image_path), cv2.IMREAD_COLOR) for f in frames]
    hws = [(im.shape[0], im.shape[1]) for im in imgs]
    gts = [_labels(f.label_path, hw) for f, hw in zip(frames, hws, strict=True)]
    raw = [detect(im) for im in imgs]
    tracks: set[int] = set()
    filtered = []
    for d in raw:
        filtered.append(filt.update(d))
        tracks.update(int(t) for t in filt.track_ids)
    n = len(frames)

    def m50(dets: list[DetectionSet]) -> float:
        return coco_map(gts, dets, hws)[-1].map50

    return {"frames": n, "map50_raw": m50(raw), "map50_filtered": m50(filtered),
            "dup_per_frame_raw": sum(duplicates(d) for d in raw) / n,
            "dup_per_frame_filtered": sum(duplicates(d) for d in filtered) / n,
            "boxes_per_frame_raw": sum(len(d) for d in raw) / n,
            "boxes_per_frame_filtered": sum(len(d) for d in filtered) / n,
            "gt_per_frame": sum(len(g) for g in gts) / n, "tracks": len(tracks)}


def _flatten(frames: list[Frame], out: Path) -> None:
    for sub, idx in subsets(frames).items():
        for kind in ("images", "labels", "labels_raw"):
            (out / sub / kind).mkdir(parents=True, exist_ok=True)
        for i in idx:
            f = frames[i]
            stem = f"{f.image_path.parents[3].name}_{f.image_path.stem}"
            for src, kind, ext in ((f.image_path, "images", ".png"),
                                   (f.label_path, "labels", ".txt"),
                                   (f.raw_label_path, "labels_raw", ".txt")):
                dst = out / sub / kind / (stem + ext)
                if not dst.exists():
                    os.symlink(src.resolve(), dst)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="held-out detector evaluation table")
    ap.add_argument("root", nargs="+", help="simgen output folder(s)")
    ap.add_argument("--model", action="append", default=[], help="ONNX model (repeatable)")
    ap.add_argument("--baselines", action="store_true", help="also HSV and edges")
    ap.add_argument("--raw", action="store_true", help="geometric labels instead of visible")
    ap.add_argument("--conf", type=float, default=None, help="ONNX confidence threshold")
    ap.add_argument("--flatten", default=None, help="write subset folders for detect eval")
    ap.add_argument("--temporal", action="store_true",
                    help="root is a survey sequence: compare with the temporal filter")
    args = ap.parse_args(argv)
    from usm_autonomy.perception.edges import EdgeDetector
    from usm_autonomy.perception.hsv import HsvDetector
    from usm_autonomy.perception.onnx_detector import OnnxDetector, OnnxParams

    frames = [f for r in args.root for f in load_frames(r)]
    if args.flatten:
        _flatten(frames, Path(args.flatten))
    dets: dict[str, Callable[[np.ndarray], DetectionSet]] = {}
    for m in args.model:
        p = OnnxParams() if args.conf is None else OnnxParams(conf_threshold=args.conf)
        dets[f"onnx:{Path(m).name}"] = OnnxDetector(m, p).detect
    if args.baselines:
        dets["hsv"] = HsvDetector().detect
        dets["edges"] = EdgeDetector().detect
    t0 = time.monotonic()
    if args.temporal:
        for name, fn in dets.items():
            print(name, json.dumps(temporal_check(frames, fn)))
        return 0
    rows = evaluate(frames, dets, args.raw)
    print(f"{len(frames)} frames, labels {'raw' if args.raw else 'visible'}, "
          f"{time.monotonic() - t0:.0f} s")
    print(f"{'detector':<28} {'subset':<10} {'imgs':>5} {'n_gt':>5} {'class':<9} "
          f"{'mAP@.5':>7} {'mAP@.5:.95':>10}")
    for name, sub, n_img, n_gt, cls, m50, m5095 in rows:
        print(f"{name:<28} {sub:<10} {n_img:>5} {n_gt:>5} {cls:<9} {m50:>7.3f} {m5095:>10.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
