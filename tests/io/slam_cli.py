"""``usm-autonomy`` with a ``slam`` node group registered (run as a script by the io tests).

The daemon's built-in factories have no SLAM group yet; this registers ``SlamNode`` on the
configured stereo camera in ``daemon.NODE_FACTORIES`` (which both ``run`` and ``replay --nodes``
use) and then runs the real CLI with the given arguments in a fresh process.
"""

from __future__ import annotations

import sys
from typing import Any

from usm_autonomy.core.node import Node, NodeContext


def slam_factory(cfg: Any, ctx: NodeContext) -> list[Node]:
    """The SLAM node on the configured stereo camera (what a daemon ``slam`` group builds)."""
    from usm_autonomy.slam.node import SlamNode
    from usm_autonomy.slam.odometry import StereoCamera

    c = cfg.sensors.camera
    cam = StereoCamera(c.fx_px, c.fy_px, c.cx_px, c.cy_px, c.baseline_m, c.width_px, c.height_px)
    return [SlamNode(ctx, cam)]


def main(argv: list[str]) -> int:
    from usm_autonomy.cli.main import main as cli_main
    from usm_autonomy.mission import daemon

    daemon.NODE_FACTORIES.setdefault("slam", slam_factory)
    import cv2

    cv2.setNumThreads(1)  # OpenCV's own thread pool: reductions in a fixed order
    return cli_main(argv)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
