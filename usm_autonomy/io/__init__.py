"""Operations: MCAP recording and repair, replay, Zenoh telemetry/commands, monitor, systemd.

``io_nodes(cfg, ctx, hsm)`` gives the daemon its operations nodes according to the ``[io]``
section (``usm_autonomy.io.settings.IoSection``): the recorder, the Zenoh bridge (with the
command queryable, which needs the mission state machine) and the systemd notifier.
Submodules import their heavy dependencies (mcap, rosbags, zenoh) only when used.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from usm_autonomy.core.node import Node, NodeContext
    from usm_autonomy.io.settings import IoSection
    from usm_autonomy.mission.hsm import MissionStateMachine

__all__ = ["io_nodes", "build_io_nodes", "config_document"]


def config_document(cfg: Any) -> dict[str, Any]:
    """The active configuration as JSON-ready data (served read-only on ``q/config``)."""
    doc: dict[str, Any] = {"path": str(getattr(cfg, "path", ""))}
    for part in ("daemon", "vehicle", "sensors", "mission"):
        sec = getattr(cfg, part, None)
        if sec is not None and hasattr(sec, "model_dump"):
            doc[part] = sec.model_dump(mode="json")
    return doc


def build_io_nodes(
    io: IoSection,
    vehicle: str,
    ctx: NodeContext,
    hsm: MissionStateMachine | None,
    *,
    config_doc: dict[str, Any] | None = None,
    base_dir: Path | None = None,
) -> list[Node]:
    """The operations nodes for explicit settings (used by ``io_nodes`` and tests)."""
    import json
    import os

    nodes: list[Node] = []
    if io.recording.enabled:
        from usm_autonomy.io.recorder import RecorderNode

        attachments = []
        if config_doc:
            attachments.append(("config.json", "application/json", json.dumps(config_doc).encode()))
        nodes.append(
            RecorderNode(
                ctx,
                io.recording,
                prefix=vehicle,
                metadata={"vehicle": vehicle},
                attachments=attachments,
            )
        )
    if io.zenoh.enabled:
        from usm_autonomy.io.zenoh_bridge import ZenohBridge

        nodes.append(
            ZenohBridge(ctx, io, vehicle, hsm=hsm, config_doc=config_doc, base_dir=base_dir)
        )
    if io.systemd.notify and hsm is not None and os.environ.get("NOTIFY_SOCKET"):
        from usm_autonomy.io.sdnotify import SystemdNode

        nodes.append(SystemdNode(ctx, hsm, io.systemd))
    return nodes


def io_nodes(cfg: Any, ctx: NodeContext, hsm: MissionStateMachine | None) -> list[Node]:
    """Operations nodes for the daemon, from ``cfg.daemon.io`` (defaults when absent)."""
    from usm_autonomy.io.settings import IoSection

    io = getattr(cfg.daemon, "io", None) or IoSection()
    vehicle = cfg.daemon.daemon.vehicle_name
    path = getattr(cfg, "path", None)
    return build_io_nodes(
        io,
        vehicle,
        ctx,
        hsm,
        config_doc=config_document(cfg),
        base_dir=Path(path).parent if path else None,
    )
