"""Dataset export: EuRoC ASL folders or ROS 2 MCAP files from a scenario.

EuRoC layout (``OUT/<scenario>/mav0/``), as the SLAM tools read real data:

- ``cam0``, ``cam1``: ``data/<t_ns>.png`` and ``data.csv`` (``#timestamp [ns],filename``),
  ``sensor.yaml`` (Kalibr/EuRoC style: T_BS, rate, resolution, pinhole, radial-tangential);
- ``imu0``: ``data.csv`` (``#timestamp [ns],w_RS_S_x [rad s^-1],...,a_RS_S_z [m s^-2]``) and
  ``sensor.yaml`` with the noise densities and random walks (table 4.2);
- ``depth0``: ``data.csv`` (``#timestamp [ns],depth [m],voltage [V]``), the pressure sensor;
- ``state_groundtruth_estimate0/data.csv``: position, quaternion (w, x, y, z), velocity and
  the IMU biases at every IMU sample (EuRoC's ground-truth columns);
- ``truth/``: per-frame depth (16-bit PNG, millimetres, 0 = nothing) and instance masks
  (16-bit PNG), 2D boxes (``boxes.csv`` and YOLO ``yolo/<t_ns>.txt``, classes 0 pipe segment,
  1 junction/bend, 2 docking entrance), ``instances.csv``, link poses ``links.csv`` and the pipe
  centre lines ``pipes.json``;
- ``../camchain.yaml`` and ``../imu.yaml`` for Kalibr.

MCAP (``OUT/<scenario>.mcap``): ROS 2 CDR messages ``/cam0/image_raw``, ``/cam1/image_raw``
(sensor_msgs/Image), ``/imu0`` (sensor_msgs/Imu), ``/depth0`` (sensor_msgs/FluidPressure, the
gauge pressure rho g D of eq. (4.5)) and ``/ground_truth/pose`` (geometry_msgs/PoseStamped of
the IMU frame), written with the ``mcap`` and ``mcap-ros2-support`` packages.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from usm_autonomy.sim.engine import SensorStep, SimEngine, StereoResult, quat_wxyz
from usm_autonomy.sim.pressure_model import G0
from usm_autonomy.sim.trajectory import path_length
from usm_autonomy.sim.world import CLASS_NAMES

__all__ = ["ExportSummary", "export_scenario", "EurocWriter", "McapWriter", "FORMATS"]

FORMATS = ("euroc", "mcap")


@dataclass(frozen=True)
class ExportSummary:
    """What an export wrote."""

    path: Path
    format: str
    duration_s: float
    imu_samples: int
    frames: int
    length_m: float  # ground-truth path length of the IMU frame


def _mat_yaml(T: np.ndarray, indent: str = "  ") -> str:
    rows = ",\n".join(indent + "  " + ", ".join(f"{v:.9f}" for v in row) for row in T)
    return f"{indent}cols: 4\n{indent}rows: 4\n{indent}data: [\n{rows}]\n"


class EurocWriter:
    """Writes one EuRoC ASL sequence folder."""

    def __init__(self, root: Path, engine: SimEngine) -> None:
        self.root = root
        self.mav = root / "mav0"
        self.engine = engine
        for sub in ("cam0/data", "cam1/data", "imu0", "depth0", "state_groundtruth_estimate0",
                    "truth/depth0", "truth/instance0", "truth/yolo"):
            (self.mav / sub).mkdir(parents=True, exist_ok=True)
        self._files: dict[str, IO[str]] = {}
        self._open("cam0", "cam0/data.csv", "#timestamp [ns],filename\n")
        self._open("cam1", "cam1/data.csv", "#timestamp [ns],filename\n")
        self._open(
            "imu", "imu0/data.csv",
            "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
            "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n",
        )
        self._open("depth", "depth0/data.csv", "#timestamp [ns],depth [m],voltage [V]\n")
        self._open(
            "gt", "state_groundtruth_estimate0/data.csv",
            "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], "
            "q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], "
            "b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], "
            "b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]\n",
        )
        self._open(
            "boxes", "truth/boxes.csv",
            "#timestamp [ns],class_id,instance_id,x_min [px],y_min [px],x_max [px],y_max [px]\n",
        )
        self._open(
            "links", "truth/links.csv",
            "#timestamp [ns],link,p_x [m],p_y [m],p_z [m],q_w [],q_x [],q_y [],q_z []\n",
        )
        self._write_static()

    def _open(self, key: str, rel: str, header: str) -> None:
        f = (self.mav / rel).open("w", encoding="utf-8")
        f.write(header)
        self._files[key] = f

    def _write_static(self) -> None:
        eng = self.engine
        cam = eng.rig.left
        rate = eng.rate_hz / eng.trigger_ratio
        for name, T in (("cam0", eng.rig.T_b_c0), ("cam1", eng.rig.T_b_c1)):
            (self.mav / name / "sensor.yaml").write_text(
                f"# Simulated camera {name} (usm-autonomy simulator, scenario {eng.scn.name})\n"
                "sensor_type: camera\ncomment: Blackfly 13S2C binned, simulated\n"
                "T_BS:\n" + _mat_yaml(T) + f"rate_hz: {rate:.4f}\n"
                f"resolution: [{cam.width}, {cam.height}]\ncamera_model: pinhole\n"
                f"intrinsics: [{cam.fx}, {cam.fy}, {cam.cx}, {cam.cy}]\n"
                "distortion_model: radial-tangential\n"
                f"distortion_coefficients: [{cam.k1}, {cam.k2}, {cam.p1}, {cam.p2}]\n",
                encoding="utf-8",
            )
        im = eng.scn.imu
        (self.mav / "imu0" / "sensor.yaml").write_text(
            "# Simulated STIM300 (eqs. 4.1-4.3, noise of table 4.2)\nsensor_type: imu\n"
            "comment: STIM300, 16 Hz internal low-pass\nT_BS:\n" + _mat_yaml(np.eye(4))
            + f"rate_hz: {eng.rate_hz}\n"
            f"gyroscope_noise_density: {im.gyro_noise_density}\n"
            f"gyroscope_random_walk: {im.gyro_bias_random_walk}\n"
            f"accelerometer_noise_density: {im.accel_noise_density}\n"
            f"accelerometer_random_walk: {im.accel_bias_random_walk}\n",
            encoding="utf-8",
        )
        (self.mav / "depth0" / "sensor.yaml").write_text(
            "sensor_type: pressure\ncomment: Honeywell PX3 on the STIM300 AUX input (eq. 4.5)\n"
            f"rate_hz: {eng.rate_hz}\n"
            f"slope_m_per_v: {eng.sensors.depth.slope_m_per_v}\n"
            f"offset_m: {eng.sensors.depth.offset_m}\n"
            f"noise_depth_m: {eng.pressure.depth_sigma_m:.6f}\n",
            encoding="utf-8",
        )
        T01 = np.linalg.inv(eng.rig.T_b_c0) @ eng.rig.T_b_c1
        (self.root / "camchain.yaml").write_text(
            "".join(
                f"{name}:\n  T_cam_imu:\n" + _mat_yaml(np.linalg.inv(T), "    ")
                + ("  T_cn_cnm1:\n" + _mat_yaml(np.linalg.inv(T01), "    ") if k else "")
                + "  camera_model: pinhole\n"
                f"  intrinsics: [{cam.fx}, {cam.fy}, {cam.cx}, {cam.cy}]\n"
                "  distortion_model: radtan\n"
                f"  distortion_coeffs: [{cam.k1}, {cam.k2}, {cam.p1}, {cam.p2}]\n"
                f"  resolution: [{cam.width}, {cam.height}]\n  rostopic: /{name}/image_raw\n"
                "  timeshift_cam_imu: 0.0\n"
                for k, (name, T) in enumerate((("cam0", eng.rig.T_b_c0), ("cam1", eng.rig.T_b_c1)))
            ),
            encoding="utf-8",
        )
        (self.root / "imu.yaml").write_text(
            "rostopic: /imu0\n"
            f"update_rate: {eng.rate_hz}\n"
            f"accelerometer_noise_density: {im.accel_noise_density}\n"
            f"accelerometer_random_walk: {im.accel_bias_random_walk}\n"
            f"gyroscope_noise_density: {im.gyro_noise_density}\n"
            f"gyroscope_random_walk: {im.gyro_bias_random_walk}\n",
            encoding="utf-8",
        )
        with (self.mav / "truth" / "instances.csv").open("w", encoding="utf-8") as f:
            f.write("#instance_id,class_id,class_name,name\n")
            for inst in eng.world.instances:
                f.write(f"{inst.id},{inst.class_id},{CLASS_NAMES[inst.class_id]},{inst.name}\n")
        (self.mav / "truth" / "pipes.json").write_text(
            json.dumps(
                [
                    {"name": p.name, "radius_m": p.radius_m, "hidden_m": p.hidden_m,
                     "axis_ned": p.dense_ned.round(4).tolist(),
                     "vertices_ned": p.vertices_ned.round(4).tolist()}
                    for p in eng.world.pipes
                ],
                indent=1,
            ),
            encoding="utf-8",
        )

    def samples(self, step: SensorStep, t_ns: np.ndarray) -> None:
        b, mo = step.imu, step.motion
        rows = np.column_stack([b.omega_rad_s, b.accel_m_s2])
        self._files["imu"].writelines(
            f"{t},{','.join(f'{v:.9g}' for v in r)}\n" for t, r in zip(t_ns, rows, strict=True)
        )
        self._files["depth"].writelines(
            f"{t},{d:.6f},{v:.6f}\n"
            for t, d, v in zip(t_ns, step.depth_m, step.voltage_v, strict=True)
        )
        q = quat_wxyz(mo.R_wb)
        gt = np.column_stack([mo.p_w, q, mo.v_w, b.gyro_bias, b.accel_bias])
        self._files["gt"].writelines(
            f"{t},{','.join(f'{v:.9g}' for v in r)}\n" for t, r in zip(t_ns, gt, strict=True)
        )

    def frame(self, t_ns: int, res: StereoResult, links: np.ndarray) -> None:
        import cv2

        for name, out in (("cam0", res.left), ("cam1", res.right)):
            img = out.image
            if img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
            cv2.imwrite(str(self.mav / name / "data" / f"{t_ns}.png"), img)
            self._files[name].write(f"{t_ns},{t_ns}.png\n")
        d = res.left.depth_m
        mm = np.where(np.isfinite(d), np.clip(np.rint(d * 1000.0), 0, 65535), 0).astype(np.uint16)
        cv2.imwrite(str(self.mav / "truth" / "depth0" / f"{t_ns}.png"), mm)
        cv2.imwrite(str(self.mav / "truth" / "instance0" / f"{t_ns}.png"),
                    res.left.label.astype(np.uint16))
        h, w = d.shape
        yolo = []
        for box, c, i in zip(res.boxes_px, res.class_ids, res.instance_ids, strict=True):
            self._files["boxes"].write(
                f"{t_ns},{c},{i},{box[0]:.2f},{box[1]:.2f},{box[2]:.2f},{box[3]:.2f}\n"
            )
            cx, cy = 0.5 * (box[0] + box[2]) / w, 0.5 * (box[1] + box[3]) / h
            bw, bh = (box[2] - box[0] + 1) / w, (box[3] - box[1] + 1) / h
            yolo.append(f"{c} {cx:.6f} {cy:.6f} {bw:.6f} {bh:.6f}\n")
        (self.mav / "truth" / "yolo" / f"{t_ns}.txt").write_text("".join(yolo), encoding="utf-8")
        q = quat_wxyz(links[:, :3, :3])
        self._files["links"].writelines(
            f"{t_ns},{k},{','.join(f'{v:.9g}' for v in np.r_[T[:3, 3], qq])}\n"
            for k, (T, qq) in enumerate(zip(links, q, strict=True))
        )

    def close(self) -> None:
        for f in self._files.values():
            f.close()


_SEP = "=" * 80 + "\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = (
    _SEP + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n" + _SEP + _TIME
)
_VEC3 = _SEP + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
_QUAT = _SEP + "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
_MSGDEFS = {
    "sensor_msgs/msg/Imu": (
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance\n" + _HEADER + _QUAT + _VEC3
    ),
    "sensor_msgs/msg/Image": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
        "uint8 is_bigendian\nuint32 step\nuint8[] data\n" + _HEADER
    ),
    "sensor_msgs/msg/FluidPressure": (
        "std_msgs/Header header\nfloat64 fluid_pressure\nfloat64 variance\n" + _HEADER
    ),
    "geometry_msgs/msg/PoseStamped": (
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n" + _HEADER + _SEP
        + "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\n"
        "geometry_msgs/Quaternion orientation\n" + _SEP
        + "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n" + _QUAT
    ),
}


def _header(t_ns: int, frame: str) -> dict[str, Any]:
    return {"stamp": {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000},
            "frame_id": frame}


class McapWriter:
    """Writes one ROS 2 MCAP file (needs the ``mcap`` and ``mcap-ros2-support`` packages)."""

    def __init__(self, path: Path, engine: SimEngine) -> None:
        try:
            from mcap_ros2.writer import Writer
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise RuntimeError(
                "MCAP export needs the 'mcap' and 'mcap-ros2-support' packages"
            ) from exc
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f = path.open("wb")
        self._w = Writer(self._f)
        self._s = {k: self._w.register_msgdef(k, v) for k, v in _MSGDEFS.items()}
        self.engine = engine
        self._var_p = float((engine.scn.pressure.noise_pa) ** 2)

    def samples(self, step: SensorStep, t_ns: np.ndarray) -> None:
        b, mo = step.imu, step.motion
        q = quat_wxyz(mo.R_wb)
        rho_g = self.engine.scn.water.density_kg_m3 * G0
        for i, t in enumerate(t_ns.tolist()):
            w, a = b.omega_rad_s[i], b.accel_m_s2[i]
            self._w.write_message("/imu0", self._s["sensor_msgs/msg/Imu"], {
                "header": _header(t, "imu0"),
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                "orientation_covariance": [-1.0] + [0.0] * 8,
                "angular_velocity": {"x": w[0], "y": w[1], "z": w[2]},
                "angular_velocity_covariance": [0.0] * 9,
                "linear_acceleration": {"x": a[0], "y": a[1], "z": a[2]},
                "linear_acceleration_covariance": [0.0] * 9,
            }, log_time=t, publish_time=t)
            self._w.write_message("/depth0", self._s["sensor_msgs/msg/FluidPressure"], {
                "header": _header(t, "depth0"),
                "fluid_pressure": float(step.depth_m[i]) * rho_g,
                "variance": self._var_p,
            }, log_time=t, publish_time=t)
            p, qq = mo.p_w[i], q[i]
            self._w.write_message("/ground_truth/pose", self._s["geometry_msgs/msg/PoseStamped"], {
                "header": _header(t, "ned"),
                "pose": {"position": {"x": p[0], "y": p[1], "z": p[2]},
                         "orientation": {"w": qq[0], "x": qq[1], "y": qq[2], "z": qq[3]}},
            }, log_time=t, publish_time=t)

    def frame(self, t_ns: int, res: StereoResult, links: np.ndarray) -> None:
        for name, out in (("cam0", res.left), ("cam1", res.right)):
            img = np.ascontiguousarray(out.image)
            h, w = img.shape[:2]
            ch = 1 if img.ndim == 2 else img.shape[2]
            self._w.write_message(f"/{name}/image_raw", self._s["sensor_msgs/msg/Image"], {
                "header": _header(t_ns, name), "height": h, "width": w,
                "encoding": "mono8" if ch == 1 else "rgb8", "is_bigendian": 0,
                "step": w * ch, "data": img.tobytes(),
            }, log_time=t_ns, publish_time=t_ns)

    def close(self) -> None:
        self._w.finish()
        self._f.close()


def export_scenario(
    engine: SimEngine,
    out: Path,
    fmt: str = "euroc",
    duration_s: float | None = None,
    workers: int = 1,
    twist_b: np.ndarray | None = None,
    progress: Callable[[float], None] | None = None,
) -> ExportSummary:
    """Run ``engine`` for ``duration_s`` (default: the scenario's) and write the dataset.

    ``twist_b`` is a constant base command for USM scenarios (no controller runs here).
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r} (known: {', '.join(FORMATS)})")
    T = float(duration_s if duration_s is not None else engine.scn.duration_s)
    if not T > 0:
        raise ValueError(f"duration must be > 0 s, got {T}")
    name = engine.scn.name
    path = out / name if fmt == "euroc" else out / f"{name}.mcap"
    writer: EurocWriter | McapWriter = (
        EurocWriter(path, engine) if fmt == "euroc" else McapWriter(path, engine)
    )
    n_total = int(round(T * engine.rate_hz))
    chunk = engine.trigger_ratio * 25
    pool = ThreadPoolExecutor(max_workers=max(workers, 1)) if engine.renderers else None
    pending: list[tuple[int, Future[StereoResult], np.ndarray]] = []
    positions: list[np.ndarray] = []
    frames = 0
    n_done = 0

    def drain(keep: int) -> int:
        done = 0
        while len(pending) > keep:
            t_ns, fut, links = pending.pop(0)
            writer.frame(t_ns, fut.result(), links)
            done += 1
        return done

    try:
        while n_done < n_total:
            n = min(chunk, n_total - n_done)
            if twist_b is not None and engine.platform.kind == "usm":
                nj = engine.platform.usm.geometry.n_joints  # type: ignore[union-attr]
                engine.command(twist_b, np.zeros(nj), engine.t_s)
            step = engine.step(n)
            t_ns = np.rint(step.imu.t_s * 1e9).astype(np.int64)
            writer.samples(step, t_ns)
            positions.append(step.motion.p_w)
            if pool is not None:
                for seq, i in step.triggers:
                    links = engine.platform.link_frames(float(step.imu.t_s[i])).copy()
                    fut = pool.submit(engine.render_stereo, seq, float(step.imu.t_s[i]),
                                      step.motion, i)
                    pending.append((int(t_ns[i]), fut, links))
                    frames += drain(2 * max(workers, 1))
            n_done += n
            if progress is not None:
                progress(n_done / n_total)
        frames += drain(0)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        writer.close()
    p = np.vstack(positions) if positions else np.zeros((0, 3))
    return ExportSummary(path, fmt, n_total / engine.rate_hz, n_total, frames,
                         path_length(p) if len(p) > 1 else 0.0)
