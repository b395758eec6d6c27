"""Bag-of-binary-words vocabulary over ORB descriptors (DBoW2's model, thesis section 8.1.2).

The vocabulary is a tree of ``k`` branches and ``L`` levels built by hierarchical k-means on
256-bit ORB descriptors: distances are Hamming distances, cluster centres are the bitwise
majority of their members (the binary mean DBoW2 uses), seeds by k-means++. The leaves are the
words; each word carries an inverse document frequency ``idf = ln(N / n_i)`` over the training
images. An image becomes a TF-IDF vector ``v_i = (n_id / n_d) * idf_i`` normalised to unit L1
norm, and two vectors are compared with DBoW2's L1 score

    s(v, w) = 1 - 0.5 * || v - w ||_1,     both L1-normalised,

which equals ``0.5 * sum_i (|v_i| + |w_i| - |v_i - w_i|)`` over the words both contain.

The tree is stored as flat arrays (centres, first child, child count, word id per node) so
that descriptors descend it in one Numba kernel.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
import numpy.typing as npt

__all__ = [
    "VocabularyError",
    "BowVector",
    "Vocabulary",
    "hamming_matrix",
    "l1_score",
    "FORMAT_VERSION",
    "default_vocabulary_path",
    "load_default_vocabulary",
]

U8 = npt.NDArray[np.uint8]
FORMAT_VERSION = 1
_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


class VocabularyError(ValueError):
    """Bad training data, parameters or vocabulary file."""


@dataclass(frozen=True)
class BowVector:
    """Sparse TF-IDF vector: sorted word ids and L1-normalised weights."""

    words: npt.NDArray[np.int64]
    weights: npt.NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.words.shape[0])


def hamming_matrix(a: U8, b: U8) -> npt.NDArray[np.int32]:
    """Hamming distances (N, M) between packed binary descriptors ``a`` (N, 32), ``b`` (M, 32)."""
    x = np.bitwise_xor(a[:, None, :], b[None, :, :])
    return _POPCOUNT[x].sum(axis=2, dtype=np.int32)


def l1_score(a: BowVector, b: BowVector) -> float:
    """DBoW2 L1 similarity in [0, 1] of two L1-normalised vectors."""
    _, ia, ib = np.intersect1d(a.words, b.words, assume_unique=True, return_indices=True)
    if ia.size == 0:
        return 0.0
    va, vb = a.weights[ia], b.weights[ib]
    return float(0.5 * np.sum(np.abs(va) + np.abs(vb) - np.abs(va - vb)))


@numba.njit(cache=True, nogil=True)
def _descend(
    desc: np.ndarray,
    centres: np.ndarray,
    first_child: np.ndarray,
    n_children: np.ndarray,
    word_of: np.ndarray,
    popcount: np.ndarray,
    out: np.ndarray,
) -> None:
    """Word id of each descriptor: greedy descent, nearest child by Hamming distance."""
    n = desc.shape[0]
    nb = desc.shape[1]
    for i in range(n):
        node = 0
        while n_children[node] > 0:
            best = 1 << 30
            best_c = -1
            c0 = first_child[node]
            for c in range(c0, c0 + n_children[node]):
                d = 0
                for j in range(nb):
                    d += popcount[desc[i, j] ^ centres[c, j]]
                if d < best:
                    best = d
                    best_c = c
            node = best_c
        out[i] = word_of[node]


@numba.njit(cache=True, nogil=True)
def _hamming_to(
    desc: np.ndarray, centres: np.ndarray, popcount: np.ndarray, out: np.ndarray
) -> None:
    """Hamming distances (N, K) from packed descriptors to packed centres."""
    for i in range(desc.shape[0]):
        for c in range(centres.shape[0]):
            d = 0
            for j in range(desc.shape[1]):
                d += popcount[desc[i, j] ^ centres[c, j]]
            out[i, c] = d


@numba.njit(cache=True, nogil=True)
def _majority(desc: np.ndarray, assign: np.ndarray, centres: np.ndarray) -> None:
    """Bitwise majority of each cluster's members (clusters left empty keep their centre)."""
    k, nb = centres.shape
    ones = np.zeros((k, nb * 8), dtype=np.int64)
    cnt = np.zeros(k, dtype=np.int64)
    for i in range(desc.shape[0]):
        c = assign[i]
        cnt[c] += 1
        for j in range(nb):
            b = desc[i, j]
            for t in range(8):
                if (b >> (7 - t)) & 1:
                    ones[c, 8 * j + t] += 1
    for c in range(k):
        if cnt[c] == 0:
            continue
        for j in range(nb):
            v = 0
            for t in range(8):
                if 2 * ones[c, 8 * j + t] >= cnt[c]:
                    v |= 1 << (7 - t)
            centres[c, j] = v


def _kmeans_binary(
    d: U8, k: int, rng: np.random.Generator, iters: int
) -> tuple[U8, npt.NDArray[np.int64]]:
    """k-means on binary descriptors: k-means++ seeds, Hamming assignment, majority centres."""
    n = d.shape[0]
    one = np.empty((n, 1), dtype=np.int64)
    idx = [int(rng.integers(n))]
    dmin = np.full(n, np.iinfo(np.int64).max, dtype=np.int64)
    for _ in range(1, k):
        _hamming_to(d, d[idx[-1]][None, :], _POPCOUNT, one)
        dmin = np.minimum(dmin, one[:, 0])
        p = dmin.astype(np.float64) ** 2
        tot = p.sum()
        if tot <= 0:
            break
        idx.append(int(rng.choice(n, p=p / tot)))
    cen = np.ascontiguousarray(d[idx])
    dist = np.empty((n, cen.shape[0]), dtype=np.int64)
    assign = np.zeros(n, dtype=np.int64)
    for it in range(iters):
        _hamming_to(d, cen, _POPCOUNT, dist)
        new = np.argmin(dist, axis=1)
        if it > 0 and np.array_equal(new, assign):
            break
        assign = new
        _majority(d, assign, cen)
    return cen, assign


class Vocabulary:
    """A trained vocabulary tree; ``transform`` maps descriptors to a :class:`BowVector`."""

    def __init__(
        self,
        k: int,
        levels: int,
        centres: U8,
        first_child: npt.NDArray[np.int64],
        n_children: npt.NDArray[np.int64],
        word_of: npt.NDArray[np.int64],
        idf: npt.NDArray[np.float64],
    ) -> None:
        if centres.ndim != 2 or centres.dtype != np.uint8:
            raise VocabularyError("centres must be (n_nodes, bytes) uint8")
        n_nodes = centres.shape[0]
        for name, a in (("first_child", first_child), ("n_children", n_children)):
            if a.shape != (n_nodes,):
                raise VocabularyError(f"{name} must have one entry per node")
        if word_of.shape != (n_nodes,) or idf.ndim != 1:
            raise VocabularyError("word_of / idf have wrong shapes")
        if int(word_of.max(initial=-1)) + 1 != idf.shape[0]:
            raise VocabularyError("word ids and idf length disagree")
        self.k, self.levels = int(k), int(levels)
        self.centres = np.ascontiguousarray(centres)
        self.first_child = np.ascontiguousarray(first_child, dtype=np.int64)
        self.n_children = np.ascontiguousarray(n_children, dtype=np.int64)
        self.word_of = np.ascontiguousarray(word_of, dtype=np.int64)
        self.idf = np.ascontiguousarray(idf, dtype=np.float64)

    @property
    def n_words(self) -> int:
        """Number of leaves."""
        return int(self.idf.shape[0])

    # ---- training ------------------------------------------------------------------------
    @classmethod
    def train(
        cls,
        images_desc: list[U8],
        k: int = 10,
        levels: int = 4,
        seed: int = 0,
        iters: int = 10,
    ) -> Vocabulary:
        """Hierarchical k-means over the descriptors of all images, then idf per word."""
        if k < 2 or levels < 1:
            raise VocabularyError(f"need k >= 2 and levels >= 1, got k={k}, levels={levels}")
        descs = [d for d in images_desc if d.shape[0] > 0]
        if not descs:
            raise VocabularyError("no descriptors to train on")
        for d in descs:
            if d.ndim != 2 or d.dtype != np.uint8 or d.shape[1] != descs[0].shape[1]:
                raise VocabularyError("descriptors must be (N, bytes) uint8 of one width")
        allv = np.vstack(descs)
        if allv.shape[0] < k:
            raise VocabularyError(f"{allv.shape[0]} descriptors are fewer than k={k}")
        rng = np.random.default_rng(seed)
        centres: list[U8] = [np.zeros(allv.shape[1], dtype=np.uint8)]
        first: list[int] = [0]
        count: list[int] = [0]
        # breadth-first: (node, member indices, depth)
        queue: list[tuple[int, npt.NDArray[np.int64], int]] = [(0, np.arange(allv.shape[0]), 0)]
        while queue:
            node, members, depth = queue.pop(0)
            if depth >= levels or members.size <= k:
                continue
            cen, assign = _kmeans_binary(allv[members], k, rng, iters)
            first[node] = len(centres)
            count[node] = cen.shape[0]
            for c in range(cen.shape[0]):
                child = len(centres)
                centres.append(cen[c])
                first.append(0)
                count.append(0)
                queue.append((child, members[assign == c], depth + 1))
        n_nodes = len(centres)
        cnt = np.asarray(count, dtype=np.int64)
        word_of = np.full(n_nodes, -1, dtype=np.int64)
        leaves = np.flatnonzero(cnt == 0)
        word_of[leaves] = np.arange(leaves.size)
        voc = cls(
            k,
            levels,
            np.asarray(centres, dtype=np.uint8),
            np.asarray(first, dtype=np.int64),
            cnt,
            word_of,
            np.ones(leaves.size),
        )
        # idf: ln(N / n_i), n_i = images containing word i (words never seen get ln(N))
        n_img = len(descs)
        df = np.zeros(leaves.size)
        for d in descs:
            df[np.unique(voc.words(d))] += 1.0
        voc.idf = np.log(n_img / np.maximum(df, 1.0))
        return voc

    # ---- use -----------------------------------------------------------------------------
    def words(self, desc: U8) -> npt.NDArray[np.int64]:
        """Word id of each descriptor (N,)."""
        d = np.ascontiguousarray(desc, dtype=np.uint8)
        if d.ndim != 2 or d.shape[1] != self.centres.shape[1]:
            raise VocabularyError(
                f"descriptors must be (N, {self.centres.shape[1]}) uint8, got {d.shape}"
            )
        out = np.empty(d.shape[0], dtype=np.int64)
        if d.shape[0]:
            _descend(
                d, self.centres, self.first_child, self.n_children, self.word_of, _POPCOUNT, out
            )
        return out

    def transform(self, desc: U8) -> BowVector:
        """TF-IDF bag-of-words vector of one image, L1-normalised."""
        w = self.words(desc)
        if w.size == 0:
            return BowVector(np.zeros(0, dtype=np.int64), np.zeros(0))
        uw, cnt = np.unique(w, return_counts=True)
        val = cnt / w.size * self.idf[uw]
        s = np.abs(val).sum()
        keep = val > 0
        uw, val = uw[keep], val[keep]
        return BowVector(uw, val / s if s > 0 else val)

    # ---- storage -------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write a compressed ``.npz`` (format version, k, L, the flat tree, idf)."""
        np.savez_compressed(
            path,
            format_version=np.int64(FORMAT_VERSION),
            k=np.int64(self.k),
            levels=np.int64(self.levels),
            centres=self.centres,
            first_child=self.first_child.astype(np.int32),
            n_children=self.n_children.astype(np.int16),
            word_of=self.word_of.astype(np.int32),
            idf=self.idf.astype(np.float32),
        )

    @classmethod
    def load(cls, path: str | Path) -> Vocabulary:
        """Read a file written by :meth:`save`; clear error on a missing or wrong file."""
        try:
            with np.load(path) as z:
                ver = int(z["format_version"])
                if ver != FORMAT_VERSION:
                    raise VocabularyError(
                        f"{path}: vocabulary format {ver}, this code reads {FORMAT_VERSION}"
                    )
                return cls(
                    int(z["k"]),
                    int(z["levels"]),
                    z["centres"],
                    z["first_child"].astype(np.int64),
                    z["n_children"].astype(np.int64),
                    z["word_of"].astype(np.int64),
                    z["idf"].astype(np.float64),
                )
        except (OSError, KeyError, EOFError) as exc:
            raise VocabularyError(f"cannot read vocabulary {path} ({exc})") from None

    def fingerprint(self) -> str:
        """Short content hash (stored in saved maps to detect a different vocabulary)."""
        import hashlib

        h = hashlib.sha256()
        for a in (self.centres, self.first_child, self.n_children, self.word_of):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()[:16]


def default_vocabulary_path() -> Path:
    """The vocabulary shipped with the package (trained by ``slam vocab train``)."""
    return Path(__file__).resolve().parent / "data" / "orb_vocabulary.npz"


def load_default_vocabulary() -> Vocabulary:
    """Load the shipped vocabulary."""
    return Vocabulary.load(default_vocabulary_path())
