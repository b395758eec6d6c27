"""Operator commands: schema, validation against the state machine, rate limit, audit log.

A request is one JSON object::

    {"command": "explore", "id": "42", "sender": "ops-laptop",
     "args": {"geofence_ned": [[0, 0], [50, 0], [50, 50], [0, 50]], "depth_max_m": 30}}

Checks, in order: size (``commands.max_bytes``), the token-bucket rate limit and the pending
limit (both in the Zenoh callback, without blocking, so a flood never reaches the event loop),
JSON syntax, the command schema (pydantic, unknown keys refused), then the mission state
machine. The reply is JSON ``{"id", "command", "accepted", "state", "previous", "reason"}``;
an accepted command is also published on ``operator/command`` for the nodes that carry it out.

=============  ==================================  ==============================================
command        state machine                       arguments
=============  ==================================  ==============================================
start_mission  ``start_mission`` (IDLE -> DP)      ``profile`` (name, '' = configured)
explore        IDLE: ``start_mission``; DP/MOVE:   ``geofence_ned`` (3..64 [n, e] vertices),
               re-task                             ``depth_min_m``, ``depth_max_m``
inspect        as explore                          ``target_ned`` [n, e, d], ``standoff_m``
return_home    IDLE: ``hold``; DP/MOVE: re-task    ``home_ned`` [n, e, d]
dp / hold      ``hold`` (IDLE/MOVE -> DP)          -
terminate      ``terminate`` (DP/MOVE -> IDLE)     -
set_lights     any state                           ``level`` in [0, 1]
=============  ==================================  ==============================================
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from usm_autonomy.core.bus import Bus
from usm_autonomy.core.clock import Clock
from usm_autonomy.io.settings import CommandsSection
from usm_autonomy.io.topics import OPERATOR_COMMAND, OperatorCommand
from usm_autonomy.mission.hsm import MissionStateMachine

__all__ = [
    "CommandError",
    "TokenBucket",
    "CommandRequest",
    "CommandReply",
    "CommandHandler",
    "parse_command",
    "COMMANDS",
]

log = logging.getLogger("usm_autonomy.io.commands")


class CommandError(ValueError):
    """A request that is malformed, unknown, oversized or not allowed now."""


class TokenBucket:
    """Thread-safe token bucket: ``rate_hz`` sustained, ``burst`` at once; never blocks."""

    def __init__(self, rate_hz: float, burst: float) -> None:
        if rate_hz <= 0 or burst < 1:
            raise ValueError(f"token bucket needs rate > 0 and burst >= 1, got {rate_hz}, {burst}")
        self.rate_hz = float(rate_hz)
        self.burst = float(burst)
        self._tokens = float(burst)
        self._t: float | None = None  # time of the previous call (starts full)
        self._lock = threading.Lock()

    def allow(self, now: float | None = None) -> bool:
        """Take one token if there is one; ``now`` [s, monotonic] defaults to the host clock."""
        with self._lock:
            t = time.monotonic() if now is None else now
            if self._t is not None:
                self._tokens = min(self.burst, self._tokens + max(0.0, t - self._t) * self.rate_hz)
            self._t = t
            if self._tokens >= 1.0:
                self._tokens -= 1.0
                return True
            return False


class _Args(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]


class NoArgs(_Args):
    pass


class StartMissionArgs(_Args):
    profile: str = Field("", max_length=64)


class ExploreArgs(_Args):
    geofence_ned: list[Vec2] = Field(min_length=3, max_length=64)
    depth_min_m: float = Field(0.0, ge=0.0, le=6000.0)
    depth_max_m: float = Field(50.0, gt=0.0, le=6000.0)

    @model_validator(mode="after")
    def _depths(self) -> ExploreArgs:
        if self.depth_max_m <= self.depth_min_m:
            raise ValueError("depth_max_m must be greater than depth_min_m")
        return self


class InspectArgs(_Args):
    target_ned: Vec3
    standoff_m: float = Field(2.0, gt=0.0, le=20.0)


class ReturnHomeArgs(_Args):
    home_ned: Vec3 = [0.0, 0.0, 0.0]


class SetLightsArgs(_Args):
    level: float = Field(ge=0.0, le=1.0)


COMMANDS: dict[str, type[_Args]] = {
    "start_mission": StartMissionArgs,
    "explore": ExploreArgs,
    "inspect": InspectArgs,
    "return_home": ReturnHomeArgs,
    "dp": NoArgs,
    "hold": NoArgs,
    "terminate": NoArgs,
    "set_lights": SetLightsArgs,
}


class CommandRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    command: Literal[
        "start_mission",
        "explore",
        "inspect",
        "return_home",
        "dp",
        "hold",
        "terminate",
        "set_lights",
    ]
    id: str = Field("", max_length=64)
    sender: str = Field("", max_length=64)
    args: dict[str, Any] = Field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class CommandReply:
    accepted: bool
    command: str
    state: str
    previous: str
    reason: str
    id: str = ""

    def to_json(self) -> bytes:
        return json.dumps(
            {
                "id": self.id,
                "command": self.command,
                "accepted": self.accepted,
                "state": self.state,
                "previous": self.previous,
                "reason": self.reason,
            }
        ).encode()


def _short(err: ValidationError) -> str:
    parts = []
    for e in err.errors()[:5]:
        loc = ".".join(str(x) for x in e["loc"]) or "(request)"
        parts.append(f"{loc}: {e['msg']}")
    return "; ".join(parts)


def parse_command(payload: bytes, max_bytes: int = 4096) -> tuple[CommandRequest, _Args]:
    """Validate a request; raises CommandError with a message naming the problem."""
    if len(payload) > max_bytes:
        raise CommandError(f"request of {len(payload)} bytes exceeds the {max_bytes}-byte limit")
    try:
        doc = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CommandError(f"request is not valid JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise CommandError("request must be a JSON object")
    cmd = doc.get("command")
    if isinstance(cmd, str) and cmd not in COMMANDS:
        raise CommandError(f"unknown command {cmd!r}; known: {', '.join(sorted(COMMANDS))}")
    try:
        req = CommandRequest.model_validate(doc)
    except ValidationError as exc:
        raise CommandError(f"bad request: {_short(exc)}") from None
    try:
        args = COMMANDS[req.command].model_validate(req.args)
    except ValidationError as exc:
        raise CommandError(f"bad arguments for {req.command}: {_short(exc)}") from None
    return req, args


class CommandHandler:
    """Admits, validates and executes commands against the mission state machine."""

    def __init__(
        self,
        hsm: MissionStateMachine,
        bus: Bus,
        clock: Clock,
        settings: CommandsSection | None = None,
    ) -> None:
        self.hsm = hsm
        self.bus = bus
        self.clock = clock
        self.s = settings or CommandsSection()
        self.bucket = TokenBucket(self.s.rate_hz, self.s.burst)
        self._pending = 0
        self._lock = threading.Lock()
        self.counts = {"accepted": 0, "refused": 0, "rate_limited": 0, "invalid": 0}

    # -- any thread (the Zenoh callback) ---------------------------------------------------
    def admit(self, size: int) -> str | None:
        """None to go ahead, else why the request is refused at once (never blocks)."""
        if size > self.s.max_bytes:
            with self._lock:
                self.counts["invalid"] += 1
            return f"request of {size} bytes exceeds the {self.s.max_bytes}-byte limit"
        with self._lock:
            if self._pending >= self.s.max_pending:
                self.counts["rate_limited"] += 1
                return "too many commands waiting; try again"
            if not self.bucket.allow():
                self.counts["rate_limited"] += 1
                return (
                    f"rate limited: more than {self.s.rate_hz:g} commands/s (burst {self.s.burst})"
                )
            self._pending += 1
        return None

    def release(self) -> None:
        with self._lock:
            self._pending = max(0, self._pending - 1)

    # -- the event loop --------------------------------------------------------------------
    async def handle(self, payload: bytes, origin: str = "") -> CommandReply:
        """Validate and execute one admitted request; logs it with its sender."""
        state = self.hsm.state
        try:
            req, args = parse_command(payload, self.s.max_bytes)
        except CommandError as exc:
            self.counts["invalid"] += 1
            log.warning("command refused (%s): %s", origin or "unknown sender", exc)
            return CommandReply(False, "", state, state, str(exc))
        sender = " ".join(x for x in (req.sender, f"[{origin}]" if origin else "") if x)
        reply = await self._execute(req, args)
        self.counts["accepted" if reply.accepted else "refused"] += 1
        log.info(
            "command %s%s from %s: %s%s",
            req.command,
            f" #{req.id}" if req.id else "",
            sender or "unknown sender",
            "accepted" if reply.accepted else "refused",
            f" ({reply.reason})" if reply.reason else "",
            extra={
                "fields": {
                    "command": req.command,
                    "sender": sender,
                    "accepted": reply.accepted,
                    "state": reply.state,
                }
            },
        )
        if reply.accepted:
            self.bus.publish(
                OPERATOR_COMMAND,
                OperatorCommand(
                    self.clock.now_ns(), req.command, args.model_dump_json(), sender, req.id
                ),
            )
        return reply

    async def _fire(self, req: CommandRequest, trigger: str, why: str) -> CommandReply:
        res = await self.hsm.fire(trigger, reason=why, source=f"operator {req.sender}".strip())
        return CommandReply(
            res.accepted,
            req.command,
            res.state,
            res.previous,
            res.reason if not res.accepted else why,
            req.id,
        )

    async def _execute(self, req: CommandRequest, args: _Args) -> CommandReply:
        st = self.hsm.state
        c = req.command
        ok = CommandReply(True, c, st, st, "", req.id)

        def refuse(why: str) -> CommandReply:
            return CommandReply(False, c, st, st, why, req.id)

        if c == "start_mission":
            return await self._fire(req, "start_mission", "operator start")
        if c in ("explore", "inspect"):
            if st == "IDLE":
                return await self._fire(req, "start_mission", f"operator {c}")
            if st in ("DP", "MOVE"):
                return CommandReply(True, c, st, st, f"re-tasked in {st}", req.id)
            return refuse(f"{c} is not allowed in state {st} (needs IDLE, DP or MOVE)")
        if c == "return_home":
            if st == "IDLE":
                return await self._fire(req, "hold", "operator return_home")
            if st in ("DP", "MOVE"):
                return CommandReply(True, c, st, st, f"returning home from {st}", req.id)
            return refuse(f"return_home is not allowed in state {st}")
        if c in ("dp", "hold"):
            if st == "DP":
                return CommandReply(True, c, st, st, "already in DP", req.id)
            return await self._fire(req, "hold", "operator hold")
        if c == "terminate":
            return await self._fire(req, "terminate", "operator terminate")
        if c == "set_lights":
            return ok
        return refuse(f"unhandled command {c!r}")
