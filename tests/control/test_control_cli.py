"""``usm-autonomy control test`` handler (through a parser built like the main CLI)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from usm_autonomy.control.cli import register


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="usm-autonomy")
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return int(args.func(args))


def test_case_prints_metrics_and_writes_png(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert _run(["control", "test", "line", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "== line" in out and "overshoot" in out and "base  cross m" in out
    png = tmp_path / "line_overview.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sweep_writes_overlay(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    rc = _run(["control", "test", "line", "--sweep", "lookahead", "--values", "0.2,1.0",
               "--out", str(tmp_path)])
    assert rc == 0
    lines = capsys.readouterr().out.splitlines()
    rows = [ln for ln in lines if ln.strip().startswith(("0.2", "1 "))]
    assert len(rows) == 2
    assert (tmp_path / "line_sweep_lookahead.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("argv", "msg"),
    [
        (["control", "test", "spiral"], "unknown case"),
        (["control", "test", "line", "--sweep", "colour"], "unknown sweep"),
        (["control", "test", "line", "--sweep", "kp", "--values", "1,x"], "comma-separated"),
        (["control", "test", "line", "--lookahead", "-1"], "invalid parameter"),
    ],
)
def test_bad_input_exit_code_2(
    argv: list[str], msg: str, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert _run([*argv, "--out", str(tmp_path)]) == 2
    assert msg in capsys.readouterr().err


def test_cli_case_names_match_the_scenarios() -> None:
    from usm_autonomy.control import cli, scenarios

    assert cli.CASES == scenarios.CASES
