"""Logging: structured JSON lines (with journald priority prefixes) or a readable console.

Under systemd (``JOURNAL_STREAM`` set) the default is ``json``: each line starts with the
sd-daemon priority prefix ``<N>`` (3 error, 4 warning, 6 info, 7 debug) so journald files it at
the right level, followed by one JSON object. Interactively the console form is used.
Extra structured fields are passed with ``log.info("msg", extra={"fields": {...}})``.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from typing import Any, Literal

__all__ = ["JsonFormatter", "configure_logging", "journald_priority"]

LogFormat = Literal["auto", "console", "json"]


def journald_priority(levelno: int) -> int:
    """Map a Python log level to a syslog/journald priority."""
    if levelno >= logging.CRITICAL:
        return 2
    if levelno >= logging.ERROR:
        return 3
    if levelno >= logging.WARNING:
        return 4
    if levelno >= logging.INFO:
        return 6
    return 7


class JsonFormatter(logging.Formatter):
    """One JSON object per line, optionally prefixed with ``<priority>``."""

    def __init__(self, priority_prefix: bool = True) -> None:
        super().__init__()
        self.priority_prefix = priority_prefix

    def format(self, record: logging.LogRecord) -> str:
        doc: dict[str, Any] = {
            "t": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        fields = getattr(record, "fields", None)
        if isinstance(fields, dict):
            doc.update(fields)
        if record.exc_info:
            doc["exc"] = self.formatException(record.exc_info)
        line = json.dumps(doc, default=str)
        if self.priority_prefix:
            return f"<{journald_priority(record.levelno)}>{line}"
        return line


def configure_logging(level: str = "info", fmt: LogFormat = "auto") -> None:
    """Install one handler on the root logger (idempotent)."""
    if fmt == "auto":
        fmt = "json" if os.environ.get("JOURNAL_STREAM") else "console"
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, "_usm_handler", False):
            root.removeHandler(h)
    handler: logging.Handler
    if fmt == "json":
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(JsonFormatter(priority_prefix=True))
    else:
        from rich.console import Console
        from rich.logging import RichHandler

        handler = RichHandler(
            console=Console(stderr=True),
            show_path=False,
            rich_tracebacks=False,
            log_time_format="%H:%M:%S.%f",
        )
    setattr(handler, "_usm_handler", True)  # noqa: B010 - marks our handler for idempotence
    root.addHandler(handler)
    root.setLevel(level.upper())
