"""``usm-autonomy plan`` handler: worlds, point-cloud files, PNG output, exit codes."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from usm_autonomy.mapping import synthetic
from usm_autonomy.mapping.io import save_point_cloud
from usm_autonomy.planning import cli


def parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    cli.register(p.add_subparsers())
    return p.parse_args(["plan", *argv])


def test_plan_in_a_builtin_world_writes_a_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                              ) -> None:
    png = tmp_path / "m.png"
    args = parse("--scenario", "mountain", "--time", "0.5", "--png", str(png))
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "min clearance" in out and "feasible" in out and "collision-free" in out
    assert png.stat().st_size > 10_000


def test_plan_from_a_cloud_file_with_voronoi(tmp_path: Path) -> None:
    w = synthetic.box_world(0.25)
    f = save_point_cloud(w.points_m, tmp_path / "boxes.npy")
    args = parse("--cloud", str(f), "--start", "3,10,6", "--goal", "37,10,6", "--method",
                 "voronoi", "--png", str(tmp_path / "v.png"))
    assert args.func(args) == 0
    assert (tmp_path / "v.png").exists()


def test_bad_input_exits_2_with_a_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    args = parse("--scenario", "mountain", "--goal", "30,15,17", "--time", "0.3")
    assert args.func(args) == 2
    err = capsys.readouterr().err
    assert "in_collision" in err and "nearest valid alternative" in err
    args = parse("--scenario", "mountain", "--goal", "30,15")
    assert args.func(args) == 2
    assert "expected x,y,z" in capsys.readouterr().err
    args = parse("--cloud", str(tmp_path / "missing.ply"), "--start", "0,0,0", "--goal", "1,1,1")
    assert args.func(args) == 2
    np.save(tmp_path / "e.npy", np.empty((0, 3)))
    args = parse("--cloud", str(tmp_path / "e.npy"), "--start", "0,0,0", "--goal", "1,1,1")
    assert args.func(args) == 2
    assert "empty" in capsys.readouterr().err
    args = parse("--scenario", "no_such_world", "--start", "0,0,0", "--goal", "1,1,1")
    assert args.func(args) == 2
