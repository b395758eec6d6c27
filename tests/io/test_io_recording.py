"""Recorder, MCAP layout and repair: real files in tmp_path, real subprocess crashes."""

from __future__ import annotations

import asyncio
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from iohelpers import imu_sample, make_ctx, read_messages, stereo_frame, stop_task
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from usm_autonomy.core import messages as m
from usm_autonomy.core import topics as T
from usm_autonomy.core.bus import Fifo, Topic
from usm_autonomy.io import cdr
from usm_autonomy.io.channels import LayoutDecoder, RecordingLayout
from usm_autonomy.io.cli import build_io_parser
from usm_autonomy.io.jsoncodec import decode_message, encode_message
from usm_autonomy.io.recorder import RecorderNode
from usm_autonomy.io.repair import RepairError, repair, scan
from usm_autonomy.io.settings import RecordingSection

HERE = Path(__file__).resolve().parent


def _odom(t_ns: int, k: float) -> m.Odometry:
    q = np.array([np.cos(k / 2), 0.0, 0.0, np.sin(k / 2)])
    return m.Odometry(
        t_ns,
        "map",
        np.array([k, 2 * k, -k]),
        q,
        np.array([0.3, 0.1, 0.0]),
        covariance=np.eye(6) * 0.01,
        gyro_bias_rad_s=np.array([1e-4, 0, 0]),
        T_ned_map=np.eye(4),
    )


async def _record(tmp: Path, n_imu: int = 120, **kw: object) -> RecorderNode:
    ctx, clock = make_ctx()
    rec = RecorderNode(ctx, RecordingSection(enabled=True, **kw), directory=tmp, rescan_s=0.05)
    await rec.configure()
    task = asyncio.create_task(rec.run())
    await asyncio.sleep(0)
    bus = ctx.bus
    for i in range(n_imu):
        clock.advance(8_000_000)
        t = clock.now_ns()
        bus.publish(T.IMU, imu_sample(i, t))
        if i % 6 == 0:
            bus.publish(T.STEREO, stereo_frame(i // 6, t))
        if i % 10 == 0:
            bus.publish(T.ODOMETRY, _odom(t, i / 100))
            bus.publish(T.DEPTH, m.DepthSample(t, 10.0 + i / 1000, float("nan")))
        if i % 40 == 0:
            bus.publish(T.MISSION_STATE, m.MissionState(t, "DP", "IDLE", "start_mission"))
            bus.publish(T.SLAM_STATE, m.SlamState(t, m.SlamStatus.TRACKING, "ok"))
        if i % 20 == 0:
            await asyncio.sleep(0.02)  # lets wall-time chunks close
        else:
            await asyncio.sleep(0)
    await stop_task(task)
    await rec.stop()
    return rec


def _decode_all(path: Path) -> list[tuple[str, object]]:
    dec = LayoutDecoder()
    out = []
    with path.open("rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(log_time_order=True):
            for meta, bm in dec.feed(
                dict(ch.metadata), ch.message_encoding, msg.data, msg.sequence
            ):
                out.append((meta["bus_topic"], bm))
    for meta, bm in dec.finish():
        out.append((meta["bus_topic"], bm))
    return out


def _eq(a: object, b: object) -> bool:
    return encode_message(a) == encode_message(b)


def test_json_codec_round_trip_is_exact() -> None:
    o = _odom(5, 0.3)
    o2 = decode_message(m.Odometry, json.loads(encode_message(o)))
    assert _eq(o, o2) and o2.covariance.dtype == np.float64
    s = m.SlamState(1, m.SlamStatus.LOST, "x")
    assert decode_message(m.SlamState, json.loads(encode_message(s))).status is m.SlamStatus.LOST
    d = m.DepthSample(3, 1.0, float("nan"))
    doc = encode_message(d)
    assert b"NaN" not in doc  # strict JSON
    assert np.isnan(decode_message(m.DepthSample, json.loads(doc)).voltage_v)
    mp = m.MapPoints(1, "map", np.arange(500), np.random.default_rng(0).normal(size=(500, 3)))
    mp2 = decode_message(m.MapPoints, json.loads(encode_message(mp)))
    assert np.array_equal(mp.p_m, mp2.p_m) and mp2.ids.dtype == np.int64


def test_cdr_mappings_decode_with_independent_decoder() -> None:
    s = imu_sample(3, 1_700_000_000_123_456_789)
    back = cdr.cdr_to_imu(cdr.imu_to_cdr(s), s.counter, s.temperature_c, s.status)
    assert _eq(s, back)
    img = np.arange(12 * 7, dtype=np.uint8).reshape(12, 7)
    t, frame, img2 = cdr.cdr_to_image(cdr.image_to_cdr(img, 42, "cam_left"))
    assert (t, frame) == (42, "cam_left") and np.array_equal(img, img2)
    # the recorder's zero-copy image encoding is byte-identical to rosbags'
    for im, fid in ((img, "cam_left"), (np.zeros((3, 5, 3), np.uint8) + 7, "x"), (img, "")):
        head, pixels = cdr.image_cdr_parts(im, 1_700_000_000_123_456_789, fid)
        assert head + bytes(pixels) == cdr.image_to_cdr(im, 1_700_000_000_123_456_789, fid)
    o = _odom(10, 0.7)
    o2 = cdr.cdr_to_odometry(cdr.odometry_to_cdr(o))
    assert np.allclose(o2.v_m_s, o.v_m_s, atol=1e-12) and np.allclose(o2.p_m, o.p_m)
    mp = m.MapPoints(1, "map", np.arange(4), np.arange(12.0).reshape(4, 3))
    _, _, xyz = cdr.cdr_to_points(cdr.map_points_to_cdr(mp))
    assert np.allclose(xyz, mp.p_m)
    with pytest.raises(cdr.CdrError, match="uint8"):
        cdr.image_to_cdr(np.zeros((3, 3), np.float32), 0, "x")
    with pytest.raises(cdr.CdrError, match="range"):
        cdr.imu_to_cdr(imu_sample(0, -5))


async def test_recording_channels_schemas_and_exact_round_trip(tmp_path: Path) -> None:
    rec = await _record(tmp_path)
    files = rec.writer.stats.files
    assert len(files) == 1 and rec.writer.stats.dropped == 0
    with files[0].open("rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        summ = r.get_summary()
        assert summ is not None
        chans = {c.topic: c for c in summ.channels.values()}
        schemas = summ.schemas
        assert schemas[chans["sensors/imu"].schema_id].name == "sensor_msgs/msg/Imu"
        assert schemas[chans["sensors/imu"].schema_id].encoding == "ros2msg"
        assert schemas[chans["sensors/stereo/left"].schema_id].name == "sensor_msgs/msg/Image"
        assert schemas[chans["slam/odometry/ros"].schema_id].name == "nav_msgs/msg/Odometry"
        assert schemas[chans["/tf"].schema_id].name == "tf2_msgs/msg/TFMessage"
        assert chans["mission/state"].message_encoding == "json"
        assert schemas[chans["mission/state"].schema_id].encoding == "jsonschema"
        assert summ.statistics is not None and len(summ.chunk_indexes) >= 2
        assert all(ci.compression in ("zstd", "") for ci in summ.chunk_indexes)
        meta = {x.name: x.metadata for x in r.iter_metadata()}
        assert meta["usm_recording"]["format_version"] == "1"
        # mcap-ros2-support decodes our CDR with the embedded schemas
        imu = [d for _, c, _, d in r.iter_decoded_messages(topics=["sensors/imu"])]
        assert len(imu) == 120 and imu[5].angular_velocity.z == pytest.approx(0.1 + 5e-3 / 7)
    got = _decode_all(files[0])
    imus = [x for t, x in got if t == "sensors/imu"]
    assert [s.counter for s in imus] == list(range(120))
    assert all(_eq(s, imu_sample(i, s.t_ns)) for i, s in enumerate(imus))
    frames = [x for t, x in got if t == "sensors/stereo"]
    assert len(frames) == 20
    for f in frames:
        ref = stereo_frame(f.seq, f.t_ns)
        assert np.array_equal(f.left, ref.left)
        assert (f.right is None) == (ref.right is None)
    odo = [x for t, x in got if t == "slam/odometry"]
    assert len(odo) == 12 and _eq(odo[3], _odom(odo[3].t_ns, 0.3))
    states = [x for t, x in got if t == "slam/state"]
    assert states[0].status is m.SlamStatus.TRACKING
    # fsync on every mission-state change plus the final one
    assert rec.writer.stats.fsyncs >= 4


async def test_rotation_by_size_and_new_topics(tmp_path: Path) -> None:
    ctx, clock = make_ctx()
    extra: Topic[m.Event] = Topic("test/extra", m.Event, Fifo(16))
    rec = RecorderNode(
        ctx,
        RecordingSection(enabled=True, rotate_mb=0.02, chunk_s=0.01),
        directory=tmp_path,
        prefix="../../escape",  # a vehicle name is a file-name prefix, never a path
        rescan_s=0.02,
    )
    await rec.configure()
    task = asyncio.create_task(rec.run())
    for i in range(40):
        clock.advance(50_000_000)
        ctx.bus.publish(T.STEREO, stereo_frame(i, clock.now_ns()))
        ctx.bus.publish(extra, m.Event(clock.now_ns(), "test", "e", str(i)))
        await asyncio.sleep(0.01)
    await stop_task(task)
    await rec.stop()
    files = rec.writer.stats.files
    assert len(files) >= 3 and all(p.parent == tmp_path for p in files)
    total = 0
    for p in files:
        with p.open("rb") as f:
            r = make_reader(f)
            assert r.get_summary() is not None  # each segment is a finished file
        total += sum(1 for t, _, _ in read_messages(p) if t == "sensors/stereo/left")
    assert total == 40
    assert any(t == "test/extra" for p in files for t, _, _ in read_messages(p))


class _FailingFile:
    """A real file whose writes start failing with ENOSPC after ``budget`` bytes."""

    def __init__(self, path: Path, budget: int) -> None:
        self._f = path.open("xb")
        self._left = budget

    def write(self, b: bytes) -> int:
        if len(b) > self._left:
            self._f.write(bytes(b[: self._left]))
            self._left = 0
            raise OSError(28, "No space left on device")
        self._left -= len(b)
        return self._f.write(b)

    def flush(self) -> None:
        self._f.flush()

    def fileno(self) -> int:
        return self._f.fileno()

    def close(self) -> None:
        self._f.close()


async def test_disk_full_stops_recording_reports_health_keeps_running(tmp_path: Path) -> None:
    ctx, clock = make_ctx()
    health = ctx.bus.subscribe(T.HEALTH)
    rec = RecorderNode(
        ctx,
        RecordingSection(enabled=True, chunk_s=0.01, chunk_max_mb=0.03),
        directory=tmp_path,
        rescan_s=0.02,
        opener=lambda p: _FailingFile(p, 60_000),
    )
    await rec.configure()
    task = asyncio.create_task(rec.run())
    for i in range(60):
        clock.advance(50_000_000)
        ctx.bus.publish(T.STEREO, stereo_frame(i, clock.now_ns(), 96, 128))
        await asyncio.sleep(0.01)
    await asyncio.wait_for(task, 2.0)  # the node ends normally, it does not raise
    await rec.stop()
    levels = [(h.level, h.message) for h in health.drain() if h.source == "recorder"]
    assert levels[-1][0] is m.HealthLevel.FAILED and "No space left" in levels[-1][1]
    ctx.bus.publish(T.IMU, imu_sample(0, clock.now_ns()))  # the bus still works
    report, _ = scan(rec.writer.stats.files[0])
    assert report.chunks_ok >= 1 and not report.complete


def _free_space_case(tmp: Path, kind: str) -> dict[str, object]:
    script = HERE / "iohelpers_procs.py"
    env = dict(os.environ, PYTHONPATH=str(HERE.parents[1]))

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (150_000, 150_000))

    proc = subprocess.run(
        [sys.executable, str(script), "fill", str(tmp), kind],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        preexec_fn=limit if kind == "fsize" else None,
    )
    assert proc.returncode == 0, proc.stderr
    result: dict[str, object] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def test_file_size_limit_is_a_real_write_error_and_the_process_survives(tmp_path: Path) -> None:
    """RLIMIT_FSIZE makes the kernel refuse writes (EFBIG) at a real file boundary."""
    res = _free_space_case(tmp_path, "fsize")
    assert res["failed"] and "File too large" in str(res["error"])
    assert res["health"] == "FAILED" and res["loop_alive"]
    assert res["chunks_ok"] >= 1


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("mount") is None, reason="needs root")
def test_full_tmpfs(tmp_path: Path) -> None:
    mnt = tmp_path / "small"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        res = _free_space_case(mnt, "enospc")
        assert res["failed"] and "No space left" in str(res["error"])
        assert res["health"] == "FAILED" and res["loop_alive"]
        for f in mnt.iterdir():
            f.unlink()
        res2 = _free_space_case(mnt / "again", "minfree")
        assert res2["failed"] and "min_free_mb" in str(res2["error"])
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_crash_loses_at_most_the_open_chunk_and_repair_recovers(tmp_path: Path) -> None:
    script = HERE / "iohelpers_procs.py"
    env = dict(os.environ, PYTHONPATH=str(HERE.parents[1]))
    proc = subprocess.run(
        [sys.executable, str(script), "crash", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    path = Path(info["file"])
    with pytest.raises(Exception):  # noqa: B017 - the unfinished file has no footer
        with path.open("rb") as f:
            list(make_reader(f).iter_messages())
    out = tmp_path / "fixed.mcap"
    report = repair(path, out)
    assert not report.complete and report.chunks_corrupt == 0
    counters = [imu.counter for t, imu in _decode_all(out) if t == "sensors/imu"]
    # Everything in closed chunks is back, in order; only the open chunk was lost.
    assert counters[: info["closed"]] == list(range(info["closed"]))
    assert len(counters) <= info["published"]
    assert info["published"] - len(counters) <= info["open_chunk"]
    with pytest.raises(RepairError, match="complete"):
        repair(out, tmp_path / "again.mcap")


async def test_truncation_anywhere_recovers_every_complete_chunk(tmp_path: Path) -> None:
    rec = await _record(tmp_path / "rec", chunk_s=0.005)
    src = rec.writer.stats.files[0]
    data = src.read_bytes()
    with src.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes  # type: ignore[union-attr]
    assert len(chunks) >= 3
    total = sum(1 for _ in read_messages(src))
    _, full = scan(src, keep_messages=True)
    cuts = [
        chunks[1].chunk_start_offset + 40,  # inside chunk 1
        chunks[2].chunk_start_offset,  # exactly at a chunk boundary
        len(data) - 30,
    ]  # inside the summary
    for k, cut in enumerate(cuts):
        p = tmp_path / f"cut{k}.mcap"
        p.write_bytes(data[:cut])
        report = repair(p, tmp_path / f"cut{k}.fixed.mcap")
        assert report.truncated_at is not None
        n_ok = sum(1 for ci in chunks if ci.chunk_start_offset + ci.chunk_length <= cut)
        assert report.chunks_ok == n_ok
        fixed = read_messages(tmp_path / f"cut{k}.fixed.mcap")
        assert len(fixed) == sum(1 for rm in full if rm.chunk < n_ok)
        if k == 2:
            assert len(fixed) == total
    # a corrupted chunk in the middle is skipped, later chunks survive
    bad = bytearray(data)
    mid = chunks[1].chunk_start_offset + chunks[1].chunk_length - 20
    bad[mid] ^= 0xFF
    p = tmp_path / "corrupt.mcap"
    p.write_bytes(bytes(bad))
    report = repair(p, tmp_path / "corrupt.fixed.mcap", force=True)
    assert report.chunks_corrupt == 1 and report.chunks_ok == len(chunks) - 1
    with pytest.raises(RepairError, match="not an MCAP"):
        (tmp_path / "junk.mcap").write_bytes(b"hello world, not mcap")
        repair(tmp_path / "junk.mcap")


async def test_cli_recording_repair_and_info(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = await _record(tmp_path / "rec", n_imu=60, chunk_s=0.005)
    src = rec.writer.stats.files[0]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    parser = build_io_parser()
    args = parser.parse_args(["recording", "repair", str(cut)])
    assert args.func(args) == 0
    assert "recovered" in capsys.readouterr().out
    assert (tmp_path / "cut.repaired.mcap").is_file()
    args = parser.parse_args(["recording", "repair", str(tmp_path / "missing.mcap")])
    assert args.func(args) == 2
    assert "no such file" in capsys.readouterr().err
    args = parser.parse_args(["recording", "info", str(src)])
    assert args.func(args) == 0
    assert "sensors/imu" in capsys.readouterr().out


def test_layout_rejects_bad_messages_with_the_topic_named() -> None:
    lay = RecordingLayout()
    bad = m.StereoFrame(1, -1, np.zeros((2, 2), np.uint8), None)
    with pytest.raises(ValueError, match="sensors/stereo"):
        lay.encode(T.STEREO, bad)


def _samples() -> list[tuple[Topic[object], object]]:
    rng = np.random.default_rng(3)
    img = rng.integers(0, 255, (6, 8), dtype=np.uint8)
    return [
        (T.IMU, imu_sample(2**32 + 5, 10)),  # counter beyond MCAP's 32-bit sequence
        (T.DEPTH, m.DepthSample(11, 3.25, 1.5)),
        (T.STEREO, m.StereoFrame(12, 4, img, img[::-1].copy())),
        (T.ODOMETRY, _odom(13, 0.2)),
        (T.SLAM_STATE, m.SlamState(14, m.SlamStatus.RELOCALISED, "loop")),
        (T.KEYFRAME, m.Keyframe(15, 3, np.eye(4), np.arange(5), img)),
        (
            T.MAP_POINTS,
            m.MapPoints(
                16,
                "map",
                np.arange(3),
                rng.normal(size=(3, 3)),
                np.array([1, -1, 2]),
                np.array([0.5, np.nan, 1.0]),
            ),
        ),
        (
            T.DETECTIONS,
            m.Detections(17, 4, np.ones((2, 4)), np.array([1, 2]), np.array([0.9, 0.8]), "yolo"),
        ),
        (T.OCCUPANCY, m.OccupancyUpdate(18, 0.1, np.zeros((2, 3)), np.array([True, False]))),
        (T.GOAL, m.Goal(19, np.array([1.0, 2.0, 3.0]))),
        (T.PATH, m.Path(20, 7, np.arange(9.0).reshape(3, 3), 0.4)),
        (T.CMD_VELOCITY, m.VelocityCommand(21, np.arange(6.0), np.zeros(9), "move")),
        (T.MISSION_STATE, m.MissionState(22, "DP", "IDLE", "hold")),
        (T.HEALTH, m.Health(23, "slam", m.HealthLevel.DEGRADED, "lost", 2)),
        (T.LOOP_LAG, m.LoopLag(24, 0.1, 2.0, 3.0, 100)),
        (T.EVENTS, m.Event(25, "slam", "lost", "few features")),
    ]


def test_every_core_message_type_round_trips_through_the_layout() -> None:
    lay = RecordingLayout()
    dec = LayoutDecoder()
    out = []
    for topic, msg in _samples():
        for r in lay.encode(topic, msg):
            data = b"".join(r.data) if isinstance(r.data, tuple) else bytes(r.data)
            out.extend(dec.feed(r.channel.meta, r.channel.message_encoding, data, r.sequence))
    out.extend(dec.finish())
    got = [(meta["bus_topic"], msg) for meta, msg in out]
    want = [(t.name, msg) for t, msg in _samples()]
    assert [g[0] for g in got] == [w[0] for w in want]
    for (_, a), (_, b) in zip(got, want, strict=True):
        assert type(a) is type(b) and _eq(a, b)
    health = [b for _, b in got if isinstance(b, m.Health)][0]
    assert health.level is m.HealthLevel.DEGRADED
