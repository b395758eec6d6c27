"""Loop closing, relocalisation and map merging over the odometry's keyframes (section 8.1.6).

:class:`LoopCloser` consumes keyframes (id, stamp, odometry pose ``T_odom``, rectified stereo
images, the odometry's track ids) in a worker thread, so the tracker never waits for it. Per
keyframe it

1. extracts ORB features with stereo depth and the bag-of-words vector;
2. places the keyframe: continuing an odometry segment it inherits the segment's correction
   ``T_map T_odom^-1``; the first keyframe after a tracking loss is relocalised against the
   whole map (BoW query + stereo PnP RANSAC) or, if that fails, starts a new map (Atlas);
3. adds it to the covisibility graph, runs the consistency-checked candidate detection and
   verifies candidates with PnP; a verified candidate in the same map closes a loop — SE(3)
   pose-graph optimisation over the essential graph, map points follow their keyframes — and a
   verified candidate in another map merges the two maps (rigid alignment, then the same
   optimisation);
4. indexes the keyframe in the inverted file.

Map points are stored per keyframe in its camera frame, so correcting a keyframe corrects its
points exactly as section 8.1.6 prescribes ("transforming them using the exact same
transformation"); matched loop points are fused by recording the correspondence and adding
their count to the covisibility edge between the two keyframes.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from usm_autonomy.slam.loop.covisibility import CovisibilityGraph
from usm_autonomy.slam.loop.database import KeyframeDatabase
from usm_autonomy.slam.loop.detector import DetectorConfig, LoopDetector
from usm_autonomy.slam.loop.keyframe import LoopKeyframe, OrbFeatures, extract_features, se3_inv
from usm_autonomy.slam.loop.pose_graph import PoseGraphConfig, optimise_pose_graph
from usm_autonomy.slam.loop.verification import Verification, VerifyConfig, verify_pnp
from usm_autonomy.slam.loop.vocabulary import BowVector, Vocabulary
from usm_autonomy.slam.odometry import StereoCamera

__all__ = ["LoopConfig", "LoopEvent", "LoopCloser", "KeyframeInput"]

FloatArray = npt.NDArray[np.float64]
EventKind = Literal["loop", "relocalised", "new_map", "merge"]


@dataclass(frozen=True)
class LoopConfig:
    """Loop-closer parameters."""

    n_orb: int = 1000
    strong_covis: int = 30  # ORB-SLAM's 100 is for ~1000 tracked ORB points; KLT keeps ~300
    covis_per_kf: int = 5  # strongest covisibility edges per keyframe in the essential graph
    reloc_candidates: int = 5
    reloc_min_inliers: int = 40
    min_kfs_between_loops: int = 5
    threaded: bool = True
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    verify: VerifyConfig = field(default_factory=VerifyConfig)
    pose_graph: PoseGraphConfig = field(default_factory=PoseGraphConfig)


@dataclass(frozen=True)
class LoopEvent:
    """Something the loop closer did (logged and published by the shell)."""

    t_ns: int
    kind: EventKind
    kf_id: int
    match_id: int
    n_inliers: int
    correction_m: float
    duration_s: float
    map_id: int


@dataclass(frozen=True)
class KeyframeInput:
    """What the odometry hands over per keyframe (images are rectified, uint8)."""

    kf_id: int
    t_ns: int
    T_odom: FloatArray
    left: npt.NDArray[np.uint8]
    right: npt.NDArray[np.uint8] | None
    point_ids: npt.NDArray[np.int64]
    new_segment: bool = False


class LoopCloser:
    """Keyframe map with place recognition, loop closing, relocalisation and map merging."""

    def __init__(self, cam: StereoCamera, vocab: Vocabulary, cfg: LoopConfig | None = None) -> None:
        self.cam = cam
        self.vocab = vocab
        self.cfg = cfg or LoopConfig()
        self.keyframes: dict[int, LoopKeyframe] = {}
        self.bow: dict[int, BowVector] = {}
        self.segment: dict[int, int] = {}
        self.db = KeyframeDatabase(vocab.n_words)
        self.graph = CovisibilityGraph()
        self.detector = LoopDetector(self.cfg.detector)
        self.loop_Z: dict[tuple[int, int], FloatArray] = {}
        self.fused: list[tuple[int, int, npt.NDArray[np.int64], npt.NDArray[np.int64]]] = []
        self.events: list[LoopEvent] = []
        self.n_maps = 0
        self._last_kf: int | None = None
        self._last_loop_kf = -(10**9)
        self._n_segments = 0
        self._lock = threading.Lock()
        self._queue: queue.Queue[KeyframeInput | None] = queue.Queue()
        self._thread: threading.Thread | None = None
        self._busy = threading.Event()
        self.error: BaseException | None = None
        if self.cfg.threaded:
            self._thread = threading.Thread(target=self._worker, name="loop-closer", daemon=True)
            self._thread.start()

    # ---- shell-facing API -------------------------------------------------------------------
    def add_keyframe(self, kf: KeyframeInput) -> None:
        """Queue a keyframe (threaded) or process it now; returns at once when threaded."""
        if self._thread is None:
            self.process(kf)
            return
        self._busy.set()
        self._queue.put(kf)

    def wait_idle(self, timeout_s: float = 60.0) -> bool:
        """Block until every queued keyframe is processed (offline runs and tests)."""
        if self._thread is None:
            return True
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if self._queue.unfinished_tasks == 0:
                return True
            time.sleep(0.002)
        return False

    def close(self) -> None:
        """Stop the worker thread."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout=10.0)
            self._thread = None

    def map_from_odom(self) -> tuple[FloatArray, int]:
        """Correction ``T_map T_odom^-1`` of the newest keyframe and its map id."""
        with self._lock:
            if self._last_kf is None:
                return np.eye(4), 0
            k = self.keyframes[self._last_kf]
            return k.T_map @ se3_inv(k.T_odom), k.map_id

    def correct(self, T_odom: FloatArray) -> FloatArray:
        """A pose from the odometry expressed in the (loop-corrected) map frame."""
        M, _ = self.map_from_odom()
        return M @ T_odom

    def _worker(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                self.process(item)
            except Exception as exc:  # keep the thread alive; the shell reports it
                self.error = exc
            finally:
                self._queue.task_done()

    # ---- core ------------------------------------------------------------------------------
    def process(self, kin: KeyframeInput) -> LoopEvent | None:
        """Insert one keyframe and run detection / correction (the worker's body)."""
        feats = extract_features(kin.left, kin.right, self.cam, self.cfg.n_orb)
        return self.insert(kin.kf_id, kin.t_ns, kin.T_odom, feats, kin.point_ids, kin.new_segment)

    def insert(
        self,
        kf_id: int,
        t_ns: int,
        T_odom: FloatArray,
        feats: OrbFeatures,
        point_ids: npt.ArrayLike,
        new_segment: bool = False,
    ) -> LoopEvent | None:
        """Insert a keyframe whose features are already extracted."""
        if kf_id in self.keyframes:
            raise ValueError(f"keyframe {kf_id} was already inserted")
        T_odom = np.asarray(T_odom, dtype=np.float64)
        bow = self.vocab.transform(feats.desc)
        kf = LoopKeyframe(kf_id, t_ns, T_odom.copy(), feats, np.asarray(point_ids, np.int64))
        event: LoopEvent | None = None
        first = self._last_kf is None
        if first or new_segment:
            self._n_segments += 1
        seg = self._n_segments - 1
        reloc: tuple[int, Verification] | None = None
        if not first and new_segment:
            reloc = self.relocalise(feats, bow)
        with self._lock:
            if first:
                kf.T_map, kf.map_id = T_odom.copy(), 0
                self.n_maps = 1
            elif reloc is not None:
                m_id, ver = reloc
                m = self.keyframes[m_id]
                kf.T_map, kf.map_id = m.T_map @ se3_inv(ver.T_qc), m.map_id
            elif new_segment:
                kf.T_map, kf.map_id = T_odom.copy(), self.n_maps
                self.n_maps += 1
            else:
                p = self.keyframes[self._last_kf]  # type: ignore[index]
                kf.T_map = p.T_map @ se3_inv(p.T_odom) @ T_odom
                kf.map_id = p.map_id
            kf.new_segment = bool(new_segment)
            self.keyframes[kf_id] = kf
            self.bow[kf_id] = bow
            self.segment[kf_id] = seg
            self.graph.add(kf_id, kf.point_ids, link_parent=not new_segment)
            self._last_kf = kf_id
        if reloc is not None:
            m_id, ver = reloc
            self._add_loop_edge(kf_id, m_id, ver)
            event = LoopEvent(t_ns, "relocalised", kf_id, m_id, ver.n_inliers, 0.0, 0.0, kf.map_id)
        elif new_segment and not first:
            event = LoopEvent(t_ns, "new_map", kf_id, -1, 0, 0.0, 0.0, kf.map_id)
        recent = self._recent(kf_id)
        cands = self.detector.candidates(kf_id, bow, self.db, self.graph, recent)
        if cands and kf_id - self._last_loop_kf >= self.cfg.min_kfs_between_loops:
            for c in cands:
                ver = verify_pnp(feats, self.keyframes[c].feats, self.cam, self.cfg.verify)
                if ver is not None:
                    event = self._close(kf_id, c, ver)
                    break
        self.db.add(kf_id, bow)
        if event is not None:
            self.events.append(event)
        return event

    def _recent(self, kf_id: int) -> set[int]:
        n = self.cfg.detector.exclude_recent
        seg = self.segment[kf_id]
        ids = sorted(self.keyframes)
        return {k for k in ids[-n - 1 :] if self.segment[k] == seg}

    def relocalise(self, feats: OrbFeatures, bow: BowVector) -> tuple[int, Verification] | None:
        """Best PnP-verified keyframe among the top BoW hits of the whole map (section 8.1.2)."""
        hits = self.db.query(bow, self.cfg.reloc_candidates)
        best: tuple[int, Verification] | None = None
        for k, _ in hits:
            ver = verify_pnp(feats, self.keyframes[k].feats, self.cam, self.cfg.verify)
            if ver is None or ver.n_inliers < self.cfg.reloc_min_inliers:
                continue
            if best is None or ver.n_inliers > best[1].n_inliers:
                best = (k, ver)
        return best

    def _add_loop_edge(self, q: int, c: int, ver: Verification) -> None:
        a, b = min(q, c), max(q, c)
        Z_cq = se3_inv(ver.T_qc)  # measured T_c^-1 T_q
        self.loop_Z[(a, b)] = Z_cq if (a, b) == (c, q) else se3_inv(Z_cq)
        self.graph.connect(q, c, ver.n_inliers, loop=True)
        self.fused.append((q, c, ver.query_idx, ver.cand_idx))

    def _close(self, q: int, c: int, ver: Verification) -> LoopEvent:
        """Close a loop (same map) or merge two maps, then optimise the essential graph."""
        t0 = time.perf_counter()
        kq, kc = self.keyframes[q], self.keyframes[c]
        kind: EventKind = "loop"
        T_q_meas = kc.T_map @ se3_inv(ver.T_qc)
        before = kq.T_map[:3, 3].copy()
        if kq.map_id != kc.map_id:
            kind = "merge"
            D = T_q_meas @ se3_inv(kq.T_map)
            old = kq.map_id
            with self._lock:
                for k in self.keyframes.values():
                    if k.map_id == old:
                        k.T_map = D @ k.T_map
                        k.map_id = kc.map_id
        self._add_loop_edge(q, c, ver)
        self.optimise_map(kc.map_id)
        self.detector.reset()
        self._last_loop_kf = q
        corr = float(np.linalg.norm(self.keyframes[q].T_map[:3, 3] - before))
        return LoopEvent(
            kq.t_ns, kind, q, c, ver.n_inliers, corr, time.perf_counter() - t0, kc.map_id
        )

    def essential_graph(self, map_id: int) -> tuple[list[int], list[tuple[int, int]], FloatArray]:
        """Nodes, edges and relative-pose measurements of one map's essential graph."""
        with self._lock:
            nodes = sorted(k for k, v in self.keyframes.items() if v.map_id == map_id)
        pos = set(nodes)
        edges: list[tuple[int, int]] = []
        Z: list[FloatArray] = []
        for a, b, _kind in self.graph.essential_edges(
            self.cfg.strong_covis, self.cfg.covis_per_kf
        ):
            if a not in pos or b not in pos:
                continue
            if (a, b) in self.loop_Z:
                Z.append(self.loop_Z[(a, b)])
            elif self.segment[a] == self.segment[b]:
                ka, kb = self.keyframes[a], self.keyframes[b]
                Z.append(se3_inv(ka.T_odom) @ kb.T_odom)
            else:
                continue
            edges.append((a, b))
        # consecutive keyframes of a segment are always linked (the odometry chain)
        have = set(edges)
        for a, b in zip(nodes[:-1], nodes[1:], strict=True):
            if (a, b) not in have and self.segment[a] == self.segment[b]:
                edges.append((a, b))
                Z.append(se3_inv(self.keyframes[a].T_odom) @ self.keyframes[b].T_odom)
        return nodes, edges, np.array(Z).reshape(-1, 4, 4)

    def optimise_map(self, map_id: int) -> float:
        """Pose-graph optimisation of one map's essential graph (its first keyframe fixed)."""
        nodes, edges, Z = self.essential_graph(map_id)
        if len(nodes) < 2 or not edges:
            return 0.0
        index = {k: i for i, k in enumerate(nodes)}
        with self._lock:
            T0 = np.array([self.keyframes[k].T_map for k in nodes])
        ij = np.array([(index[a], index[b]) for a, b in edges], dtype=np.int64)
        res = optimise_pose_graph(T0, ij, Z, fixed=0, cfg=self.cfg.pose_graph)
        with self._lock:
            for k, T in zip(nodes, res.T, strict=True):
                self.keyframes[k].T_map = T
        return res.cost
