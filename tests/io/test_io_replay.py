"""Replay: determinism of re-run nodes, exact topic reproduction, bags, EuRoC, bad input."""

from __future__ import annotations

import asyncio
import hashlib
import time
from pathlib import Path

import numpy as np
import pytest
from iohelpers import DeadReckoner, imu_sample, make_ctx, read_messages, stereo_frame

from usm_autonomy.core import messages as m
from usm_autonomy.core import topics as T
from usm_autonomy.core.node import Node, NodeContext, Supervisor
from usm_autonomy.io.cli import build_io_parser
from usm_autonomy.io.mcapwriter import McapChunkWriter
from usm_autonomy.io.recorder import RecorderNode
from usm_autonomy.io.replay import ReplayError, ReplayOptions, replay
from usm_autonomy.io.settings import RecordingSection
from usm_autonomy.io.sources import SourceError, open_source

FACTORIES = {"dr": lambda cfg, ctx: [DeadReckoner(ctx)]}


async def _original_run(out: Path, n: int = 250) -> Path:
    """A 'daemon' run: IMU + stereo publishers, the deterministic node, the recorder."""
    ctx, clock = make_ctx()
    sup = Supervisor(ctx)
    rec = RecorderNode(ctx, RecordingSection(enabled=True, chunk_s=0.05), directory=out)
    node = DeadReckoner(ctx)
    for x in (rec, node):
        sup.add(x)
        await x.configure()
        sup.start(x)
    await asyncio.sleep(0)
    for i in range(n):
        clock.advance(8_000_000)
        ctx.bus.publish(T.IMU, imu_sample(i, clock.now_ns()))
        if i % 6 == 0:
            ctx.bus.publish(T.STEREO, stereo_frame(i // 6, clock.now_ns()))
            ctx.bus.publish(T.DEPTH, m.DepthSample(clock.now_ns(), 12.0 + i * 1e-3))
        for _ in range(3):
            await asyncio.sleep(0)
    await asyncio.sleep(0.01)
    await sup.stop_all()
    return rec.writer.stats.files[0]


async def test_replay_rerun_node_reproduces_outputs_bit_for_bit(tmp_path: Path) -> None:
    original = await _original_run(tmp_path / "a")
    src = open_source(original)
    summary = await replay(
        src,
        ReplayOptions(nodes=["dr"], output_dir=tmp_path / "b"),
        cfg=object(),
        factories=FACTORIES,
    )
    assert summary.nodes == ["dead_reckoner"] and summary.per_topic["sensors/imu"] == 250
    assert "slam/odometry" not in summary.per_topic  # recorded outputs are not fed back
    a = read_messages(original, ["slam/odometry"])
    b = read_messages(summary.files[0], ["slam/odometry"])
    assert len(a) == 250
    assert [d for _, _, d in a] == [d for _, _, d in b]  # identical JSON bytes
    assert [t for _, t, _ in a] == [t for _, t, _ in b]  # and log times (replay clock)
    # the sensor streams themselves come back byte-identical too
    for ch in ("sensors/imu", "sensors/stereo/left", "sensors/stereo/right", "sensors/depth"):
        assert read_messages(original, [ch]) == read_messages(summary.files[0], [ch])


async def test_replay_window_rate_and_all_topics(tmp_path: Path) -> None:
    original = await _original_run(tmp_path / "a", n=125)  # 1 s of vehicle time
    src = open_source(original)
    w0 = time.perf_counter()
    s = await replay(
        src, ReplayOptions(rate=2.0, t_from_s=0.2, t_to_s=0.6, output_dir=tmp_path / "c")
    )
    wall = time.perf_counter() - w0
    assert 0.35 <= s.sim_s <= 0.4
    assert wall >= s.sim_s / 2.0 * 0.9  # paced: cannot be faster than the rate allows
    assert 45 <= s.per_topic["sensors/imu"] <= 51
    assert s.per_topic["slam/odometry"] >= 45  # without --nodes every topic is fed
    with pytest.raises(ReplayError, match="unknown node"):
        await replay(src, ReplayOptions(nodes=["nope"]), cfg=object(), factories=FACTORIES)
    with pytest.raises(ReplayError, match="empty time window"):
        await replay(src, ReplayOptions(t_from_s=0.8, t_to_s=0.1))


def test_replay_refuses_newer_format_and_truncated_files(tmp_path: Path) -> None:
    p = tmp_path / "future.mcap"
    with p.open("wb") as f:
        w = McapChunkWriter(f)
        w.add_metadata("usm_recording", {"format_version": "99"})
        w.finish()
    with pytest.raises(SourceError, match="version 99 is newer"):
        open_source(p)
    t = tmp_path / "trunc.mcap"
    t.write_bytes(p.read_bytes()[:-40])
    with pytest.raises(SourceError, match="recording repair"):
        open_source(t)
    with pytest.raises(SourceError, match="no such file"):
        open_source(tmp_path / "missing.mcap")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(SourceError, match="unknown recording type"):
        open_source(tmp_path / "x.txt")


def _ros_msgs(ts: object, ros1: bool) -> tuple[object, object]:
    T_ = ts.types  # type: ignore[attr-defined]
    hdr_kw = {"seq": 0} if ros1 else {}

    def hdr(t_ns: int, frame: str) -> object:
        stamp = T_["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        return T_["std_msgs/msg/Header"](**hdr_kw, stamp=stamp, frame_id=frame)

    def imu(i: int, t_ns: int) -> object:
        V = T_["geometry_msgs/msg/Vector3"]
        return T_["sensor_msgs/msg/Imu"](
            header=hdr(t_ns, "imu"),
            orientation=T_["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.zeros(9),
            angular_velocity=V(x=0.1 * i, y=0.0, z=0.0),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=V(x=0.0, y=0.0, z=9.81),
            linear_acceleration_covariance=np.zeros(9),
        )

    def image(t_ns: int, val: int) -> object:
        return T_["sensor_msgs/msg/Image"](
            header=hdr(t_ns, "cam"),
            height=4,
            width=6,
            encoding="mono8",
            is_bigendian=0,
            step=6,
            data=np.full(24, val, np.uint8),
        )

    return imu, image


def _write_bag(path: Path, ros1: bool) -> None:
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    imu, image = _ros_msgs(ts, ros1)
    if ros1:
        from rosbags.rosbag1 import Writer

        w = Writer(path)
        ser = ts.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer

        w = Writer(path, version=9)
        ser = ts.serialize_cdr
    with w:
        ci = w.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)
        cl = w.add_connection("/cam0/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        cr = w.add_connection("/cam1/image_raw", "sensor_msgs/msg/Image", typestore=ts)
        t0 = 1_600_000_000_000_000_000
        for i in range(30):
            t = t0 + i * 8_000_000
            w.write(ci, t, ser(imu(i, t), "sensor_msgs/msg/Imu"))
            if i % 6 == 0:
                w.write(cl, t, ser(image(t, i), "sensor_msgs/msg/Image"))
                w.write(cr, t + 1, ser(image(t, 200 + i), "sensor_msgs/msg/Image"))


@pytest.mark.parametrize("ros1", [True, False], ids=["ros1-bag", "rosbag2"])
async def test_replay_ros_bags(tmp_path: Path, ros1: bool) -> None:
    path = tmp_path / ("x.bag" if ros1 else "bag2")
    _write_bag(path, ros1)
    src = open_source(path)
    items = list(src.items())
    imus = [x.msg for x in items if x.topic is T.IMU]
    frames = [x.msg for x in items if x.topic is T.STEREO]
    assert len(imus) == 30 and imus[3].omega_rad_s[0] == pytest.approx(0.3)
    assert len(frames) == 5 and frames[1].left[0, 0] == 6 and frames[1].right[0, 0] == 206
    s = await replay(src, ReplayOptions(output_dir=tmp_path / "out"))
    assert s.per_topic == {"sensors/imu": 30, "sensors/stereo": 5}
    assert len(read_messages(s.files[0], ["sensors/stereo/right"])) == 5


async def test_replay_euroc_folder(tmp_path: Path) -> None:
    import cv2

    root = tmp_path / "MH_test" / "mav0"
    (root / "imu0").mkdir(parents=True)
    lines = [
        "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
        "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"
    ]
    t0 = 1_403_636_579_758_555_392
    for i in range(40):
        lines.append(f"{t0 + i * 5_000_000},0.1,{i * 0.01},-0.2,9.7,0.1,0.3")
    (root / "imu0" / "data.csv").write_text("\n".join(lines) + "\n")
    for cam, val in (("cam0", 50), ("cam1", 150)):
        (root / cam / "data").mkdir(parents=True)
        rows = ["#timestamp [ns],filename"]
        for k in range(4):
            t = t0 + k * 50_000_000
            cv2.imwrite(str(root / cam / "data" / f"{t}.png"), np.full((8, 10), val + k, np.uint8))
            rows.append(f"{t},{t}.png")
        (root / cam / "data.csv").write_text("\n".join(rows) + "\n")
    src = open_source(tmp_path / "MH_test")
    s = await replay(src, ReplayOptions(output_dir=None, progress=True))
    assert s.per_topic == {"sensors/imu": 40, "sensors/stereo": 4}
    items = list(src.items())
    fr = [x.msg for x in items if x.topic is T.STEREO]
    assert fr[2].left[0, 0] == 52 and fr[2].right[0, 0] == 152 and fr[2].t_ns == t0 + 10**8
    (root / "imu0" / "data.csv").write_text("#h\n1,2,3\n")
    with pytest.raises(SourceError, match="columns"):
        open_source(tmp_path / "MH_test")


async def test_replay_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    original = await _original_run(tmp_path / "a", n=60)
    parser = build_io_parser()
    args = parser.parse_args(
        ["replay", str(original), "--output", str(tmp_path / "o"), "--json", "--no-progress"]
    )
    rc = await asyncio.to_thread(args.func, args)
    assert rc == 0
    out = capsys.readouterr().out
    assert '"sensors/imu": 60' in out and "replay_" in out
    args = parser.parse_args(["replay", str(tmp_path / "nothing"), "--no-progress"])
    assert await asyncio.to_thread(args.func, args) == 2
    assert "no such file" in capsys.readouterr().err
    args = parser.parse_args(["replay", str(original), "--rate", "0"])
    assert await asyncio.to_thread(args.func, args) == 2


class FrameHasher(Node):
    """Works on each stereo frame in a worker thread (like SLAM), publishes a digest per frame."""

    name = "frame_hasher"

    def __init__(self, ctx: NodeContext) -> None:
        super().__init__(ctx)
        self._sub = ctx.bus.subscribe(T.STEREO)

    @staticmethod
    def _digest(f: m.StereoFrame) -> str:
        time.sleep(0.004)  # the work takes a while; the GIL is free meanwhile
        return hashlib.sha1(f.left.tobytes()).hexdigest()[:16]

    async def run(self) -> None:
        async for f in self._sub:
            d = await self.ctx.workers.run(self._digest, f)
            self.ctx.bus.publish(T.EVENTS, m.Event(f.t_ns, "hasher", "frame", f"{f.seq}:{d}"))


async def test_replay_waits_for_nodes_working_in_threads(tmp_path: Path) -> None:
    ctx, clock = make_ctx()
    sup = Supervisor(ctx)
    rec = RecorderNode(ctx, RecordingSection(enabled=True), directory=tmp_path / "a")
    for x in (rec, FrameHasher(ctx)):
        sup.add(x)
        await x.configure()
        sup.start(x)
    for i in range(40):
        clock.advance(48_000_000)
        ctx.bus.publish(T.STEREO, stereo_frame(i, clock.now_ns()))
        for k in range(6):
            ctx.bus.publish(T.IMU, imu_sample(6 * i + k, clock.now_ns() + k))
        await asyncio.sleep(0.012)  # live: the node keeps up
    await asyncio.sleep(0.05)
    await sup.stop_all()
    original = rec.writer.stats.files[0]
    s = await replay(
        open_source(original),
        ReplayOptions(nodes=["hasher"], output_dir=tmp_path / "b"),
        cfg=object(),
        factories={"hasher": lambda cfg, ctx: [FrameHasher(ctx)]},
    )
    a = [d for _, _, d in read_messages(original, ["mission/events"])]
    b = [d for _, _, d in read_messages(s.files[0], ["mission/events"])]
    assert len(a) == 40 and a == b  # every frame processed, none dropped from the Fifo(4)
