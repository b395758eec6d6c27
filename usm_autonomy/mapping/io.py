"""Map and point-cloud files: save/load of the occupancy map, OctoMap binary streams, clouds.

- ``save_map`` / ``load_map``: the log-odds grid, its geometry and sensor model in one ``.npz``.
- ``octomap_binary_stream``: the occupied cells as OctoMap's binary node stream (what
  ``OcTree::readBinaryData`` reads: depth-first, two bytes per inner node, two bits per child,
  ``01`` = occupied leaf, ``11`` = inner node). Keys are the grid indices offset by 2**15, so the
  tree's frame is the map frame shifted by the grid origin. ``fcl.OcTree(res, stream)`` and
  OctoMap tools (via ``write_bt``) read it.
- ``load_point_cloud``: ``.npy`` (N, 3) arrays, ``.npz`` with a ``points`` array, and ``.ply``
  vertex lists (ASCII or binary, read with Open3D).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from usm_autonomy.mapping.occupancy import GridSpec, LogOddsParams, MapError, OccupancyMap

__all__ = [
    "save_map",
    "load_map",
    "octomap_binary_stream",
    "write_bt",
    "load_point_cloud",
    "save_point_cloud",
    "TREE_DEPTH",
]

TREE_DEPTH = 16
_KEY_OFFSET = 1 << (TREE_DEPTH - 1)
_FORMAT = "usm-occupancy-1"


def save_map(occ: OccupancyMap, path: str | Path) -> Path:
    """Write the map to ``path`` (``.npz``); returns the path written."""
    p = Path(path)
    if p.suffix != ".npz":
        p = p.with_suffix(".npz")
    prm = occ.params
    np.savez_compressed(
        p,
        format=np.array(_FORMAT),
        logodds=occ.logodds,
        origin_m=np.asarray(occ.spec.origin_m, dtype=np.float64),
        resolution_m=np.float64(occ.spec.resolution_m),
        max_range_m=np.float64(occ.max_range_m),
        params=np.array(
            [prm.p_hit, prm.p_miss, prm.clamp_min, prm.clamp_max, prm.occupancy_threshold]
        ),
        version=np.int64(occ.version),
    )
    return p


def load_map(path: str | Path) -> OccupancyMap:
    """Read a map written by ``save_map``."""
    p = Path(path)
    if not p.is_file():
        raise MapError(f"{p}: map file not found")
    try:
        with np.load(p, allow_pickle=False) as z:
            if str(z["format"]) != _FORMAT:
                raise MapError(f"{p}: not an occupancy map file (format {z['format']})")
            lo = z["logodds"]
            if lo.ndim != 3:
                raise MapError(f"{p}: log-odds grid must be 3D, got shape {lo.shape}")
            o = z["origin_m"]
            spec = GridSpec(
                (float(o[0]), float(o[1]), float(o[2])),
                float(z["resolution_m"]),
                (int(lo.shape[0]), int(lo.shape[1]), int(lo.shape[2])),
            )
            prm = LogOddsParams(*(float(v) for v in z["params"]))
            occ = OccupancyMap(spec, prm, float(z["max_range_m"]))
            occ.logodds[...] = lo.astype(np.float32)
            occ.version = int(z["version"])
    except (KeyError, ValueError, OSError) as exc:
        if isinstance(exc, MapError):
            raise
        raise MapError(f"{p}: cannot read map: {exc}") from None
    return occ


def _morton(keys: npt.NDArray[np.int64]) -> npt.NDArray[np.uint64]:
    """48-bit codes: 3 bits per tree level (x | y << 1 | z << 2), root level first."""
    code = np.zeros(keys.shape[0], dtype=np.uint64)
    for level in range(TREE_DEPTH):
        bit = TREE_DEPTH - 1 - level
        c = (
            ((keys[:, 0] >> bit) & 1)
            | (((keys[:, 1] >> bit) & 1) << 1)
            | (((keys[:, 2] >> bit) & 1) << 2)
        ).astype(np.uint64)
        code |= c << np.uint64(3 * (TREE_DEPTH - 1 - level))
    return code


def octomap_binary_stream(
    occupied_idx: npt.ArrayLike, shape: tuple[int, int, int] | None = None
) -> tuple[bytes, int]:
    """OctoMap binary node stream of the occupied cells (M, 3) and the tree's node count.

    Grid index (i, j, k) becomes key (i, j, k) + 2**15; with resolution ``res`` the leaf spans
    ``[i, i + 1) * res`` in the tree frame, i.e. the grid cell shifted by the grid origin.
    """
    idx = np.asarray(occupied_idx, dtype=np.int64).reshape(-1, 3)
    if shape is not None and idx.size and (np.any(idx < 0) or np.any(idx >= np.asarray(shape))):
        raise MapError("occupied indices outside the grid")
    if idx.size and (np.any(idx < -_KEY_OFFSET) or np.any(idx >= _KEY_OFFSET)):
        raise MapError(f"grid indices must lie in [-{_KEY_OFFSET}, {_KEY_OFFSET})")
    if idx.shape[0] == 0:
        return b"\x00\x00", 1  # a root without children
    codes = np.unique(_morton(idx + _KEY_OFFSET))
    node_keys: list[npt.NDArray[np.uint64]] = []
    node_depth: list[npt.NDArray[np.int64]] = []
    node_bytes: list[npt.NDArray[np.uint8]] = []
    n_nodes = 0
    for depth in range(TREE_DEPTH):
        child = codes >> np.uint64(3 * (TREE_DEPTH - depth - 1))
        child = np.unique(child)
        parent = child >> np.uint64(3)
        ci = (child & np.uint64(7)).astype(np.int64)
        # 2 bits per child: 01 occupied leaf (last level), 11 inner node
        if depth == TREE_DEPTH - 1:
            bits = np.left_shift(np.int64(2), 2 * (ci % 4))
        else:
            bits = np.left_shift(np.int64(3), 2 * (ci % 4))
        lo_bits = np.where(ci < 4, bits, 0)
        hi_bits = np.where(ci >= 4, bits, 0)
        starts = np.flatnonzero(np.r_[True, parent[1:] != parent[:-1]])
        lo_b = np.bitwise_or.reduceat(lo_bits, starts)
        hi_b = np.bitwise_or.reduceat(hi_bits, starts)
        parents = parent[starts]
        node_keys.append(parents << np.uint64(3 * (TREE_DEPTH - depth)))
        node_depth.append(np.full(parents.shape[0], depth, dtype=np.int64))
        node_bytes.append(np.stack([lo_b, hi_b], axis=1).astype(np.uint8))
        n_nodes += parents.shape[0]
    keys = np.concatenate(node_keys)
    depths = np.concatenate(node_depth)
    order = np.lexsort((depths, keys))  # pre-order: a node before its descendants
    stream = np.concatenate(node_bytes)[order].tobytes()
    return stream, n_nodes + int(codes.shape[0])


def write_bt(occ: OccupancyMap, path: str | Path) -> Path:
    """Write the occupied cells as an OctoMap ``.bt`` file (tree frame = map - grid origin)."""
    p = Path(path)
    stream, size = octomap_binary_stream(np.argwhere(occ.occupied_mask()), occ.spec.shape)
    header = (
        f"# Octomap OcTree binary file\nid OcTree\nsize {size}\nres {occ.spec.resolution_m}\ndata\n"
    ).encode()
    p.write_bytes(header + stream)
    return p


def _check_cloud(a: npt.NDArray[np.float64], where: str) -> npt.NDArray[np.float64]:
    if a.ndim != 2 or a.shape[1] < 3:
        raise MapError(f"{where}: point cloud must have shape (N, 3), got {a.shape}")
    pts = np.ascontiguousarray(a[:, :3], dtype=np.float64)
    finite = np.all(np.isfinite(pts), axis=1)
    return pts[finite]


def load_point_cloud(path: str | Path) -> npt.NDArray[np.float64]:
    """Points (N, 3) from ``.npy``, ``.npz`` (array ``points``) or ``.ply``; non-finite dropped."""
    p = Path(path)
    if not p.is_file():
        raise MapError(f"{p}: point-cloud file not found")
    suffix = p.suffix.lower()
    if suffix == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except ValueError as exc:
            raise MapError(f"{p}: cannot read: {exc}") from None
        return _check_cloud(np.asarray(a, dtype=np.float64), str(p))
    if suffix == ".npz":
        with np.load(p, allow_pickle=False) as z:
            if "points" not in z:
                raise MapError(f"{p}: no 'points' array (has {list(z.keys())})")
            return _check_cloud(np.asarray(z["points"], dtype=np.float64), str(p))
    if suffix == ".ply":
        import open3d as o3d

        pc = o3d.io.read_point_cloud(str(p))
        a = np.asarray(pc.points, dtype=np.float64)
        if a.shape[0] == 0:
            raise MapError(f"{p}: no vertices read from the PLY file")
        return _check_cloud(a, str(p))
    raise MapError(f"{p}: unsupported point-cloud format {suffix!r} (use .npy, .npz or .ply)")


def save_point_cloud(points: npt.ArrayLike, path: str | Path) -> Path:
    """Write points (N, 3) as ``.npy`` or ASCII ``.ply`` (by suffix)."""
    p = Path(path)
    a = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if p.suffix.lower() == ".ply":
        lines = [
            "ply",
            "format ascii 1.0",
            f"element vertex {a.shape[0]}",
            "property float x",
            "property float y",
            "property float z",
            "end_header",
        ]
        body = "\n".join(f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in a)
        p.write_text("\n".join(lines) + "\n" + body + ("\n" if a.shape[0] else ""))
        return p
    if p.suffix.lower() != ".npy":
        raise MapError(f"{p}: unsupported point-cloud format {p.suffix!r} (use .npy or .ply)")
    np.save(p, a)
    return p
