"""STIM300 datagrams on a pty, EuRoC/MCAP export and the ``sim`` CLI."""

from __future__ import annotations

import argparse
import os
import select
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from usm_autonomy.drivers.stim300.codec import Stim300Decoder
from usm_autonomy.drivers.stim300.protocol import AUX_LSB_V, Stim300Config
from usm_autonomy.sim import cli as sim_cli
from usm_autonomy.sim.engine import SimEngine
from usm_autonomy.sim.export import export_scenario
from usm_autonomy.sim.scenarios import load_scenario
from usm_autonomy.sim.trajectory import path_length
from usm_autonomy.sim.virtual_stim300 import VirtualStim300

TABLE_9_1 = {
    "pool_lin1": (19.2, 58), "pool_lin2": (14.1, 31), "pool_lin3": (13.9, 33),
    "pool_rot1": (7.4, 30), "pool_rot2": (8.3, 27), "pool_rot3": (7.9, 24),
    "pool_rot4": (8.1, 23), "pool_map1": (53.1, 271), "pool_map2": (41.3, 235),
}


def _read_all(fd: int, want: int, timeout_s: float = 2.0) -> bytes:
    out = bytearray()
    end = time.monotonic() + timeout_s
    while len(out) < want and time.monotonic() < end:
        r, _, _ = select.select([fd], [], [], 0.05)
        if r:
            out += os.read(fd, 65536)
    return bytes(out)


def test_pty_datagrams_decode_to_the_simulated_values(tmp_path: Path) -> None:
    scn, path = load_scenario("pool_rot4")
    eng = SimEngine(scn, path, render=False)
    eng.step(125 * 11)  # into the fast rotation
    step = eng.step(125)
    link = tmp_path / "stim300"
    with VirtualStim300(link) as dev:
        fd = os.open(link, os.O_RDONLY | os.O_NOCTTY)
        try:
            n = sum(dev.write(step, i, i + 1) for i in range(125))
            data = _read_all(fd, n)
        finally:
            os.close(fd)
    assert dev.bytes_dropped == 0 and len(data) == n == 125 * 63
    samples = Stim300Decoder(auto_configure=False).feed(data)
    assert len(samples) == 125
    gyro = np.array([s.gyro for s in samples])
    acc = np.array([s.acc for s in samples])
    aux = np.array([s.aux_v for s in samples])
    _, si = Stim300Config().scales()  # one count of each field in SI units
    half = 0.5 * 1.001
    assert np.abs(gyro - step.imu.omega_rad_s).max() <= half * si[0]  # 2^-14 deg/s
    assert np.abs(acc - step.imu.accel_m_s2).max() <= half * si[4]  # 10 g range, 2^-19 g
    assert np.abs(aux - step.voltage_v).max() <= half * AUX_LSB_V
    assert np.abs(gyro - step.imu.omega_rad_s).max() > 0.05 * si[0]  # really quantised
    assert [s.counter for s in samples] == list(step.counters % 256)
    assert not link.exists()


def _gt(root: Path) -> np.ndarray:
    return np.loadtxt(root / "mav0" / "state_groundtruth_estimate0" / "data.csv", delimiter=",")


@pytest.mark.parametrize("name", ["pool_lin2", "pool_rot4"])
def test_exported_pool_sequence_matches_table_9_1(tmp_path: Path, name: str) -> None:
    eng = SimEngine.from_name(name, render=False)
    summary = export_scenario(eng, tmp_path, "euroc")
    gt = _gt(summary.path)
    length, duration = TABLE_9_1[name]
    span = (gt[-1, 0] - gt[0, 0]) * 1e-9 + 1.0 / eng.rate_hz
    assert span == pytest.approx(duration, rel=0.05)
    assert path_length(gt[:, 1:4]) == pytest.approx(length, rel=0.05)
    imu = np.loadtxt(summary.path / "mav0" / "imu0" / "data.csv", delimiter=",")
    assert imu.shape == (gt.shape[0], 7)
    assert np.all(np.diff(imu[:, 0]) == 8_000_000)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TABLE_9_1))
def test_all_nine_exported_pool_sequences_match_table_9_1(tmp_path: Path, name: str) -> None:
    eng = SimEngine.from_name(name, render=False)
    gt = _gt(export_scenario(eng, tmp_path, "euroc").path)
    length, duration = TABLE_9_1[name]
    assert (gt[-1, 0] - gt[0, 0]) * 1e-9 == pytest.approx(duration, rel=0.05)
    assert path_length(gt[:, 1:4]) == pytest.approx(length, rel=0.05)


def test_euroc_export_with_images_and_truth(tmp_path: Path) -> None:
    scn, path = load_scenario("pipe_field")
    scn = scn.model_copy(update={"camera": scn.camera.model_copy(update={"preset": "quarter"})})
    eng = SimEngine(scn, path)
    s = export_scenario(eng, tmp_path, "euroc", duration_s=1.0,
                        twist_b=np.array([0.3, 0, 0, 0, 0, 0.1]))
    mav = s.path / "mav0"
    assert s.frames == 21 and s.imu_samples == 125
    rows = [r.split(",") for r in (mav / "cam0" / "data.csv").read_text().splitlines()[1:]]
    stamps = np.array([int(r[0]) for r in rows])
    assert len(rows) == 21 and all(r[1] == f"{r[0]}.png" for r in rows)
    assert np.all(np.diff(stamps) == 48_000_000)
    img = cv2.imread(str(mav / "cam1" / "data" / f"{stamps[3]}.png"))
    assert img.shape == (120, 161, 3)
    depth = cv2.imread(str(mav / "truth" / "depth0" / f"{stamps[3]}.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.max() > 1000
    yaml = (mav / "cam0" / "sensor.yaml").read_text()
    assert "distortion_model: radial-tangential" in yaml and "resolution: [161, 120]" in yaml
    assert "gyroscope_noise_density: 4e-05" in (s.path / "imu.yaml").read_text()
    links = np.loadtxt(mav / "truth" / "links.csv", delimiter=",")
    assert links.shape == (21 * 10, 9)
    gt = _gt(s.path)
    assert gt[-1, 1] - gt[0, 1] > 0.2  # the commanded surge moved the vehicle
    assert (mav / "truth" / "pipes.json").exists()
    dep = np.loadtxt(mav / "depth0" / "data.csv", delimiter=",")
    assert dep[:, 1] == pytest.approx(gt[:, 3], abs=0.05)


def test_mcap_export_is_readable(tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    scn, path = load_scenario("pool_lin1")
    scn = scn.model_copy(update={"camera": scn.camera.model_copy(update={"preset": "quarter"})})
    s = export_scenario(SimEngine(scn, path), tmp_path, "mcap", duration_s=0.5)
    counts: dict[str, int] = {}
    with s.path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/cam0/image_raw":
                assert msg.width == 161 and msg.encoding == "rgb8"
    assert counts["/imu0"] == 62 and counts["/depth0"] == 62
    assert counts["/cam0/image_raw"] == counts["/cam1/image_raw"] == 11
    assert counts["/ground_truth/pose"] == 62


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    sim_cli.register(p.add_subparsers(dest="command"))
    return p


def test_cli_export_and_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _parser()
    args = p.parse_args(["sim", "export", "--scenario", "pool_rot1", "--out", str(tmp_path),
                         "--duration", "0.2", "--no-images"])
    assert args.func(args) == 0
    assert "25 IMU samples" in capsys.readouterr().out
    assert (tmp_path / "pool_rot1" / "mav0" / "imu0" / "data.csv").exists()
    for bad in (["--format", "bag"], ["--duration", "-1"], ["--twist", "1,2"]):
        args = p.parse_args(["sim", "export", "--scenario", "pool_rot1", "--out",
                             str(tmp_path), *bad])
        assert args.func(args) == 2
    args = p.parse_args(["sim", "export", "--scenario", "nope", "--out", str(tmp_path)])
    assert args.func(args) == 2
    assert "no such scenario" in capsys.readouterr().err


def test_cli_list_and_render(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = _parser()
    args = p.parse_args(["sim", "list"])
    assert args.func(args) == 0
    assert "pipe_field" in capsys.readouterr().out
    out = tmp_path / "f.png"
    args = p.parse_args(["sim", "render", "--scenario", "pool_lin1", "--out", str(out),
                         "--time", "1.0"])
    assert args.func(args) == 0
    assert cv2.imread(str(out)).shape == (482, 644, 3)
