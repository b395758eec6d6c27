"""Vocabulary tree, TF-IDF vectors, L1 score and the inverted index."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.slam.loop.database import KeyframeDatabase
from usm_autonomy.slam.loop.vocabulary import (
    Vocabulary,
    VocabularyError,
    default_vocabulary_path,
    hamming_matrix,
    l1_score,
)


def _images(rng: np.random.Generator, n_img: int = 12, per: int = 150) -> list[np.ndarray]:
    centres = rng.integers(0, 256, (40, 32), dtype=np.uint8)
    out = []
    for _ in range(n_img):
        c = centres[rng.integers(0, 40, per)]
        noise = rng.random((per, 32, 8)) < 0.03
        out.append(c ^ np.packbits(noise, axis=2).reshape(per, 32))
    return out


@pytest.fixture(scope="module")
def voc() -> Vocabulary:
    return Vocabulary.train(_images(np.random.default_rng(3)), k=4, levels=3, seed=1)


def test_hamming_matches_bit_count() -> None:
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (5, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (7, 32), dtype=np.uint8)
    ref = np.unpackbits(a[:, None, :] ^ b[None, :, :], axis=2).sum(axis=2)
    assert np.array_equal(hamming_matrix(a, b), ref)


def test_tree_shape_and_descent(voc: Vocabulary) -> None:
    assert 4 < voc.n_words <= 4**3
    rng = np.random.default_rng(5)
    d = _images(rng, 1, 50)[0]
    w = voc.words(d)
    assert w.shape == (50,) and w.min() >= 0 and w.max() < voc.n_words
    assert np.array_equal(w, voc.words(d))  # deterministic
    # a descriptor lands in the same word as an exact copy of it
    assert voc.words(d[:1])[0] == w[0]


def test_transform_is_l1_normalised_and_self_score_is_one(voc: Vocabulary) -> None:
    d = _images(np.random.default_rng(6), 2, 120)
    v, u = voc.transform(d[0]), voc.transform(d[1])
    assert np.isclose(np.abs(v.weights).sum(), 1.0)
    assert np.all(np.diff(v.words) > 0)
    assert l1_score(v, v) == pytest.approx(1.0)
    s = l1_score(v, u)
    assert 0.0 <= s < 1.0
    assert l1_score(u, v) == pytest.approx(s)


def test_save_load_roundtrip_and_version_check(voc: Vocabulary, tmp_path) -> None:
    p = tmp_path / "voc.npz"
    voc.save(p)
    back = Vocabulary.load(p)
    assert back.fingerprint() == voc.fingerprint()
    d = _images(np.random.default_rng(7), 1, 80)[0]
    assert np.array_equal(back.words(d), voc.words(d))
    with np.load(p) as z:
        arrays = dict(z)
    arrays["format_version"] = np.int64(99)
    np.savez(tmp_path / "old.npz", **arrays)
    with pytest.raises(VocabularyError, match="format 99"):
        Vocabulary.load(tmp_path / "old.npz")
    with pytest.raises(VocabularyError, match="cannot read"):
        Vocabulary.load(tmp_path / "missing.npz")


def test_training_rejects_bad_input() -> None:
    with pytest.raises(VocabularyError, match="no descriptors"):
        Vocabulary.train([])
    with pytest.raises(VocabularyError, match="k >= 2"):
        Vocabulary.train([np.zeros((10, 32), np.uint8)], k=1)


def test_inverted_index_scores_equal_pairwise_l1(voc: Vocabulary) -> None:
    imgs = _images(np.random.default_rng(8), 10, 100)
    db = KeyframeDatabase(voc.n_words)
    vecs = [voc.transform(d) for d in imgs]
    for i, v in enumerate(vecs):
        db.add(i, v)
    q = voc.transform(imgs[4][:90])
    hits = db.query(q)
    assert hits[0][0] == 4
    for k, s in hits:
        assert s == pytest.approx(l1_score(q, vecs[k]))
    assert [k for k, _ in hits] == sorted(
        (k for k, _ in hits), key=lambda k: -l1_score(q, vecs[k])
    )
    assert 4 not in [k for k, _ in db.query(q, exclude=[4])]
    assert len(db.query(q, max_results=3)) == 3
    db.remove(4)
    assert 4 not in [k for k, _ in db.query(q)]
    with pytest.raises(ValueError, match="already"):
        db.add(3, vecs[3])


def test_shipped_vocabulary_loads() -> None:
    v = Vocabulary.load(default_vocabulary_path())
    assert v.n_words > 1000
    assert default_vocabulary_path().stat().st_size < 5_000_000
