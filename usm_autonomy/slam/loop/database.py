"""Inverted index over keyframes' bag-of-words vectors (DBoW2's database, section 8.1.2).

For every word the index keeps the keyframes that contain it and their weight, so a query
touches only keyframes sharing at least one word with it. The score accumulated per keyframe
is DBoW2's L1 score ``0.5 * sum_i (|q_i| + |v_i| - |q_i - v_i|)`` over the shared words
(see :func:`usm_autonomy.slam.loop.vocabulary.l1_score`).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import numpy.typing as npt

from usm_autonomy.slam.loop.vocabulary import BowVector

__all__ = ["KeyframeDatabase"]


class KeyframeDatabase:
    """Keyframe ids per word plus the stored vectors; append-only with removal by id."""

    def __init__(self, n_words: int) -> None:
        if n_words < 1:
            raise ValueError(f"n_words must be positive, got {n_words}")
        self.n_words = int(n_words)
        # per word: keyframe ids and weights in arrays grown by doubling, and their fill
        self._kf: list[npt.NDArray[np.int64] | None] = [None] * n_words
        self._w: list[npt.NDArray[np.float64] | None] = [None] * n_words
        self._n = np.zeros(n_words, dtype=np.int64)
        self.vectors: dict[int, BowVector] = {}

    def __len__(self) -> int:
        return len(self.vectors)

    def add(self, kf_id: int, v: BowVector) -> None:
        """Index one keyframe's vector (a keyframe id can be added once)."""
        if kf_id < 0:
            raise ValueError(f"keyframe ids must be non-negative, got {kf_id}")
        if kf_id in self.vectors:
            raise ValueError(f"keyframe {kf_id} is already in the database")
        if v.words.size and int(v.words.max()) >= self.n_words:
            raise ValueError(f"word id {int(v.words.max())} outside the vocabulary")
        self.vectors[kf_id] = v
        for w, x in zip(v.words.tolist(), v.weights.tolist(), strict=True):
            n = int(self._n[w])
            ka, wa = self._kf[w], self._w[w]
            if ka is None or wa is None or n == ka.shape[0]:
                cap = max(8, 2 * n)
                nk, nw = np.empty(cap, dtype=np.int64), np.empty(cap)
                if ka is not None and wa is not None:
                    nk[:n], nw[:n] = ka[:n], wa[:n]
                self._kf[w], self._w[w] = nk, nw
                ka, wa = nk, nw
            ka[n] = kf_id
            wa[n] = x
            self._n[w] = n + 1

    def remove(self, kf_id: int) -> None:
        """Drop a keyframe from the index."""
        v = self.vectors.pop(kf_id, None)
        if v is None:
            return
        for w in v.words.tolist():
            n = int(self._n[w])
            ka, wa = self._kf[w], self._w[w]
            assert ka is not None and wa is not None
            keep = np.flatnonzero(ka[:n] != kf_id)
            ka[: keep.size], wa[: keep.size] = ka[keep], wa[keep]
            self._n[w] = keep.size

    def query(
        self,
        q: BowVector,
        max_results: int = 0,
        exclude: Iterable[int] = (),
        min_score: float = 0.0,
    ) -> list[tuple[int, float]]:
        """Keyframes sharing words with ``q``, by descending L1 score.

        ``exclude`` ids are left out, scores below ``min_score`` are dropped and at most
        ``max_results`` are returned (0 = all).
        """
        kf_parts: list[npt.NDArray[np.int64]] = []
        w_parts: list[npt.NDArray[np.float64]] = []
        qw_parts: list[npt.NDArray[np.float64]] = []
        for w, x in zip(q.words.tolist(), q.weights.tolist(), strict=True):
            n = int(self._n[w])
            if n:
                kf_parts.append(self._kf[w][:n])  # type: ignore[index]
                w_parts.append(self._w[w][:n])  # type: ignore[index]
                qw_parts.append(np.full(n, x))
        if not kf_parts:
            return []
        kf = np.concatenate(kf_parts)
        vw = np.concatenate(w_parts)
        qw = np.concatenate(qw_parts)
        contrib = np.abs(qw) + np.abs(vw) - np.abs(qw - vw)
        acc = 0.5 * np.bincount(kf, weights=contrib)
        uk = np.flatnonzero(acc > 0)
        score = acc[uk]
        keep = score >= min_score
        ex = np.fromiter(exclude, dtype=np.int64)
        if ex.size:
            keep &= ~np.isin(uk, ex)
        uk, score = uk[keep], score[keep]
        order = np.argsort(-score, kind="stable")
        if max_results > 0:
            order = order[:max_results]
        return [(int(uk[i]), float(score[i])) for i in order]

    def score(self, a: int, b: int) -> float:
        """L1 score between two stored keyframes."""
        from usm_autonomy.slam.loop.vocabulary import l1_score

        return l1_score(self.vectors[a], self.vectors[b])
