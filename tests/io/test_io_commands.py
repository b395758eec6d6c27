"""Command schema, state-machine checks, rate limit, key space and settings (in-process)."""

from __future__ import annotations

import json

import pytest
from iohelpers import make_ctx
from pydantic import ValidationError

from usm_autonomy.io.commands import CommandError, CommandHandler, TokenBucket, parse_command
from usm_autonomy.io.keyspace import KeySpace, KeySpaceError, pack_attachment, unpack_attachment
from usm_autonomy.io.settings import CommandsSection, IoSection, TelemetrySection, ZenohSection
from usm_autonomy.io.topics import OPERATOR_COMMAND
from usm_autonomy.mission.hsm import MissionStateMachine


async def _idle_hsm() -> MissionStateMachine:
    hsm = MissionStateMachine()
    for trig in ("hardware_ok", "sensors_ok", "slam_initialised", "boot_complete"):
        await hsm.fire(trig)
    return hsm


def _req(command: str, **args: object) -> bytes:
    return json.dumps({"command": command, "sender": "unit", "args": args}).encode()


@pytest.mark.parametrize(
    ("payload", "why"),
    [
        (b"\xff\xfe", "not valid JSON"),
        (b'"start"', "JSON object"),
        (b'{"command": "warp"}', "unknown command 'warp'"),
        (b'{"command": 7}', "command"),
        (b'{"command": "terminate", "extra": 1}', "extra"),
        (b'{"command": "inspect", "args": {"target_ned": [1, 2]}}', "target_ned"),
        (
            b'{"command": "inspect", "args": {"target_ned": [1, 2, 3], "standoff_m": -1}}',
            "standoff_m",
        ),
        (
            b'{"command": "explore", "args": {"geofence_ned": [[0,0],[1,0],[1,1]],'
            b' "depth_min_m": 20, "depth_max_m": 10}}',
            "depth_max_m must be greater",
        ),
        (b'{"command": "set_lights", "args": {"level": "bright"}}', "level"),
        (b'{"command": "dp", "args": {"x": 1}}', "x"),
        (b"{" + b" " * 5000 + b"}", "exceeds"),
    ],
)
def test_parse_command_refuses_bad_requests(payload: bytes, why: str) -> None:
    with pytest.raises(CommandError, match=why):
        parse_command(payload)


def test_parse_command_accepts_valid_requests() -> None:
    req, args = parse_command(_req("explore", geofence_ned=[[0, 0], [9, 0], [9, 9]]))
    assert req.command == "explore" and args.depth_max_m == 50.0  # type: ignore[attr-defined]
    req, args = parse_command(_req("set_lights", level=1))
    assert args.level == 1.0  # type: ignore[attr-defined]


def test_token_bucket() -> None:
    b = TokenBucket(rate_hz=2.0, burst=3)
    assert [b.allow(now=100.0) for _ in range(4)] == [True, True, True, False]
    assert b.allow(now=100.5) and not b.allow(now=100.5)
    assert b.allow(now=110.0) and b.allow(now=110.0) and b.allow(now=110.0)
    assert not b.allow(now=110.0)  # refills to the burst, not beyond
    with pytest.raises(ValueError, match="rate"):
        TokenBucket(0.0, 1)


async def test_handler_checks_the_state_machine_and_publishes_accepted() -> None:
    ctx, _ = make_ctx()
    hsm = await _idle_hsm()
    sub = ctx.bus.subscribe(OPERATOR_COMMAND)
    h = CommandHandler(hsm, ctx.bus, ctx.clock, CommandsSection())
    r = await h.handle(_req("terminate"))
    assert not r.accepted and "not allowed in state IDLE" in r.reason and hsm.state == "IDLE"
    r = await h.handle(_req("inspect", target_ned=[10, 0, 20]))
    assert r.accepted and (r.previous, r.state) == ("IDLE", "DP")
    r = await h.handle(_req("explore", geofence_ned=[[0, 0], [9, 0], [9, 9]]))
    assert r.accepted and r.state == "DP" and "re-tasked" in r.reason
    r = await h.handle(_req("hold"))
    assert r.accepted and r.reason == "already in DP"
    r = await h.handle(_req("return_home", home_ned=[0, 0, 0]))
    assert r.accepted and r.state == "DP"
    r = await h.handle(_req("terminate"))
    assert r.accepted and r.state == "IDLE"
    r = await h.handle(_req("start_mission", profile="pipe_inspection"))
    assert r.accepted and r.state == "DP"
    await hsm.fire("abort")
    for c, a in (
        ("explore", {"geofence_ned": [[0, 0], [1, 0], [1, 1]]}),
        ("return_home", {}),
        ("hold", {}),
        ("start_mission", {}),
    ):
        r = await h.handle(_req(c, **a))
        assert not r.accepted and r.state == "ABORT", c
    r = await h.handle(_req("set_lights", level=0.8))  # lights help to find the vehicle
    assert r.accepted
    r = await h.handle(b"{oops")
    assert not r.accepted and h.counts["invalid"] == 1
    cmds = sub.drain()
    assert [c.command for c in cmds] == [
        "inspect",
        "explore",
        "hold",
        "return_home",
        "terminate",
        "start_mission",
        "set_lights",
    ]
    assert json.loads(cmds[0].args_json)["target_ned"] == [10.0, 0.0, 20.0]
    assert cmds[0].sender == "unit"
    assert json.loads(r.to_json())["accepted"] is False


async def test_admission_limits_size_rate_and_pending() -> None:
    ctx, _ = make_ctx()
    hsm = await _idle_hsm()
    h = CommandHandler(
        hsm, ctx.bus, ctx.clock, CommandsSection(rate_hz=1.0, burst=3, max_bytes=100, max_pending=2)
    )
    assert "exceeds" in str(h.admit(101))
    assert h.admit(10) is None and h.admit(10) is None
    assert "waiting" in str(h.admit(10))  # two pending, none released
    h.release()
    h.release()
    assert h.admit(10) is None  # third token
    h.release()
    assert "rate limited" in str(h.admit(10))
    assert h.counts["rate_limited"] == 2 and h.counts["invalid"] == 1


def test_keyspace() -> None:
    ks = KeySpace("usm1")
    assert ks.telemetry("slam/odometry") == "usm/@v1/usm1/tm/slam/odometry"
    assert ks.topic_of("usm/@v1/usm1/tm/sensors/imu") == "sensors/imu"
    assert ks.command == "usm/@v1/usm1/cmd" and ks.alive_node("slam").endswith("alive/node/slam")
    assert ks.ros2_mirror("usm1", "slam/odometry") == "usm1/slam/odometry"
    for bad in ("a/b", "", "x*", "@v2"):
        with pytest.raises(KeySpaceError):
            KeySpace(bad)
    with pytest.raises(KeySpaceError):
        ks.telemetry("bad//topic")
    with pytest.raises(KeySpaceError):
        ks.topic_of("usm/@v1/usm2/tm/x")
    att = pack_attachment(7, 123, b"g" * 16)
    assert len(att) == 33 and unpack_attachment(att) == (7, 123, b"g" * 16)
    with pytest.raises(ValueError, match="33 bytes"):
        unpack_attachment(att[:-1])


def test_settings_validation() -> None:
    io = IoSection()
    assert not io.zenoh.enabled and io.telemetry.rates_hz["slam/odometry"] == 50.0
    with pytest.raises(ValidationError, match="rates must be >= 0"):
        TelemetrySection(rates_hz={"slam/odometry": -1.0})
    with pytest.raises(ValidationError, match="not a plain Zenoh key prefix"):
        ZenohSection(key_prefix="usm/*")
    with pytest.raises(ValidationError, match="extra"):
        IoSection.model_validate({"zenoh": {"enabeld": True}})
    from usm_autonomy.config.params import iter_params

    docs = list(iter_params(IoSection))
    assert docs and all(p.unit and p.description for p in docs)
