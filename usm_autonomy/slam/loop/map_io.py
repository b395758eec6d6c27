"""Map save/load: a versioned, documented ``.npz`` file (docs/slam-map-format.md).

The file is a ZIP of ``.npy`` arrays written in a fixed order with fixed member timestamps, so
saving a loaded map reproduces the file byte for byte. Ragged per-keyframe data (features,
track ids, BoW vectors) are concatenated with ``*_offsets`` arrays of length ``N + 1``.
Loading checks the magic, the format version, the camera (intrinsics, baseline, size and
extrinsic) and the vocabulary fingerprint, and raises :class:`MapFormatError` naming the
mismatch.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import numpy.typing as npt

from usm_autonomy.slam.loop.closer import LoopCloser, LoopConfig
from usm_autonomy.slam.loop.covisibility import CovisibilityGraph
from usm_autonomy.slam.loop.keyframe import LoopKeyframe, OrbFeatures
from usm_autonomy.slam.loop.vocabulary import BowVector, Vocabulary
from usm_autonomy.slam.odometry import StereoCamera

__all__ = [
    "MAP_FORMAT_VERSION",
    "MAP_MAGIC",
    "MapFormatError",
    "save_map",
    "load_map",
    "camera_vector",
]

MAP_MAGIC = "usm-slam-map"
MAP_FORMAT_VERSION = 1
_DATE = (1980, 1, 1, 0, 0, 0)


class MapFormatError(ValueError):
    """A map file that cannot be used: unreadable, other version, other camera or vocabulary."""


def camera_vector(cam: StereoCamera) -> npt.NDArray[np.float64]:
    """fx, fy, cx, cy, baseline, width, height, R_bc (9), p_bc (3) as one float64 vector."""
    return np.concatenate(
        [
            [cam.fx, cam.fy, cam.cx, cam.cy, cam.baseline_m, float(cam.width), float(cam.height)],
            np.asarray(cam.R_bc, dtype=np.float64).reshape(9),
            np.asarray(cam.p_bc, dtype=np.float64).reshape(3),
        ]
    )


def _offsets(lengths: list[int]) -> npt.NDArray[np.int64]:
    return np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)


def save_map(path: str | Path, closer: LoopCloser) -> None:
    """Write the loop closer's map (keyframes, points, descriptors, BoW, covisibility)."""
    ids = sorted(closer.keyframes)
    kfs = [closer.keyframes[k] for k in ids]
    graph = closer.graph.to_arrays()
    loops = sorted(closer.loop_Z)
    arrays: dict[str, np.ndarray] = {
        "magic": np.array(MAP_MAGIC),
        "format_version": np.array(MAP_FORMAT_VERSION, dtype=np.int64),
        "camera": camera_vector(closer.cam),
        "vocabulary": np.array(closer.vocab.fingerprint()),
        "kf_id": np.array(ids, dtype=np.int64),
        "t_ns": np.array([k.t_ns for k in kfs], dtype=np.int64),
        "map_id": np.array([k.map_id for k in kfs], dtype=np.int64),
        "segment": np.array([closer.segment[k] for k in ids], dtype=np.int64),
        "new_segment": np.array([k.new_segment for k in kfs], dtype=np.bool_),
        "T_odom": np.array([k.T_odom for k in kfs], dtype=np.float64).reshape(-1, 4, 4),
        "T_map": np.array([k.T_map for k in kfs], dtype=np.float64).reshape(-1, 4, 4),
        "feat_offsets": _offsets([len(k.feats) for k in kfs]),
        "uv": np.vstack([k.feats.uv for k in kfs] or [np.zeros((0, 2))]),
        "desc": np.vstack([k.feats.desc for k in kfs] or [np.zeros((0, 32), np.uint8)]),
        "u_right": np.concatenate([k.feats.u_right_px for k in kfs] or [np.zeros(0)]),
        "p_c": np.vstack([k.feats.p_c for k in kfs] or [np.zeros((0, 3))]),
        "track_offsets": _offsets([k.point_ids.size for k in kfs]),
        "track_ids": np.concatenate([k.point_ids for k in kfs] or [np.zeros(0, np.int64)]),
        "bow_offsets": _offsets([len(closer.bow[k]) for k in ids]),
        "bow_words": np.concatenate([closer.bow[k].words for k in ids] or [np.zeros(0, np.int64)]),
        "bow_weights": np.concatenate([closer.bow[k].weights for k in ids] or [np.zeros(0)]),
        "covis_edges": graph["covis_edges"],
        "parents": graph["parents"],
        "loop_edges": np.array(loops, dtype=np.int64).reshape(-1, 2),
        "loop_Z": np.array([closer.loop_Z[e] for e in loops], dtype=np.float64).reshape(-1, 4, 4),
        "n_maps": np.array(closer.n_maps, dtype=np.int64),
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, a in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.require(a, requirements='C'), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue())


def load_map(
    path: str | Path,
    cam: StereoCamera,
    vocab: Vocabulary,
    cfg: LoopConfig | None = None,
    check_camera: bool = True,
) -> LoopCloser:
    """Rebuild a :class:`LoopCloser` from a map file (synchronous unless ``cfg`` says so)."""
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise MapFormatError(f"cannot read map {path} ({exc})") from None
    with z:
        try:
            a = {k: z[k] for k in z.files}
        except (ValueError, zipfile.BadZipFile) as exc:
            raise MapFormatError(f"corrupt map {path} ({exc})") from None
    if "magic" not in a or a["magic"].shape != () or str(a["magic"]) != MAP_MAGIC:
        raise MapFormatError(f"{path} is not a usm-autonomy SLAM map")
    ver = int(a["format_version"])
    if ver != MAP_FORMAT_VERSION:
        raise MapFormatError(
            f"{path}: map format version {ver}, this code reads version {MAP_FORMAT_VERSION}"
        )
    if check_camera:
        want = camera_vector(cam)
        got = a["camera"]
        if got.shape != want.shape or not np.allclose(got, want, rtol=1e-6, atol=1e-9):
            raise MapFormatError(
                f"{path}: map was built with camera fx,fy,cx,cy,b={got[:5].tolist()}, "
                f"size {int(got[5])}x{int(got[6])}; this camera is {want[:5].tolist()}, "
                f"{int(want[5])}x{int(want[6])} (or the extrinsic differs)"
            )
    if str(a["vocabulary"]) != vocab.fingerprint():
        raise MapFormatError(
            f"{path}: map indexed with vocabulary {a['vocabulary']}, loaded vocabulary is "
            f"{vocab.fingerprint()}"
        )
    base = cfg or LoopConfig(threaded=False)
    closer = LoopCloser(cam, vocab, base)
    fo, to, bo = a["feat_offsets"], a["track_offsets"], a["bow_offsets"]
    points: dict[int, npt.NDArray[np.int64]] = {}
    for i, k in enumerate(a["kf_id"].tolist()):
        s, e = int(fo[i]), int(fo[i + 1])
        feats = OrbFeatures(
            a["uv"][s:e].copy(),
            a["desc"][s:e].copy(),
            a["u_right"][s:e].copy(),
            a["p_c"][s:e].copy(),
        )
        pids = a["track_ids"][int(to[i]) : int(to[i + 1])].copy()
        kf = LoopKeyframe(
            k,
            int(a["t_ns"][i]),
            a["T_odom"][i].copy(),
            feats,
            pids,
            bool(a["new_segment"][i]),
            a["T_map"][i].copy(),
            int(a["map_id"][i]),
        )
        bow = BowVector(
            a["bow_words"][int(bo[i]) : int(bo[i + 1])].copy(),
            a["bow_weights"][int(bo[i]) : int(bo[i + 1])].copy(),
        )
        closer.keyframes[k] = kf
        closer.bow[k] = bow
        closer.segment[k] = int(a["segment"][i])
        closer.db.add(k, bow)
        points[k] = pids
    closer.graph = CovisibilityGraph.from_arrays(
        points, a["covis_edges"], a["parents"], a["loop_edges"]
    )
    closer.loop_Z = {
        (int(e[0]), int(e[1])): Z.copy() for e, Z in zip(a["loop_edges"], a["loop_Z"], strict=True)
    }
    closer.n_maps = int(a["n_maps"])
    if closer.keyframes:
        closer._last_kf = max(closer.keyframes)
        closer._n_segments = int(a["segment"].max()) + 1
    return closer
