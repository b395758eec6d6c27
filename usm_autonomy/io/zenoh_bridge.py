"""The Zenoh bridge: one session per daemon for telemetry, liveliness, queries and commands.

A node like any other: it subscribes to the bus topics that have a telemetry rate
(``io.telemetry.rates_hz``), rate-limits them per topic (token bucket, wall time: the limit is
about link bandwidth), encodes them (``keyspace.py``: ROS 2 CDR for standard types, JSON
otherwise) and puts them on ``<root>/tm/<topic>``. Images are JPEG-encoded and published from
the worker pool so the loop never waits on them.

Zenoh delivers queries on its own threads. The callbacks here do nothing that waits: a state,
config or map query is handed to the event loop with ``loop.call_soon_threadsafe`` and answered
there; a command is first checked for size and rate in the callback (a flood is refused
there, without touching the loop) and then handed over the same way.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from usm_autonomy.core import messages as m
from usm_autonomy.core import topics as T
from usm_autonomy.core.bus import Subscription, Topic
from usm_autonomy.core.messages import HealthLevel
from usm_autonomy.core.node import Node, NodeContext
from usm_autonomy.io import cdr
from usm_autonomy.io.commands import CommandHandler, CommandReply, TokenBucket
from usm_autonomy.io.jsoncodec import encode_message, to_jsonable, type_ref
from usm_autonomy.io.keyspace import KeySpace, pack_attachment
from usm_autonomy.io.settings import IoSection, ZenohSection
from usm_autonomy.io.topics import OPERATOR_COMMAND
from usm_autonomy.mission.hsm import MissionStateMachine

__all__ = ["ZenohBridge", "zenoh_config", "resolve_config_paths", "BridgeError", "PATH_KEYS"]

log = logging.getLogger("usm_autonomy.io.zenoh")

#: Config keys holding file paths; relative values are resolved against the config file.
PATH_KEYS = (
    "transport/auth/usrpwd/dictionary_file",
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key",
)

_IMPORTANT = ("mission/", "daemon/health", "slam/state", "operator/")


class BridgeError(RuntimeError):
    """The Zenoh session cannot be configured or opened."""


def resolve_config_paths(cfg: Any, base_dir: Path) -> None:
    """Make the relative file paths of a Zenoh config (``PATH_KEYS``) relative to ``base_dir``."""
    for key in PATH_KEYS:
        try:
            val = json.loads(cfg.get_json(key))
        except Exception:  # the key is absent in this config
            continue
        if isinstance(val, str) and val and not Path(val).is_absolute():
            cfg.insert_json5(key, json.dumps(str((base_dir / val).resolve())))


def zenoh_config(s: ZenohSection, base_dir: Path | None = None) -> Any:
    """A ``zenoh.Config`` from the settings: file (paths made absolute), then overrides."""
    import zenoh

    if s.config_file:
        path = Path(s.config_file)
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        if not path.is_file():
            raise BridgeError(f"Zenoh config file {path} not found")
        try:
            cfg = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises ZError for syntax and key errors
            raise BridgeError(f"Zenoh config {path}: {exc}") from None
        resolve_config_paths(cfg, path.parent)
        listen_default: list[str] = []
    else:
        cfg = zenoh.Config()
        listen_default = ["tcp/127.0.0.1:7447"]
    try:
        cfg.insert_json5("mode", json.dumps(s.mode))
        listen = s.listen or listen_default
        if listen:
            cfg.insert_json5("listen/endpoints", json.dumps(listen))
        if s.connect:
            cfg.insert_json5("connect/endpoints", json.dumps(s.connect))
        if not s.multicast_scouting:
            cfg.insert_json5("scouting/multicast/enabled", "false")
            cfg.insert_json5("scouting/gossip/enabled", "false")
    except Exception as exc:
        raise BridgeError(f"bad Zenoh setting: {exc}") from None
    return cfg


class _Telemetry:
    """How one bus topic goes out: key, encoding, rate limit, per-key sequence."""

    def __init__(self, topic: Topic[Any], rate_hz: float, ks: KeySpace, io: IoSection) -> None:
        self.topic = topic
        self.limit = TokenBucket(rate_hz, 2.0) if rate_hz > 0 else None
        t = topic.msg_type
        self.image = issubclass(t, m.StereoFrame)
        self.jpeg = self.image and io.telemetry.image_format == "jpeg"
        self.ros_type = ""
        self.encode: Callable[[Any], bytes] = encode_message
        if issubclass(t, m.ImuSample):
            self.ros_type, self.encode = cdr.IMU_TYPE, cdr.imu_to_cdr
        elif issubclass(t, m.Odometry):
            self.ros_type, self.encode = cdr.ODOMETRY_TYPE, cdr.odometry_to_cdr
        elif issubclass(t, m.Path):
            self.ros_type, self.encode = cdr.PATH_TYPE, cdr.path_to_cdr
        elif issubclass(t, m.MapPoints):
            self.ros_type, self.encode = cdr.POINTCLOUD2_TYPE, cdr.map_points_to_cdr
        elif self.image:
            self.ros_type = cdr.COMPRESSED_IMAGE_TYPE if self.jpeg else cdr.IMAGE_TYPE
        name = topic.name + ("/left" if self.image else "")
        self.key = ks.telemetry(name)
        mirror = io.zenoh.ros2_mirror_prefix
        self.mirror_key = ks.ros2_mirror(mirror, name) if mirror and self.ros_type else ""
        self.schema = self.ros_type or type_ref(t)
        self.important = topic.name.startswith(_IMPORTANT)
        self.quality = io.telemetry.jpeg_quality
        self.seq = 0
        self.sent = 0
        self.limited = 0
        self.errors = 0
        self.gid = b""
        self.pubs: list[Any] = []

    def image_payload(self, f: m.StereoFrame) -> bytes:
        if not self.jpeg:
            return cdr.image_to_cdr(f.left, f.t_ns, "cam_left")
        import cv2

        ok, buf = cv2.imencode(".jpg", f.left, [int(cv2.IMWRITE_JPEG_QUALITY), self.quality])
        if not ok:
            raise cdr.CdrError("JPEG encoding failed")
        return cdr.compressed_image_to_cdr(buf.tobytes(), f.t_ns, "cam_left")


class ZenohBridge(Node):
    """See the module docstring. ``hsm`` enables the command queryable."""

    name = "zenoh"
    boot_step = "hardware"  # the link is up before the drivers, so boot can be watched

    def __init__(
        self,
        ctx: NodeContext,
        io: IoSection,
        vehicle: str,
        *,
        hsm: MissionStateMachine | None = None,
        config_doc: dict[str, Any] | None = None,
        base_dir: Path | None = None,
        rescan_s: float = 1.0,
    ) -> None:
        super().__init__(ctx)
        self.io = io
        self.ks = KeySpace(vehicle, io.zenoh.key_prefix)
        self.hsm = hsm
        self.config_doc = config_doc or {}
        self.base_dir = base_dir
        self.rescan_s = rescan_s
        self.commands = (
            CommandHandler(hsm, ctx.bus, ctx.clock, io.commands)
            if hsm is not None and io.commands.enabled
            else None
        )
        self.session: Any = None
        self._entities: list[Any] = []
        self._node_tokens: dict[str, Any] = {}
        self._health: dict[str, m.Health] = {}
        self._tm: dict[str, _Telemetry] = {}
        self._subs: dict[str, Subscription[Any]] = {}
        self._tasks: list[asyncio.Task[None]] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._health_sub = ctx.bus.subscribe(T.HEALTH)
        self._t0 = time.monotonic()
        self.zid = ""

    # -- lifecycle -------------------------------------------------------------------------
    async def configure(self) -> None:
        import zenoh

        zenoh.init_log_from_env_or("error")
        cfg = zenoh_config(self.io.zenoh, self.base_dir)
        self._loop = asyncio.get_running_loop()
        try:
            self.session = await asyncio.to_thread(zenoh.open, cfg)
        except Exception as exc:
            raise BridgeError(f"cannot open the Zenoh session: {exc}") from None
        s = self.session
        self.zid = str(s.info.zid())
        lv = s.liveliness()
        self._entities.append(lv.declare_token(self.ks.alive_daemon))
        for key, kind in (
            (self.ks.query_state, "state"),
            (self.ks.query_config, "config"),
            (self.ks.query_map, "map"),
        ):
            self._entities.append(s.declare_queryable(key, self._query_cb(kind)))
        if self.commands is not None:
            self._entities.append(s.declare_queryable(self.ks.command, self._on_command))
        self._status_pub = s.declare_publisher(
            self.ks.status,
            encoding=zenoh.Encoding.APPLICATION_JSON.with_schema("usm/daemon_status"),
            priority=zenoh.Priority.INTERACTIVE_HIGH,
        )
        self._status_seq = 0
        self._status_gid = self._gid(self.ks.status)
        self._entities.append(self._status_pub)
        self._add_topics()
        self.log.info("Zenoh session %s up; keys under %s", self.zid, self.ks.root)

    def _gid(self, key: str) -> bytes:
        return hashlib.blake2b(f"{self.zid}/{key}".encode(), digest_size=16).digest()

    def _declare(self, tm: _Telemetry) -> None:
        import zenoh

        enc_base = (
            zenoh.Encoding.APPLICATION_CDR if tm.ros_type else zenoh.Encoding.APPLICATION_JSON
        )
        enc = enc_base.with_schema(tm.schema)
        prio = zenoh.Priority.INTERACTIVE_HIGH if tm.important else zenoh.Priority.DATA
        cc = zenoh.CongestionControl.DROP
        keys = [tm.key] + ([tm.mirror_key] if tm.mirror_key else [])
        for k in keys:
            pub = self.session.declare_publisher(
                k, encoding=enc, priority=prio, congestion_control=cc
            )
            tm.pubs.append(pub)
            self._entities.append(pub)
        tm.gid = self._gid(tm.key)

    def _add_topics(self) -> list[_Telemetry]:
        rates = self.io.telemetry.rates_hz
        bus = self.ctx.bus
        known = {t.name: t for t in (*T.ALL_TOPICS, OPERATOR_COMMAND)}
        for t in bus.topics():
            known.setdefault(t.name, t)
        new = []
        for name, rate in rates.items():
            if name in self._tm or name not in known:
                continue
            tm = _Telemetry(known[name], rate, self.ks, self.io)
            self._declare(tm)
            self._tm[name] = tm
            if tm.topic is not T.HEALTH:  # health has its own pump (liveliness tokens)
                self._subs[name] = bus.subscribe(tm.topic)
            new.append(tm)
        return new

    async def run(self) -> None:
        loop = asyncio.get_running_loop()

        def start(tms: list[_Telemetry]) -> None:
            for tm in tms:
                sub = self._subs.get(tm.topic.name)
                if sub is not None:
                    self._tasks.append(loop.create_task(self._pump(tm, sub), name=f"tm:{tm.key}"))

        start(list(self._tm.values()))
        self.report(HealthLevel.OK, f"Zenoh session {self.zid} up")
        self._tasks.append(loop.create_task(self._health_pump(), name="zenoh:health"))
        period = self.io.telemetry.state_period_s
        t_rescan = t_status = loop.time()
        try:
            while True:
                await asyncio.sleep(
                    max(0.0, min(t_rescan + self.rescan_s, t_status + period) - loop.time())
                )
                now = loop.time()
                if now >= t_rescan + self.rescan_s:
                    t_rescan = now
                    start(self._add_topics())
                if now >= t_status + period:
                    t_status = now
                    self._put_status()
        finally:
            for t in self._tasks:
                t.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)
            self._tasks.clear()

    async def stop(self) -> None:
        ents, self._entities = self._entities, []
        toks, self._node_tokens = list(self._node_tokens.values()), {}
        s, self.session = self.session, None

        def close() -> None:
            for e in toks + ents[::-1]:
                try:
                    e.undeclare()
                except Exception:  # already gone with the session
                    pass
            if s is not None:
                s.close()

        await asyncio.to_thread(close)

    # -- telemetry -------------------------------------------------------------------------
    def _put(self, tm: _Telemetry, payload: bytes) -> None:
        tm.seq += 1
        att = pack_attachment(tm.seq, time.time_ns(), tm.gid)  # host time: link latency only
        for pub in tm.pubs:
            pub.put(payload, attachment=att)
        tm.sent += 1

    async def _pump(self, tm: _Telemetry, sub: Subscription[Any]) -> None:
        def send_image(f: m.StereoFrame) -> None:
            try:
                self._put(tm, tm.image_payload(f))
            except Exception as exc:  # a bad frame must not end image telemetry
                tm.errors += 1
                log.warning("image telemetry on %s failed: %s", tm.key, exc)

        async for msg in sub:
            if tm.limit is not None and not tm.limit.allow():
                tm.limited += 1
                continue
            if tm.image:  # encode and put on a worker; frames that came meanwhile are stale
                await self.ctx.workers.run(send_image, msg)
                stale = sub.drain()
                tm.limited += len(stale)
                continue
            try:
                self._put(tm, tm.encode(msg))
            except (ValueError, TypeError) as exc:
                tm.errors += 1
                if tm.errors <= 5:
                    log.warning("telemetry %s not sent: %s", tm.key, exc)

    async def _health_pump(self) -> None:
        tm = self._tm.get(T.HEALTH.name)
        async for h in self._health_sub:
            self._health[h.source] = h
            if tm is not None and (tm.limit is None or tm.limit.allow()):
                self._put(tm, encode_message(h))
            self._update_token(h)

    def _update_token(self, h: m.Health) -> None:
        if self.session is None:
            return
        have = h.source in self._node_tokens
        if h.level is HealthLevel.FAILED and have:
            self._node_tokens.pop(h.source).undeclare()
        elif h.level is not HealthLevel.FAILED and not have:
            try:
                key = self.ks.alive_node(h.source)
            except ValueError:
                return
            self._node_tokens[h.source] = self.session.liveliness().declare_token(key)

    def status_doc(self) -> dict[str, Any]:
        """The periodic status summary (also part of the state query)."""
        stats = self.ctx.bus.stats()
        return {
            "vehicle": self.ks.vehicle,
            "t_ns": self.ctx.clock.now_ns(),
            "uptime_s": round(time.monotonic() - self._t0, 3),
            "mission_state": self.hsm.state if self.hsm is not None else "",
            "health": {
                k: {"level": h.level.name, "message": h.message, "restarts": h.restarts}
                for k, h in sorted(self._health.items())
            },
            "topics": {
                s.name: {
                    "rate_hz": round(s.rate_hz, 2),
                    "published": s.published,
                    "dropped": s.dropped,
                }
                for s in stats
            },
            "telemetry": {
                k: {"sent": tm.sent, "rate_limited": tm.limited, "errors": tm.errors}
                for k, tm in self._tm.items()
            },
            "commands": dict(self.commands.counts) if self.commands is not None else {},
        }

    def _put_status(self) -> None:
        self._status_seq += 1
        att = pack_attachment(self._status_seq, time.time_ns(), self._status_gid)
        try:
            self._status_pub.put(json.dumps(self.status_doc()).encode(), attachment=att)
        except Exception as exc:  # the session may be closing
            log.debug("status put failed: %s", exc)

    def state_doc(self) -> dict[str, Any]:
        """Current state for ``q/state``: status plus pose, SLAM, depth, detections, path."""
        bus = self.ctx.bus
        doc = self.status_doc()
        odo = bus.latest(T.ODOMETRY)
        if odo is not None:
            doc["pose"] = {
                "t_ns": odo.t_ns,
                "frame_id": odo.frame_id,
                "p_m": odo.p_m.tolist(),
                "q_wb": odo.q_wb.tolist(),
                "v_m_s": odo.v_m_s.tolist(),
                "source": odo.source,
            }
        slam = bus.latest(T.SLAM_STATE)
        if slam is not None:
            doc["slam"] = {"status": slam.status.value, "reason": slam.reason}
        dep = bus.latest(T.DEPTH)
        if dep is not None:
            doc["depth_m"] = dep.depth_m
        det = bus.latest(T.DETECTIONS)
        if det is not None:
            doc["detections"] = {
                "t_ns": det.t_ns,
                "count": int(len(det.class_ids)),
                "class_ids": det.class_ids.tolist(),
            }
        path = bus.latest(T.PATH)
        if path is not None and len(path.waypoints_ned):
            wp = np.asarray(path.waypoints_ned)
            prog = 0.0
            if odo is not None and len(wp) > 1:
                i = int(np.argmin(np.linalg.norm(wp - odo.p_m[None, :], axis=1)))
                prog = i / (len(wp) - 1)
            doc["path"] = {"path_id": path.path_id, "waypoints": len(wp), "progress": prog}
        lag = bus.latest(T.LOOP_LAG)
        if lag is not None:
            doc["loop_lag_ms"] = {"p50": lag.p50_ms, "p99": lag.p99_ms}
        if self.hsm is not None and self.hsm.history:
            last = self.hsm.history[-1]
            doc["last_trigger"] = to_jsonable(last)
        return doc

    # -- queries (Zenoh threads hand over to the loop) -------------------------------------
    def _query_cb(self, kind: str) -> Callable[[Any], None]:
        def on_query(query: Any) -> None:  # Zenoh thread: hand over, never wait
            loop = self._loop
            if loop is None or loop.is_closed():
                query.drop()
                return
            loop.call_soon_threadsafe(self._answer, kind, query)

        return on_query

    def _answer(self, kind: str, query: Any) -> None:
        import zenoh

        try:
            if kind == "state":
                query.reply(
                    self.ks.query_state,
                    json.dumps(self.state_doc()).encode(),
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                )
            elif kind == "config":
                query.reply(
                    self.ks.query_config,
                    json.dumps(self.config_doc, default=str).encode(),
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                )
            else:
                mp = self._map_snapshot()
                if mp is None:
                    query.reply_err(b'{"reason": "no map yet"}')
                else:
                    enc = zenoh.Encoding.APPLICATION_CDR.with_schema(cdr.POINTCLOUD2_TYPE)
                    query.reply(self.ks.query_map, cdr.map_points_to_cdr(mp), encoding=enc)
        except Exception as exc:  # a closed querier must not disturb the loop
            log.debug("query %s not answered: %s", kind, exc)
        finally:
            query.drop()

    #: what the map query answers, best first: the labelled maps of section 16.2 (on SLAM map
    #: points, or the pipe observer's), then the SLAM node's latest keyframe points
    MAP_TOPICS = ("perception/semantic_map", "inspection/semantic_map", T.MAP_POINTS.name)

    def _map_snapshot(self) -> Any:
        by_name = {t.name: t for t in self.ctx.bus.topics()}
        for name in self.MAP_TOPICS:
            topic = by_name.get(name)
            mp = self.ctx.bus.latest(topic) if topic is not None else None
            if mp is not None:
                return mp
        return None

    def _on_command(self, query: Any) -> None:  # Zenoh thread: cheap checks, then hand over
        handler = self.commands
        loop = self._loop
        assert handler is not None
        payload = query.payload.to_bytes() if query.payload is not None else b""
        why = handler.admit(len(payload))
        if why is not None or loop is None or loop.is_closed():
            state = self.hsm.state if self.hsm is not None else ""
            reply = CommandReply(False, "", state, state, why or "daemon stopping")
            try:
                query.reply_err(reply.to_json())
                query.drop()
            except Exception as exc:  # the querier went away; nothing to do on this thread
                log.debug("refusal not sent: %s", exc)
            return
        origin = ""
        si = getattr(query, "source_info", None)
        if si is not None:
            origin = f"zid {si.source_id.zid}"
        loop.call_soon_threadsafe(self._start_command, query, payload, origin)

    def _start_command(self, query: Any, payload: bytes, origin: str) -> None:
        task = asyncio.get_running_loop().create_task(self._run_command(query, payload, origin))
        self._tasks.append(task)
        task.add_done_callback(lambda t: self._tasks.remove(t) if t in self._tasks else None)

    def _peer_identities(self) -> str:
        try:
            ids = sorted(
                {lk.auth_identifier for lk in self.session.info.links() if lk.auth_identifier}
            )
        except Exception:  # session closing
            return ""
        return ",".join(ids)

    async def _run_command(self, query: Any, payload: bytes, origin: str) -> None:
        import zenoh

        assert self.commands is not None
        ids = self._peer_identities()
        who = " ".join(x for x in (origin, f"peers {ids}" if ids else "") if x)
        try:
            reply = await self.commands.handle(payload, who)
            if reply.accepted:
                query.reply(
                    self.ks.command, reply.to_json(), encoding=zenoh.Encoding.APPLICATION_JSON
                )
            else:
                query.reply_err(reply.to_json(), encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as exc:  # never leave a querier hanging
            log.error("command handling failed: %s", exc)
        finally:
            query.drop()
            self.commands.release()
