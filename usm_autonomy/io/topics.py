"""Bus topics owned by the operations layer.

``operator/command`` carries every accepted operator command (after schema validation and the
state-machine check) to the nodes that carry it out: the mission executor (start, explore,
inspect), the planner (return home) and the lights driver. It is recorded like any topic, so a
recording shows who asked for what and when.
"""

from __future__ import annotations

from dataclasses import dataclass

from usm_autonomy.core.bus import Fifo, Topic

__all__ = ["OperatorCommand", "OPERATOR_COMMAND"]


@dataclass(frozen=True, slots=True)
class OperatorCommand:
    """An accepted command; ``args_json`` holds the validated arguments as JSON."""

    t_ns: int
    command: str
    args_json: str
    sender: str
    request_id: str = ""


OPERATOR_COMMAND: Topic[OperatorCommand] = Topic("operator/command", OperatorCommand, Fifo(64))
