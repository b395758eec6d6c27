"""Zenoh bridge and commands with real sessions in separate processes on 127.0.0.1 only.

The vehicle runs ``zenoh_vehicle.py`` (state machine, mission node, Zenoh bridge with the
shipped example config: user/password or mTLS, and ACL); this test process is the topside.
"""

from __future__ import annotations

import json
import secrets
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from usm_autonomy.io import cdr
from usm_autonomy.io.keyspace import KeySpace, unpack_attachment
from usm_autonomy.io.monitor import MonitorError, client_config, open_client

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
KS = KeySpace("usm1")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Vehicle:
    def __init__(self, tmp: Path, config: str, scheme: str = "tcp", *extra: str) -> None:
        self.port = _free_port()
        self.endpoint = f"{scheme}/{'localhost' if scheme == 'tls' else '127.0.0.1'}:{self.port}"
        self.proc = subprocess.Popen(
            [
                sys.executable,
                str(HERE / "zenoh_vehicle.py"),
                str(self.port),
                "--scheme",
                scheme,
                *(["--zenoh-config", config] if config else []),
                *extra,
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=tmp,
        )
        line = self.proc.stdout.readline() if self.proc.stdout else ""
        if not line.startswith("READY"):
            self.proc.kill()
            err = self.proc.stderr.read() if self.proc.stderr else ""
            raise RuntimeError(f"vehicle did not start: {line!r}\n{err[-3000:]}")

    def close(self) -> tuple[str, str]:
        if self.proc.returncode is None:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
            self.proc.stdin = None
            self._out = self.proc.communicate(timeout=20)
        return self._out


@pytest.fixture
def usrpwd_vehicle(tmp_path: Path) -> Iterator[tuple[Vehicle, dict[str, str]]]:
    shutil.copy(REPO / "configs/zenoh/vehicle-usrpwd.json5", tmp_path)
    pw = {"operator": secrets.token_hex(8), "viewer": secrets.token_hex(8)}
    (tmp_path / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in pw.items()))
    v = Vehicle(tmp_path, str(tmp_path / "vehicle-usrpwd.json5"))
    try:
        yield v, pw
    finally:
        v.close()


def _cmd(s: Any, doc: Any, timeout: float = 2.0) -> list[tuple[bool, dict[str, Any]]]:
    payload = doc if isinstance(doc, bytes) else json.dumps(doc).encode()
    out = []
    for r in s.get(KS.command, payload=payload, timeout=timeout):
        if r.ok is not None:
            out.append((True, json.loads(r.ok.payload.to_bytes())))
        else:
            out.append((False, json.loads(r.err.payload.to_bytes())))
    return out


def _state(s: Any) -> dict[str, Any]:
    replies = [r for r in s.get(KS.query_state, timeout=2.0) if r.ok is not None]
    assert replies, "no answer to the state query"
    doc: dict[str, Any] = json.loads(replies[0].ok.payload.to_bytes())
    return doc


def test_telemetry_authenticated_command_and_refused_peers(
    usrpwd_vehicle: tuple[Vehicle, dict[str, str]],
) -> None:
    v, pw = usrpwd_vehicle
    op = open_client(client_config([v.endpoint], "operator", pw["operator"]))
    viewer = open_client(client_config([v.endpoint], "viewer", pw["viewer"]))
    samples: list[tuple[str, str, bytes, bytes | None]] = []

    def on_sample(smp: Any) -> None:
        att = smp.attachment.to_bytes() if smp.attachment is not None else None
        samples.append((str(smp.key_expr), str(smp.encoding), smp.payload.to_bytes(), att))

    viewer_rx: list[str] = []
    subs = [
        op.declare_subscriber(KS.telemetry_all, on_sample),
        viewer.declare_subscriber(KS.telemetry_all, lambda s: viewer_rx.append(str(s.key_expr))),
    ]
    time.sleep(0.6)
    assert _state(op)["mission_state"] == "IDLE"
    # the operator's command changes the mission state
    replies = _cmd(op, {"command": "start_mission", "id": "c1", "sender": "pytest-operator"})
    assert replies and replies[0][0] and replies[0][1]["state"] == "DP"
    assert replies[0][1]["id"] == "c1" and replies[0][1]["previous"] == "IDLE"
    time.sleep(0.4)
    # the viewer reads telemetry and the state, but its command is dropped by the ACL
    assert _state(viewer)["mission_state"] == "DP"
    assert _cmd(viewer, {"command": "terminate", "sender": "pytest-viewer"}, 1.0) == []
    assert _state(op)["mission_state"] == "DP"
    # peers without (or with wrong) credentials get no link at all
    for user, password in (("viewer", "wrong"), (None, None)):
        with pytest.raises(MonitorError, match="no Zenoh peer"):
            open_client(client_config([v.endpoint], user, password), wait_s=1.5)
    # the map query answers the labelled semantic map (PointCloud2 with label and certainty)
    maps = [r for r in viewer.get(KS.query_map, timeout=2.0) if r.ok is not None]
    assert maps and "sensor_msgs/msg/PointCloud2" in str(maps[0].ok.encoding)
    pc = cdr.typestore().deserialize_cdr(maps[0].ok.payload.to_bytes(), cdr.POINTCLOUD2_TYPE)
    assert pc.width == 5 and [f.name for f in pc.fields][3:] == ["label", "certainty"]
    rec = np.frombuffer(bytes(pc.data), dtype=cdr._CLOUD_DTYPE)
    assert rec["label"].tolist() == [0, 0, -1, 1, 2] and np.allclose(rec["certainty"], 0.8)
    for e in subs:
        e.undeclare()
    op.close()
    viewer.close()
    out, err = v.close()
    assert "STATE DP" in out
    assert "from pytest-operator" in err and "terminate" not in err
    # telemetry: CDR odometry with the type in the encoding, JSON state, rmw-style attachment
    odo = [s for s in samples if s[0] == KS.telemetry("slam/odometry")]
    assert len(odo) > 10 and odo[0][1] == "application/cdr;nav_msgs/msg/Odometry"
    o = cdr.cdr_to_odometry(odo[-1][2])
    assert o.frame_id == "map" and o.p_m[2] == 5.0
    seqs = [unpack_attachment(s[3])[0] for s in odo if s[3] is not None]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # nothing lost
    states = [json.loads(s[2]) for s in samples if s[0] == KS.telemetry("mission/state")]
    assert any(d["state"] == "DP" and d["trigger"] == "start_mission" for d in states)
    assert any(k == KS.telemetry("slam/odometry") for k in viewer_rx)


def test_bad_commands_and_flood(usrpwd_vehicle: tuple[Vehicle, dict[str, str]]) -> None:
    v, pw = usrpwd_vehicle
    op = open_client(client_config([v.endpoint], "operator", pw["operator"]))
    odo_seq: list[int] = []
    sub = op.declare_subscriber(
        KS.telemetry("slam/odometry"),
        lambda s: odo_seq.append(unpack_attachment(s.attachment.to_bytes())[0]),
    )
    time.sleep(0.5)
    cases = [
        (b"{not json", "not valid JSON"),
        (b"[1, 2]", "JSON object"),
        ({"command": "self_destruct"}, "unknown command"),
        ({"command": "explore", "args": {"geofence_ned": [[0, 0], [1, 1]]}}, "geofence_ned"),
        ({"command": "set_lights", "args": {"level": 3}}, "level"),
        ({"command": "set_lights", "args": {"level": 0.5, "strobe": True}}, "strobe"),
        ({"command": "terminate"}, "not allowed in state IDLE"),
        (b"x" * 5000, "exceeds the 4096-byte limit"),
    ]
    for payload, why in cases:
        replies = _cmd(op, payload)
        assert len(replies) == 1 and not replies[0][0], (payload, replies)
        assert why in replies[0][1]["reason"]
        assert replies[0][1]["state"] == "IDLE"
    # a flood of 1000 commands in about a second: a few admitted, the rest refused at once
    handlers = []
    t0 = time.perf_counter()
    for i in range(1000):
        handlers.append(
            op.get(
                KS.command,
                payload=json.dumps({"command": "set_lights", "id": str(i), "args": {"level": 0.1}}),
                timeout=5.0,
            )
        )
        if i % 10 == 9:
            time.sleep(max(0.0, t0 + (i + 1) / 1000 - time.perf_counter()))
    ok = refused = 0
    for h in handlers:
        for r in h:
            if r.ok is not None:
                ok += 1
            else:
                refused += 1
                assert (
                    "rate limited" in r.err.payload.to_string()
                    or "waiting" in r.err.payload.to_string()
                )
    elapsed = time.perf_counter() - t0
    assert ok + refused == 1000  # every request answered
    assert 1 <= ok <= 10 + 5 * elapsed + 2  # burst + rate * time
    doc = _state(op)
    assert doc["mission_state"] == "IDLE" and doc["commands"]["rate_limited"] >= 1000 - ok - 5
    sub.undeclare()
    op.close()
    assert odo_seq == list(range(odo_seq[0], odo_seq[0] + len(odo_seq)))  # telemetry unbroken
    out, _ = v.close()
    assert "STATE IDLE" in out


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not installed")
def test_mtls_operator_and_viewer(tmp_path: Path) -> None:
    subprocess.run(
        ["bash", str(REPO / "scripts/make_test_ca.sh"), str(tmp_path / "certs")],
        check=True,
        capture_output=True,
    )
    for name in ("vehicle-mtls.json5", "topside-mtls-operator.json5"):
        shutil.copy(REPO / "configs/zenoh" / name, tmp_path)
    v = Vehicle(tmp_path, str(tmp_path / "vehicle-mtls.json5"), scheme="tls")
    try:

        def session(cert: str | None) -> Any:
            cfg = client_config(
                [v.endpoint], config_file=str(tmp_path / "topside-mtls-operator.json5")
            )
            if cert is None:
                cfg.insert_json5("transport/link/tls/connect_certificate", "null")
                cfg.insert_json5("transport/link/tls/connect_private_key", "null")
            else:
                cfg.insert_json5(
                    "transport/link/tls/connect_certificate",
                    json.dumps(str(tmp_path / f"certs/{cert}.pem")),
                )
                cfg.insert_json5(
                    "transport/link/tls/connect_private_key",
                    json.dumps(str(tmp_path / f"certs/{cert}.key")),
                )
            return open_client(cfg, wait_s=3.0)

        op = session("operator")
        r = _cmd(op, {"command": "hold", "sender": "mtls-op"})
        assert r and r[0][0] and r[0][1]["state"] == "DP"
        viewer = session("viewer")
        assert _state(viewer)["mission_state"] == "DP"
        assert _cmd(viewer, {"command": "terminate"}, 1.0) == []
        with pytest.raises(MonitorError):
            session(None)
        op.close()
        viewer.close()
    finally:
        out, err = v.close()
    assert "STATE DP" in out
    assert "peers operator" in err  # the certificate CN is logged as the sender identity


def test_monitor_json_and_dashboard(
    usrpwd_vehicle: tuple[Vehicle, dict[str, str]],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from rich.console import Console

    from usm_autonomy.io.cli import build_io_parser
    from usm_autonomy.io.monitor import render

    v, pw = usrpwd_vehicle
    monkeypatch.setenv("USM_ZENOH_PASSWORD", pw["viewer"])
    args = build_io_parser().parse_args(
        [
            "monitor",
            "--connect",
            v.endpoint,
            "--user",
            "viewer",
            "--json",
            "--period",
            "0.5",
            "--duration",
            "1.6",
        ]
    )
    assert args.func(args) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    assert len(lines) >= 2
    snap = lines[-1]
    assert snap["mission_state"] == "IDLE" and snap["slam"] == "tracking"
    assert snap["pose"]["frame_id"] == "map" and snap["rates_hz"]["slam/odometry"] > 5
    assert snap["link"]["rtt_ms"] is not None and snap["link"]["latency_p50_ms"] is not None
    assert {"daemon", "zenoh", "slam"} <= set(snap["alive"])
    assert snap["health"]["slam"]["level"] == "OK"
    con = Console(record=True, width=120)
    con.print(render(snap))
    text = con.export_text()
    assert "IDLE" in text and "slam/odometry" in text
    monkeypatch.setenv("USM_ZENOH_PASSWORD", "wrong")
    bad = build_io_parser().parse_args(
        [
            "monitor",
            "--connect",
            v.endpoint,
            "--user",
            "viewer",
            "--json",
            "--duration",
            "0.5",
            "--wait",
            "1",
        ]
    )
    assert bad.func(bad) == 2
    assert "no Zenoh peer" in capsys.readouterr().err


def test_image_telemetry_and_ros2_mirror_on_an_open_loopback_link(tmp_path: Path) -> None:
    import cv2
    import numpy as np

    v = Vehicle(tmp_path, "", "tcp", "--mirror", "usm1", "--stereo")
    try:
        s = open_client(client_config([v.endpoint]))
        img_rx: list[tuple[str, bytes]] = []
        mirror_rx: list[str] = []
        subs = [
            s.declare_subscriber(
                KS.telemetry("sensors/stereo/left"),
                lambda x: img_rx.append((str(x.encoding), x.payload.to_bytes())),
            ),
            s.declare_subscriber("usm1/**", lambda x: mirror_rx.append(str(x.key_expr))),
        ]
        time.sleep(1.6)
        for e in subs:
            e.undeclare()
        s.close()
    finally:
        v.close()
    # stereo at 5 Hz, limited to 2 Hz, JPEG in sensor_msgs/CompressedImage
    assert 1 <= len(img_rx) <= 5
    enc, payload = img_rx[-1]
    assert enc == "application/cdr;sensor_msgs/msg/CompressedImage"
    msg = cdr.deserialize(payload, cdr.COMPRESSED_IMAGE_TYPE)
    img = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
    assert msg.format == "jpeg" and img.shape == (48, 64)
    keys = set(mirror_rx)
    assert "usm1/slam/odometry" in keys and "usm1/sensors/stereo/left" in keys
    assert not any("mission" in k for k in keys)  # only CDR topics are mirrored
