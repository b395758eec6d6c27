"""``slam vocab train`` and ``slam loop`` handlers, through a parser built like the main CLI."""

from __future__ import annotations

import argparse

import cv2
import numpy as np

from usm_autonomy.slam.loop.cli import register_slam
from usm_autonomy.slam.loop.vocabulary import Vocabulary


def _parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    slam = p.add_subparsers().add_parser("slam").add_subparsers()
    register_slam(slam)
    return p.parse_args(["slam", *argv])


def test_vocab_train_writes_a_loadable_vocabulary(tmp_path, capsys) -> None:
    rng = np.random.default_rng(0)
    img_dir = tmp_path / "imgs" / "cam0" / "data"
    img_dir.mkdir(parents=True)
    for i in range(4):
        img = cv2.GaussianBlur(rng.integers(0, 256, (240, 320), dtype=np.uint8), (3, 3), 1.0)
        cv2.imwrite(str(img_dir / f"{i}.png"), img)
    out = tmp_path / "voc.npz"
    args = _parse(["vocab", "train", str(tmp_path / "imgs"), "--out", str(out), "--k", "4",
                   "--levels", "2", "--every", "1", "--features", "200"])
    assert args.func(args) == 0
    assert "words" in capsys.readouterr().out
    assert Vocabulary.load(out).n_words > 4


def test_bad_inputs_exit_2(tmp_path, capsys) -> None:
    args = _parse(["vocab", "train", str(tmp_path / "none"), "--out", str(tmp_path / "v.npz")])
    assert args.func(args) == 2
    assert "not a directory" in capsys.readouterr().err
    args = _parse(["loop", "run", str(tmp_path), "--out", str(tmp_path / "o")])
    assert args.func(args) == 2
    assert "EuRoC" in capsys.readouterr().err
    args = _parse(["loop", "run", str(tmp_path), "--out", str(tmp_path / "o"), "--dark", "x"])
    assert args.func(args) == 2
    args = _parse(["loop", "localise", str(tmp_path), "--map", str(tmp_path / "m.npz"),
                   "--out", str(tmp_path / "t.txt")])
    assert args.func(args) == 2
