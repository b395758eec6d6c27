"""Issue 7 done-when: a recording made by ``usm-autonomy run`` replays and reproduces the SLAM
trajectory of the run within 1e-9 m.

The run is the real CLI (``usm-autonomy run --config ... --duration ...``) on the built-in
simulator (pool scenario, scripted hand-held rig) with SLAM localisation (the daemon's built-in
``slam`` group) and the recorder enabled; ``slam_cli.py`` runs the CLI with OpenCV
single-threaded. The recording is then replayed twice (``usm-autonomy replay
--nodes slam``), each command in its own process like the run; each replay's
``slam/odometry`` must equal the run's within 1e-9 m, message by message (the replay may add
the poses of the last frame or two, whose processing the run's stop cut off).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from usm_autonomy.core import topics as T
from usm_autonomy.io.sources import open_source

pytestmark = pytest.mark.slow  # a simulated run with rendering and SLAM, then two replays

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
CONFIGS = REPO / "configs"


def write_config(d: Path, rec_dir: Path, scenario: str, sim_rate: float) -> Path:
    """A daemon file: simulator source on the sim clock, idle mission, SLAM localisation,
    recorder on, Zenoh off, one worker thread; vehicle and sensors from the repository's
    configs."""
    (d / "missions").mkdir(parents=True)
    (d / "missions" / "idle_slam.toml").write_text(
        f'name = "idle_slam"\nkind = "idle"\nscenario = "{scenario}"\nspeed_m_s = 0.5\n'
        'localisation = "slam"\nautostart = false\n'
    )
    text = (CONFIGS / "daemon.toml").read_text()
    text = text.replace("sim_rate = 1.0", f"sim_rate = {sim_rate}")
    # one worker thread, in the run and (from the same file) in the replays: OpenCV keeps its
    # RANSAC generator per thread, so the SLAM is deterministic only when its jobs always run on
    # the same thread in the same order
    text = text.replace("workers = 2", "workers = 1")
    text = text.replace(
        'vehicle = "vehicle/usm_10link.toml"', f'vehicle = "{CONFIGS / "vehicle/usm_10link.toml"}"'
    )
    text = text.replace(
        'sensors = "sensors/stereo_rig.toml"', f'sensors = "{CONFIGS / "sensors/stereo_rig.toml"}"'
    )
    text = text.replace('mission = "missions/pipe_following.toml"',
                        'mission = "missions/idle_slam.toml"')
    assert "idle_slam" in text and "sim_rate = " + str(sim_rate) in text
    assert "workers = 1" in text
    text += (
        "\n[io.zenoh]\nenabled = false\n\n[io.commands]\nenabled = false\n\n"
        f'[io.recording]\nenabled = true\ndirectory = "{rec_dir}"\n'
        'topics = ["sensors/*", "slam/*", "mission/*"]\n'
    )
    path = d / "daemon.toml"
    path.write_text(text)
    return path


def odometry(path: Path) -> list[tuple[int, np.ndarray]]:
    """(t_ns, p) of every ``slam/odometry`` message of a recording, in log-time order."""
    src = open_source(path)
    return [
        (it.msg.t_ns, np.asarray(it.msg.p_m, dtype=np.float64))
        for it in src.items(src.start_ns, src.end_ns)
        if it.topic.name == T.ODOMETRY.name
    ]


def _cli(*args: str) -> None:
    """``usm-autonomy ARGS`` (OpenCV single-threaded), in a fresh process."""
    proc = subprocess.run(
        [sys.executable, str(HERE / "slam_cli.py"), *args],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"usm-autonomy {args[0]} failed:\n{proc.stderr[-3000:]}"


Poses = list[tuple[int, np.ndarray]]


@pytest.fixture(scope="module")
def run_and_replays(tmp_path_factory: pytest.TempPathFactory) -> tuple[Poses, list[Poses]]:
    """The SLAM poses of one ``usm-autonomy run`` and of two replays of its recording."""
    tmp = tmp_path_factory.mktemp("run_replay")
    rec_dir = tmp / "run"
    cfg_path = write_config(tmp / "cfg", rec_dir, "pool_lin1", sim_rate=0.25)
    # warm the Numba caches (renderer, SLAM kernels) first: on a cold cache the live run's
    # first frames would wait for JIT compilation and the run would hold only a pose or two
    warm = tmp / "warm"
    _cli("sim", "export", "--scenario", "pool_lin1", "--out", str(warm), "--format", "euroc",
         "--duration", "1")
    _cli("slam", "run", str(warm / "pool_lin1"), "--out", str(tmp / "warm.tum"))
    # (and the visual-inertial window's kernel, which 1 s at rest never reaches)
    subprocess.run([sys.executable, "-c", "from usm_autonomy.slam.vi_factors import warm_up; "
                    "warm_up()"], check=True, timeout=600)
    _cli("run", "--config", str(cfg_path), "--duration", "4", "--log-format", "json")
    files = sorted(rec_dir.glob("*.mcap"))
    assert len(files) == 1
    original = odometry(files[0])
    replays: list[Poses] = []
    for k in range(2):
        out = tmp / f"replay{k}"
        _cli("replay", str(files[0]), "--nodes", "slam", "--config", str(cfg_path),
             "--output", str(out), "--no-progress")
        (rfile,) = sorted(out.glob("*.mcap"))
        replays.append(odometry(rfile))
    return original, replays


def test_replays_of_a_run_are_deterministic(run_and_replays: tuple[Poses, list[Poses]]) -> None:
    original, replays = run_and_replays
    assert len(original) >= 20, f"the run's SLAM published only {len(original)} poses"
    travelled = float(np.linalg.norm(original[-1][1] - original[0][1]))
    assert travelled > 0.05  # the rig moves: the trajectory is not trivially constant
    # both replays agree bit for bit, and hold a pose for every one of the run
    assert [t for t, _ in replays[0]] == [t for t, _ in replays[1]]
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(*replays, strict=True))
    # the run's stop can cut off the SLAM output of its last recorded frame(s); the replay
    # processes every recorded frame, so it may end with one or two more poses
    assert 0 <= len(replays[0]) - len(original) <= 2
    assert [t for t, _ in replays[0][: len(original)]] == [t for t, _ in original]


def test_replay_reproduces_the_run_slam_trajectory(
    run_and_replays: tuple[Poses, list[Poses]],
) -> None:
    original, replays = run_and_replays
    again = replays[0]
    diffs = [float(np.abs(a - b).max()) for (_, a), (_, b) in zip(original, again, strict=False)]
    first = next((i for i, e in enumerate(diffs) if e > 1e-9), None)
    assert max(diffs) <= 1e-9, (
        f"SLAM trajectory of the replay differs from the run's by {max(diffs):.3g} m, first at "
        f"pose {first} of {len(original)}"
    )
