"""``usm-autonomy slam vocab train`` and ``slam loop run|localise``.

- ``slam vocab train DIR... --out FILE``: ORB descriptors from every ``--every``-th PNG under
  the given folders (EuRoC ``cam0/data`` of simulator exports, or any image folder), then the
  hierarchical k-means vocabulary (``--k``, ``--levels``), written as a compressed ``.npz``.
  The package's ``data/orb_vocabulary.npz`` is produced by this command.
- ``slam loop run DATA --out DIR``: odometry + loop closing; writes ``odometry.txt``,
  ``online.txt``, ``final.txt`` (TUM), ``events.csv`` and, with ``--map``, the map file; with
  ``--gt`` prints ATE of the odometry and of the loop-closed trajectory.
- ``slam loop localise DATA --map FILE --out TRAJ``: localisation-only mode on a saved map.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register_slam", "vocab_train_handler", "loop_run_handler", "localise_handler"]


def register_slam(slam_subparsers: argparse._SubParsersAction) -> None:
    """Add ``vocab`` and ``loop`` under the existing ``slam`` sub-command parser."""
    vocab = slam_subparsers.add_parser("vocab", help="bag-of-words vocabulary tools")
    vsub = vocab.add_subparsers(dest="vocab_command", required=True)
    tr = vsub.add_parser("train", help="train an ORB vocabulary on image folders")
    tr.add_argument("images", nargs="+", help="folders searched recursively for *.png")
    tr.add_argument("--out", required=True, help="output .npz")
    tr.add_argument("--k", type=int, default=10, help="branching factor")
    tr.add_argument("--levels", type=int, default=4, help="tree depth")
    tr.add_argument("--every", type=int, default=10, help="use every N-th image")
    tr.add_argument("--max-images", type=int, default=400)
    tr.add_argument("--features", type=int, default=1000, help="ORB features per image")
    tr.add_argument("--pattern", default="cam0/data/*.png", help="glob under each folder")
    tr.add_argument("--seed", type=int, default=0)
    tr.set_defaults(func=vocab_train_handler)

    loop = slam_subparsers.add_parser("loop", help="loop closing, maps and localisation mode")
    lsub = loop.add_subparsers(dest="loop_command", required=True)
    rn = lsub.add_parser("run", help="odometry + loop closing on an EuRoC folder")
    rn.add_argument("data", help="EuRoC ASL folder")
    rn.add_argument("--out", required=True, help="output directory")
    rn.add_argument("--mode", choices=("stereo", "stereo_inertial"), default="stereo_inertial")
    rn.add_argument("--vocab", default=None, help="vocabulary .npz (default: shipped)")
    rn.add_argument("--map", default=None, help="save the map to this file")
    rn.add_argument("--gt", default=None, help="reference trajectory for ATE")
    rn.add_argument("--max-frames", type=int, default=0)
    rn.add_argument("--dark", default=None, help="T0,T1: blank the images between [s]")
    rn.add_argument("--no-loop", action="store_true", help="odometry only (baseline)")
    rn.set_defaults(func=loop_run_handler)

    lo = lsub.add_parser("localise", help="localisation-only mode on a saved map")
    lo.add_argument("data", help="EuRoC ASL folder")
    lo.add_argument("--map", required=True, help="map file written by 'slam loop run --map'")
    lo.add_argument("--out", required=True, help="output TUM trajectory")
    lo.add_argument("--mode", choices=("stereo", "stereo_inertial"), default="stereo_inertial")
    lo.add_argument("--vocab", default=None)
    lo.add_argument("--gt", default=None, help="reference trajectory for ATE")
    lo.add_argument("--max-frames", type=int, default=0)
    lo.set_defaults(func=localise_handler)


def _err(cmd: str, msg: str) -> int:
    print(f"slam {cmd}: {msg}", file=sys.stderr)
    return 2


def vocab_train_handler(args: argparse.Namespace) -> int:
    """Collect ORB descriptors from image folders and train the vocabulary."""
    import cv2

    from usm_autonomy.slam.loop.vocabulary import Vocabulary, VocabularyError

    if args.every < 1 or args.max_images < 1:
        return _err("vocab train", "--every and --max-images must be >= 1")
    files: list[Path] = []
    for d in args.images:
        p = Path(d)
        if not p.is_dir():
            return _err("vocab train", f"{p} is not a directory")
        found = sorted(p.glob(args.pattern)) or sorted(p.rglob("*.png"))
        files += found[:: args.every]
    if not files:
        return _err("vocab train", "no images found")
    if len(files) > args.max_images:
        idx = sorted(set(int(i) for i in range(0, len(files), len(files) // args.max_images + 1)))
        files = [files[i] for i in idx]
    orb = cv2.ORB_create(nfeatures=args.features, fastThreshold=12)
    descs = []
    for f in files:
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        if img is None:
            continue
        _, d = orb.detectAndCompute(img, None)
        if d is not None:
            descs.append(d)
    try:
        voc = Vocabulary.train(descs, k=args.k, levels=args.levels, seed=args.seed)
    except VocabularyError as exc:
        return _err("vocab train", str(exc))
    voc.save(args.out)
    n = sum(d.shape[0] for d in descs)
    print(
        f"vocabulary: {voc.n_words} words (k {args.k}, L {args.levels}) from {len(descs)} "
        f"images, {n} descriptors -> {args.out}"
    )
    return 0


def _vocab(path: str | None):  # noqa: ANN202 - Vocabulary, imported lazily
    from usm_autonomy.slam.loop.vocabulary import Vocabulary, load_default_vocabulary

    return Vocabulary.load(path) if path else load_default_vocabulary()


def _ate(est, gt_path: str) -> float:  # noqa: ANN001
    from usm_autonomy.slam.evaluation import evaluate
    from usm_autonomy.slam.trajectory_io import read_trajectory

    return evaluate(est, read_trajectory(gt_path), align="se3", rpe_delta=None).ate.rmse


def loop_run_handler(args: argparse.Namespace) -> int:
    """Odometry + loop closing over a sequence; trajectories, events and the map out."""
    from usm_autonomy.slam.evaluation import EvaluationError
    from usm_autonomy.slam.loop.map_io import save_map
    from usm_autonomy.slam.loop.pipeline import open_sequence, run_with_loop
    from usm_autonomy.slam.loop.vocabulary import VocabularyError
    from usm_autonomy.slam.runner import RunnerError
    from usm_autonomy.slam.trajectory_io import TrajectoryFormatError, write_tum

    dark = None
    if args.dark:
        try:
            a, b = (float(x) for x in args.dark.split(","))
        except ValueError:
            return _err("loop run", f"--dark wants T0,T1 in seconds, got {args.dark!r}")
        dark = (a, b)
    try:
        voc = _vocab(args.vocab)
        seq = open_sequence(Path(args.data))
        run = run_with_loop(
            seq, voc, args.mode, max_frames=args.max_frames, dark=dark, loop=not args.no_loop
        )
    except (VocabularyError, RunnerError) as exc:
        return _err("loop run", str(exc))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_tum(out / "odometry.txt", run.odometry)
    if len(run.online):
        write_tum(out / "online.txt", run.online)
    if len(run.final):
        write_tum(out / "final.txt", run.final)
    with open(out / "events.csv", "w", encoding="utf-8") as f:
        f.write("t_ns,kind,kf_id,match_id,n_inliers,correction_m,duration_s,map_id\n")
        for e in run.closer.events:
            f.write(
                f"{e.t_ns},{e.kind},{e.kf_id},{e.match_id},{e.n_inliers},"
                f"{e.correction_m:.4f},{e.duration_s:.4f},{e.map_id}\n"
            )
    for e in run.closer.events:
        print(
            f"{e.kind}: keyframe {e.kf_id} -> {e.match_id}, {e.n_inliers} inliers, "
            f"moved {e.correction_m:.3f} m in {e.duration_s * 1e3:.0f} ms (map {e.map_id})"
        )
    print(
        f"frames {run.n_frames}, lost {run.n_lost}, keyframes {run.n_keyframes}, maps "
        f"{run.closer.n_maps}, per-frame {run.frame_ms.mean():.1f} ms mean"
    )
    if args.map:
        save_map(args.map, run.closer)
        print(f"map: {args.map}")
    if args.gt:
        try:
            print(f"ATE odometry {_ate(run.odometry, args.gt):.4f} m")
            if len(run.final) >= 3:
                print(f"ATE loop-closed {_ate(run.final, args.gt):.4f} m")
        except (EvaluationError, TrajectoryFormatError) as exc:
            return _err("loop run", str(exc))
    return 0


def localise_handler(args: argparse.Namespace) -> int:
    """Localisation-only mode on a saved map."""
    from usm_autonomy.slam.evaluation import EvaluationError
    from usm_autonomy.slam.loop.map_io import MapFormatError, load_map
    from usm_autonomy.slam.loop.pipeline import open_sequence, run_localisation
    from usm_autonomy.slam.loop.vocabulary import VocabularyError
    from usm_autonomy.slam.runner import RunnerError
    from usm_autonomy.slam.trajectory_io import TrajectoryFormatError, write_tum

    try:
        voc = _vocab(args.vocab)
        seq = open_sequence(Path(args.data))
        slam_map = load_map(args.map, seq.cam, voc)
        run = run_localisation(seq, slam_map, args.mode, max_frames=args.max_frames)
    except (VocabularyError, RunnerError, MapFormatError) as exc:
        return _err("loop localise", str(exc))
    if len(run.trajectory) == 0:
        return _err("loop localise", "never localised in the map")
    write_tum(args.out, run.trajectory)
    print(
        f"frames {run.n_frames}, localised {len(run.trajectory)}, anchors {run.n_anchors} "
        f"(failed {run.n_failed}); tracking {run.track_ms.mean():.1f} ms/frame, anchoring "
        f"{run.anchor_ms.mean() if run.anchor_ms.size else 0.0:.1f} ms/keyframe"
    )
    if args.gt:
        try:
            print(f"ATE localisation {_ate(run.trajectory, args.gt):.4f} m")
        except (EvaluationError, TrajectoryFormatError) as exc:
            return _err("loop localise", str(exc))
    return 0
