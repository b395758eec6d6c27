"""Perception latency per 644 x 482 frame on one core: HSV, edges, ONNX model + pre/post.

Run: .venv/bin/python benchmarks/bench_perception.py [--model PATH] [--frames N]
Target: the model path (letterbox, onnxruntime with one intra-op thread, decode, NMS) <= 10 ms.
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
