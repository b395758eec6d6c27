"""``usm-autonomy`` command line: argument parsing and wiring only.

Subcommands of other areas live in ``usm_autonomy/<area>/cli.py`` and expose
``register(subparsers)``; they are listed in ``AREA_CLIS`` and must import heavy libraries
inside their handlers so that start-up stays fast.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib
import importlib.util
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from usm_autonomy import __version__

__all__ = ["main", "build_parser", "AREA_CLIS"]

_T_IMPORT = time.perf_counter()  # start-up figures count from here (interpreter start excluded)

#: Area CLI modules, each with ``register(subparsers)``; missing ones are skipped.
AREA_CLIS: tuple[str, ...] = (
    "usm_autonomy.drivers.cli",
    "usm_autonomy.sim.cli",
    "usm_autonomy.control.cli",
    "usm_autonomy.planning.cli",
    "usm_autonomy.slam.cli",
    "usm_autonomy.perception.cli",
    "usm_autonomy.exploration.cli",
    "usm_autonomy.io.cli",
)


def _cmd_run(args: argparse.Namespace) -> int:
    t0 = _T_IMPORT
    from usm_autonomy.config.loader import ConfigError, load_config
    from usm_autonomy.core.logsetup import configure_logging
    from usm_autonomy.mission.daemon import Daemon

    try:
        cfg = load_config(Path(args.config) if args.config else None)
    except ConfigError as exc:
        print(f"invalid configuration:\n{exc}", file=sys.stderr)
        return 2
    d = cfg.daemon.daemon
    configure_logging(args.log_level or d.log_level, args.log_format or d.log_format)
    if args.duration is not None and args.duration <= 0:
        print("--duration must be > 0 seconds", file=sys.stderr)
        return 2

    async def _main() -> int:
        summary = await Daemon(cfg).run(args.duration, t0=t0)
        return summary.exit_code

    return asyncio.run(_main())


def _cmd_config_show(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from usm_autonomy.config.params import iter_params
    from usm_autonomy.config.schema import FILE_KINDS

    kinds = [args.kind] if args.kind else list(FILE_KINDS)
    console = Console()
    for kind in kinds:
        table = Table(title=f"{kind} file", show_lines=False)
        for col in ("key", "type", "default", "unit", "range", "description"):
            table.add_column(col, overflow="fold")
        for p in iter_params(FILE_KINDS[kind]):
            table.add_row(p.key, p.type, repr(p.default), p.unit, p.range, p.description)
        console.print(table)
    return 0


def _cmd_config_check(args: argparse.Namespace) -> int:
    from usm_autonomy.config.loader import ConfigError, check_file

    path = Path(args.file)
    try:
        kind = check_file(path, args.kind)
    except ConfigError as exc:
        print(f"invalid: {exc}", file=sys.stderr)
        return 2
    print(f"{path}: valid {kind} file")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usm-autonomy",
        description="Onboard autonomy for an underwater swimming manipulator.",
    )
    parser.add_argument("--version", action="version", version=f"usm-autonomy {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="boot the daemon and run the configured mission")
    run.add_argument("--config", help="daemon TOML file (default: configs/daemon.toml)")
    run.add_argument(
        "--duration", type=float, help="stop after S seconds of vehicle-clock time", metavar="S"
    )
    run.add_argument("--log-level", choices=["debug", "info", "warning", "error"])
    run.add_argument("--log-format", choices=["auto", "console", "json"])
    run.set_defaults(func=_cmd_run)

    from usm_autonomy.config.schema import FILE_KINDS

    cfg = sub.add_parser("config", help="document and validate configuration files")
    cfg_sub = cfg.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    show = cfg_sub.add_parser("show", help="print every key with unit, default, range, meaning")
    show.add_argument("--kind", choices=sorted(FILE_KINDS))
    show.set_defaults(func=_cmd_config_show)
    check = cfg_sub.add_parser("check", help="validate a file; exit 2 naming every bad key")
    check.add_argument("file")
    check.add_argument("--kind", choices=sorted(FILE_KINDS), help="default: from the directory")
    check.set_defaults(func=_cmd_config_check)

    for modname in AREA_CLIS:
        if importlib.util.find_spec(modname.rsplit(".", 1)[0]) is None:
            continue
        if importlib.util.find_spec(modname) is None:
            continue
        importlib.import_module(modname).register(sub)
    return parser


class _Terminated(BaseException):
    """SIGTERM arrived before the daemon installed its own handler (nothing to clean up)."""


def _early_sigterm(signum: int, frame: object) -> None:
    raise _Terminated


def main(argv: Sequence[str] | None = None) -> int:
    # Until the daemon's loop installs its handlers, SIGTERM ends start-up cleanly (exit 0).
    signal.signal(signal.SIGTERM, _early_sigterm)
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        rc: int = args.func(args)
    except KeyboardInterrupt:
        return 130
    except _Terminated:
        print("usm-autonomy: terminated during start-up", file=sys.stderr)
        return 0
    return rc


if __name__ == "__main__":
    sys.exit(main())
