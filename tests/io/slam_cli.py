"""``usm-autonomy`` with OpenCV single-threaded (run as a script by the io tests).

The daemon's built-in ``slam`` group (``slam.node.slam_nodes``) runs the SLAM node whenever
``mission.localisation = "slam"`` or the source is a replay. OpenCV's own thread pool reduces in
a varying order, so for the determinism test the CLI runs with ``cv2.setNumThreads(1)``.
"""

from __future__ import annotations

import sys


def main(argv: list[str]) -> int:
    import cv2

    from usm_autonomy.cli.main import main as cli_main

    cv2.setNumThreads(1)  # OpenCV's own thread pool: reductions in a fixed order
    return cli_main(argv)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
