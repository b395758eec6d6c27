"""Fast exploration simulation, the comparison report and the ``explore compare`` CLI."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest

from usm_autonomy.exploration.cli import register
from usm_autonomy.exploration.compare import (
    compare,
    field_from_scenario,
    format_table,
    summarise,
)
from usm_autonomy.exploration.gridplan import GridPlanner
from usm_autonomy.exploration.sim import SimSettings, TruthSensor, run_exploration
from usm_autonomy.mapping.occupancy import GridSpec, OccupancyMap
from usm_autonomy.sim.scenarios import load_scenario


@pytest.fixture(scope="module")
def field():  # type: ignore[no-untyped-def]
    scn, _ = load_scenario("exploration_375")
    return field_from_scenario(scn, 0)


def test_truth_sensor_scan(field) -> None:  # type: ignore[no-untyped-def]
    sensor = TruthSensor(field.world, field.spec, 7.0, 2000)
    pts = sensor.scan(field.start_m)
    d = np.linalg.norm(pts - field.start_m, axis=1)
    hits = d <= 7.0
    assert hits.sum() > 500 and (~hits).sum() > 500  # seabed echoes and no-echo beams
    down = (pts[~hits] - field.start_m)[:, 2] / d[~hits]
    assert down.max() < 0.5  # no beam passes through the seabed ~2 m below
    expl = sensor.explorable(field.geofence)
    assert expl.any() and not np.any(expl & (sensor.clearance_m < -0.25))


def test_run_is_consistent(field) -> None:  # type: ignore[no-untyped-def]
    st = SimSettings(max_path_m=12.0, n_rays=2000)
    r = run_exploration(field.world, field.spec, field.geofence, field.start_m,
                        field.start_yaw_rad, "combined", st)
    assert 11.0 <= r.path_length_m <= 12.0 + st.scan_step_m
    assert np.all(np.diff(r.coverage) >= -1e-12)  # knowledge is never lost
    assert 0.0 < r.coverage[0] < r.final_coverage <= 1.0
    assert r.t_s[-1] == pytest.approx(r.path_length_m / st.speed_m_s)
    steps = np.linalg.norm(np.diff(r.path_m, axis=0), axis=1)
    assert steps.sum() == pytest.approx(r.path_length_m)
    assert r.n_goals >= 1 and r.yaw_change_rad >= 0.0 and not r.complete
    stats = summarise({"combined": [r]})
    assert "mean path length" in format_table(stats)


def test_grid_planner_goes_around_a_wall() -> None:
    occ = OccupancyMap(GridSpec.from_bounds([0, 0, 0], [10, 10, 3], 0.5))
    occ.logodds[...] = np.float32(occ.params.l_min)
    wall = occ.spec.slices_of_box([4.5, 0, 0], [5.5, 7, 3])
    occ.logodds[wall] = np.float32(occ.params.l_max)
    gp = GridPlanner(occ, clearance_m=0.5)
    path = gp.plan([2.0, 2.0, 1.5], [8.0, 2.0, 1.5])
    assert path is not None and gp.n_astar == 1
    assert path[:, 1].max() > 7.0  # around the end of the wall
    assert all(gp.segment_clear(a, b) for a, b in zip(path[:-1], path[1:], strict=True))
    assert gp.plan([2.0, 2.0, 1.5], [2.0, 5.0, 1.5]).shape == (2, 3)  # straight line
    occ.logodds[occ.spec.slices_of_box([0, 7, 0], [10, 10, 3])] = np.float32(occ.params.l_max)
    occ.version += 1
    assert gp.plan([2.0, 2.0, 1.5], [8.0, 2.0, 1.5]) is None  # sealed off


def _parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    register(p.add_subparsers())
    return p.parse_args(argv)


def test_cli_bad_input(capsys: pytest.CaptureFixture[str]) -> None:
    a = _parse(["explore", "compare", "--seeds", "0"])
    assert a.func(a) == 2
    a = _parse(["explore", "compare", "--strategies", "nearest,zigzag"])
    assert a.func(a) == 2
    a = _parse(["explore", "compare", "--scenario", "no_such_field", "--seeds", "1"])
    assert a.func(a) == 2
    err = capsys.readouterr().err
    assert "seeds" in err and "zigzag" in err and "no_such_field" in err


def test_cli_writes_table_and_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = _parse(["explore", "compare", "--seeds", "1", "--max-path", "4", "--rays", "1000",
                "--out", str(tmp_path)])
    assert a.func(a) == 0
    out = capsys.readouterr().out
    assert "median path length" in out and "time to 95 % coverage" in out
    for name in ("exploration_375_coverage.png", "exploration_375_paths.png"):
        png = tmp_path / name
        assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_combined_meets_the_targets_over_ten_seeds() -> None:
    scn, _ = load_scenario("exploration_375")
    results, _ = compare(scn, 10)
    stats = {s.strategy: s for s in summarise(results)}
    c, n = stats["combined"], stats["nearest"]
    assert c.n_reached_95 == 10 and c.min_coverage >= 0.95
    assert c.mean_length_m < 99.68
    assert c.mean_yaw_change_deg < n.mean_yaw_change_deg
    assert all(math.isfinite(s.mean_length_m) for s in stats.values())
