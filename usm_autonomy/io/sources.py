"""Replay sources: own MCAP recordings, ROS 1 / ROS 2 bags (rosbags) and EuRoC ASL folders.

Every source yields ``ReplayItem(log_time_ns, topic, msg)`` in log-time order, with ``topic``
the very ``Topic`` object nodes subscribe to. ``open_source(path)`` picks the reader:

- a ``.mcap`` file or a directory of them with the ``usm_recording`` metadata: our own layout
  (``channels.py``), every bus topic restored exactly; a newer ``format_version`` is refused;
  a truncated file is refused with a pointer to ``usm-autonomy recording repair``;
- a ROS 1 ``.bag``, a rosbag2 directory (``metadata.yaml``) or another MCAP with ROS 2 CDR
  channels: ``sensor_msgs/Imu`` -> IMU, ``sensor_msgs/Image`` pairs -> stereo (left/right topic
  names given, or guessed from ``left``/``cam0`` and ``right``/``cam1``),
  ``sensor_msgs/FluidPressure`` -> depth, ``nav_msgs/Odometry`` -> odometry;
- a EuRoC ASL folder (``mav0/imu0/data.csv``, ``mav0/cam0``, ``mav0/cam1``).
"""

from __future__ import annotations

import abc
import heapq
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from usm_autonomy.core import messages as m
from usm_autonomy.core import topics as T
from usm_autonomy.core.bus import Topic
from usm_autonomy.io import cdr
from usm_autonomy.io.channels import (
    FORMAT_VERSION,
    METADATA_NAME,
    LayoutDecoder,
    LayoutError,
    parse_policy,
)
from usm_autonomy.io.jsoncodec import JsonCodecError, resolve_type

__all__ = [
    "SourceError",
    "ReplayItem",
    "Source",
    "McapRecordingSource",
    "RosSource",
    "EurocSource",
    "open_source",
    "TopicResolver",
    "depth_from_pressure",
]

#: Sea-water density [kg/m^3], gravity [m/s^2] and surface pressure [Pa] for bag pressure data.
RHO_SEAWATER = 1025.0
G = 9.81
P_SURFACE_PA = 101_325.0


class SourceError(ValueError):
    """A recording that cannot be replayed (format, version, truncation, content)."""


@dataclass(frozen=True, slots=True)
class ReplayItem:
    log_time_ns: int
    topic: Topic[Any]
    msg: Any


class Source(abc.ABC):
    """Base: ``items()`` in log-time order; ``start_ns``/``end_ns`` bound the log times."""

    description = ""
    start_ns = 0
    end_ns = 0

    @abc.abstractmethod
    def items(self, t0_ns: int | None = None, t1_ns: int | None = None) -> Iterator[ReplayItem]:
        """The recorded messages between ``t0_ns`` and ``t1_ns`` (log time), in order."""


def depth_from_pressure(p_pa: float) -> float:
    """Depth [m] from absolute pressure: (p - p_surface) / (rho g)."""
    return (p_pa - P_SURFACE_PA) / (RHO_SEAWATER * G)


class TopicResolver:
    """Bus topic objects from recording metadata (module reference first, then the catalogue)."""

    def __init__(self) -> None:
        self._by_name: dict[str, Topic[Any]] = {t.name: t for t in T.ALL_TOPICS}

    def resolve(self, meta: dict[str, str]) -> Topic[Any]:
        name = meta["bus_topic"]
        t = self._by_name.get(name)
        if t is not None:
            return t
        ref = meta.get("topic_ref", "")
        if ref:
            import importlib

            mod_name, _, attr = ref.partition(":")
            try:
                cand = getattr(importlib.import_module(mod_name), attr, None)
            except ImportError:
                cand = None
            if isinstance(cand, Topic) and cand.name == name:
                self._by_name[name] = cand
                return cand
        try:
            msg_type = resolve_type(meta["msg_type"])
            policy = parse_policy(meta.get("policy", "latest"))
        except (JsonCodecError, LayoutError) as exc:
            raise SourceError(f"topic {name!r}: {exc}") from None
        t = Topic(name, msg_type, policy)
        self._by_name[name] = t
        return t


# -- own recordings ------------------------------------------------------------------------
class McapRecordingSource(Source):
    """One recording: a ``.mcap`` file or a directory of segment files (name order)."""

    def __init__(self, paths: Sequence[Path]) -> None:
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        if not paths:
            raise SourceError("no MCAP files given")
        self.paths = [Path(p) for p in paths]
        self.resolver = TopicResolver()
        self.meta: dict[str, str] = {}
        starts, ends = [], []
        for p in self.paths:
            with p.open("rb") as f:
                try:
                    reader = make_reader(f)
                    summary = reader.get_summary()
                    meta = {r.name: dict(r.metadata) for r in reader.iter_metadata()}
                except (McapError, EOFError, ValueError, struct.error) as exc:
                    raise SourceError(
                        f"{p}: cannot read the MCAP summary ({type(exc).__name__}: {exc}); a "
                        f"truncated recording needs `usm-autonomy recording repair {p}` first"
                    ) from None
            if summary is None or summary.statistics is None:
                raise SourceError(
                    f"{p}: no summary (truncated?); run `usm-autonomy recording repair {p}`"
                )
            rec = meta.get(METADATA_NAME)
            if rec is None:
                raise SourceError(f"{p}: not a usm-autonomy recording (no {METADATA_NAME!r})")
            try:
                version = int(rec.get("format_version", "0"))
            except ValueError:
                bad = rec.get("format_version")
                raise SourceError(f"{p}: bad format_version {bad!r}") from None
            if version > FORMAT_VERSION:
                raise SourceError(
                    f"{p}: recording format version {version} is newer than this build "
                    f"supports ({FORMAT_VERSION}); update usm-autonomy to replay it"
                )
            self.meta = rec
            if summary.statistics.message_count:
                starts.append(summary.statistics.message_start_time)
                ends.append(summary.statistics.message_end_time)
        self.start_ns = min(starts) if starts else 0
        self.end_ns = max(ends) if ends else 0
        self.description = f"{len(self.paths)} usm MCAP file(s)"

    def items(self, t0_ns: int | None = None, t1_ns: int | None = None) -> Iterator[ReplayItem]:
        from mcap.reader import make_reader

        dec = LayoutDecoder()
        for p in self.paths:
            with p.open("rb") as f:
                reader = make_reader(f)
                for _, ch, msg in reader.iter_messages(
                    log_time_order=True, starting_at=t0_ns, ending_at=t1_ns
                ):
                    meta = dict(ch.metadata)
                    try:
                        done = dec.feed(meta, ch.message_encoding, msg.data, msg.sequence)
                    except (LayoutError, JsonCodecError, cdr.CdrError) as exc:
                        raise SourceError(f"{p}: channel {ch.topic!r}: {exc}") from None
                    for mmeta, bus_msg in done:
                        yield ReplayItem(msg.log_time, self.resolver.resolve(mmeta), bus_msg)
        for mmeta, bus_msg in dec.finish():
            yield ReplayItem(getattr(bus_msg, "t_ns", 0), self.resolver.resolve(mmeta), bus_msg)


# -- ROS bags and foreign MCAP -------------------------------------------------------------
@dataclass
class _StereoPairer:
    """Pairs left/right images with equal stamps (within ``tol_ns``) into StereoFrames."""

    tol_ns: int = 1_000_000
    left: tuple[int, int, Any] | None = None  # (log time, t_ns, image)
    right: tuple[int, int, Any] | None = None
    seq: int = 0
    out: list[tuple[int, m.StereoFrame]] = field(default_factory=list)

    def _emit(self, log_t: int, t_ns: int, left: Any, right: Any) -> None:
        self.out.append((log_t, m.StereoFrame(t_ns, self.seq, left, right)))
        self.seq += 1

    def add(self, side: str, log_t: int, t_ns: int, img: Any) -> None:
        if side == "left":
            if self.left is not None:
                self._emit(*self.left[:2], self.left[2], None)
            self.left = (log_t, t_ns, img)
        else:
            self.right = (log_t, t_ns, img)
        lft, rgt = self.left, self.right
        if lft is not None and rgt is not None:
            if abs(lft[1] - rgt[1]) <= self.tol_ns:
                self._emit(max(lft[0], rgt[0]), lft[1], lft[2], rgt[2])
                self.left = self.right = None
            elif rgt[1] < lft[1]:
                self.right = None  # a right image older than the pending left: unmatched

    def finish(self) -> None:
        if self.left is not None:
            self._emit(self.left[0], self.left[1], self.left[2], None)
            self.left = None


def _guess_side(topic: str, left: str | None, right: str | None) -> str | None:
    if left or right:
        return "left" if topic == left else ("right" if topic == right else None)
    t = topic.lower()
    if "left" in t or "cam0" in t:
        return "left"
    if "right" in t or "cam1" in t:
        return "right"
    return None


class RosSource(Source):
    """ROS 1 bag, rosbag2 directory, or a ROS 2 CDR MCAP file, through ``rosbags``."""

    def __init__(
        self, path: Path, left_topic: str | None = None, right_topic: str | None = None
    ) -> None:
        self.path = Path(path)
        self.left_topic, self.right_topic = left_topic, right_topic
        self._mcap = self.path.is_file() and self.path.suffix == ".mcap"
        if self._mcap:
            from mcap.reader import make_reader

            with self.path.open("rb") as f:
                st = make_reader(f).get_summary()
            if st is None or st.statistics is None:
                raise SourceError(f"{self.path}: MCAP without summary (truncated?)")
            self.start_ns = st.statistics.message_start_time
            self.end_ns = st.statistics.message_end_time
            self.description = "ROS 2 MCAP file"
        else:
            from rosbags.highlevel import AnyReader, AnyReaderError

            try:
                with AnyReader([self.path], default_typestore=cdr.typestore()) as r:
                    self.start_ns, self.end_ns = int(r.start_time), int(r.end_time)
                    self.description = f"ROS bag with {len(r.connections)} connections"
            except (AnyReaderError, OSError) as exc:
                raise SourceError(f"{self.path}: cannot read the bag: {exc}") from None
        self.skipped: dict[str, int] = {}

    def _raw(self) -> Iterator[tuple[str, str, int, Any]]:
        """(topic, msgtype, log time, decoded message) in time order."""
        if self._mcap:
            from mcap.reader import make_reader
            from rosbags.typesys import get_types_from_msg

            ts = cdr.typestore()
            with self.path.open("rb") as f:
                for sch, ch, msg in make_reader(f).iter_messages(log_time_order=True):
                    if ch.message_encoding != "cdr" or sch is None:
                        self.skipped[ch.topic] = self.skipped.get(ch.topic, 0) + 1
                        continue
                    if sch.name not in ts.types and sch.encoding == "ros2msg":
                        ts.register(get_types_from_msg(sch.data.decode(), sch.name))
                    try:
                        yield ch.topic, sch.name, msg.log_time, cdr.deserialize(msg.data, sch.name)
                    except cdr.CdrError as exc:
                        raise SourceError(f"{self.path}: {ch.topic}: {exc}") from None
            return
        from rosbags.highlevel import AnyReader

        with AnyReader([self.path], default_typestore=cdr.typestore()) as r:
            for conn, t, raw in r.messages():
                yield conn.topic, conn.msgtype, int(t), r.deserialize(raw, conn.msgtype)

    def items(self, t0_ns: int | None = None, t1_ns: int | None = None) -> Iterator[ReplayItem]:
        pair = _StereoPairer()
        imu_count = 0
        for topic, mtype, log_t, msg in self._raw():
            if t0_ns is not None and log_t < t0_ns:
                continue
            if t1_ns is not None and log_t > t1_ns:
                break
            base = mtype.replace("/msg/", "/")
            try:
                if base == "sensor_msgs/Imu":
                    yield ReplayItem(log_t, T.IMU, cdr.imu_from_msg(msg, imu_count))
                    imu_count += 1
                elif base == "sensor_msgs/Image":
                    side = _guess_side(topic, self.left_topic, self.right_topic)
                    if side is None:
                        self.skipped[topic] = self.skipped.get(topic, 0) + 1
                        continue
                    t_ns, _, img = cdr.image_from_msg(msg)
                    pair.add(side, log_t, t_ns, img)
                elif base == "sensor_msgs/FluidPressure":
                    t_ns = cdr.stamp_to_ns(msg.header.stamp)
                    d = depth_from_pressure(float(msg.fluid_pressure))
                    yield ReplayItem(log_t, T.DEPTH, m.DepthSample(t_ns, d))
                elif base == "nav_msgs/Odometry":
                    p = msg.pose.pose
                    q = np.array(
                        [p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z]
                    )
                    v_b = np.array(
                        [
                            msg.twist.twist.linear.x,
                            msg.twist.twist.linear.y,
                            msg.twist.twist.linear.z,
                        ]
                    )
                    yield ReplayItem(
                        log_t,
                        T.ODOMETRY,
                        m.Odometry(
                            cdr.stamp_to_ns(msg.header.stamp),
                            str(msg.header.frame_id),
                            np.array([p.position.x, p.position.y, p.position.z]),
                            q,
                            cdr.R_from_quat(q) @ v_b,
                            np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6),
                        ),
                    )
                else:
                    self.skipped[topic] = self.skipped.get(topic, 0) + 1
            except cdr.CdrError as exc:
                raise SourceError(f"{self.path}: {topic}: {exc}") from None
            for lt, frame in pair.out:
                yield ReplayItem(lt, T.STEREO, frame)
            pair.out.clear()
        pair.finish()
        for lt, frame in pair.out:
            yield ReplayItem(lt, T.STEREO, frame)


# -- EuRoC ---------------------------------------------------------------------------------
def _read_csv(path: Path, cols: int) -> list[list[str]]:
    rows = []
    with path.open() as f:
        for line in f:
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            parts = [p.strip() for p in line.split(",")]
            if len(parts) < cols:
                raise SourceError(f"{path}: expected {cols} columns, got {line!r}")
            rows.append(parts)
    return rows


class EurocSource(Source):
    """A EuRoC MAV dataset in ASL format (the sequence folder holding ``mav0``, or ``mav0``)."""

    def __init__(self, path: Path) -> None:
        root = Path(path)
        if (root / "mav0").is_dir():
            root = root / "mav0"
        self.root = root
        imu = root / "imu0" / "data.csv"
        if not imu.is_file():
            raise SourceError(f"{path}: not a EuRoC ASL folder (no mav0/imu0/data.csv)")
        try:
            self.imu = [(int(r[0]), [float(x) for x in r[1:7]]) for r in _read_csv(imu, 7)]
        except ValueError as exc:
            raise SourceError(f"{imu}: bad number: {exc}") from None
        self.cams: dict[str, list[tuple[int, Path]]] = {}
        for cam in ("cam0", "cam1"):
            csv = root / cam / "data.csv"
            if csv.is_file():
                self.cams[cam] = [
                    (int(r[0]), root / cam / "data" / r[1]) for r in _read_csv(csv, 2)
                ]
        times = [t for t, _ in self.imu] + [t for c in self.cams.values() for t, _ in c]
        if not times:
            raise SourceError(f"{path}: empty dataset")
        self.start_ns, self.end_ns = min(times), max(times)
        self.description = f"EuRoC ASL ({len(self.imu)} IMU samples, cameras {list(self.cams)})"

    def items(self, t0_ns: int | None = None, t1_ns: int | None = None) -> Iterator[ReplayItem]:
        import cv2

        def imu_items() -> Iterator[tuple[int, int, str, Any]]:
            for i, (t, v) in enumerate(self.imu):
                yield t, 0, "imu", (i, v)

        def cam_items() -> Iterator[tuple[int, int, str, Any]]:
            right = dict(self.cams.get("cam1", []))
            for seq, (t, p) in enumerate(self.cams.get("cam0", [])):
                yield t, 1, "cam", (seq, p, right.get(t))

        for t, _, kind, payload in heapq.merge(imu_items(), cam_items()):
            if t0_ns is not None and t < t0_ns:
                continue
            if t1_ns is not None and t > t1_ns:
                break
            if kind == "imu":
                i, v = payload
                yield ReplayItem(t, T.IMU, m.ImuSample(t, np.array(v[:3]), np.array(v[3:]), i))
            else:
                seq, lp, rp = payload
                left = cv2.imread(str(lp), cv2.IMREAD_GRAYSCALE)
                if left is None:
                    raise SourceError(f"cannot read image {lp}")
                right = None
                if rp is not None:
                    right = cv2.imread(str(rp), cv2.IMREAD_GRAYSCALE)
                    if right is None:
                        raise SourceError(f"cannot read image {rp}")
                yield ReplayItem(
                    t,
                    T.STEREO,
                    m.StereoFrame(
                        t,
                        seq,
                        np.asarray(left, dtype=np.uint8),
                        None if right is None else np.asarray(right, dtype=np.uint8),
                    ),
                )


def _is_usm_mcap(path: Path) -> bool:
    from mcap.reader import make_reader

    try:
        with path.open("rb") as f:
            reader = make_reader(f)
            return any(r.name == METADATA_NAME for r in reader.iter_metadata())
    except Exception:  # truncated or foreign files are sorted out by the caller
        return _truncated_usm(path)


def _truncated_usm(path: Path) -> bool:
    head = path.read_bytes()[:4096] if path.stat().st_size else b""
    return METADATA_NAME.encode() in head


def open_source(
    path: Path, left_topic: str | None = None, right_topic: str | None = None
) -> Source:
    """The right reader for ``path`` (see the module docstring); SourceError otherwise."""
    p = Path(path)
    if not p.exists():
        raise SourceError(f"{p}: no such file or directory")
    if p.is_dir():
        if (p / "mav0").is_dir() or (p / "imu0" / "data.csv").is_file():
            return EurocSource(p)
        if (p / "metadata.yaml").is_file():
            return RosSource(p, left_topic, right_topic)
        segs = sorted(p.glob("*.mcap"))
        if segs:
            return McapRecordingSource(segs)
        raise SourceError(f"{p}: no recording found (no *.mcap, metadata.yaml or mav0/)")
    if p.suffix == ".bag":
        return RosSource(p, left_topic, right_topic)
    if p.suffix == ".mcap":
        if _is_usm_mcap(p):
            return McapRecordingSource([p])
        return RosSource(p, left_topic, right_topic)
    raise SourceError(f"{p}: unknown recording type (expected .mcap, .bag or a folder)")
