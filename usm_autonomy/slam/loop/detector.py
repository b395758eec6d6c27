"""Loop candidate detection with ORB-SLAM's covisibility-consistency checks (section 8.1.6).

For a new keyframe ``K``:

1. ``min_score`` is the lowest L1 score between ``K`` and its covisible neighbours; database
   hits below it, and keyframes connected to ``K`` in the covisibility graph, are discarded;
2. each remaining hit is scored together with its best covisible neighbours (accumulated
   score); only groups above ``acc_ratio`` of the best accumulated score survive, represented
   by their best-scoring keyframe;
3. consistency over consecutive keyframes: every candidate group (the candidate and its
   covisible neighbours) is compared with the groups kept at the previous keyframes; a group
   sharing a keyframe with an earlier group inherits its consistency count plus one. Candidates
   whose count reaches ``min_consistency`` are returned for geometric verification.
"""

from __future__ import annotations

from dataclasses import dataclass

from usm_autonomy.slam.loop.covisibility import CovisibilityGraph
from usm_autonomy.slam.loop.database import KeyframeDatabase
from usm_autonomy.slam.loop.vocabulary import BowVector, l1_score

__all__ = ["DetectorConfig", "LoopDetector"]


@dataclass(frozen=True)
class DetectorConfig:
    """Candidate selection thresholds (ORB-SLAM2 defaults where the thesis gives none)."""

    min_consistency: int = 2
    acc_ratio: float = 0.75
    group_neighbours: int = 10
    exclude_recent: int = 10
    min_score_floor: float = 0.01
    max_hits: int = 50


class LoopDetector:
    """Stateful detector: keeps the consistent groups of the previous keyframe."""

    def __init__(self, cfg: DetectorConfig | None = None) -> None:
        self.cfg = cfg or DetectorConfig()
        self._groups: list[tuple[set[int], int]] = []

    def reset(self) -> None:
        """Forget the consistency history (after a loop is closed)."""
        self._groups = []

    def min_covisible_score(
        self, kf_id: int, v: BowVector, db: KeyframeDatabase, graph: CovisibilityGraph
    ) -> float:
        """Lowest similarity between ``kf_id`` and its covisible neighbours (step 1)."""
        scores = [l1_score(v, db.vectors[n]) for n in graph.neighbours(kf_id) if n in db.vectors]
        return min(scores) if scores else self.cfg.min_score_floor

    def candidates(
        self,
        kf_id: int,
        v: BowVector,
        db: KeyframeDatabase,
        graph: CovisibilityGraph,
        recent: set[int] | None = None,
    ) -> list[int]:
        """Consistent loop candidates for ``kf_id`` (already in ``graph``, not yet in ``db``)."""
        c = self.cfg
        min_s = max(self.min_covisible_score(kf_id, v, db, graph), c.min_score_floor)
        connected = set(graph.neighbours(kf_id)) | {kf_id} | (recent or set())
        hits = db.query(v, c.max_hits, exclude=connected, min_score=min_s)
        if not hits:
            self._groups = []
            return []
        hit_score = dict(hits)
        groups: list[tuple[int, float, set[int]]] = []
        for h, s in hits:
            best_id, best_s, acc = h, s, s
            members = {h}
            for n in graph.best_neighbours(h, c.group_neighbours):
                members.add(n)
                ns = hit_score.get(n)
                if ns is not None:
                    acc += ns
                    if ns > best_s:
                        best_id, best_s = n, ns
            groups.append((best_id, acc, members))
        best_acc = max(g[1] for g in groups)
        kept: dict[int, set[int]] = {}
        for best_id, acc, members in groups:
            if acc >= c.acc_ratio * best_acc and best_id not in connected:
                kept.setdefault(best_id, set()).update(members)
        # consistency with the groups of the previous keyframe
        new_groups: list[tuple[set[int], int]] = []
        out: list[int] = []
        for cand, members in kept.items():
            count = 0
            for prev, prev_count in self._groups:
                if members & prev:
                    count = max(count, prev_count + 1)
            new_groups.append((members, count))
            if count >= c.min_consistency:
                out.append(cand)
        self._groups = new_groups
        out.sort(key=lambda k: -hit_score.get(k, 0.0))
        return out
