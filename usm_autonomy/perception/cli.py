"""``usm-autonomy detect run|eval``: boxes as COCO JSON, and COCO mAP of any detector.

argparse cannot have both a positional ``IMAGES`` and a sub-command word ``eval`` on one
parser, so ``detect`` has two sub-commands:

* ``detect run IMAGES_OR_DIR [--detector hsv|edges|onnx] [--model PATH] [--out DIR]
  [--annotate]`` writes ``OUT/detections.json`` (COCO ``images``/``categories`` plus the
  detection list under ``annotations`` with scores) and, with ``--annotate``, drawn images;
* ``detect eval IMAGES LABELS [--detector ...]`` prints mAP@0.5 and mAP@0.5:0.95 per class.
  ``LABELS`` is a folder of YOLO ``<stem>.txt`` files (``class cx cy w h`` normalised, the
  simulator's export) or a COCO JSON file whose ``file_name`` entries match the images.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from usm_autonomy.perception.detector import CLASS_NAMES, DetectionSet, Detector, ImageError
from usm_autonomy.perception.evaluation import coco_map, to_coco

__all__ = ["register", "make_detector", "list_images", "load_labels"]

IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def make_detector(kind: str, model: str | None = None) -> Detector:
    """A detector by name: ``hsv``, ``edges`` or ``onnx`` (``model`` = ONNX path)."""
    if kind == "hsv":
        from usm_autonomy.perception.hsv import HsvDetector

        return HsvDetector()
    if kind == "edges":
        from usm_autonomy.perception.edges import EdgeDetector

        return EdgeDetector()
    if kind == "onnx":
        from usm_autonomy.perception.onnx_detector import OnnxDetector

        return OnnxDetector(model)
    raise ValueError(f"unknown detector {kind!r} (hsv, edges or onnx)")


def list_images(paths: list[str]) -> list[Path]:
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_EXT)
        elif p.is_file():
            out.append(p)
        else:
            raise FileNotFoundError(f"no such image or folder: {p}")
    if not out:
        raise FileNotFoundError(f"no images found in {', '.join(paths)}")
    return out


def _read(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ImageError(f"cannot read image {path}")
    return img


def load_labels(labels: Path, images: list[Path], hws: list[tuple[int, int]]
                ) -> list[DetectionSet]:
    """Ground truth per image from a YOLO folder or a COCO JSON file."""
    if labels.is_dir():
        out = []
        for img, (h, w) in zip(images, hws, strict=True):
            f = labels / (img.stem + ".txt")
            rows = np.loadtxt(f, ndmin=2) if f.is_file() and f.stat().st_size else np.zeros(
                (0, 5))
            if rows.shape[1] != 5:
                raise ValueError(f"{f}: expected rows 'class cx cy w h'")
            cx, cy, bw, bh = rows[:, 1] * w, rows[:, 2] * h, rows[:, 3] * w, rows[:, 4] * h
            out.append(DetectionSet(np.column_stack([cx - bw / 2, cy - bh / 2, cx + bw / 2,
                                                     cy + bh / 2]), rows[:, 0], np.ones(len(rows))))
        return out
    data = json.loads(labels.read_text())
    by_name = {Path(im["file_name"]).name: im["id"] for im in data["images"]}
    per: dict[int, list[tuple[list[float], int]]] = {}
    for a in data["annotations"]:
        per.setdefault(a["image_id"], []).append((a["bbox"], a["category_id"]))
    out = []
    for img in images:
        items = per.get(by_name.get(img.name, -1), [])
        b = np.array([[x, y, x + w, y + h] for (x, y, w, h), _ in items]).reshape(-1, 4)
        out.append(DetectionSet(b, np.array([c for _, c in items]), np.ones(len(items))))
    return out


def _draw(img: np.ndarray, d: DetectionSet) -> np.ndarray:
    out = img.copy()
    for b, c, s in zip(d.boxes_px, d.class_ids, d.scores, strict=True):
        p0, p1 = (int(b[0]), int(b[1])), (int(b[2]), int(b[3]))
        cv2.rectangle(out, p0, p1, (0, 0, 255), 2)
        name = CLASS_NAMES[c] if 0 <= c < len(CLASS_NAMES) else str(c)
        cv2.putText(out, f"{name} {s:.2f}", (p0[0], max(12, p0[1] - 4)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 255), 1)
    return out


def _run(args: argparse.Namespace) -> int:
    try:
        det = make_detector(args.detector, args.model)
        images = list_images(args.images)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        results, hws = [], []
        for p in images:
            img = _read(p)
            results.append(det.detect(img))
            hws.append(img.shape[:2])
            if args.annotate:
                cv2.imwrite(str(out / f"{p.stem}_det.png"), _draw(img, results[-1]))
    except (ValueError, FileNotFoundError) as exc:
        print(f"detect run: {exc}", file=sys.stderr)
        return 2
    coco, dts = to_coco([p.name for p in images], hws, None, results)
    coco["annotations"] = [dict(d, id=k + 1, area=d["bbox"][2] * d["bbox"][3], iscrowd=0)
                           for k, d in enumerate(dts)]
    coco["info"] = {"detector": det.name}
    (out / "detections.json").write_text(json.dumps(coco, indent=1))
    print(f"{len(images)} images, {len(dts)} boxes -> {out / 'detections.json'}")
    return 0


def _eval(args: argparse.Namespace) -> int:
    try:
        det = make_detector(args.detector, args.model)
        images = list_images([args.images])
        imgs = [_read(p) for p in images]
        hws = [(im.shape[0], im.shape[1]) for im in imgs]
        gts = load_labels(Path(args.labels), images, hws)
        dets = [det.detect(im) for im in imgs]
    except (ValueError, FileNotFoundError, KeyError) as exc:
        print(f"detect eval: {exc}", file=sys.stderr)
        return 2
    rows = coco_map(gts, dets, hws)
    print(f"detector {det.name}, {len(images)} images")
    print(f"{'class':<10} {'n_gt':>6} {'mAP@0.5':>9} {'mAP@0.5:0.95':>13}")
    for r in rows:
        print(f"{r.name:<10} {r.n_gt:>6} {r.map50:>9.3f} {r.map50_95:>13.3f}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``detect run`` and ``detect eval``."""
    p = subparsers.add_parser("detect", help="pipe detection: run a detector, evaluate mAP")
    sub = p.add_subparsers(dest="detect_cmd", required=True)
    for name, fn, hlp in (("run", _run, "detect boxes, write COCO JSON"),
                          ("eval", _eval, "mAP@0.5 and mAP@0.5:0.95 per class")):
        q = sub.add_parser(name, help=hlp)
        if name == "run":
            q.add_argument("images", nargs="+", help="image files or folders")
            q.add_argument("--out", default="detections", help="output folder")
            q.add_argument("--annotate", action="store_true", help="also write drawn images")
        else:
            q.add_argument("images", help="image folder")
            q.add_argument("labels", help="YOLO label folder or COCO JSON")
        q.add_argument("--detector", choices=("hsv", "edges", "onnx"), default="hsv")
        q.add_argument("--model", default=None, help="ONNX model (default: the shipped one)")
        q.set_defaults(func=fn)
