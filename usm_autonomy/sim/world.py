"""Procedural, seeded simulator worlds built from a scenario's ``world`` section.

A world is a seabed height field (absent in the pool) plus analytic primitives: cylinders and
spheres (pipelines, their bends and junctions, debris), oriented boxes (structures, docking
station walls, pool objects, quay walls), an inverted box (the pool) and portals (docking
entrances: invisible quads used only for labels). Everything is stored in flat NumPy arrays the
Numba renderer reads directly. Frames: NED (x north, y east, z down), depths positive down, the
water surface at z = 0.

Queries for other modules: ``seabed_depth`` (ground-truth bathymetry), ``pipe_axes`` (pipe
centre lines with covered sections), ``perception_cloud`` (the idealised 'perfect perception'
point cloud within a range, as the thesis's sonar map) and ``occupied``/``clearance``
(free-space checks for planning evaluation).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.spatial import cKDTree

from usm_autonomy.sim.scenarios import ScenarioFile
from usm_autonomy.sim.terrain import (
    HeightField,
    flat_seabed,
    generate_seabed,
    polyline_distance,
    smoothstep,
)
from usm_autonomy.sim.textures import (
    TEX_FLOOR,
    TEX_SEABED,
    TEX_SURFACE,
    TextureAtlas,
    caustic_texture,
    pool_floor_texture,
    seabed_detail,
    surface_texture,
)

__all__ = [
    "CLASS_PIPE",
    "CLASS_JUNCTION",
    "CLASS_DOCK_ENTRANCE",
    "CLASS_STRUCTURE",
    "CLASS_DOCK",
    "CLASS_CLUTTER",
    "CLASS_SEABED",
    "CLASS_NAMES",
    "DETECTION_CLASSES",
    "P_CYL",
    "P_SPH",
    "P_BOX",
    "P_PORTAL",
    "M_SEABED",
    "M_FLOOR",
    "M_SURFACE",
    "Instance",
    "PipeAxis",
    "World",
    "build_world",
]

# label classes (the detector's three of figure 10.8b first)
CLASS_PIPE = 0
CLASS_JUNCTION = 1
CLASS_DOCK_ENTRANCE = 2
CLASS_STRUCTURE = 3
CLASS_DOCK = 4
CLASS_CLUTTER = 5
CLASS_SEABED = -1
CLASS_NAMES = {
    CLASS_PIPE: "pipe",
    CLASS_JUNCTION: "junction",
    CLASS_DOCK_ENTRANCE: "dock_entrance",
    CLASS_STRUCTURE: "structure",
    CLASS_DOCK: "dock",
    CLASS_CLUTTER: "clutter",
    CLASS_SEABED: "seabed",
}
DETECTION_CLASSES = (CLASS_PIPE, CLASS_JUNCTION, CLASS_DOCK_ENTRANCE)

# primitive types and the row layout of World.prims (float64, 20 columns)
P_CYL, P_SPH, P_BOX, P_PORTAL = 0, 1, 2, 3
PRIM_COLS = 20
# material mapping kinds and the row layout of World.materials (float64, 12 columns)
M_SEABED, M_FLOOR, M_SURFACE = 0, 1, 2
MAT_COLS = 12

_FOUL_RGB = (0.22, 0.27, 0.12)
_SEABED_RGB = np.array([[0.56, 0.50, 0.38], [0.44, 0.41, 0.36], [0.34, 0.33, 0.31]])
_MUD_RGB = np.array([[0.30, 0.28, 0.21], [0.27, 0.26, 0.22], [0.25, 0.25, 0.23]])


@dataclass(frozen=True)
class Instance:
    """One labelled object; ``id`` is what the label buffer holds (0 = no object)."""

    id: int
    class_id: int
    name: str


@dataclass(frozen=True)
class PipeAxis:
    """Ground-truth centre line of one pipe."""

    name: str
    vertices_ned: np.ndarray  # (M, 3) user vertices with their axis depth
    dense_ned: np.ndarray  # (K, 3) axis including the seabed-following sub-vertices
    radius_m: float
    hidden_m: list[tuple[float, float]]  # covered sections by horizontal arc length
    segment_ids: list[int]  # instance id of every straight segment (user vertex pair)
    junction_ids: list[int]  # instance id of every interior vertex


@dataclass
class World:
    """Scene arrays for rendering and ground-truth queries."""

    kind: str
    seabed: HeightField
    hf_enabled: bool
    seabed_rgb: np.ndarray  # (3, 3) sand, gravel, rock albedo
    room: np.ndarray  # (7,) x0, x1, y0, y1, z0, z1, enabled; the pool interior
    prims: np.ndarray  # (N, PRIM_COLS)
    materials: np.ndarray  # (K, MAT_COLS)
    atlas: TextureAtlas
    instances: list[Instance]
    pipes: list[PipeAxis]
    floor_origin: tuple[float, float] = (0.0, 0.0)
    samples: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sample_class: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    # -- rendering -------------------------------------------------------------------------
    @cached_property
    def packed_textures(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.atlas.pack()

    @property
    def instance_class(self) -> np.ndarray:
        """Class id per instance id (index 0 = background)."""
        out = np.full(len(self.instances) + 1, CLASS_SEABED, np.int64)
        for inst in self.instances:
            out[inst.id] = inst.class_id
        return out

    def instance(self, iid: int) -> Instance:
        return self.instances[iid - 1]

    # -- ground-truth queries --------------------------------------------------------------
    def seabed_depth(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground-truth bottom depth (pool floor in the pool)."""
        if self.room[6] > 0:
            return np.full(np.shape(x), self.room[5], float)
        return self.seabed.depth_at(x, y)

    def pipe_axes(self) -> list[PipeAxis]:
        return list(self.pipes)

    @cached_property
    def _tree(self) -> cKDTree:
        return cKDTree(self.samples)

    def perception_cloud(
        self, p_ned: np.ndarray, range_m: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Surface samples within ``range_m`` of ``p_ned``: points (N, 3) and class ids (N,)."""
        idx = np.asarray(self._tree.query_ball_point(np.asarray(p_ned, float), r=range_m))
        idx = np.sort(idx.astype(np.int64))
        return self.samples[idx], self.sample_class[idx]

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) from each point to the nearest solid (negative inside a solid)."""
        pts = np.atleast_2d(np.asarray(points, float))
        if self.room[6] > 0:
            r = self.room
            d = np.minimum.reduce(
                [pts[:, 0] - r[0], r[1] - pts[:, 0], pts[:, 1] - r[2], r[3] - pts[:, 1],
                 r[5] - pts[:, 2]]
            )
        else:
            d = self.seabed_depth(pts[:, 0], pts[:, 1]) - pts[:, 2]
        for row in self.prims:
            t = int(row[0])
            if t == P_PORTAL:
                continue
            d = np.minimum(d, _prim_distance(row, pts))
        return d

    def occupied(self, points: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """True where a point is inside a solid or closer than ``margin_m`` to one."""
        return self.clearance(points) < margin_m


def _prim_distance(row: np.ndarray, pts: np.ndarray) -> np.ndarray:
    t = int(row[0])
    if t == P_SPH:
        return np.linalg.norm(pts - row[3:6], axis=1) - row[9]
    if t == P_CYL:
        a, b = row[3:6], row[6:9]
        ab = b - a
        s = np.clip((pts - a) @ ab / (ab @ ab), 0.0, 1.0)
        return np.linalg.norm(pts - (a + s[:, None] * ab), axis=1) - row[9]
    c, s_ = row[9], row[10]
    d = pts - row[3:6]
    local = np.column_stack([c * d[:, 0] + s_ * d[:, 1], -s_ * d[:, 0] + c * d[:, 1], d[:, 2]])
    q = np.abs(local) - row[6:9]
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return outside + inside


class _Builder:
    def __init__(self, seed: int) -> None:
        self.prims: list[np.ndarray] = []
        self.materials: list[np.ndarray] = []
        self.instances: list[Instance] = []
        self.seed = seed

    def material(
        self,
        rgb: tuple[float, float, float] | list[float] | np.ndarray,
        kind: int = M_SURFACE,
        fouling: float = 0.0,
        grime: float = 1.0,
        texel_m: float = 0.004,
        tex: int = TEX_SURFACE,
    ) -> int:
        row = np.zeros(MAT_COLS)
        row[0:3] = rgb
        row[3] = tex
        row[4] = texel_m
        row[5] = grime
        row[6] = fouling
        row[7] = kind
        row[9:12] = _FOUL_RGB
        self.materials.append(row)
        return len(self.materials) - 1

    def instance(self, class_id: int, name: str) -> int:
        iid = len(self.instances) + 1
        self.instances.append(Instance(iid, class_id, name))
        return iid

    def _row(self, kind: int, iid: int, mat: int, class_id: int) -> np.ndarray:
        row = np.zeros(PRIM_COLS)
        row[0], row[1], row[2], row[19] = kind, iid, mat, class_id
        return row

    def cylinder(self, p0: np.ndarray, p1: np.ndarray, r: float, iid: int, mat: int,
                 class_id: int, max_len: float = 0.6) -> None:
        """A cylinder, split into collinear pieces of at most ``max_len`` (tighter culling)."""
        n = max(int(np.ceil(float(np.linalg.norm(p1 - p0)) / max_len)), 1)
        for k in range(n):
            a = p0 + (p1 - p0) * (k / n)
            b = p0 + (p1 - p0) * ((k + 1) / n)
            row = self._row(P_CYL, iid, mat, class_id)
            row[3:6], row[6:9], row[9] = a, b, r
            row[15:18] = 0.5 * (a + b)
            row[18] = float(np.hypot(0.5 * float(np.linalg.norm(b - a)), r))
            self.prims.append(row)

    def sphere(self, c: np.ndarray, r: float, iid: int, mat: int, class_id: int) -> None:
        row = self._row(P_SPH, iid, mat, class_id)
        row[3:6], row[9] = c, r
        row[15:18], row[18] = c, r
        self.prims.append(row)

    def box(self, c: np.ndarray, half: np.ndarray, yaw: float, iid: int, mat: int,
            class_id: int) -> None:
        row = self._row(P_BOX, iid, mat, class_id)
        row[3:6], row[6:9] = c, half
        row[9], row[10] = np.cos(yaw), np.sin(yaw)
        row[15:18], row[18] = c, float(np.linalg.norm(half))
        self.prims.append(row)

    def portal(self, c: np.ndarray, normal: np.ndarray, u: np.ndarray, half_u: float,
               half_v: float, iid: int, class_id: int) -> None:
        row = self._row(P_PORTAL, iid, -1, class_id)
        row[3:6], row[6:9], row[11:14] = c, normal, u
        row[9], row[10] = half_u, half_v
        row[15:18], row[18] = c, float(np.hypot(half_u, half_v))
        self.prims.append(row)


def _seabed_top(hf: HeightField, cx: float, cy: float, half: np.ndarray, yaw: float) -> float:
    """Shallowest seabed depth under a footprint (a box resting on the highest point)."""
    c, s = np.cos(yaw), np.sin(yaw)
    u = np.linspace(-1, 1, 5)
    U, V = np.meshgrid(u * half[0], u * half[1])
    x = cx + c * U - s * V
    y = cy + s * U + c * V
    return float(hf.depth_at(x.ravel(), y.ravel()).min())


def _add_pipe(b: _Builder, hf: HeightField, sculpt: bool, pipe, rng: np.random.Generator
              ) -> PipeAxis:
    wp = np.asarray(pipe.waypoints_m, float)
    r = 0.5 * pipe.diameter_m
    seg_len = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    s_v = np.concatenate([[0.0], np.cumsum(seg_len)])
    total = float(s_v[-1])
    s_dense = np.linspace(0.0, total, max(int(total / 0.1), 2) + 1)
    xy_dense = np.column_stack(
        [np.interp(s_dense, s_v, wp[:, 0]), np.interp(s_dense, s_v, wp[:, 1])]
    )
    ground = hf.depth_at(xy_dense[:, 0], xy_dense[:, 1])
    win = max(int(3.0 / max(s_dense[1] - s_dense[0], 1e-3)), 1)
    ground = uniform_filter1d(ground, size=win, mode="nearest")
    bottom = ground + pipe.burial * pipe.diameter_m - pipe.free_span_m
    axis_z = bottom - r
    if sculpt:
        X, Y = np.meshgrid(*hf.node_xy())
        d, s_foot = polyline_distance(X, Y, wp)
        near = d < 1.5 * pipe.diameter_m + 1.0
        gz = np.interp(s_foot[near], s_dense, ground)
        w = smoothstep(1.5 * pipe.diameter_m + 1.0, 0.5 * pipe.diameter_m + 0.2, d[near])
        dep = hf.depth.astype(np.float64)
        dep[near] = (1.0 - w) * dep[near] + w * gz
        for s0, s1 in pipe.hidden_m:
            top = np.interp(s_foot[near], s_dense, axis_z) - r - 0.08
            along = smoothstep(s0 - 0.8, s0, s_foot[near]) * smoothstep(s1 + 0.8, s1, s_foot[near])
            width = pipe.diameter_m + 0.7
            heap = top + (d[near] / width) ** 2 * 0.6
            heap_w = along * smoothstep(width * 1.4, width * 0.3, d[near])
            new = np.minimum(dep[near], heap)
            dep[near] = (1.0 - heap_w) * dep[near] + heap_w * new
            mat = hf.material[near]
            mat[:, 0] = np.maximum(mat[:, 0], heap_w)
            mat[:, 1:3] *= (1.0 - heap_w)[:, None]
            hf.material[near] = mat
        hf.depth = dep.astype(np.float32)
    mat_id = b.material(pipe.color, fouling=pipe.biofouling, grime=1.0, texel_m=0.003)
    seg_ids: list[int] = []
    junction_ids: list[int] = []
    dense: list[np.ndarray] = []
    verts = np.column_stack([wp, np.interp(s_v, s_dense, axis_z)])
    for k in range(len(wp) - 1):
        iid = b.instance(CLASS_PIPE, f"{pipe.name}/segment{k}")
        seg_ids.append(iid)
        n_sub = max(int(np.ceil(seg_len[k] / 2.0)), 1)
        ss = np.linspace(s_v[k], s_v[k + 1], n_sub + 1)
        pts = np.column_stack([
            np.interp(ss, s_v, wp[:, 0]), np.interp(ss, s_v, wp[:, 1]),
            np.interp(ss, s_dense, axis_z),
        ])
        for j in range(n_sub):
            b.cylinder(pts[j], pts[j + 1], r, iid, mat_id, CLASS_PIPE)
            if 0 < j:
                b.sphere(pts[j], r, iid, mat_id, CLASS_PIPE)
        dense.append(pts if k == 0 else pts[1:])
    b.sphere(verts[0], r, seg_ids[0], mat_id, CLASS_PIPE)
    b.sphere(verts[-1], r, seg_ids[-1], mat_id, CLASS_PIPE)
    for k in range(1, len(wp) - 1):
        jid = b.instance(CLASS_JUNCTION, f"{pipe.name}/junction{k}")
        junction_ids.append(jid)
        if pipe.junction_m > 0:
            jm = b.material((0.55, 0.55, 0.5), fouling=pipe.biofouling, texel_m=0.003)
            d_in = verts[k, :2] - verts[k - 1, :2]
            d_out = verts[k + 1, :2] - verts[k, :2]
            for dvec in (-d_in, d_out):
                u = np.append(dvec / np.linalg.norm(dvec), 0.0)
                c0 = verts[k] + u * (r + 0.02)
                b.cylinder(c0, c0 + u * 0.12, r + pipe.junction_m, jid, jm, CLASS_JUNCTION)
            b.sphere(verts[k], r + 0.5 * pipe.junction_m, jid, jm, CLASS_JUNCTION)
        else:
            b.sphere(verts[k], r, jid, mat_id, CLASS_JUNCTION)
    return PipeAxis(
        name=pipe.name,
        vertices_ned=verts,
        dense_ned=np.vstack(dense),
        radius_m=r,
        hidden_m=[(float(a), float(c)) for a, c in pipe.hidden_m],
        segment_ids=seg_ids,
        junction_ids=junction_ids,
    )


def _add_structure(b: _Builder, hf: HeightField, st) -> None:
    yaw = np.radians(st.yaw_deg)
    half = 0.5 * np.asarray(st.size_m, float)
    top = _seabed_top(hf, st.position_m[0], st.position_m[1], half, yaw)
    c = np.array([st.position_m[0], st.position_m[1], top + 0.15 - half[2]])
    iid = b.instance(CLASS_STRUCTURE, st.name)
    m = b.material(st.color, fouling=st.biofouling, texel_m=0.005)
    b.box(c, half, yaw, iid, m, CLASS_STRUCTURE)
    # a frame on top breaks the silhouette (lifting points)
    for sx in (-1, 1):
        post = c + np.array([sx * 0.7 * half[0] * np.cos(yaw), sx * 0.7 * half[0] * np.sin(yaw),
                             -half[2] - 0.3])
        b.box(post, np.array([0.08, 0.08, 0.3]), yaw, iid, m, CLASS_STRUCTURE)


def _add_dock(b: _Builder, hf: HeightField, dk) -> None:
    yaw = np.radians(dk.yaw_deg)
    L, W, H = dk.size_m
    t = dk.wall_m
    half = np.array([L, W, H]) * 0.5
    top = _seabed_top(hf, dk.position_m[0], dk.position_m[1], half, yaw)
    c = np.array([dk.position_m[0], dk.position_m[1], top + 0.1 - half[2]])
    fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    lat = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    down = np.array([0.0, 0.0, 1.0])
    iid = b.instance(CLASS_DOCK, dk.name)
    m = b.material(dk.color, fouling=0.1, texel_m=0.005)
    inner = b.material((0.15, 0.17, 0.2), fouling=0.05, texel_m=0.005)
    b.box(c - down * (half[2] - t / 2), np.array([half[0], half[1], t / 2]), yaw, iid, m,
          CLASS_DOCK)  # roof
    b.box(c + down * (half[2] - t / 2), np.array([half[0], half[1], t / 2]), yaw, iid, inner,
          CLASS_DOCK)  # floor
    for s in (-1, 1):
        b.box(c + s * lat * (half[1] - t / 2), np.array([half[0], t / 2, half[2]]), yaw, iid, m,
              CLASS_DOCK)
    b.box(c - fwd * (half[0] - t / 2), np.array([t / 2, half[1], half[2]]), yaw, iid, inner,
          CLASS_DOCK)
    eid = b.instance(CLASS_DOCK_ENTRANCE, f"{dk.name}/entrance")
    b.portal(c + fwd * half[0], fwd, lat, half[1] - t, half[2] - t, eid, CLASS_DOCK_ENTRANCE)


def _surface_samples(row: np.ndarray, res: float) -> np.ndarray:
    t = int(row[0])
    if t == P_CYL:
        a, bb, r = row[3:6], row[6:9], row[9]
        ax = bb - a
        L = float(np.linalg.norm(ax))
        u = ax / L
        tmp = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = np.cross(u, tmp)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u, e1)
        s = np.linspace(0.0, L, max(int(L / res), 1) + 1)
        n_c = max(int(2 * np.pi * r / res), 6)
        ang = np.linspace(0, 2 * np.pi, n_c, endpoint=False)
        S, A = np.meshgrid(s, ang)
        pts = (a + S.ravel()[:, None] * u + r * (np.cos(A).ravel()[:, None] * e1
               + np.sin(A).ravel()[:, None] * e2))
        return pts
    if t == P_SPH:
        r = row[9]
        n = max(int(4 * np.pi * r * r / res**2), 8)
        k = np.arange(n) + 0.5
        phi = np.arccos(1 - 2 * k / n)
        th = np.pi * (1 + 5**0.5) * k
        return row[3:6] + r * np.column_stack(
            [np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)]
        )
    if t == P_BOX:
        half = row[6:9]
        out = []
        for axis in range(3):
            o = [i for i in range(3) if i != axis]
            g0 = np.linspace(-half[o[0]], half[o[0]], max(int(2 * half[o[0]] / res), 1) + 1)
            g1 = np.linspace(-half[o[1]], half[o[1]], max(int(2 * half[o[1]] / res), 1) + 1)
            G0, G1 = np.meshgrid(g0, g1)
            for sgn in (-1, 1):
                p = np.zeros((G0.size, 3))
                p[:, axis] = sgn * half[axis]
                p[:, o[0]] = G0.ravel()
                p[:, o[1]] = G1.ravel()
                out.append(p)
        loc = np.vstack(out)
        c, s = row[9], row[10]
        return row[3:6] + np.column_stack(
            [c * loc[:, 0] - s * loc[:, 1], s * loc[:, 0] + c * loc[:, 1], loc[:, 2]]
        )
    return np.zeros((0, 3))


def _sample_world(w: World, res: float) -> None:
    pts: list[np.ndarray] = []
    cls: list[np.ndarray] = []
    if w.hf_enabled:
        hf = w.seabed
        step = max(int(round(res / hf.cell)), 1)
        xs, ys = hf.node_xy()
        X, Y = np.meshgrid(xs[::step], ys[::step])
        Z = hf.depth[::step, ::step]
        pts.append(np.column_stack([X.ravel(), Y.ravel(), Z.ravel()]))
        cls.append(np.full(X.size, CLASS_SEABED))
    if w.room[6] > 0:
        x0, x1, y0, y1, _, z1 = w.room[:6]
        gx = np.arange(x0, x1 + 1e-9, res)
        gy = np.arange(y0, y1 + 1e-9, res)
        gz = np.arange(0.0, z1 + 1e-9, res)
        X, Y = np.meshgrid(gx, gy)
        pts.append(np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z1)]))
        for xw in (x0, x1):
            Yw, Zw = np.meshgrid(gy, gz)
            pts.append(np.column_stack([np.full(Yw.size, xw), Yw.ravel(), Zw.ravel()]))
        for yw in (y0, y1):
            Xw, Zw = np.meshgrid(gx, gz)
            pts.append(np.column_stack([Xw.ravel(), np.full(Xw.size, yw), Zw.ravel()]))
        cls.append(np.full(sum(p.shape[0] for p in pts[-5:]), CLASS_SEABED))
    for row in w.prims:
        p = _surface_samples(row, res)
        if p.size == 0:
            continue
        if w.hf_enabled:
            keep = p[:, 2] <= w.seabed.depth_at(p[:, 0], p[:, 1]) + 0.02
            p = p[keep]
        pts.append(p)
        cls.append(np.full(p.shape[0], int(row[19])))
    w.samples = np.vstack(pts) if pts else np.zeros((0, 3))
    w.sample_class = np.concatenate(cls).astype(np.int64) if cls else np.zeros(0, np.int64)


def build_world(scn: ScenarioFile) -> World:
    """Build the scene of a scenario (deterministic for a given ``seed``)."""
    ws = scn.world
    rng = np.random.default_rng([scn.seed, 1])
    b = _Builder(scn.seed)
    atlas = TextureAtlas()
    atlas.add(seabed_detail(scn.seed), wrap=True, texel_m=0.004)
    atlas.add(surface_texture(scn.seed), wrap=True, texel_m=0.004)
    atlas.add(caustic_texture(scn.seed), wrap=True, texel_m=1.0 / 256)
    b.material((1.0, 1.0, 1.0), kind=M_SEABED, tex=TEX_SEABED)  # material 0 = seabed
    room = np.zeros(7)
    seabed_rgb = _SEABED_RGB
    floor_origin = (0.0, 0.0)
    if ws.kind == "pool":
        ps = ws.pool
        lx, ly, depth = ps.size_m
        room[:] = (0.0, lx, 0.0, ly, 0.0, depth, 1.0)
        hf = flat_seabed([0.0, lx], [0.0, ly], depth, cell=0.5)
        hf_enabled = False
        prng = np.random.default_rng([ps.layout_seed, 2])
        floor = pool_floor_texture(
            ps.layout_seed, (lx, ly), 0.0025, tuple(ps.floor_color), ps.tile_m, ps.grout_contrast,
            ps.stain_contrast, tuple(ps.aprilgrid_origin_m), tuple(ps.aprilgrid_tags),
            ps.aprilgrid_tag_m, ps.aprilgrid_spacing,
        )
        tex = atlas.add(floor, wrap=False, texel_m=0.0025)
        assert tex == TEX_FLOOR
        b.material((1.0, 1.0, 1.0), kind=M_FLOOR, tex=TEX_FLOOR, texel_m=0.0025)  # material 1
        wall = np.asarray(ps.floor_color) * 0.95
        b.material(wall, grime=0.6, texel_m=0.004)  # material 2: walls
        b.material((0.75, 0.85, 0.95), grime=0.0)  # material 3: water surface from below
        grid_w = ps.aprilgrid_tags[0] * ps.aprilgrid_tag_m * (1 + ps.aprilgrid_spacing)
        grid_h = ps.aprilgrid_tags[1] * ps.aprilgrid_tag_m * (1 + ps.aprilgrid_spacing)
        gx0, gy0 = ps.aprilgrid_origin_m
        dark = b.material((0.05, 0.05, 0.06), grime=1.6, texel_m=0.002)
        rust = b.material((0.16, 0.09, 0.05), grime=1.6, texel_m=0.002)
        placed = 0
        while placed < ps.objects:
            sz = prng.uniform(*ps.object_size_m)
            x = prng.uniform(0.2, lx - 0.2)
            y = prng.uniform(0.2, ly - 0.2)
            if gx0 - 0.1 < x < gx0 + grid_w + 0.1 and gy0 - 0.1 < y < gy0 + grid_h + 0.1:
                continue
            kind = prng.random()
            if kind < 0.5:  # plate
                half = np.array([sz / 2, prng.uniform(0.3, 1.0) * sz / 2, 0.004])
            elif kind < 0.8:  # bar
                half = np.array([sz / 2, 0.012, 0.012])
            else:  # block
                half = np.array([sz / 3, sz / 3, sz / 4])
            iid = b.instance(CLASS_CLUTTER, f"object{placed}")
            b.box(np.array([x, y, depth - half[2]]), half, prng.uniform(0, np.pi), iid,
                  dark if prng.random() < 0.7 else rust, CLASS_CLUTTER)
            placed += 1
    else:
        hf_enabled = True
        hf = generate_seabed(ws.seabed, ws.extent_x_m, ws.extent_y_m, rng)
        if ws.kind == "harbour":
            seabed_rgb = _MUD_RGB
            _add_harbour(b, hf, scn, rng)
    sculpt = hf_enabled
    pipes = [_add_pipe(b, hf, sculpt, p, rng) for p in ws.pipes]
    for st in ws.structures:
        _add_structure(b, hf, st)
    for dk in ws.docks:
        _add_dock(b, hf, dk)
    hf.update_slope()
    w = World(
        kind=ws.kind,
        seabed=hf,
        hf_enabled=hf_enabled,
        seabed_rgb=np.asarray(seabed_rgb, float),
        room=room,
        prims=np.vstack(b.prims) if b.prims else np.zeros((0, PRIM_COLS)),
        materials=np.vstack(b.materials),
        atlas=atlas,
        instances=b.instances,
        pipes=pipes,
        floor_origin=floor_origin,
    )
    _sample_world(w, scn.truth.cloud_resolution_m)
    return w


def _add_harbour(b: _Builder, hf: HeightField, scn: ScenarioFile, rng: np.random.Generator
                 ) -> None:
    """Quay walls, pillars and debris of the dark dock."""
    hs = scn.world.harbour
    x0, x1 = scn.world.extent_x_m
    depth = scn.world.seabed.depth_m
    concrete = b.material((0.42, 0.43, 0.40), fouling=0.45, grime=2.0, texel_m=0.006)
    steel = b.material((0.20, 0.14, 0.10), fouling=0.3, grime=2.0, texel_m=0.004)
    rubber = b.material((0.05, 0.05, 0.05), fouling=0.2, grime=1.2, texel_m=0.004)
    wall_id = b.instance(CLASS_STRUCTURE, "quay")
    z_mid = 0.5 * (depth + 1.0) - 1.0
    half_h = 0.5 * (depth + 2.0)
    length = x1 - x0
    for s in (-1, 1):
        c = np.array([0.5 * (x0 + x1), s * (0.5 * hs.width_m + 0.5), z_mid])
        b.box(c, np.array([0.5 * length, 0.5, half_h]), 0.0, wall_id, concrete, CLASS_STRUCTURE)
    b.box(np.array([x1 + 0.5, 0.0, z_mid]), np.array([0.5, 0.5 * hs.width_m + 1.0, half_h]), 0.0,
          wall_id, concrete, CLASS_STRUCTURE)
    for k in range(hs.pillars):
        s = -1 if k % 2 == 0 else 1
        x = x0 + (k // 2 + 0.5) * length / max((hs.pillars + 1) // 2, 1)
        c = np.array([x, s * (0.5 * hs.width_m - 0.3), z_mid])
        b.box(c, np.array([0.3, 0.3, half_h]), 0.0, wall_id, concrete, CLASS_STRUCTURE)
    for k in range(hs.clutter):
        x = rng.uniform(x0 + 0.5, x1 - 0.5)
        y = rng.uniform(-0.5 * hs.width_m + 0.3, 0.5 * hs.width_m - 0.3)
        sz = rng.uniform(*hs.clutter_size_m)
        ground = float(hf.depth_at(np.array([x]), np.array([y]))[0])
        iid = b.instance(CLASS_CLUTTER, f"debris{k}")
        u = rng.random()
        if u < 0.4:
            half = np.array([sz / 2, sz / 2 * rng.uniform(0.4, 1.0), sz / 4 * rng.uniform(0.5, 1)])
            b.box(np.array([x, y, ground - half[2] + 0.05]), half, rng.uniform(0, np.pi), iid,
                  concrete, CLASS_CLUTTER)
        elif u < 0.7:
            ang = rng.uniform(0, np.pi)
            d = np.array([np.cos(ang), np.sin(ang), 0.0]) * sz
            r = rng.uniform(0.03, 0.12)
            p = np.array([x, y, ground - r + 0.02])
            b.cylinder(p - d, p + d, r, iid, steel, CLASS_CLUTTER)
        else:
            r = 0.25 + 0.2 * rng.random()
            p = np.array([x, y, ground - 0.12])
            b.cylinder(p, p + np.array([0.0, 0.0, 0.1]), r, iid, rubber, CLASS_CLUTTER)
