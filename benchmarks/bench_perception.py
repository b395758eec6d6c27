"""Perception latency per 644 x 482 frame on one core: HSV, edges, ONNX model + pre/post.

Run: .venv/bin/python benchmarks/bench_perception.py [--model PATH] [--frames N]
     [--heldout SIMGEN_DIR ...] [--survey SIMGEN_SURVEY_DIR]
Targets: the model path (letterbox, onnxruntime with one intra-op thread, decode, NMS) <= 10 ms;
with ``--heldout`` (folders of ``python -m usm_autonomy.perception.training.simgen``, scenes and
seeds not used in training) mAP@0.5 >= 0.90 over all frames, with the hard subsets and the HSV
and edge baselines on the same table; with ``--survey`` the temporal filter on a sequence.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from usm_autonomy.perception.edges import EdgeDetector  # noqa: E402
from usm_autonomy.perception.hsv import HsvDetector  # noqa: E402
from usm_autonomy.perception.onnx_detector import OnnxDetector, default_model_path  # noqa: E402
from usm_autonomy.perception.synthetic import draw_pipe_scene  # noqa: E402


def _time(fn, frames: list[np.ndarray], rounds: int) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    for f in frames[:3]:
        fn(f)
    ts = []
    for _ in range(rounds):
        for f in frames:
            t0 = time.perf_counter()
            fn(f)
            ts.append(time.perf_counter() - t0)
    a = np.array(ts) * 1e3
    return float(a.min()), float(np.median(a))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default=str(default_model_path()))
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--heldout", nargs="*", default=[], help="simgen held-out folders")
    ap.add_argument("--survey", default=None, help="simgen survey folder (temporal check)")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    frames = [draw_pipe_scene(rng, green_shift=float(k % 2) * 0.5).image_bgr
              for k in range(args.frames)]
    print(f"perception latency per 644x482 frame, one core, min / median of "
          f"{args.frames * args.rounds} frames")
    rows = [("hsv (algorithm 2)", HsvDetector().detect, None),
            ("edges (algorithm 3)", EdgeDetector().detect, None)]
    if os.path.isfile(args.model):
        det = OnnxDetector(args.model)
        rows.append((f"onnx {os.path.basename(args.model)} {det.input_hw[1]}x{det.input_hw[0]}"
                     " + pre/post", det.detect, 10.0))
        blob, _ = det.preprocess(frames[0])
        rows.append(("  of which onnxruntime run", lambda f: det.infer(blob), None))
    else:
        print(f"onnx: no model at {args.model}")
    for name, fn, target in rows:
        mn, med = _time(fn, frames, args.rounds)
        verdict = "" if target is None else (
            f"  target <= {target:.0f} ms: {'PASS' if med <= target else 'FAIL'} (median)")
        print(f"{name:<44} {mn:7.2f} / {med:7.2f} ms{verdict}")
    if args.heldout:
        _heldout(args.heldout, args.model)
    if args.survey:
        from usm_autonomy.perception.training.heldout import load_frames, temporal_check

        st = temporal_check(load_frames(args.survey), OnnxDetector(args.model).detect)
        print("temporal filter on the survey sequence: " + ", ".join(
            f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in st.items()))
    return 0


def _heldout(roots: list[str], model: str) -> None:
    from usm_autonomy.perception.training.heldout import evaluate, load_frames

    frames = [f for r in roots for f in load_frames(r)]
    dets = {"onnx": OnnxDetector(model).detect, "hsv": HsvDetector().detect,
            "edges": EdgeDetector().detect}
    rows = evaluate(frames, dets)
    print(f"held-out simulator set: {len(frames)} frames ({', '.join(roots)})")
    print(f"{'detector':<8} {'subset':<10} {'imgs':>5} {'n_gt':>5} {'class':<9} "
          f"{'mAP@.5':>7} {'mAP@.5:.95':>10}")
    for name, sub, n_img, n_gt, cls, m50, m5095 in rows:
        verdict = ""
        if name == "onnx" and sub == "all" and cls == "all":
            verdict = f"  target >= 0.90: {'PASS' if m50 >= 0.90 else 'FAIL'}"
        print(f"{name:<8} {sub:<10} {n_img:>5} {n_gt:>5} {cls:<9} {m50:>7.3f} "
              f"{m5095:>10.3f}{verdict}")


if __name__ == "__main__":
    raise SystemExit(main())
