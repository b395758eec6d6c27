"""``usm-autonomy recording repair|info``, ``replay`` and ``monitor`` subcommands.

Heavy imports (mcap, rosbags, zenoh, rich) happen inside the handlers so the CLI starts fast.
Exit codes: 0 ok, 1 the operation failed at run time, 2 bad input (message on stderr).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["register", "build_io_parser"]


def _err(msg: str) -> int:
    print(msg, file=sys.stderr)
    return 2


def _cmd_repair(args: argparse.Namespace) -> int:
    from usm_autonomy.io.repair import RepairError, repair

    try:
        report = repair(Path(args.file), Path(args.output) if args.output else None, args.force)
    except RepairError as exc:
        return _err(f"recording repair: {exc}")
    out = (
        Path(args.output)
        if args.output
        else Path(args.file).with_name(Path(args.file).stem + ".repaired.mcap")
    )
    print(report.summary())
    for p in report.problems:
        print(f"  {p}")
    print(f"recovered {report.messages} messages into {out}")
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from usm_autonomy.io.repair import RepairError, scan

    try:
        report, msgs = scan(Path(args.file), keep_messages=True)
    except RepairError as exc:
        return _err(f"recording info: {exc}")
    counts: dict[int, int] = {}
    t_lo = min((rm.log_time_ns for rm in msgs), default=0)
    t_hi = max((rm.log_time_ns for rm in msgs), default=0)
    for rm in msgs:
        counts[rm.channel_id] = counts.get(rm.channel_id, 0) + 1
    channels: dict[str, dict[str, Any]] = {
        info[0]: {
            "encoding": info[1],
            "schema": report.schemas.get(info[2], ("", "", b""))[0],
            "messages": counts.get(cid, 0),
        }
        for cid, info in sorted(report.channels.items())
    }
    doc = {
        "file": str(report.path),
        "state": report.summary(),
        "duration_s": (t_hi - t_lo) / 1e9,
        "metadata": dict(report.metadata),
        "channels": channels,
    }
    if args.json:
        print(json.dumps(doc, indent=1))
        return 0
    print(doc["state"])
    print(f"duration {doc['duration_s']:.3f} s")
    for name, c in channels.items():
        print(f"  {name:36s} {c['encoding']:5s} {c['schema']:36s} {c['messages']:8d}")
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from usm_autonomy.io.replay import ReplayError, ReplayOptions, replay
    from usm_autonomy.io.sources import SourceError, open_source

    if args.rate is not None and args.rate <= 0:
        return _err("--rate must be > 0 (omit it to replay as fast as possible)")
    cfg = None
    if args.config or args.nodes:
        from usm_autonomy.config.loader import ConfigError, load_config

        try:
            cfg = load_config(Path(args.config) if args.config else None)
        except ConfigError as exc:
            return _err(f"invalid configuration:\n{exc}")
    try:
        source = open_source(Path(args.file), args.left_topic, args.right_topic)
    except SourceError as exc:
        return _err(f"replay: {exc}")
    opts = ReplayOptions(
        rate=args.rate,
        t_from_s=args.t_from,
        t_to_s=args.t_to,
        topics=args.topics,
        nodes=args.nodes or (),
        output_dir=None if args.no_record else Path(args.output),
        progress=not args.no_progress and sys.stderr.isatty(),
        metadata={"source_path": str(args.file)},
        lockstep=not args.pipelined,
    )
    try:
        summary = asyncio.run(replay(source, opts, cfg=cfg))
    except (ReplayError, SourceError) as exc:
        return _err(f"replay: {exc}")
    doc = {
        "messages": summary.messages,
        "per_topic": summary.per_topic,
        "vehicle_time_s": round(summary.sim_s, 6),
        "wall_time_s": round(summary.wall_s, 6),
        "speed_x": round(summary.speed, 3),
        "nodes": summary.nodes,
        "recording": [str(p) for p in summary.files],
    }
    if args.json:
        print(json.dumps(doc))
    else:
        print(
            f"replayed {summary.messages} messages, {summary.sim_s:.2f} s of vehicle time in "
            f"{summary.wall_s:.2f} s (x{summary.speed:.1f})"
            + (f"; nodes {', '.join(summary.nodes)}" if summary.nodes else "")
        )
        for p in summary.files:
            print(f"new recording: {p}")
    return 0


def _cmd_monitor(args: argparse.Namespace) -> int:
    from usm_autonomy.io.monitor import MonitorError, run_monitor

    try:
        return run_monitor(args)
    except MonitorError as exc:
        return _err(f"monitor: {exc}")


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``recording``, ``replay`` and ``monitor`` to the main CLI."""
    rec = subparsers.add_parser("recording", help="inspect and repair MCAP recordings")
    rec_sub = rec.add_subparsers(dest="recording_command", required=True, metavar="ACTION")
    rep = rec_sub.add_parser("repair", help="recover the completed chunks of a truncated file")
    rep.add_argument("file")
    rep.add_argument("--output", "-o", help="output file (default FILE stem + .repaired.mcap)")
    rep.add_argument("--force", action="store_true", help="rewrite even a complete file")
    rep.set_defaults(func=_cmd_repair)
    info = rec_sub.add_parser("info", help="channels, message counts and state of a recording")
    info.add_argument("file")
    info.add_argument("--json", action="store_true")
    info.set_defaults(func=_cmd_info)

    rp = subparsers.add_parser(
        "replay", help="replay a recording (MCAP, ROS bag, EuRoC) on the replay clock"
    )
    rp.add_argument("file", help="MCAP file or folder of segments, .bag, rosbag2 or EuRoC folder")
    rp.add_argument("--rate", type=float, help="real-time factor (default: as fast as possible)")
    rp.add_argument(
        "--from",
        dest="t_from",
        type=float,
        metavar="T",
        help="start T seconds after the first message",
    )
    rp.add_argument(
        "--to", dest="t_to", type=float, metavar="T", help="stop T seconds after the first message"
    )
    rp.add_argument(
        "--nodes",
        nargs="+",
        metavar="NAME",
        help="node groups to re-run (NODE_FACTORIES names, e.g. slam perception)",
    )
    rp.add_argument(
        "--topics",
        nargs="+",
        metavar="PATTERN",
        help="topics to feed (fnmatch; default all, or sensors/* with --nodes)",
    )
    rp.add_argument("--output", default="recordings", help="directory of the new recording")
    rp.add_argument(
        "--pipelined",
        action="store_true",
        help="feed the next message while the nodes' worker jobs still run (faster, but what "
        "a node sees per frame then depends on timing; default: lockstep, deterministic)",
    )
    rp.add_argument("--no-record", action="store_true", help="do not write a new recording")
    rp.add_argument("--config", help="daemon TOML file for the re-run nodes")
    rp.add_argument("--left-topic", help="bag topic of the left images")
    rp.add_argument("--right-topic", help="bag topic of the right images")
    rp.add_argument("--no-progress", action="store_true")
    rp.add_argument("--json", action="store_true", help="print the summary as JSON")
    rp.set_defaults(func=_cmd_replay)

    mon = subparsers.add_parser("monitor", help="terminal dashboard of a vehicle over Zenoh")
    mon.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="Zenoh endpoint, e.g. tcp/192.168.1.10:7447 (repeatable)",
    )
    mon.add_argument("--vehicle", default="usm1")
    mon.add_argument("--key-prefix", default="usm/@v1")
    mon.add_argument("--zenoh-config", help="Zenoh JSON5 config (TLS, credentials)")
    mon.add_argument("--user", help="Zenoh user name (password from $USM_ZENOH_PASSWORD)")
    mon.add_argument("--json", action="store_true", help="print one JSON snapshot per period")
    mon.add_argument("--period", type=float, default=1.0, help="refresh period [s]")
    mon.add_argument("--duration", type=float, help="exit after S seconds")
    mon.add_argument("--wait", type=float, default=5.0, help="seconds to wait for the link")
    mon.set_defaults(func=_cmd_monitor)


def build_io_parser() -> argparse.ArgumentParser:
    """A parser with only these subcommands (tests, and ``python -m usm_autonomy.io.cli``)."""
    p = argparse.ArgumentParser(prog="usm-autonomy")
    register(p.add_subparsers(dest="command", required=True))
    return p


if __name__ == "__main__":
    a = build_io_parser().parse_args()
    sys.exit(a.func(a))
