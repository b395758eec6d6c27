"""``slam table``: cached sequences, every mode, table 9.2 layout, bad arguments."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from test_slam_odometry import _write_euroc

from usm_autonomy.slam.cli import register
from usm_autonomy.slam.table import (
    SEQUENCES,
    TableError,
    TableRow,
    data_tag,
    format_markdown,
    format_rows,
    run_table,
)


def _cached(out: Path, seq: str, duration: float) -> Path:
    folder = out / "data" / data_tag(duration) / seq
    _write_euroc(folder, 25)
    (folder / ".complete").write_text("ok\n")
    return folder


@pytest.mark.slow
def test_table_runs_modes_on_cached_sequence(tmp_path: Path) -> None:
    _cached(tmp_path, "pool_lin1", 1.25)
    logs: list[str] = []
    rows = run_table(tmp_path, ["pool_lin1"], ["stereo", "mono"], 1.25, log=logs.append)
    assert [(r.seq, r.mode) for r in rows] == [("pool_lin1", "stereo"), ("pool_lin1", "mono")]
    st = rows[0]
    assert not st.error and not st.lost and st.tracked == 25
    assert st.ate_m < 0.02 and st.end_m < 0.05 and st.length_m > 0.3
    assert (tmp_path / "traj" / "stereo" / "pool_lin1.txt").is_file()
    assert not any("exporting" in m for m in logs)  # the cache was reused
    text = format_rows(rows)
    assert text.splitlines()[0].split()[:2] == ["sequence", "mode"]
    assert "pool_lin1" in text and format_markdown(rows).count("\n") == 4


def test_table_formats_failures_and_rejects_bad_arguments(tmp_path: Path) -> None:
    text = format_rows([TableRow("pool_rot4", "mono", error="no frame was tracked")])
    assert "failed" in text and " X " in text
    with pytest.raises(TableError, match="unknown sequence"):
        run_table(tmp_path, ["pool_lin9"])
    with pytest.raises(TableError, match="unknown mode"):
        run_table(tmp_path, ["pool_lin1"], ["rgbd"])
    with pytest.raises(TableError, match="duration"):
        run_table(tmp_path, ["pool_lin1"], ["stereo"], -1.0)
    assert len(SEQUENCES) == 9


def test_cli_table_handler(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _cached(tmp_path, "pool_rot1", 1.25)
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers(dest="cmd"))
    args = ap.parse_args(
        ["slam", "table", "--out", str(tmp_path), "--modes", "stereo", "--sequences",
         "pool_rot1", "--duration", "1.25"]
    )  # fmt: skip
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "pool_rot1" in out and "stereo" in out
    assert (tmp_path / "table.md").is_file() and (tmp_path / "table.txt").is_file()
    args = ap.parse_args(["slam", "table", "--out", str(tmp_path), "--sequences", "nope"])
    assert args.func(args) == 2
    assert "unknown sequence" in capsys.readouterr().err
