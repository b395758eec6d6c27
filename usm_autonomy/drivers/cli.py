"""``usm-autonomy imu ...`` and ``usm-autonomy calibrate ...``: the driver tools on user files.

- ``imu decode CAPTURE [--format summary|csv]``: a raw STIM300 byte capture to samples, with the
  counts of good datagrams, CRC-failed candidates and skipped bytes;
- ``calibrate depth PAIRS.csv``: least-squares depth line from (voltage, depth) rows (4.3.3);
- ``calibrate imu-allan LOG [--png OUT]``: Allan deviation of a ``t,gx,gy,gz,ax,ay,az`` log
  against table 4.2;
- ``calibrate stereo IMAGES_DIR``: stereo calibration from ``left_*``/``right_*`` image pairs;
- ``calibrate time-offset RECORDING``: camera-IMU offset by rotation-rate correlation.

Handlers import the heavy libraries themselves and return 2 with a message on stderr naming
the file, line and problem for malformed input. Other driver families add their commands
through ``EXTENSIONS``: a module there may define ``register(subparsers)`` for top-level
commands and ``register_calibrate(calibrate_subparsers)`` for ``calibrate`` subcommands.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    from usm_autonomy.drivers.stim300.codec import SampleBatch

    F64 = npt.NDArray[np.float64]

__all__ = ["register", "EXTENSIONS", "InputError", "read_columns"]

#: driver modules that may contribute commands (see the module docstring)
EXTENSIONS: tuple[str, ...] = (
    "usm_autonomy.drivers.gige.cli",
    "usm_autonomy.drivers.syncboard.cli",
)


class InputError(ValueError):
    """A user file that cannot be used; the message names the file (and line)."""


def _fail(command: str, exc: Exception) -> int:
    print(f"usm-autonomy {command}: error: {exc}", file=sys.stderr)
    return 2


# -- CSV input --------------------------------------------------------------------------------
def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_columns(
    path: Path, names: Sequence[str], aliases: Mapping[str, Sequence[str]]
) -> dict[str, F64]:
    """Read numeric CSV columns ``names`` from ``path``.

    Blank lines and ``#`` comments are skipped. A first line that is not numeric is a header
    whose column names (or ``aliases``) select the columns in any order; without a header the
    first ``len(names)`` columns are taken in order. Raises ``InputError`` naming the line.
    """
    import numpy as np

    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read as text: {exc}") from exc
    lines = text.splitlines()
    rows = [
        (i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not rows:
        raise InputError(f"{path}: no data rows")
    first_no, first = rows[0]
    fields = [f.strip() for f in first.split(",")]
    if all(_is_number(f) for f in fields):
        index = list(range(len(names)))
        width = len(fields)
        if width < len(names):
            raise InputError(
                f"{path}:{first_no}: expected {len(names)} columns ({', '.join(names)}), "
                f"got {width}"
            )
        data_rows = rows
    else:
        lower = [f.lower() for f in fields]
        index = []
        for name in names:
            cands = [name, *aliases.get(name, ())]
            hit = next((lower.index(c) for c in cands if c in lower), None)
            if hit is None:
                raise InputError(
                    f"{path}:{first_no}: header {first.strip()!r} has no column {name!r} "
                    f"(accepted: {', '.join(cands)})"
                )
            index.append(hit)
        width = len(fields)
        data_rows = rows[1:]
        if not data_rows:
            raise InputError(f"{path}: a header but no data rows")
    skip = first_no if data_rows is not rows else first_no - 1
    try:  # fast path (C parser); any trouble is located by the line-by-line pass below
        fast = np.loadtxt(path, delimiter=",", comments="#", skiprows=skip, usecols=index, ndmin=2)
        if fast.shape == (len(data_rows), len(names)) and np.isfinite(fast).all():
            widths = {ln.count(",") for _, ln in data_rows}
            if widths == {width - 1}:
                return {name: fast[:, c] for c, name in enumerate(names)}
    except ValueError:
        pass
    out = np.empty((len(data_rows), len(names)))
    for r, (no, line) in enumerate(data_rows):
        parts = line.split(",")
        if len(parts) != width:
            raise InputError(
                f"{path}:{no}: expected {width} comma-separated values, got {len(parts)}"
            )
        for c, col in enumerate(index):
            try:
                v = float(parts[col])
            except ValueError:
                raise InputError(
                    f"{path}:{no}: column {names[c]!r} is not a number: {parts[col].strip()!r}"
                ) from None
            if not math.isfinite(v):
                raise InputError(f"{path}:{no}: column {names[c]!r} is not finite: {v}")
            out[r, c] = v
    return {name: out[:, c] for c, name in enumerate(names)}


_IMU_ALIASES = {
    "t": ("t_s", "time", "time_s", "timestamp"),
    "gx": ("gyro_x", "wx", "omega_x"),
    "gy": ("gyro_y", "wy", "omega_y"),
    "gz": ("gyro_z", "wz", "omega_z"),
    "ax": ("acc_x", "accel_x"),
    "ay": ("acc_y", "accel_y"),
    "az": ("acc_z", "accel_z"),
}


# -- imu decode -------------------------------------------------------------------------------
_CSV_COLUMNS = (
    "offset,datagram_id,gx_rad_s,gy_rad_s,gz_rad_s,ax_m_s2,ay_m_s2,az_m_s2,"
    "ix_m_s2,iy_m_s2,iz_m_s2,temp_gyro_c,temp_acc_c,temp_incl_c,aux_v,ext_raw,"
    "status_gyro,status_acc,status_incl,counter,latency_us"
)


def _cmd_imu_decode(args: argparse.Namespace) -> int:
    import numpy as np

    from usm_autonomy.drivers.stim300.codec import Stim300Decoder
    from usm_autonomy.drivers.stim300.protocol import (
        NORMAL_DATAGRAMS,
        GyroUnit,
        Stim300Config,
        Stim300Error,
    )

    path = Path(args.capture)
    if not path.is_file():
        return _fail("imu decode", InputError(f"{path}: no such file"))
    try:
        cfg = Stim300Config(
            gyro_unit=GyroUnit(1 if args.gyro_unit == "incremental" else 0),
            acc_range_g=args.acc_range,
            aux_signed=not args.aux_unsigned,
        )
    except Stim300Error as exc:
        return _fail("imu decode", exc)
    dec = Stim300Decoder(cfg, auto_configure=not args.no_auto_config)
    ids: dict[int, int] = {}
    n_samples = 0
    with contextlib.ExitStack() as stack:
        fh: TextIO = sys.stdout
        if args.out:
            try:
                fh = stack.enter_context(open(args.out, "w", encoding="utf-8"))
            except OSError as exc:
                return _fail("imu decode", InputError(f"{args.out}: cannot write: {exc}"))
        if args.format == "csv":
            gyro_unit = "rad" if args.gyro_unit == "incremental" else "rad_s"
            fh.write(_CSV_COLUMNS.replace("_rad_s", "_" + gyro_unit) + "\n")
        with path.open("rb") as f:
            while chunk := f.read(1 << 16):
                batch = dec.feed_batch(chunk)
                n_samples += len(batch)
                uniq, cnt = np.unique(batch.datagram_id, return_counts=True)
                for did, k in zip(uniq.tolist(), cnt.tolist(), strict=True):
                    ids[did] = ids.get(did, 0) + k
                if args.format == "csv" and len(batch):
                    _write_csv(fh, batch)
        dec.finish()
    c = dec.counters
    report = sys.stderr if args.format == "csv" and args.out is None else sys.stdout
    print(f"{path}: {c.bytes_fed} bytes", file=report)
    print(f"  good datagrams      {c.good} ({n_samples} normal, {c.special} special)", file=report)
    print(f"  CRC-failed          {c.crc_failed}", file=report)
    print(f"  skipped bytes       {c.skipped_bytes}", file=report)
    print(f"  CR/LF trailer bytes {c.trailer_bytes}", file=report)
    for did, n_did in sorted(ids.items()):
        print(f"  datagram 0x{did:02X} ({NORMAL_DATAGRAMS[did].name}): {n_did}", file=report)
    for sp in dec.pop_specials():
        summary = getattr(sp.decoded, "summary", None)
        what = sp.error or (summary() if summary is not None else str(sp.decoded))
        print(f"  {sp.kind.value} at byte {sp.offset}: {what}", file=report)
    if c.good == 0:
        print(f"usm-autonomy imu decode: error: {path}: no valid STIM300 datagram", file=sys.stderr)
        return 2
    return 0


def _write_csv(fh: TextIO, batch: SampleBatch) -> None:
    """Rows of a ``SampleBatch``; blocks a datagram does not carry are empty fields."""
    import numpy as np

    from usm_autonomy.drivers.stim300.protocol import NORMAL_DATAGRAMS

    counts, si = batch.counts, batch.si
    lines = []
    for r in range(counts.shape[0]):
        row = counts[r]
        spec = NORMAL_DATAGRAMS[int(row[29])]
        s = si[r]
        vals = [str(int(row[28])), f"0x{int(row[29]):02X}"]
        vals += [repr(float(v)) for v in s[0:3]]
        vals += [repr(float(v)) for v in s[4:7]] if spec.has_acc else ["", "", ""]
        vals += [repr(float(v)) for v in s[8:11]] if spec.has_incl else ["", "", ""]
        for cluster, col in (("gyro", 12), ("acc", 16), ("incl", 20)):
            present = cluster in spec.temp_clusters
            vals.append(repr(float(np.mean(s[col : col + 3]))) if present else "")
        vals.append(repr(float(s[24])) if spec.ext == "aux" else "")
        vals.append(str(int(row[24])) if spec.ext else "")
        vals.append(str(int(row[3])))
        vals.append(str(int(row[7])) if spec.has_acc else "")
        vals.append(str(int(row[11])) if spec.has_incl else "")
        vals += [str(int(row[26])), str(int(row[27]))]
        lines.append(",".join(vals))
    fh.write("\n".join(lines) + "\n")


# -- calibrate depth --------------------------------------------------------------------------
def _cmd_calibrate_depth(args: argparse.Namespace) -> int:
    from usm_autonomy.drivers.depth import (
        THESIS_OFFSET_M,
        THESIS_SLOPE_M_PER_V,
        DepthCalibrationError,
        fit_depth_calibration,
    )

    path = Path(args.pairs)
    try:
        cols = read_columns(
            path,
            ["voltage", "depth"],
            {
                "voltage": ("voltage_v", "v", "volt", "volts", "aux_v", "p_output"),
                "depth": ("depth_m", "d", "d_m"),
            },
        )
        fit = fit_depth_calibration(cols["voltage"], cols["depth"])
    except (InputError, DepthCalibrationError) as exc:
        return _fail(
            "calibrate depth", exc if isinstance(exc, InputError) else InputError(f"{path}: {exc}")
        )
    print(f"{path}: {fit.n} pairs")
    print(f"  D = {fit.slope_m_per_v:.4f} V {fit.offset_m:+.4f}  (depth in m, V in volts)")
    print(f"  slope  {fit.slope_m_per_v:.6g} m/V")
    print(f"  offset {fit.offset_m:.6g} m")
    print(f"  r^2    {fit.r2:.6f}")
    print(
        f"  residual std {fit.residual_std_m:.4g} m, max |residual| {fit.max_abs_residual_m:.4g} m"
    )
    print(f"  thesis section 4.3.3: D = {THESIS_SLOPE_M_PER_V} V {THESIS_OFFSET_M:+} (r^2 0.9999)")
    print("  for the sensors file:")
    print(f"  [depth]\n  slope_m_per_v = {fit.slope_m_per_v:.6g}\n  offset_m = {fit.offset_m:.6g}")
    return 0


# -- calibrate imu-allan ----------------------------------------------------------------------
def _cmd_calibrate_allan(args: argparse.Namespace) -> int:
    import numpy as np

    from usm_autonomy.drivers.calibration.allan import (
        AllanError,
        analyse_imu,
        compare_with_table_4_2,
        plot_allan,
    )

    path = Path(args.log)
    names = ["t", "gx", "gy", "gz", "ax", "ay", "az"]
    try:
        cols = read_columns(path, names, _IMU_ALIASES)
        gyro = np.stack([cols["gx"], cols["gy"], cols["gz"]], axis=1)
        if args.gyro_unit == "deg":
            gyro = np.deg2rad(gyro)
        acc = np.stack([cols["ax"], cols["ay"], cols["az"]], axis=1)
        results = analyse_imu(cols["t"], gyro, acc)
    except (InputError, AllanError) as exc:
        return _fail(
            "calibrate imu-allan",
            exc if isinstance(exc, InputError) else InputError(f"{path}: {exc}"),
        )
    r0 = next(iter(results.values()))
    print(
        f"{path}: {r0.n_samples} samples at {r0.fs_hz:.2f} Hz "
        f"({r0.n_samples / r0.fs_hz / 3600:.2f} h)"
    )
    head = (
        f"{'axis':5s}{'white noise N':>15s}{'table 4.2':>11s}{'ratio':>7s}"
        f"{'bias instab. B':>16s}{'at tau':>9s}{'random walk K':>15s}"
        f"{'table 4.2':>11s}{'ratio':>7s}"
    )
    print(head)
    for row in compare_with_table_4_2(results):
        print(
            f"{row['channel']!s:5s}{row['white_noise']:15.3e}{row['table_white_noise']:11.2e}"
            f"{row['white_ratio']:7.2f}{row['bias_instability']:16.3e}"
            f"{row['tau_bias_instability_s']:8.1f}s{row['random_walk']:15.3e}"
            f"{row['table_random_walk']:11.2e}{row['random_walk_ratio']:7.2f}"
        )
    print("units: gyro N rad/s/sqrt(Hz), K rad/s^2/sqrt(Hz), B rad/s; acc N m/s^2/sqrt(Hz),")
    print("       K m/s^3/sqrt(Hz), B m/s^2. K is nan when the log is too short to show +1/2.")
    if args.png:
        out = plot_allan(results, args.png, title=path.name)
        print(f"plot written to {out}")
    return 0


# -- calibrate stereo -------------------------------------------------------------------------
def _board_from_args(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from usm_autonomy.drivers.calibration.boards import AprilGridSpec, CharucoSpec, CheckerboardSpec

    if args.board == "checkerboard":
        return CheckerboardSpec(args.cols, args.rows, args.square)
    if args.board == "aprilgrid":
        return AprilGridSpec(args.tags_x, args.tags_y, args.tag, args.spacing)
    return CharucoSpec(args.squares_x, args.squares_y, args.square, args.marker)


def _stereo_pairs(folder: Path) -> list[tuple[Path, Path]]:
    if not folder.is_dir():
        raise InputError(f"{folder}: not a directory")
    exts = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
    files = [p for p in sorted(folder.iterdir()) if p.suffix.lower() in exts]
    left = {
        p.name[len("left_") :].rsplit(".", 1)[0]: p for p in files if p.name.startswith("left_")
    }
    right = {
        p.name[len("right_") :].rsplit(".", 1)[0]: p for p in files if p.name.startswith("right_")
    }
    if not left and not right:
        raise InputError(f"{folder}: no left_*/right_* images (png, jpg, bmp, tif)")
    unmatched = sorted(set(left) ^ set(right))
    if unmatched:
        names = ", ".join(unmatched[:5])
        print(
            f"warning: {len(unmatched)} image(s) without a partner skipped: {names}",
            file=sys.stderr,
        )
    keys = sorted(set(left) & set(right))
    if not keys:
        raise InputError(f"{folder}: no left_X/right_X pair with the same X")
    return [(left[k], right[k]) for k in keys]


def _cmd_calibrate_stereo(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from usm_autonomy.drivers.calibration.boards import BoardError
    from usm_autonomy.drivers.calibration.stereo_calib import (
        CalibrationError,
        calibrate_stereo_images,
    )

    try:
        board = _board_from_args(args)
        pairs = _stereo_pairs(Path(args.images))
        images: list[tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]] = []
        for lp, rp in pairs:
            pair: list[npt.NDArray[np.uint8]] = []
            for p in (lp, rp):
                img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
                if img is None:
                    raise InputError(f"{p}: not a readable image")
                pair.append(np.asarray(img, dtype=np.uint8))
            images.append((pair[0], pair[1]))
        cal, found = calibrate_stereo_images(images, board)
    except (InputError, BoardError, CalibrationError) as exc:
        return _fail("calibrate stereo", exc)
    for (lp, rp), (fl, fr) in zip(pairs, found, strict=True):
        if not (fl and fr):
            missing = ", ".join(p.name for p, f in ((lp, fl), (rp, fr)) if not f)
            print(f"board not found in {missing}", file=sys.stderr)
    print(f"{args.images}: {len(pairs)} pairs, board {board}")
    print(cal.table())
    if args.out:
        Path(args.out).write_text(json.dumps(cal.to_dict(), indent=2) + "\n", encoding="utf-8")
        print(f"calibration written to {args.out}")
    return 0


# -- calibrate time-offset --------------------------------------------------------------------
def _load_recording(path: Path) -> tuple[F64, F64, F64, F64]:
    """(t_imu, gyro (N, 3), t_cam, camera rotation rate) from a folder or an .npz file."""
    import numpy as np

    from usm_autonomy.drivers.calibration.time_offset import rotation_rate_from_quaternions

    if path.is_dir():
        imu = read_columns(path / "imu.csv", ["t", "gx", "gy", "gz"], _IMU_ALIASES)
        cam_path = path / "camera.csv"
        if not cam_path.is_file():
            raise InputError(f"{cam_path}: no such file (camera poses t,qw,qx,qy,qz or t,rate)")
        header = cam_path.read_text(encoding="utf-8").lstrip().split("\n", 1)[0].lower()
        if "rate" in header:
            cam = read_columns(
                cam_path, ["t", "rate"], {"t": _IMU_ALIASES["t"], "rate": ("rate_rad_s",)}
            )
            t_cam, rate = cam["t"], cam["rate"]
        else:
            cam = read_columns(cam_path, ["t", "qw", "qx", "qy", "qz"], {"t": _IMU_ALIASES["t"]})
            q = np.stack([cam["qw"], cam["qx"], cam["qy"], cam["qz"]], axis=1)
            t_cam, rate = rotation_rate_from_quaternions(cam["t"], q)
        gyro = np.stack([imu["gx"], imu["gy"], imu["gz"]], axis=1)
        return imu["t"], gyro, t_cam, rate
    if path.suffix == ".npz" and path.is_file():
        try:
            with np.load(path) as z:
                keys = set(z.files)
                need = {"t_imu", "gyro", "t_cam"}
                if not need <= keys or not ({"q_wxyz", "rate_cam"} & keys):
                    raise InputError(
                        f"{path}: needs arrays t_imu, gyro, t_cam and q_wxyz or rate_cam; "
                        f"has {', '.join(sorted(keys))}"
                    )
                t_imu, gyro, t_cam = (
                    np.asarray(z[k], dtype=np.float64) for k in ("t_imu", "gyro", "t_cam")
                )
                if "rate_cam" in keys:
                    rate = np.asarray(z["rate_cam"], dtype=np.float64)
                else:
                    t_cam, rate = rotation_rate_from_quaternions(t_cam, z["q_wxyz"])
        except (OSError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError(f"{path}: not a readable .npz file: {exc}") from exc
        return t_imu, gyro, t_cam, rate
    raise InputError(f"{path}: expected a folder with imu.csv and camera.csv, or an .npz file")


def _cmd_calibrate_time_offset(args: argparse.Namespace) -> int:
    from usm_autonomy.drivers.calibration.time_offset import (
        TimeOffsetError,
        estimate_time_offset,
        windowed_time_offset,
    )

    path = Path(args.recording)
    try:
        t_imu, gyro, t_cam, rate = _load_recording(path)
        res = estimate_time_offset(t_imu, gyro, t_cam, rate, args.max_offset)
        windows = None
        if args.window:
            windows = windowed_time_offset(t_imu, gyro, t_cam, rate, args.window, args.max_offset)
    except (InputError, TimeOffsetError) as exc:
        return _fail(
            "calibrate time-offset",
            exc if isinstance(exc, InputError) else InputError(f"{path}: {exc}"),
        )
    print(f"{path}: camera - IMU time offset {res.offset_s * 1e3:.3f} ms")
    print(
        f"  correlation {res.correlation:.4f} over {res.n_samples} samples "
        f"of {res.dt_s * 1e3:.2f} ms"
    )
    print("  correct camera stamps with t_cam - offset")
    if windows is not None:
        centres, offs = windows
        print(f"  per {args.window:g} s window (a growing offset means a growing backlog):")
        for c, o in zip(centres.tolist(), offs, strict=True):
            print(
                f"    t = {c:9.2f} s: {o.offset_s * 1e3:9.3f} ms (correlation {o.correlation:.3f})"
            )
    return 0


# -- registration -----------------------------------------------------------------------------
def _positive_float(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def _register_imu(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    imu = sub.add_parser("imu", help="STIM300 tools")
    imu_sub = imu.add_subparsers(dest="imu_command", required=True, metavar="ACTION")
    dec = imu_sub.add_parser("decode", help="decode a raw STIM300 byte capture")
    dec.add_argument("capture", help="raw bytes as read from the serial port")
    dec.add_argument("--format", choices=["summary", "csv"], default="summary")
    dec.add_argument("--out", help="write the CSV here instead of stdout")
    dec.add_argument("--acc-range", type=int, default=10, choices=[2, 5, 10, 30, 80], help="g")
    dec.add_argument("--gyro-unit", choices=["rate", "incremental"], default="rate")
    dec.add_argument("--aux-unsigned", action="store_true", help="AUX as unsigned 0..5 V")
    dec.add_argument(
        "--no-auto-config",
        action="store_true",
        help="ignore Configuration datagrams in the capture",
    )
    dec.set_defaults(func=_cmd_imu_decode)


def _register_calibrate(sub: argparse._SubParsersAction) -> argparse._SubParsersAction:  # type: ignore[type-arg]
    cal = sub.add_parser("calibrate", help="sensor calibration tools")
    cal_sub: argparse._SubParsersAction = cal.add_subparsers(  # type: ignore[type-arg]
        dest="calibrate_command", required=True, metavar="WHAT"
    )

    depth = cal_sub.add_parser("depth", help="fit D = slope V + offset to voltage,depth pairs")
    depth.add_argument("pairs", help="CSV with voltage,depth rows (header optional)")
    depth.set_defaults(func=_cmd_calibrate_depth)

    allan = cal_sub.add_parser("imu-allan", help="Allan deviation of a static IMU log")
    allan.add_argument("log", help="CSV t,gx,gy,gz,ax,ay,az (s, rad/s, m/s^2)")
    allan.add_argument("--png", help="write the Allan deviation plot to this PNG")
    allan.add_argument(
        "--gyro-unit", choices=["rad", "deg"], default="rad", help="gyro column unit"
    )
    allan.set_defaults(func=_cmd_calibrate_allan)

    st = cal_sub.add_parser("stereo", help="stereo calibration from left_*/right_* images")
    st.add_argument("images", help="folder with left_X.png / right_X.png pairs")
    st.add_argument(
        "--board", choices=["checkerboard", "aprilgrid", "charuco"], default="checkerboard"
    )
    st.add_argument("--cols", type=int, default=6, help="checkerboard inner corners across")
    st.add_argument("--rows", type=int, default=4, help="checkerboard inner corners down")
    st.add_argument("--square", type=_positive_float, default=0.1, help="square size [m]")
    st.add_argument("--tags-x", type=int, default=5, help="AprilGrid tags across")
    st.add_argument("--tags-y", type=int, default=5, help="AprilGrid tags down")
    st.add_argument("--tag", type=_positive_float, default=0.08, help="AprilGrid tag size [m]")
    st.add_argument("--spacing", type=_positive_float, default=0.3, help="AprilGrid gap / tag")
    st.add_argument("--squares-x", type=int, default=7, help="ChArUco squares across")
    st.add_argument("--squares-y", type=int, default=5, help="ChArUco squares down")
    st.add_argument("--marker", type=_positive_float, default=0.07, help="ChArUco marker [m]")
    st.add_argument("--out", help="write the calibration as JSON")
    st.set_defaults(func=_cmd_calibrate_stereo)

    to = cal_sub.add_parser("time-offset", help="camera-IMU time offset from a recording")
    to.add_argument(
        "recording", help="folder with imu.csv and camera.csv, or .npz (t_imu, gyro, t_cam, q_wxyz)"
    )
    to.add_argument("--max-offset", type=_positive_float, default=1.0, help="search range [s]")
    to.add_argument("--window", type=_positive_float, help="also estimate per window of S s")
    to.set_defaults(func=_cmd_calibrate_time_offset)
    return cal_sub


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``imu`` and ``calibrate`` commands (and those of ``EXTENSIONS``)."""
    _register_imu(subparsers)
    cal_sub = _register_calibrate(subparsers)
    here = Path(__file__).resolve().parent
    for modname in EXTENSIONS:
        # look for the file first: importing a sibling package just to ask would load it all
        rel = modname.removeprefix(__package__ + ".").split(".") if __package__ else []
        if rel and not here.joinpath(*rel[:-1], rel[-1] + ".py").is_file():
            if modname not in sys.modules:
                continue
        mod = importlib.import_module(modname)
        for hook_name, target in (("register", subparsers), ("register_calibrate", cal_sub)):
            hook: Callable[[argparse._SubParsersAction], None] | None  # type: ignore[type-arg]
            hook = getattr(mod, hook_name, None)
            if hook is not None:
                hook(target)
