"""Labelled detector data from the simulator: randomised scenes, cameras aimed at objects.

A recorded ``sim export`` follows one trajectory through one scene, so most of its frames show
the same few objects (or none). This generator instead builds many randomised variants of the
shipped scenarios and renders the left camera at sampled poses:

* scenes (:func:`random_scenario`): ``pipe_field`` with a random pipe polyline (3-5 vertices,
  diameter, burial, biofouling, coating colour, sand-covered sections, flanges), random dock
  and structure placement, seabed relief/boulders/patches, water preset, turbidity, green
  shift, marine snow, daylight and lamps; ``terrain_field``-like bare seabed, ``dora_dock``
  harbour and ``pool_map1`` pool variants are negatives (no labelled object);
* cameras (:func:`sample_camera`): aimed at a pipe point, a junction, the dock entrance (from
  in front of it) or bare seabed, 0.5-8 m away, 0.3-3.5 m above the bottom, with random
  aiming offset and roll; poses inside solids are rejected;
* labels: the simulator's geometric boxes (:func:`usm_autonomy.sim.truth.frame_boxes`, kept as
  ``truth/yolo_raw``) and the boxes after the visibility rule of
  :mod:`.visibility` (``truth/yolo``, the training and evaluation labels).

Output: one EuRoC-like folder per scene, ``OUT/<scene>/mav0/cam0/data/<k>.png`` (BGR PNG),
``mav0/truth/yolo/<k>.txt`` and ``yolo_raw/<k>.txt`` (``class cx cy w h`` normalised, the
simulator's convention) and ``OUT/<scene>/scene.json`` (the scene parameters and per-frame
tags for the hard subsets: green shift, distant, fouled, buried).
Command line: ``python -m usm_autonomy.perception.training.simgen --out DIR --scenes 40
--frames 60 --seed 1000 --waters I,II,1C,3C,5C,harbour``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from usm_autonomy.perception.training.visibility import VisibilityRule, visible_boxes
from usm_autonomy.sim.engine import SimEngine
from usm_autonomy.sim.scenarios import ScenarioFile, load_scenario
from usm_autonomy.sim.truth import frame_boxes
from usm_autonomy.sim.world import CLASS_DOCK_ENTRANCE, CLASS_JUNCTION, CLASS_PIPE, P_PORTAL

__all__ = ["random_scenario", "look_at", "sample_camera", "survey_poses", "generate_scene",
           "main"]

_COLOURS = ([0.85, 0.55, 0.1], [0.9, 0.8, 0.15], [0.25, 0.25, 0.25], [0.6, 0.6, 0.6],
            [0.7, 0.15, 0.1], [0.08, 0.08, 0.08], [0.9, 0.9, 0.85])


def _pipe(rng: np.random.Generator, name: str, x0: float, y0: float) -> dict[str, Any]:
    n = int(rng.integers(3, 6))
    pts = [[x0, y0]]
    heading = rng.uniform(-np.pi, np.pi)
    for _ in range(n - 1):
        heading += rng.uniform(-0.9, 0.9)
        step = rng.uniform(4.0, 9.0)
        pts.append([pts[-1][0] + step * np.cos(heading), pts[-1][1] + step * np.sin(heading)])
    length = sum(float(np.hypot(b[0] - a[0], b[1] - a[1])) for a, b in zip(pts, pts[1:],
                                                                          strict=False))
    hidden = []
    if rng.random() < 0.4:
        s0 = rng.uniform(0.2, 0.7) * length
        hidden.append([s0, min(s0 + rng.uniform(1.0, 4.0), length)])
    col = np.clip(np.asarray(_COLOURS[int(rng.integers(len(_COLOURS)))])
                  + rng.normal(0, 0.05, 3), 0.0, 1.0)
    return {"name": name, "waypoints_m": pts, "diameter_m": float(rng.uniform(0.15, 0.8)),
            "burial": float(rng.uniform(0.0, 0.6)), "biofouling": float(rng.uniform(0.0, 0.9)),
            "color": col.tolist(), "hidden_m": hidden,
            "junction_m": float(rng.choice([0.0, rng.uniform(0.03, 0.15)]))}


def random_scenario(seed: int, kind: str, waters: list[str]) -> tuple[ScenarioFile, Path]:
    """A randomised scene: ``kind`` in pipes, seabed (no objects), harbour, pool."""
    rng = np.random.default_rng([seed, 77])
    base = {"pipes": "pipe_field", "seabed": "pipe_field", "harbour": "dora_dock",
            "pool": "pool_map1"}[kind]
    scn, path = load_scenario(base)
    d = scn.model_dump()
    d["seed"] = int(seed)
    d["name"] = f"{kind}_{seed}"
    w = d["water"]
    if kind in ("pipes", "seabed"):
        w["preset"] = str(rng.choice(waters))
        w["turbidity"] = float(np.exp(rng.uniform(np.log(0.5), np.log(2.0))))
        w["green_shift"] = float(rng.uniform(0.3, 1.0)) if rng.random() < 0.3 else 0.0
        w["marine_snow_per_m3"] = float(rng.uniform(0.0, 25.0))
        w["surface_irradiance"] = float(rng.uniform(0.1, 1.5))
        d["lights"]["on"] = bool(rng.random() < 0.75)
        d["lights"]["power"] = float(rng.uniform(1.0, 5.0))
        sb = d["world"]["seabed"]
        sb["depth_m"] = float(rng.uniform(8.0, 30.0))
        sb["relief_m"] = float(rng.uniform(0.1, 1.0))
        sb["boulders"] = int(rng.integers(0, 150))
        sb["outcrops"] = int(rng.integers(0, 8))
        sb["gravel_fraction"] = float(rng.uniform(0.0, 0.5))
        sb["rock_fraction"] = float(rng.uniform(0.0, 0.3))
        d["usm"]["start_m"] = [4.5, 0.0, sb["depth_m"] - 1.4]
        ex, ey = d["world"]["extent_x_m"], d["world"]["extent_y_m"]
        cx, cy = 0.5 * (ex[0] + ex[1]), 0.5 * (ey[0] + ey[1])
        if kind == "pipes":
            pipes = [_pipe(rng, "pipeline", cx + rng.uniform(-12, 0), cy + rng.uniform(-6, 6))]
            if rng.random() < 0.3:
                pipes.append(_pipe(rng, "pipeline2", cx + rng.uniform(0, 12),
                                   cy + rng.uniform(-6, 6)))
            for p in pipes:  # keep the vertices inside the seabed
                p["waypoints_m"] = [[float(np.clip(x, ex[0] + 2, ex[1] - 2)),
                                     float(np.clip(y, ey[0] + 2, ey[1] - 2))]
                                    for x, y in p["waypoints_m"]]
                p["waypoints_m"] = [q for k, q in enumerate(p["waypoints_m"])
                                    if k == 0 or q != p["waypoints_m"][k - 1]]
                if len(p["waypoints_m"]) < 2:
                    p["waypoints_m"].append([p["waypoints_m"][0][0] + 3.0,
                                             p["waypoints_m"][0][1]])
                p["hidden_m"] = []  # recomputed lengths may be shorter after clipping
            d["world"]["pipes"] = pipes
            d["world"]["docks"][0]["position_m"] = [float(rng.uniform(ex[0] + 4, ex[1] - 4)),
                                                    float(rng.uniform(ey[0] + 4, ey[1] - 4))]
            d["world"]["docks"][0]["yaw_deg"] = float(rng.uniform(-180, 180))
            for st in d["world"]["structures"]:
                st["position_m"] = [float(rng.uniform(ex[0] + 3, ex[1] - 3)),
                                    float(rng.uniform(ey[0] + 3, ey[1] - 3))]
        else:
            d["world"]["pipes"], d["world"]["docks"] = [], []
    elif kind == "pool":
        d["world"]["pool"]["layout_seed"] = int(seed)
    return ScenarioFile.model_validate(d), path


def look_at(p_cam: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """T_w_c of an optical camera (x right, y down, z forward) at ``p_cam`` facing ``target``."""
    z = target - p_cam
    z = z / np.linalg.norm(z)
    x = np.cross(np.array([0.0, 0.0, 1.0]), z)  # NED: world down is +z
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, p_cam
    return T


def _targets(eng: SimEngine) -> dict[str, np.ndarray]:
    w = eng.world
    cls = w.instance_class
    out: dict[str, np.ndarray] = {}
    pipe_pts = [p.dense_ned for p in w.pipes]
    if pipe_pts:
        out["pipe"] = np.vstack(pipe_pts)
    junc = [r[3:6] for r in w.prims if cls[int(r[1])] == CLASS_JUNCTION]
    if junc:
        out["junction"] = np.vstack(junc)
    portals = [r for r in w.prims if int(r[0]) == P_PORTAL
               and cls[int(r[1])] == CLASS_DOCK_ENTRANCE]
    if portals:
        out["dock"] = np.vstack(portals)
    return out


def sample_camera(eng: SimEngine, rng: np.random.Generator,
                  targets: dict[str, np.ndarray]) -> np.ndarray | None:
    """A camera pose aimed at a random object (or bare bottom); None if it hits a solid."""
    w = eng.world
    kinds = [k for k in ("pipe", "junction", "dock") if k in targets]
    probs = {"pipe": 0.55, "junction": 0.2, "dock": 0.15}
    p = np.array([probs[k] for k in kinds] + [0.1 if kinds else 1.0])
    pick = rng.choice(len(p), p=p / p.sum())
    dist = float(np.exp(rng.uniform(np.log(0.6), np.log(8.0))))
    if pick < len(kinds) and kinds[pick] == "dock":
        row = targets["dock"][int(rng.integers(len(targets["dock"])))]
        tgt, nrm = row[3:6].copy(), row[6:9].copy()
        nrm[2] = 0.0
        nrm /= max(np.linalg.norm(nrm), 1e-9)
        side = np.cross(nrm, [0.0, 0.0, 1.0])
        sign = 1.0 if rng.random() < 0.5 else -1.0
        off = sign * nrm * dist + side * rng.normal(0.0, 0.3 * dist)
    else:
        if pick < len(kinds):
            pts = targets[kinds[pick]]
            tgt = pts[int(rng.integers(len(pts)))].copy()
        else:
            if w.room[6] > 0:
                tgt = np.array([rng.uniform(w.room[0], w.room[1]),
                                rng.uniform(w.room[2], w.room[3]), 0.0])
            else:
                x0, x1, y0, y1 = w.seabed.extent
                tgt = np.array([rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2), 0.0])
            tgt[2] = float(w.seabed_depth(tgt[:1], tgt[1:2])[0])
        a = rng.uniform(-np.pi, np.pi)
        off = dist * np.array([np.cos(a), np.sin(a), 0.0])
    pos = tgt + off
    bottom = float(w.seabed_depth(pos[:1], pos[1:2])[0])
    top = 0.3 if w.room[6] > 0 else 1.0
    pos[2] = bottom - rng.uniform(0.3, 3.5)
    pos[2] = max(pos[2], top)
    if w.room[6] > 0 and not (w.room[0] < pos[0] < w.room[1] and w.room[2] < pos[1] < w.room[3]):
        return None
    if bool(w.occupied(pos[None], 0.15)[0]):
        return None
    aim = tgt + rng.normal(0.0, 0.12 * dist + 0.1, 3)
    return look_at(pos, aim, float(rng.normal(0.0, np.radians(8.0))))


def _yolo(boxes: np.ndarray, cls: np.ndarray, hw: tuple[int, int]) -> str:
    h, w = hw
    rows = []
    for b, c in zip(boxes, cls, strict=True):
        cx, cy = 0.5 * (b[0] + b[2]) / w, 0.5 * (b[1] + b[3]) / h
        bw, bh = (b[2] - b[0] + 1) / w, (b[3] - b[1] + 1) / h
        rows.append(f"{int(c)} {cx:.6f} {cy:.6f} {bw:.6f} {bh:.6f}\n")
    return "".join(rows)


def survey_poses(eng: SimEngine, n_frames: int, step_m: float = 0.08,
                 altitude_m: float = 1.6, lead_m: float = 2.0) -> list[np.ndarray]:
    """Camera poses of a survey along the first pipe: ``step_m`` per frame, ``altitude_m``
    above the axis, looking at the axis point ``lead_m`` ahead (a temporal sequence)."""
    axis = eng.world.pipes[0].dense_ned
    seg = np.linalg.norm(np.diff(axis[:, :2], axis=0), axis=1)
    s_acc = np.concatenate([[0.0], np.cumsum(seg)])

    def at(s: float) -> np.ndarray:
        s = float(np.clip(s, 0.0, s_acc[-1]))
        return np.array([np.interp(s, s_acc, axis[:, k]) for k in range(3)])

    poses = []
    for k in range(n_frames):
        s = 0.5 + k * step_m
        p = at(s) - np.array([0.0, 0.0, altitude_m])
        poses.append(look_at(p, at(s + lead_m)))
    return poses


def generate_scene(scn: ScenarioFile, path: Path, out: Path, n_frames: int, seed: int,
                   rule: VisibilityRule | None = None, survey: bool = False) -> dict[str, Any]:
    """Render ``n_frames`` labelled left images of one scene into ``out/<scene name>``.

    ``survey``: the poses of :func:`survey_poses` (a sequence) instead of random ones; the
    folder is then ``out/<scene name>_survey``.
    """
    eng = SimEngine(scn, path, render=True)
    rng = np.random.default_rng([seed, 78])
    root = out / (scn.name + ("_survey" if survey else ""))
    fixed = survey_poses(eng, n_frames) if survey else None
    mav = root / "mav0"
    for sub in ("cam0/data", "truth/yolo", "truth/yolo_raw"):
        (mav / sub).mkdir(parents=True, exist_ok=True)
    targets = _targets(eng)
    cls = eng.world.instance_class
    fam = [i.id for i in eng.world.instances if i.class_id in (CLASS_PIPE, CLASS_JUNCTION)]
    objs = [i.id for i in eng.world.instances
            if i.class_id in (CLASS_PIPE, CLASS_JUNCTION, CLASS_DOCK_ENTRANCE)]
    cam = eng.rig.left
    frames: list[dict[str, Any]] = []
    k = tries = 0
    while k < n_frames and tries < 20 * n_frames:
        tries += 1
        T = fixed[k] if fixed is not None else sample_camera(eng, rng, targets)
        if T is None:
            continue
        res = eng.renderers[0].render(T, float(k) * 0.5, seed=seed * 10000 + k)  # type: ignore
        img = res.image if res.image.ndim == 3 else cv2.cvtColor(res.image, cv2.COLOR_GRAY2RGB)
        bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        b, c, iid = frame_boxes(eng.world, cam, T, res.depth_m, res.label, scn.truth.min_box_px)
        vb, vc, kept = visible_boxes(bgr, res.label, b, c, iid, fam, objs, rule)
        stem = f"{k:06d}"
        cv2.imwrite(str(mav / "cam0" / "data" / f"{stem}.png"), bgr)
        hw = bgr.shape[:2]
        (mav / "truth" / "yolo" / f"{stem}.txt").write_text(_yolo(vb, vc, hw))
        (mav / "truth" / "yolo_raw" / f"{stem}.txt").write_text(_yolo(b, c, hw))
        ranges = [float(np.median(res.depth_m[res.label == i])) for i in iid[kept]]
        frames.append({"stem": stem, "n_raw": len(b), "n_visible": len(vb),
                       "classes": [int(x) for x in vc],
                       "max_range_m": max(ranges) if ranges else None,
                       "min_range_m": min(ranges) if ranges else None})
        k += 1
    meta = {"name": scn.name, "seed": scn.seed, "water": scn.water.model_dump(),
            "lights": scn.lights.model_dump(),
            "pipes": [p.model_dump() for p in scn.world.pipes],
            "instance_class": [int(x) for x in cls], "frames": frames}
    (root / "scene.json").write_text(json.dumps(meta, indent=1))
    return meta


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="generate labelled detector data from the simulator")
    ap.add_argument("--out", required=True)
    ap.add_argument("--scenes", type=int, default=10, help="scenes with pipes")
    ap.add_argument("--negatives", type=int, default=2, help="scenes of each negative kind")
    ap.add_argument("--frames", type=int, default=50, help="frames per scene")
    ap.add_argument("--seed", type=int, default=1000, help="first scene seed")
    ap.add_argument("--waters", default="I,II,1C,3C,5C,harbour", help="water presets")
    ap.add_argument("--scenario", action="append", default=[],
                    help="also render this scenario unchanged (name or .toml; repeatable)")
    ap.add_argument("--survey", action="store_true",
                    help="with --scenario: a survey sequence along its first pipe")
    args = ap.parse_args(argv)
    waters = [w for w in args.waters.split(",") if w]
    out = Path(args.out)
    for k, name in enumerate(args.scenario):
        scn, path = load_scenario(name)
        meta = generate_scene(scn, path, out, args.frames, args.seed + 900 + k,
                              survey=args.survey)
        print(f"{scn.name}: {len(meta['frames'])} frames (unchanged scenario)", flush=True)
    jobs = [("pipes", args.seed + i) for i in range(args.scenes)]
    for j, kind in enumerate(("seabed", "harbour", "pool")):
        jobs += [(kind, args.seed + 500 + 100 * j + i) for i in range(args.negatives)]
    t0 = time.monotonic()
    for kind, seed in jobs:
        scn, path = random_scenario(seed, kind, waters)
        n = args.frames if kind == "pipes" else max(args.frames // 3, 1)
        meta = generate_scene(scn, path, out, n, seed)
        n_vis = sum(f["n_visible"] for f in meta["frames"])
        n_raw = sum(f["n_raw"] for f in meta["frames"])
        print(f"{scn.name}: {len(meta['frames'])} frames, {n_raw} raw / {n_vis} visible "
              f"boxes, water {scn.water.preset}, t={time.monotonic() - t0:.0f}s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
