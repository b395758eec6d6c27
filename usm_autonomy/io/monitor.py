"""``usm-autonomy monitor``: a terminal dashboard (or JSON lines) of a vehicle over Zenoh.

The monitor opens its own Zenoh session (``client_config``: explicit endpoints, scouting off,
optional user/password or a JSON5 file for TLS), subscribes to the vehicle's telemetry
(``<root>/tm/**``, inside the prefix an ACL allows), watches the liveliness tokens
(``<root>/alive/**``) and queries ``<root>/q/state`` every period, which also measures the link
round trip. Zenoh callbacks only enqueue samples; the main thread decodes them into a
``MonitorState`` and renders it with rich (``Live``) or prints one JSON object per period.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from usm_autonomy.io import cdr
from usm_autonomy.io.keyspace import KeySpace, KeySpaceError, unpack_attachment

__all__ = ["MonitorError", "MonitorState", "client_config", "open_client", "run_monitor", "render"]


class MonitorError(ValueError):
    """Bad monitor options or no usable Zenoh session."""


def client_config(
    connect: list[str],
    user: str | None = None,
    password: str | None = None,
    config_file: str | None = None,
    mode: str = "peer",
) -> Any:
    """A Zenoh config for a topside tool: connect to ``connect``, listen nowhere, no scouting."""
    import zenoh

    if config_file:
        if not Path(config_file).is_file():
            raise MonitorError(f"Zenoh config file {config_file} not found")
        from usm_autonomy.io.zenoh_bridge import resolve_config_paths

        cfg = zenoh.Config.from_file(config_file)
        resolve_config_paths(cfg, Path(config_file).resolve().parent)
    else:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(mode))
        cfg.insert_json5("listen/endpoints", "[]")
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    if user:
        cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(password or ""))
    return cfg


def open_client(cfg: Any, wait_s: float = 5.0) -> Any:
    """Open a session and wait until it has a peer or router (MonitorError after ``wait_s``).

    In peer mode Zenoh opens the session even when the link is refused (wrong password, no
    certificate) and keeps retrying, so the wait is what detects a refused connection.
    """
    import zenoh

    zenoh.init_log_from_env_or("error")
    s = zenoh.open(cfg)
    t_end = time.monotonic() + wait_s
    while time.monotonic() < t_end:
        info = s.info
        if info.peers_zid() or info.routers_zid():
            return s
        time.sleep(0.02)
    s.close()
    raise MonitorError(
        f"no Zenoh peer reachable within {wait_s:g} s (wrong endpoint, credentials or certificate?)"
    )


@dataclass
class _Rate:
    window_s: float = 5.0
    times: deque[float] = field(default_factory=deque)

    def add(self, t: float) -> None:
        self.times.append(t)
        while self.times and t - self.times[0] > self.window_s:
            self.times.popleft()

    def hz(self, now: float) -> float:
        while self.times and now - self.times[0] > self.window_s:
            self.times.popleft()
        if len(self.times) < 2:
            return 0.0
        return (len(self.times) - 1) / max(self.times[-1] - self.times[0], 1e-9)


class MonitorState:
    """What the dashboard shows, built from decoded telemetry (pure: no Zenoh, no I/O)."""

    def __init__(self, ks: KeySpace) -> None:
        self.ks = ks
        self.mission_state = ""
        self.slam = ""
        self.pose: dict[str, Any] = {}
        self.depth_m: float | None = None
        self.detections: int | None = None
        self.path: dict[str, Any] = {}
        self.health: dict[str, dict[str, Any]] = {}
        self.alive: set[str] = set()
        self.rates: dict[str, _Rate] = {}
        self.latency_ms: deque[float] = deque(maxlen=50)
        self.rtt_ms: float | None = None
        self.status: dict[str, Any] = {}
        self.last_rx = 0.0
        self.errors = 0

    def feed(
        self,
        key: str,
        payload: bytes,
        encoding: str,
        attachment: bytes | None,
        now: float,
        now_ns: int,
    ) -> None:
        """Account one telemetry sample (``now`` monotonic s, ``now_ns`` host epoch ns)."""
        try:
            topic = self.ks.topic_of(key)
        except KeySpaceError:
            return
        self.last_rx = now
        self.rates.setdefault(topic, _Rate()).add(now)
        if attachment is not None:
            try:
                _, t_src, _ = unpack_attachment(attachment)
                self.latency_ms.append((now_ns - t_src) / 1e6)
            except ValueError:
                self.errors += 1
        schema = encoding.split(";", 1)[1] if ";" in encoding else ""
        try:
            if encoding.startswith("application/cdr"):
                self._cdr(topic, schema, payload)
            elif encoding.startswith("application/json"):
                self._json(topic, json.loads(payload))
        except (ValueError, KeyError, TypeError):
            self.errors += 1

    def _cdr(self, topic: str, schema: str, payload: bytes) -> None:
        if schema == cdr.ODOMETRY_TYPE:
            o = cdr.cdr_to_odometry(payload)
            self.pose = {
                "frame_id": o.frame_id,
                "p_m": [round(float(x), 3) for x in o.p_m],
                "q_wb": [round(float(x), 4) for x in o.q_wb],
                "t_ns": o.t_ns,
            }
        elif schema == cdr.PATH_TYPE:
            p = cdr.cdr_to_path(payload)
            self.path = {"waypoints": int(len(p.waypoints_ned))}

    def _json(self, topic: str, doc: Any) -> None:
        if topic == "mission/state":
            self.mission_state = str(doc.get("state", ""))
        elif topic == "slam/state":
            self.slam = str(doc.get("status", ""))
        elif topic == "sensors/depth":
            v = doc.get("depth_m")
            self.depth_m = float(v) if isinstance(v, (int, float)) else None
        elif topic == "perception/detections":
            ids = doc.get("class_ids", {})
            shape = ids.get("shape", [0]) if isinstance(ids, dict) else [len(ids)]
            self.detections = int(shape[0]) if shape else 0
        elif topic == "daemon/health":
            self.health[str(doc.get("source"))] = {
                "level": {0: "OK", 1: "DEGRADED", 2: "FAILED"}.get(doc.get("level"), "?"),
                "message": doc.get("message", ""),
            }
        elif topic == "daemon/status":
            self.apply_state(doc)

    def apply_state(self, doc: dict[str, Any]) -> None:
        """Fold a ``q/state`` answer or a status summary in."""
        self.status = doc
        if doc.get("mission_state"):
            self.mission_state = str(doc["mission_state"])
        for name, h in doc.get("health", {}).items():
            self.health[name] = {"level": h.get("level", "?"), "message": h.get("message", "")}
        if "pose" in doc:
            p = doc["pose"]
            self.pose = {
                "frame_id": p.get("frame_id"),
                "p_m": p.get("p_m"),
                "q_wb": p.get("q_wb"),
                "t_ns": p.get("t_ns"),
            }
        if "slam" in doc:
            self.slam = str(doc["slam"].get("status", ""))
        if "depth_m" in doc:
            self.depth_m = float(doc["depth_m"])
        if "detections" in doc:
            self.detections = int(doc["detections"].get("count", 0))
        if "path" in doc:
            self.path = dict(doc["path"])

    def snapshot(self, now: float) -> dict[str, Any]:
        lat = sorted(self.latency_ms)
        return {
            "vehicle": self.ks.vehicle,
            "mission_state": self.mission_state,
            "slam": self.slam,
            "pose": self.pose,
            "depth_m": self.depth_m,
            "detections": self.detections,
            "path": self.path,
            "health": self.health,
            "alive": sorted(self.alive),
            "rates_hz": {k: round(r.hz(now), 2) for k, r in sorted(self.rates.items())},
            "link": {
                "rtt_ms": None if self.rtt_ms is None else round(self.rtt_ms, 3),
                "latency_p50_ms": round(lat[len(lat) // 2], 3) if lat else None,
                "since_last_rx_s": round(now - self.last_rx, 3) if self.last_rx else None,
            },
            "decode_errors": self.errors,
        }


def render(snap: dict[str, Any]) -> Any:
    """A rich renderable of a snapshot."""
    from rich.console import Group
    from rich.panel import Panel
    from rich.table import Table

    head = Table.grid(padding=(0, 2))
    for k in ("vehicle", "mission_state", "slam", "depth_m", "detections"):
        head.add_row(k, str(snap.get(k) if snap.get(k) is not None else "-"))
    pose = snap.get("pose") or {}
    head.add_row("pose", f"{pose.get('p_m', '-')} in {pose.get('frame_id', '-')}")
    path = snap.get("path") or {}
    head.add_row(
        "path", f"{path.get('waypoints', '-')} waypoints, progress {path.get('progress', '-')}"
    )
    link = snap["link"]
    head.add_row(
        "link",
        f"rtt {link['rtt_ms']} ms, latency p50 {link['latency_p50_ms']} ms, "
        f"last rx {link['since_last_rx_s']} s ago",
    )
    health = Table("subsystem", "health", "message", "alive", title="health")
    alive = set(snap.get("alive", []))
    for name, h in sorted(snap.get("health", {}).items()):
        style = {"OK": "green", "DEGRADED": "yellow", "FAILED": "red"}.get(h["level"], "")
        health.add_row(
            name,
            f"[{style}]{h['level']}[/]",
            str(h.get("message", ""))[:60],
            "yes" if name in alive else "no",
        )
    rates = Table("topic", "rate [Hz]", title="telemetry")
    for k, v in snap.get("rates_hz", {}).items():
        rates.add_row(k, f"{v:.1f}")
    return Group(Panel(head, title="usm-autonomy monitor"), health, rates)


def run_monitor(args: argparse.Namespace) -> int:
    """The CLI handler: connect, then render or print snapshots until Ctrl-C or --duration."""
    import zenoh

    if args.period <= 0:
        raise MonitorError("--period must be > 0")
    try:
        ks = KeySpace(args.vehicle, args.key_prefix)
    except KeySpaceError as exc:
        raise MonitorError(str(exc)) from None
    connect = args.connect or ([] if args.zenoh_config else ["tcp/127.0.0.1:7447"])
    password = os.environ.get("USM_ZENOH_PASSWORD") if args.user else None
    try:
        session = open_client(
            client_config(connect, args.user, password, args.zenoh_config), wait_s=args.wait
        )
    except zenoh.ZError as exc:
        raise MonitorError(f"cannot open a Zenoh session: {exc}") from None
    q: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
    state = MonitorState(ks)

    def on_sample(s: Any) -> None:  # Zenoh thread: enqueue only
        att = s.attachment.to_bytes() if s.attachment is not None else None
        q.put(
            (
                "tm",
                (
                    str(s.key_expr),
                    s.payload.to_bytes(),
                    str(s.encoding),
                    att,
                    time.monotonic(),
                    time.time_ns(),
                ),
            )
        )

    def on_alive(s: Any) -> None:
        q.put(("alive", (str(s.key_expr), s.kind == zenoh.SampleKind.PUT)))

    ents = [
        session.declare_subscriber(ks.telemetry_all, on_sample),
        session.liveliness().declare_subscriber(ks.alive_all, on_alive, history=True),
    ]
    t_end = None if args.duration is None else time.monotonic() + args.duration
    live = None
    if not args.json:
        from rich.live import Live

        live = Live(render(state.snapshot(time.monotonic())), refresh_per_second=4)
        live.start()
    try:
        while t_end is None or time.monotonic() < t_end:
            t0 = time.perf_counter()
            replies = list(session.get(ks.query_state, timeout=min(args.period, 2.0)))
            for r in replies:
                if r.ok is not None:
                    state.rtt_ms = (time.perf_counter() - t0) * 1e3
                    state.apply_state(json.loads(r.ok.payload.to_bytes()))
            deadline = t0 + args.period
            while True:
                try:
                    kind, item = q.get(timeout=max(0.0, deadline - time.perf_counter()))
                except queue.Empty:
                    break
                if kind == "tm":
                    state.feed(*item)
                else:
                    key, up = item
                    name = key.rsplit("/alive/", 1)[-1].removeprefix("node/")
                    (state.alive.add if up else state.alive.discard)(name)
            snap = state.snapshot(time.monotonic())
            if live is not None:
                live.update(render(snap))
            else:
                print(json.dumps(snap), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        if live is not None:
            live.stop()
        for e in ents:
            e.undeclare()
        session.close()
    return 0
