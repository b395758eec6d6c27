"""COCO evaluation of any detector: mAP@0.5 and mAP@0.5:0.95 per class (pycocotools).

Ground truth and detections are converted to COCO dictionaries (boxes ``[x, y, w, h]``,
categories = the class ids); ``COCOeval`` (101-point interpolated precision, IoU thresholds
0.50:0.05:0.95, maxDets 100) is run once per class and for all classes together.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from usm_autonomy.perception.detector import CLASS_NAMES, DetectionSet

__all__ = ["ClassAP", "to_coco", "coco_map"]


@dataclass(frozen=True, slots=True)
class ClassAP:
    name: str
    n_gt: int
    map50: float  # nan when the class has no ground truth
    map50_95: float


def _xywh(b: np.ndarray) -> list[float]:
    return [float(b[0]), float(b[1]), float(b[2] - b[0]), float(b[3] - b[1])]


def to_coco(
    file_names: Sequence[str],
    hws: Sequence[tuple[int, int]],
    gts: Sequence[DetectionSet] | None,
    dets: Sequence[DetectionSet] | None,
    class_names: Sequence[str] = CLASS_NAMES,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(COCO ground-truth dict, COCO detection list); image ids are 1-based indices."""
    images = [{"id": i + 1, "file_name": f, "height": hw[0], "width": hw[1]}
              for i, (f, hw) in enumerate(zip(file_names, hws, strict=True))]
    cats = [{"id": k, "name": n} for k, n in enumerate(class_names)]
    anns: list[dict[str, Any]] = []
    for i, g in enumerate(gts or []):
        for b, c in zip(g.boxes_px, g.class_ids, strict=True):
            x, y, w, h = _xywh(b)
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": int(c),
                         "bbox": [x, y, w, h], "area": w * h, "iscrowd": 0})
    out: list[dict[str, Any]] = []
    for i, d in enumerate(dets or []):
        for b, c, s in zip(d.boxes_px, d.class_ids, d.scores, strict=True):
            out.append({"image_id": i + 1, "category_id": int(c), "bbox": _xywh(b),
                        "score": float(s)})
    return {"images": images, "annotations": anns, "categories": cats}, out


def coco_map(
    gts: Sequence[DetectionSet],
    dets: Sequence[DetectionSet],
    hws: Sequence[tuple[int, int]],
    class_names: Sequence[str] = CLASS_NAMES,
) -> list[ClassAP]:
    """Per-class rows plus a final "all" row (classes with ground truth)."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    if not (len(gts) == len(dets) == len(hws)):
        raise ValueError("coco_map: gts, dets and hws must have the same length")
    names = [f"{i}" for i in range(len(gts))]
    gt_dict, dt_list = to_coco(names, hws, gts, dets, class_names)
    rows: list[ClassAP] = []
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink):
        coco_gt = COCO()
        coco_gt.dataset = gt_dict
        coco_gt.createIndex()
        coco_dt = coco_gt.loadRes(dt_list) if dt_list else None
        present = []
        for k, name in enumerate(class_names):
            n_gt = sum(int(np.sum(g.class_ids == k)) for g in gts)
            if n_gt == 0:
                rows.append(ClassAP(name, 0, float("nan"), float("nan")))
                continue
            present.append(k)
            rows.append(ClassAP(name, n_gt, *_eval(coco_gt, coco_dt, [k], COCOeval)))
        n_all = sum(r.n_gt for r in rows)
        if present:
            rows.append(ClassAP("all", n_all, *_eval(coco_gt, coco_dt, present, COCOeval)))
        else:
            rows.append(ClassAP("all", 0, float("nan"), float("nan")))
    return rows


def _eval(coco_gt: Any, coco_dt: Any, cat_ids: list[int], cls: Any) -> tuple[float, float]:
    if coco_dt is None:
        return 0.0, 0.0
    ev = cls(coco_gt, coco_dt, "bbox")
    ev.params.catIds = cat_ids
    ev.evaluate()
    ev.accumulate()
    ev.summarize()
    # stats[0] = AP@[.5:.95], stats[1] = AP@.5; -1 means "no detections and no gt"
    return max(0.0, float(ev.stats[1])), max(0.0, float(ev.stats[0]))
