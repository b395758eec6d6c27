"""Ground truth from rendered frames: 2D boxes of pipe segments, junctions and dock entrances.

Boxes follow the labelling scheme of figure 10.8b: every straight pipe segment gets its own box,
each bend/junction a box around the joint, and the docking-station entrance a box of its
opening. They are computed geometrically and tested for visibility against the rendered depth:

- pipe segment: points sampled densely on the segment's cylinder surfaces are projected into
  the image (with distortion); a point counts if the rendered depth at its pixel matches its own
  depth and the pixel shows that segment (it is the visible surface, not buried, covered or
  behind something); the box bounds the visible points;
- junction/bend: the box bounds the visible pipe surface within a radius of the vertex
  (max(3 r, r + flange + 0.15 m)), found by back-projecting the depth buffer;
- dock entrance: points sampled on the entrance quad that are not occluded (rendered depth
  behind the quad) bound the box.

An object gets a box only if it covers at least ``min_px`` pixels of the label buffer.
:func:`mask_boxes` gives the bounding boxes of the label buffer itself, for consistency checks.
"""

from __future__ import annotations

import numpy as np

from usm_autonomy.sim.camera_model import PinholeRadtan
from usm_autonomy.sim.world import (
    CLASS_DOCK_ENTRANCE,
    CLASS_JUNCTION,
    CLASS_PIPE,
    P_CYL,
    P_PORTAL,
    P_SPH,
    World,
)

__all__ = ["frame_boxes", "mask_boxes", "box_iou", "backproject"]


def backproject(camera: PinholeRadtan, depth: np.ndarray, T_w_c: np.ndarray) -> np.ndarray:
    """World points (H, W, 3) of a z-depth image (inf stays inf)."""
    rays = camera.ray_lut()[..., :3].astype(np.float64)
    finite = np.isfinite(depth)
    scale = np.where(finite, depth, 0.0) / rays[..., 2]
    p_w = (rays * scale[..., None]) @ T_w_c[:3, :3].T + T_w_c[:3, 3]
    p_w[~finite] = np.inf
    return p_w


def _visible(
    camera: PinholeRadtan,
    depth: np.ndarray,
    T_w_c: np.ndarray,
    pts_w: np.ndarray,
    label: np.ndarray | None = None,
    ids: list[int] | None = None,
) -> np.ndarray:
    """Pixels (M, 2) of the world points on the visible surface: the rendered depth at the
    point's pixel matches its depth and (with ``label``) the pixel shows one of ``ids``."""
    T_c_w = np.linalg.inv(T_w_c)
    p_c = pts_w @ T_c_w[:3, :3].T + T_c_w[:3, 3]
    uv, front = camera.project(p_c)
    ok = front & camera.in_image(uv)
    uv, z = uv[ok], p_c[ok, 2]
    iu = np.clip(np.rint(uv[:, 0]).astype(int), 0, camera.width - 1)
    iv = np.clip(np.rint(uv[:, 1]).astype(int), 0, camera.height - 1)
    d = depth[iv, iu]
    tol = 0.01 + 0.015 * z
    vis = np.abs(d - z) < tol
    if label is not None and ids is not None:
        vis &= np.isin(label[iv, iu], ids)
    return uv[vis]


def _cyl_samples(row: np.ndarray, n_circ: int = 32) -> np.ndarray:
    a, b, r = row[3:6], row[6:9], row[9]
    ax = b - a
    L = float(np.linalg.norm(ax))
    u = ax / L
    tmp = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(u, tmp)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    s = np.linspace(0.0, L, int(np.clip(L / 0.01, 8, 600)))
    ang = np.linspace(0, 2 * np.pi, n_circ, endpoint=False)
    S, A = np.meshgrid(s, ang)
    c, sn = np.cos(A).ravel(), np.sin(A).ravel()
    return a + S.ravel()[:, None] * u + r * (c[:, None] * e1 + sn[:, None] * e2)


def _sph_samples(row: np.ndarray, n: int = 400) -> np.ndarray:
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    th = np.pi * (1 + 5**0.5) * k
    return row[3:6] + row[9] * np.column_stack(
        [np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)]
    )


def _quad_samples(row: np.ndarray, n: int = 40) -> np.ndarray:
    c, nrm, u = row[3:6], row[6:9], row[11:14]
    v = np.cross(nrm, u)
    g = np.linspace(-1.0, 1.0, n)
    U, V = np.meshgrid(g * row[9], g * row[10])
    return c + U.ravel()[:, None] * u + V.ravel()[:, None] * v


def _bbox(uv: np.ndarray) -> np.ndarray:
    return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])


def mask_boxes(label: np.ndarray, min_px: int = 1) -> dict[int, np.ndarray]:
    """Bounding box (x_min, y_min, x_max, y_max) of every instance in a label buffer."""
    out: dict[int, np.ndarray] = {}
    ids, counts = np.unique(label, return_counts=True)
    for iid, cnt in zip(ids, counts, strict=True):
        if iid == 0 or cnt < min_px:
            continue
        v, u = np.nonzero(label == iid)
        out[int(iid)] = np.array([u.min(), v.min(), u.max(), v.max()], float)
    return out


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two pixel boxes with inclusive integer extents (+1 px convention)."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]) + 1.0)
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]) + 1.0)
    inter = ix * iy
    area = lambda x: (x[2] - x[0] + 1.0) * (x[3] - x[1] + 1.0)  # noqa: E731
    return float(inter / (area(a) + area(b) - inter))


def frame_boxes(
    world: World,
    camera: PinholeRadtan,
    T_w_c: np.ndarray,
    depth: np.ndarray,
    label: np.ndarray,
    min_px: int = 30,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Detection ground truth of one frame: boxes (N, 4), class ids (N,), instance ids (N,)."""
    ids, counts = np.unique(label, return_counts=True)
    present = {int(i): int(c) for i, c in zip(ids, counts, strict=True) if i != 0}
    cls = world.instance_class
    boxes: list[np.ndarray] = []
    classes: list[int] = []
    inst: list[int] = []
    for iid, cnt in sorted(present.items()):
        c = int(cls[iid])
        if c not in (CLASS_PIPE, CLASS_JUNCTION, CLASS_DOCK_ENTRANCE) or cnt < min_px:
            continue
        rows = world.prims[world.prims[:, 1] == iid]
        if c == CLASS_PIPE:
            samples = [
                _cyl_samples(r) if int(r[0]) == P_CYL else _sph_samples(r)
                for r in rows if int(r[0]) in (P_CYL, P_SPH)
            ]
            uv = _visible(camera, depth, T_w_c, np.vstack(samples), label, [iid])
        elif c == CLASS_JUNCTION:
            centre = rows[int(np.argmax(rows[:, 0] == P_SPH)), 3:6]
            r_j = max(3.0 * rows[:, 9].min(), rows[:, 9].max() + 0.15)
            v, u = np.nonzero(np.isin(label, _pipe_family(world, iid)))
            rays = camera.ray_lut()[v, u, :3].astype(np.float64)
            p_c = rays * (depth[v, u] / rays[:, 2])[:, None]
            p_w = p_c @ T_w_c[:3, :3].T + T_w_c[:3, 3]
            near = np.linalg.norm(p_w - centre, axis=1) < r_j
            uv = np.column_stack([u[near], v[near]]).astype(float)
        else:
            quad = rows[rows[:, 0] == P_PORTAL][0]
            pts = _quad_samples(quad)
            T_c_w = np.linalg.inv(T_w_c)
            p_c = pts @ T_c_w[:3, :3].T + T_c_w[:3, 3]
            uvq, front = camera.project(p_c)
            ok = front & camera.in_image(uvq)
            uvq, z = uvq[ok], p_c[ok, 2]
            iu = np.clip(np.rint(uvq[:, 0]).astype(int), 0, camera.width - 1)
            iv = np.clip(np.rint(uvq[:, 1]).astype(int), 0, camera.height - 1)
            uv = uvq[depth[iv, iu] >= z - (0.01 + 0.01 * z)]
        if uv.shape[0] == 0:
            continue
        boxes.append(_bbox(uv))
        classes.append(c)
        inst.append(iid)
    if not boxes:
        return np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    b = np.vstack(boxes)
    b[:, [0, 2]] = np.clip(b[:, [0, 2]], 0, camera.width - 1)
    b[:, [1, 3]] = np.clip(b[:, [1, 3]], 0, camera.height - 1)
    return b, np.asarray(classes, np.int64), np.asarray(inst, np.int64)


def _pipe_family(world: World, junction_id: int) -> list[int]:
    """Instance ids of a junction and of the pipe segments of the same pipe."""
    for pipe in world.pipes:
        if junction_id in pipe.junction_ids:
            return [junction_id, *pipe.segment_ids]
    return [junction_id]
