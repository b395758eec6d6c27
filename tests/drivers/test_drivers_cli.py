"""``usm-autonomy imu decode`` and ``usm-autonomy calibrate ...`` on real files in tmp_path."""

from __future__ import annotations

import argparse
import importlib.machinery
import json
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from usm_autonomy.drivers import cli
from usm_autonomy.drivers.stim300.codec import encode_configuration
from usm_autonomy.drivers.stim300.emulator import default_datagrams
from usm_autonomy.drivers.stim300.special import ConfigurationDatagram


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="usm-autonomy")
    sub = parser.add_subparsers(dest="command", required=True)
    cli.register(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


def _capture(tmp_path: Path) -> tuple[Path, bytes]:
    frames = default_datagrams()(0, 50)
    bad = bytearray(frames[:63])
    bad[10] ^= 0x04  # a corrupted datagram: fails its CRC
    data = encode_configuration(ConfigurationDatagram()) + b"\x00\x01\x02" + bytes(bad) + frames
    path = tmp_path / "capture.bin"
    path.write_bytes(data)
    return path, frames


def test_imu_decode_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = _capture(tmp_path)
    assert run(["imu", "decode", str(path)]) == 0
    out = capsys.readouterr().out
    assert "good datagrams      51 (50 normal, 1 special)" in out
    assert "skipped bytes       66" in out  # 3 garbage bytes and the corrupted 63-byte frame
    crc_line = next(ln for ln in out.splitlines() if "CRC-failed" in ln)
    assert int(crc_line.split()[-1]) >= 1
    assert "datagram 0xAF" in out and "configuration at byte 0: normal datagram 0xAF" in out


def test_imu_decode_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = _capture(tmp_path)
    out_csv = tmp_path / "samples.csv"
    assert run(["imu", "decode", str(path), "--format", "csv", "--out", str(out_csv)]) == 0
    lines = out_csv.read_text().splitlines()
    header = lines[0].split(",")
    assert header[:3] == ["offset", "datagram_id", "gx_rad_s"] and len(lines) == 51
    row = dict(zip(header, lines[1].split(","), strict=True))
    assert row["datagram_id"] == "0xAF"
    assert float(row["az_m_s2"]) == pytest.approx(9.80665, abs=1e-4)
    assert float(row["temp_gyro_c"]) == pytest.approx(25.0)
    capsys.readouterr()
    assert run(["imu", "decode", str(path), "--format", "csv"]) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith("offset,datagram_id")
    assert "skipped bytes" in captured.err  # counts go to stderr when the CSV is on stdout


def test_imu_decode_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["imu", "decode", str(tmp_path / "missing.bin")]) == 2
    assert "missing.bin: no such file" in capsys.readouterr().err
    zeros = tmp_path / "zeros.bin"
    zeros.write_bytes(bytes(1000))
    assert run(["imu", "decode", str(zeros)]) == 2
    err = capsys.readouterr().err
    assert "zeros.bin: no valid STIM300 datagram" in err


def test_calibrate_depth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    v = np.linspace(1.6, 2.6, 12)
    d = 8.86 * v - 14.29
    f = tmp_path / "pairs.csv"
    f.write_text(
        "# pool test\ndepth_m,voltage_v\n"
        + "\n".join(f"{b},{a}" for a, b in zip(v, d, strict=True))
        + "\n"
    )
    assert run(["calibrate", "depth", str(f)]) == 0
    out = capsys.readouterr().out
    assert "slope  8.86 m/V" in out and "offset -14.29 m" in out and "r^2    1.000000" in out
    g = tmp_path / "noheader.csv"
    g.write_text("\n".join(f"{a},{b}" for a, b in zip(v, d, strict=True)))
    assert run(["calibrate", "depth", str(g)]) == 0
    assert "12 pairs" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("voltage,depth\n1.0,2.0\n1.5,abc\n", "bad.csv:3: column 'depth' is not a number: 'abc'"),
        ("1.0,2.0\n1.5\n", "bad.csv:2: expected 2 comma-separated values, got 1"),
        ("1.0\n", "bad.csv:1: expected 2 columns"),
        ("volts,metres\n1,2\n", "bad.csv:1: header 'volts,metres' has no column 'depth'"),
        ("1.0,2.0\n", "at least 2 pairs"),
        ("\n# nothing\n", "bad.csv: no data rows"),
        ("1.0,2.0\n1.0,3.0\n", "all voltages are equal"),
        ("1.0,2.0\n2.0,nan\n", "bad.csv:2: column 'depth' is not finite"),
    ],
)
def test_calibrate_depth_malformed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    f = tmp_path / "bad.csv"
    f.write_text(text)
    assert run(["calibrate", "depth", str(f)]) == 2
    assert message in capsys.readouterr().err


def _imu_log(path: Path, seconds: float = 120.0, fs: float = 125.0, header: bool = True) -> None:
    rng = np.random.default_rng(4)
    n = int(seconds * fs)
    t = np.arange(n) / fs
    g = rng.normal(0, 4e-5 * np.sqrt(fs), (n, 3))
    a = rng.normal(0, 4.7e-4 * np.sqrt(fs), (n, 3)) + [0, 0, 9.81]
    body = "\n".join(",".join(f"{x:.9g}" for x in row) for row in np.column_stack([t, g, a]))
    path.write_text(("t,gx,gy,gz,ax,ay,az\n" if header else "") + body + "\n")


def test_calibrate_imu_allan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "static.csv"
    _imu_log(log)
    png = tmp_path / "allan.png"
    assert run(["calibrate", "imu-allan", str(log), "--png", str(png)]) == 0
    out = capsys.readouterr().out
    assert "15000 samples at 125.00 Hz" in out and "table 4.2" in out
    gx = next(ln for ln in out.splitlines() if ln.startswith("gx"))
    assert float(gx.split()[1]) == pytest.approx(4e-5, rel=0.1)  # white noise as generated
    assert float(gx.split()[3]) == pytest.approx(1.0, abs=0.1)  # ratio to table 4.2
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_calibrate_imu_allan_malformed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "log.csv"
    _imu_log(log, seconds=2.0, header=False)
    lines = log.read_text().splitlines()
    lines[5] = lines[5].replace(",", ";", 1)
    log.write_text("\n".join(lines))
    assert run(["calibrate", "imu-allan", str(log)]) == 2
    assert "log.csv:6: expected 7 comma-separated values" in capsys.readouterr().err
    _imu_log(log, seconds=2.0, header=True)
    lines = log.read_text().splitlines()
    lines[100] = "0.5" + lines[100][lines[100].index(",") :]  # time goes backwards
    log.write_text("\n".join(lines))
    assert run(["calibrate", "imu-allan", str(log)]) == 2
    assert "time stamps must increase" in capsys.readouterr().err


def test_calibrate_stereo(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], checkerboard_views: tuple[Any, list]
) -> None:
    import cv2

    board, pairs = checkerboard_views
    folder = tmp_path / "images"
    folder.mkdir()
    for k, (left, right) in enumerate(pairs):
        cv2.imwrite(str(folder / f"left_{k:03d}.png"), left)
        cv2.imwrite(str(folder / f"right_{k:03d}.png"), right)
    cv2.imwrite(str(folder / "left_999.png"), pairs[0][0])  # no partner: skipped with a warning
    out_json = tmp_path / "calib.json"
    argv = ["calibrate", "stereo", str(folder), "--cols", "9", "--rows", "6", "--square", "0.04"]
    assert run([*argv, "--out", str(out_json)]) == 0
    captured = capsys.readouterr()
    assert "Left camera" in captured.out and "Right camera" in captured.out
    assert "without a partner" in captured.err
    cal = json.loads(out_json.read_text())
    assert cal["left"]["fx_px"] == pytest.approx(450.0, rel=0.01)
    assert cal["baseline_m"] == pytest.approx(0.12, rel=0.01)
    (folder / "left_500.png").write_bytes(b"not an image")
    (folder / "right_500.png").write_bytes(b"not an image")
    assert run(argv) == 2
    assert "left_500.png: not a readable image" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run(["calibrate", "stereo", str(empty)]) == 2
    assert "no left_*/right_* images" in capsys.readouterr().err


def _recording(tmp_path: Path, shift: float) -> Path:
    sys.path.insert(0, str(Path(__file__).parent))
    from test_drivers_time_offset import _body_rate, _quaternions

    folder = tmp_path / "rec"
    folder.mkdir()
    ti = np.arange(0.0, 30.0, 1 / 125.0)
    g = _body_rate(ti)
    (folder / "imu.csv").write_text(
        "t,gx,gy,gz\n"
        + "\n".join(f"{t:.6f},{a:.9g},{b:.9g},{c:.9g}" for t, (a, b, c) in zip(ti, g, strict=True))
    )
    tc = np.arange(0.5, 29.5, 1 / 20.8)
    q = _quaternions(tc)
    (folder / "camera.csv").write_text(
        "t,qw,qx,qy,qz\n"
        + "\n".join(
            f"{t + shift:.6f}," + ",".join(f"{x:.12g}" for x in row)
            for t, row in zip(tc, q, strict=True)
        )
    )
    return folder


def test_calibrate_time_offset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = _recording(tmp_path, 0.05)
    assert (
        run(["calibrate", "time-offset", str(folder), "--max-offset", "0.3", "--window", "10"]) == 0
    )
    out = capsys.readouterr().out
    first = out.splitlines()[0]
    assert float(first.split("time offset")[1].split()[0]) == pytest.approx(50.0, abs=1.0)
    assert "per 10 s window" in out
    npz = tmp_path / "rec.npz"
    t = np.arange(0.0, 20.0, 0.01)
    w = np.column_stack([np.sin(t), np.cos(2 * t), 0.3 * np.sin(5 * t)])
    np.savez(npz, t_imu=t, gyro=w, t_cam=t + 0.02, rate_cam=np.linalg.norm(w, axis=1))
    assert run(["calibrate", "time-offset", str(npz), "--max-offset", "0.2"]) == 0
    assert "offset 20.0" in capsys.readouterr().out
    (folder / "camera.csv").unlink()
    assert run(["calibrate", "time-offset", str(folder)]) == 2
    assert "camera.csv: no such file" in capsys.readouterr().err
    np.savez(npz, t_imu=t)
    assert run(["calibrate", "time-offset", str(npz)]) == 2
    assert "needs arrays" in capsys.readouterr().err


def test_extension_hook(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    name = "usm_autonomy.drivers._cli_test_extension"
    mod = types.ModuleType(name)
    mod.__spec__ = importlib.machinery.ModuleSpec(name, None)

    def register_calibrate(cal_sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
        p = cal_sub.add_parser("camera-offset")
        p.set_defaults(func=lambda args: print("hooked") or 0)

    mod.register_calibrate = register_calibrate  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, name, mod)
    monkeypatch.setattr(cli, "EXTENSIONS", (name,))
    assert run(["calibrate", "camera-offset"]) == 0
    assert "hooked" in capsys.readouterr().out
