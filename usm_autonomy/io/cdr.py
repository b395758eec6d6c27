"""ROS 2 CDR serialisation of bus messages with ``rosbags`` (no ROS installation needed).

The same bytes go into recordings (MCAP channels with ``ros2msg`` schemas) and onto Zenoh
(encoding ``application/cdr`` with the ROS type as schema), so Foxglove/Lichtblick and ROS 2
tools (through ``zenoh-bridge-ros2dds``) read them natively. Mappings:

- ``ImuSample`` -> ``sensor_msgs/msg/Imu``: orientation unknown (``orientation_covariance[0] =
  -1`` per the message documentation), rates and specific force exact;
- stereo images -> ``sensor_msgs/msg/Image`` (``mono8`` / ``rgb8``) or
  ``sensor_msgs/msg/CompressedImage`` (JPEG);
- ``Odometry`` -> ``nav_msgs/msg/Odometry`` (pose in ``frame_id``, twist rotated into the body
  frame ``child_frame_id`` as the message requires) and ``tf2_msgs/msg/TFMessage``
  (``ned -> map -> base_link``) so the 3D panel has a transform path;
- ``Path`` -> ``nav_msgs/msg/Path`` in ``ned``; ``MapPoints`` -> ``sensor_msgs/msg/PointCloud2``
  (x, y, z float32, label int32, certainty float32).

Quaternions are ``(w, x, y, z)`` on the bus and ``(x, y, z, w)`` in ROS messages.
"""

from __future__ import annotations

import functools
import struct
from typing import Any

import numpy as np
import numpy.typing as npt

from usm_autonomy.core import messages as m

__all__ = [
    "CdrError",
    "ROS_STORE",
    "typestore",
    "msgdef",
    "serialize",
    "deserialize",
    "stamp_to_ns",
    "R_from_quat",
    "quat_from_R",
    "imu_to_cdr",
    "cdr_to_imu",
    "image_to_cdr",
    "cdr_to_image",
    "image_from_msg",
    "image_cdr_parts",
    "imu_from_msg",
    "compressed_image_to_cdr",
    "odometry_to_cdr",
    "cdr_to_odometry",
    "odometry_tf_to_cdr",
    "path_to_cdr",
    "cdr_to_path",
    "map_points_to_cdr",
    "cdr_to_points",
    "IMU_TYPE",
    "IMAGE_TYPE",
    "COMPRESSED_IMAGE_TYPE",
    "ODOMETRY_TYPE",
    "PATH_TYPE",
    "POINTCLOUD2_TYPE",
    "TF_TYPE",
]

#: The rosbags type store used for every message (Jazzy; these types are the same since Humble).
ROS_STORE = "ros2_jazzy"

IMU_TYPE = "sensor_msgs/msg/Imu"
IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
PATH_TYPE = "nav_msgs/msg/Path"
POINTCLOUD2_TYPE = "sensor_msgs/msg/PointCloud2"
TF_TYPE = "tf2_msgs/msg/TFMessage"

_NS = 1_000_000_000


class CdrError(ValueError):
    """A message that cannot be converted (bad shape, dtype, time stamp or CDR bytes)."""


@functools.cache
def typestore() -> Any:
    """The shared rosbags type store (built once; first use per type generates code)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores(ROS_STORE))


@functools.cache
def msgdef(ros_type: str) -> str:
    """The ``.msg`` text with dependencies, as used for MCAP ``ros2msg`` schemas."""
    text, _ = typestore().generate_msgdef(ros_type, ros_version=2)
    return str(text)


def serialize(obj: Any, ros_type: str) -> bytes:
    """CDR bytes of a rosbags message object."""
    return bytes(typestore().serialize_cdr(obj, ros_type))


def deserialize(data: bytes, ros_type: str) -> Any:
    try:
        return typestore().deserialize_cdr(data, ros_type)
    except Exception as exc:  # rosbags raises assorted errors for truncated/garbled bytes
        raise CdrError(f"cannot decode {ros_type} from {len(data)} bytes: {exc}") from None


def _T(name: str) -> Any:
    return typestore().types[name]


def _stamp(t_ns: int) -> Any:
    t = int(t_ns)
    if t < 0 or t >= (1 << 31) * _NS:
        raise CdrError(f"time stamp {t_ns} ns outside the ROS 2 Time range")
    return _T("builtin_interfaces/msg/Time")(sec=t // _NS, nanosec=t % _NS)


def stamp_to_ns(stamp: Any) -> int:
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def _header(t_ns: int, frame_id: str) -> Any:
    return _T("std_msgs/msg/Header")(stamp=_stamp(t_ns), frame_id=frame_id)


def _vec3(v: npt.ArrayLike) -> Any:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise CdrError(f"expected a 3-vector, got shape {np.shape(v)}")
    return _T("geometry_msgs/msg/Vector3")(x=float(a[0]), y=float(a[1]), z=float(a[2]))


def _point(v: npt.ArrayLike) -> Any:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,):
        raise CdrError(f"expected a 3-vector, got shape {np.shape(v)}")
    return _T("geometry_msgs/msg/Point")(x=float(a[0]), y=float(a[1]), z=float(a[2]))


def _quat(q_wxyz: npt.ArrayLike) -> Any:
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(-1)
    if q.shape != (4,):
        raise CdrError(f"expected a (w, x, y, z) quaternion, got shape {np.shape(q_wxyz)}")
    return _T("geometry_msgs/msg/Quaternion")(
        x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0])
    )


def _wxyz(q: Any) -> m.FloatArray:
    return np.array([q.w, q.x, q.y, q.z], dtype=np.float64)


def _xyz(v: Any) -> m.FloatArray:
    return np.array([v.x, v.y, v.z], dtype=np.float64)


def R_from_quat(q_wxyz: npt.ArrayLike) -> m.FloatArray:
    """Rotation matrix of a unit quaternion (w, x, y, z), Hamilton convention."""
    w, x, y, z = np.asarray(q_wxyz, dtype=np.float64) / np.linalg.norm(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_R(R: npt.ArrayLike) -> m.FloatArray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method)."""
    M = np.asarray(R, dtype=np.float64)
    tr = M[0, 0] + M[1, 1] + M[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (M[2, 1] - M[1, 2]) / s, (M[0, 2] - M[2, 0]) / s, (M[1, 0] - M[0, 1]) / s]
    elif M[0, 0] > M[1, 1] and M[0, 0] > M[2, 2]:
        s = 2.0 * np.sqrt(1.0 + M[0, 0] - M[1, 1] - M[2, 2])
        q = [(M[2, 1] - M[1, 2]) / s, 0.25 * s, (M[0, 1] + M[1, 0]) / s, (M[0, 2] + M[2, 0]) / s]
    elif M[1, 1] > M[2, 2]:
        s = 2.0 * np.sqrt(1.0 + M[1, 1] - M[0, 0] - M[2, 2])
        q = [(M[0, 2] - M[2, 0]) / s, (M[0, 1] + M[1, 0]) / s, 0.25 * s, (M[1, 2] + M[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + M[2, 2] - M[0, 0] - M[1, 1])
        q = [(M[1, 0] - M[0, 1]) / s, (M[0, 2] + M[2, 0]) / s, (M[1, 2] + M[2, 1]) / s, 0.25 * s]
    qa = np.asarray(q)
    qa /= np.linalg.norm(qa)
    return -qa if qa[0] < 0 else qa


# -- IMU -----------------------------------------------------------------------------------
_NO_ORIENTATION = np.array([-1.0] + [0.0] * 8)


def imu_to_cdr(s: m.ImuSample, frame_id: str = "imu") -> bytes:
    """``sensor_msgs/msg/Imu`` of one sample; orientation marked unknown."""
    zeros = np.zeros(9)
    msg = _T(IMU_TYPE)(
        header=_header(s.t_ns, frame_id),
        orientation=_T("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=_NO_ORIENTATION,
        angular_velocity=_vec3(s.omega_rad_s),
        angular_velocity_covariance=zeros,
        linear_acceleration=_vec3(s.accel_m_s2),
        linear_acceleration_covariance=zeros,
    )
    return serialize(msg, IMU_TYPE)


def cdr_to_imu(
    data: bytes, counter: int = 0, temperature_c: float = float("nan"), status: int = 0
) -> m.ImuSample:
    """Inverse of ``imu_to_cdr``; fields the ROS type lacks are passed in."""
    return imu_from_msg(deserialize(data, IMU_TYPE), counter, temperature_c, status)


def imu_from_msg(
    r: Any, counter: int = 0, temperature_c: float = float("nan"), status: int = 0
) -> m.ImuSample:
    """ImuSample of a decoded ``sensor_msgs/Imu`` (ROS 1 or ROS 2)."""
    return m.ImuSample(
        t_ns=stamp_to_ns(r.header.stamp),
        omega_rad_s=_xyz(r.angular_velocity),
        accel_m_s2=_xyz(r.linear_acceleration),
        counter=int(counter),
        temperature_c=float(temperature_c),
        status=int(status),
    )


# -- images --------------------------------------------------------------------------------
def image_to_cdr(img: npt.NDArray[np.uint8], t_ns: int, frame_id: str) -> bytes:
    """``sensor_msgs/msg/Image``: (H, W) uint8 as mono8, (H, W, 3) uint8 as rgb8."""
    a = np.asarray(img)
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise CdrError(f"images must be (H, W) or (H, W, 3) uint8, got {a.shape} {a.dtype}")
    h, w = a.shape[:2]
    enc = "mono8" if a.ndim == 2 else "rgb8"
    msg = _T(IMAGE_TYPE)(
        header=_header(t_ns, frame_id),
        height=h,
        width=w,
        encoding=enc,
        is_bigendian=0,
        step=w * (1 if a.ndim == 2 else 3),
        data=np.ascontiguousarray(a).reshape(-1),
    )
    return serialize(msg, IMAGE_TYPE)


def _cdr_align(buf: bytearray, n: int) -> None:
    buf.extend(b"\0" * (-len(buf) % n))


def _cdr_u32(buf: bytearray, v: int) -> None:
    _cdr_align(buf, 4)
    buf.extend(struct.pack("<I", v))


def _cdr_string(buf: bytearray, s: str) -> None:
    b = s.encode() + b"\0"
    _cdr_u32(buf, len(b))
    buf.extend(b)


def image_cdr_parts(
    img: npt.NDArray[np.uint8], t_ns: int, frame_id: str
) -> tuple[bytes, memoryview]:
    """``sensor_msgs/msg/Image`` CDR as (prefix, pixels) without copying the pixels.

    ``prefix + pixels`` is byte-for-byte what ``image_to_cdr`` (rosbags) produces (tested); the
    recorder writes the two parts into a chunk, so a 300 KB image is never copied on the loop.
    """
    a = np.ascontiguousarray(img)
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise CdrError(f"images must be (H, W) or (H, W, 3) uint8, got {a.shape} {a.dtype}")
    t = int(t_ns)
    if t < 0 or t >= (1 << 31) * _NS:
        raise CdrError(f"time stamp {t_ns} ns outside the ROS 2 Time range")
    h, w = a.shape[:2]
    ch = 1 if a.ndim == 2 else 3
    body = bytearray(struct.pack("<iI", t // _NS, t % _NS))
    _cdr_string(body, frame_id)
    _cdr_u32(body, h)
    _cdr_u32(body, w)
    _cdr_string(body, "mono8" if ch == 1 else "rgb8")
    body.append(0)  # is_bigendian
    _cdr_u32(body, w * ch)
    _cdr_u32(body, a.nbytes)
    return b"\x00\x01\x00\x00" + bytes(body), memoryview(a).cast("B")


def image_from_msg(r: Any) -> tuple[int, str, npt.NDArray[np.uint8]]:
    """(t_ns, frame_id, image) of a decoded mono8/rgb8/bgr8 ``Image`` (ROS 1 or ROS 2)."""
    ch = {"mono8": 1, "8UC1": 1, "rgb8": 3, "bgr8": 3, "8UC3": 3}.get(r.encoding)
    if ch is None:
        raise CdrError(f"unsupported image encoding {r.encoding!r}")
    buf = np.asarray(r.data, dtype=np.uint8)
    h, w, step = int(r.height), int(r.width), int(r.step)
    if step < w * ch or buf.size < h * step:
        raise CdrError(f"image data ({buf.size} B, step {step}) too short for {w}x{h}x{ch}")
    rows = buf[: h * step].reshape(h, step)[:, : w * ch]
    img = rows.reshape(h, w, ch) if ch == 3 else rows.reshape(h, w)
    if r.encoding == "bgr8":
        img = img[:, :, ::-1]
    return stamp_to_ns(r.header.stamp), str(r.header.frame_id), np.ascontiguousarray(img)


def cdr_to_image(data: bytes) -> tuple[int, str, npt.NDArray[np.uint8]]:
    """(t_ns, frame_id, image) of a CDR ``sensor_msgs/msg/Image``."""
    return image_from_msg(deserialize(data, IMAGE_TYPE))


def compressed_image_to_cdr(jpeg: bytes, t_ns: int, frame_id: str, fmt: str = "jpeg") -> bytes:
    """``sensor_msgs/msg/CompressedImage`` around already-encoded bytes."""
    msg = _T(COMPRESSED_IMAGE_TYPE)(
        header=_header(t_ns, frame_id),
        format=fmt,
        data=np.frombuffer(jpeg, dtype=np.uint8),
    )
    return serialize(msg, COMPRESSED_IMAGE_TYPE)


# -- odometry and transforms ---------------------------------------------------------------
def odometry_to_cdr(o: m.Odometry, child_frame_id: str = "base_link") -> bytes:
    """``nav_msgs/msg/Odometry``; the twist is the velocity rotated into the body frame."""
    R_wb = R_from_quat(o.q_wb)
    v_b = R_wb.T @ np.asarray(o.v_m_s, dtype=np.float64)
    cov = np.asarray(o.covariance, dtype=np.float64)
    if cov.shape != (6, 6):
        raise CdrError(f"odometry covariance must be 6x6, got {cov.shape}")
    T = typestore().types
    msg = T[ODOMETRY_TYPE](
        header=_header(o.t_ns, o.frame_id),
        child_frame_id=child_frame_id,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=T["geometry_msgs/msg/Pose"](position=_point(o.p_m), orientation=_quat(o.q_wb)),
            covariance=cov.reshape(-1).copy(),
        ),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=_vec3(v_b), angular=_vec3(np.zeros(3))),
            covariance=np.zeros(36),
        ),
    )
    return serialize(msg, ODOMETRY_TYPE)


def cdr_to_odometry(data: bytes) -> m.Odometry:
    """Odometry from ``nav_msgs/msg/Odometry`` (biases and T_ned_map are not in the type)."""
    r = deserialize(data, ODOMETRY_TYPE)
    q = _wxyz(r.pose.pose.orientation)
    v_b = _xyz(r.twist.twist.linear)
    return m.Odometry(
        t_ns=stamp_to_ns(r.header.stamp),
        frame_id=str(r.header.frame_id),
        p_m=_xyz(r.pose.pose.position),
        q_wb=q,
        v_m_s=R_from_quat(q) @ v_b,
        covariance=np.asarray(r.pose.covariance, dtype=np.float64).reshape(6, 6).copy(),
    )


def _transform(t_ns: int, parent: str, child: str, p: npt.ArrayLike, q_wxyz: npt.ArrayLike) -> Any:
    T = typestore().types
    return T["geometry_msgs/msg/TransformStamped"](
        header=_header(t_ns, parent),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](translation=_vec3(p), rotation=_quat(q_wxyz)),
    )


def odometry_tf_to_cdr(
    o: m.Odometry, world_frame: str = "ned", body_frame: str = "base_link"
) -> bytes:
    """``tf2_msgs/msg/TFMessage`` with ``world -> map`` (T_ned_map) and ``map -> body``."""
    T_nm = np.asarray(o.T_ned_map, dtype=np.float64)
    if T_nm.shape != (4, 4):
        raise CdrError(f"T_ned_map must be 4x4, got {T_nm.shape}")
    transforms = [
        _transform(o.t_ns, world_frame, o.frame_id, T_nm[:3, 3], quat_from_R(T_nm[:3, :3])),
        _transform(o.t_ns, o.frame_id, body_frame, o.p_m, o.q_wb),
    ]
    return serialize(typestore().types[TF_TYPE](transforms=transforms), TF_TYPE)


# -- paths and point clouds ----------------------------------------------------------------
def path_to_cdr(p: m.Path, frame_id: str = "ned") -> bytes:
    """``nav_msgs/msg/Path`` of the waypoints (identity orientation)."""
    wp = np.asarray(p.waypoints_ned, dtype=np.float64)
    if wp.ndim != 2 or wp.shape[1] != 3:
        raise CdrError(f"path waypoints must be (N, 3), got {wp.shape}")
    T = typestore().types
    ident = np.array([1.0, 0.0, 0.0, 0.0])
    poses = [
        T["geometry_msgs/msg/PoseStamped"](
            header=_header(p.t_ns, frame_id),
            pose=T["geometry_msgs/msg/Pose"](position=_point(w), orientation=_quat(ident)),
        )
        for w in wp
    ]
    return serialize(T[PATH_TYPE](header=_header(p.t_ns, frame_id), poses=poses), PATH_TYPE)


def cdr_to_path(data: bytes, path_id: int = 0, speed_m_s: float = 0.5) -> m.Path:
    r = deserialize(data, PATH_TYPE)
    wp = np.array([_xyz(ps.pose.position) for ps in r.poses], dtype=np.float64).reshape(-1, 3)
    return m.Path(stamp_to_ns(r.header.stamp), path_id, wp, speed_m_s)


_CLOUD_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "<i4"), ("certainty", "<f4")]
)
_CLOUD_OFFSETS = {"x": 0, "y": 4, "z": 8, "label": 12, "certainty": 16}


def map_points_to_cdr(mp: m.MapPoints) -> bytes:
    """``sensor_msgs/msg/PointCloud2`` (x, y, z, label, certainty) in ``mp.frame_id``."""
    p = np.asarray(mp.p_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise CdrError(f"map points must be (N, 3), got {p.shape}")
    n = p.shape[0]
    rec = np.zeros(n, dtype=_CLOUD_DTYPE)
    rec["x"], rec["y"], rec["z"] = p[:, 0], p[:, 1], p[:, 2]
    rec["label"] = -1 if mp.labels is None else np.asarray(mp.labels).reshape(-1)
    rec["certainty"] = np.nan if mp.certainty is None else np.asarray(mp.certainty).reshape(-1)
    T = typestore().types
    PF = T["sensor_msgs/msg/PointField"]
    fields = [
        PF(name=name, offset=_CLOUD_OFFSETS[name], datatype=dt, count=1)
        for name, dt in (
            ("x", PF.FLOAT32),
            ("y", PF.FLOAT32),
            ("z", PF.FLOAT32),
            ("label", PF.INT32),
            ("certainty", PF.FLOAT32),
        )
    ]
    msg = T[POINTCLOUD2_TYPE](
        header=_header(mp.t_ns, mp.frame_id),
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=_CLOUD_DTYPE.itemsize,
        row_step=_CLOUD_DTYPE.itemsize * n,
        data=rec.view(np.uint8).reshape(-1),
        is_dense=True,
    )
    return serialize(msg, POINTCLOUD2_TYPE)


def cdr_to_points(data: bytes) -> tuple[int, str, npt.NDArray[np.float32]]:
    """(t_ns, frame_id, (N, 3) float32 xyz) of a PointCloud2 with float32 x, y, z fields."""
    r = deserialize(data, POINTCLOUD2_TYPE)
    offs = {f.name: (f.offset, f.datatype) for f in r.fields}
    if any(offs.get(k, (0, 0))[1] != 7 for k in ("x", "y", "z")):
        raise CdrError("point cloud needs float32 x, y, z fields")
    n = int(r.width) * int(r.height)
    raw = np.asarray(r.data, dtype=np.uint8)[: n * r.point_step].reshape(n, r.point_step)
    xyz = np.empty((n, 3), dtype=np.float32)
    for i, k in enumerate(("x", "y", "z")):
        o = offs[k][0]
        xyz[:, i] = np.ascontiguousarray(raw[:, o : o + 4]).view("<f4").reshape(-1)
    return stamp_to_ns(r.header.stamp), str(r.header.frame_id), xyz
