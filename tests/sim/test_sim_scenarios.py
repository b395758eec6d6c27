"""Scenario files: the shipped ones validate, bad ones fail with the key named."""

from __future__ import annotations

from pathlib import Path

import pytest

from usm_autonomy.config.loader import ConfigError, check_file, infer_kind, load_file
from usm_autonomy.config.params import iter_params
from usm_autonomy.sim.scenarios import ScenarioFile, list_scenarios, load_scenario, scenario_dir

TABLE_9_1 = {  # name: (length m, duration s)
    "pool_lin1": (19.2, 58), "pool_lin2": (14.1, 31), "pool_lin3": (13.9, 33),
    "pool_rot1": (7.4, 30), "pool_rot2": (8.3, 27), "pool_rot3": (7.9, 24),
    "pool_rot4": (8.1, 23), "pool_map1": (53.1, 271), "pool_map2": (41.3, 235),
}


def test_every_shipped_scenario_validates_as_its_own_kind() -> None:
    names = list_scenarios()
    for required in [*TABLE_9_1, "pipe_field", "exploration_375", "terrain_field", "dora_dock"]:
        assert required in names
    for name in names:
        path = scenario_dir() / f"{name}.toml"
        assert infer_kind(path) == "scenario"
        assert check_file(path) == "scenario"


def test_pool_sequences_carry_table_9_1() -> None:
    for name, (length, duration) in TABLE_9_1.items():
        scn, _ = load_scenario(name)
        assert scn.platform == "rig" and scn.world.kind == "pool"
        assert scn.rig.length_m == pytest.approx(length)
        assert scn.rig.duration_s == pytest.approx(duration)
    rates = [load_scenario(f"pool_rot{k}")[0].rig.peak_rate_rad_s for k in range(1, 5)]
    assert rates == sorted(rates) and rates[-1] == pytest.approx(2.3)


def test_exploration_field_is_375_square_metres() -> None:
    scn, _ = load_scenario("exploration_375")
    (x0, x1), (y0, y1) = scn.world.extent_x_m, scn.world.extent_y_m
    assert (x1 - x0) * (y1 - y0) == pytest.approx(375.0)


def test_every_key_is_documented() -> None:
    docs = list(iter_params(ScenarioFile))
    assert len(docs) > 100
    for d in docs:
        assert d.unit, d.key
        assert d.description, d.key


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[world.pool]\ntiles = 3\n", "world.pool.tiles"),
        ("[rig]\nlength_m = -1.0\n", "rig.length_m"),
        ("[water]\npreset = \"milky\"\n", "water.preset"),
        ("[[world.pipes]]\nwaypoints_m = [[0.0, 0.0], [3.0, 4.0]]\nhidden_m = [[1.0, 9.0]]\n",
         "world.pipes[0]"),
        ("[world]\nextent_x_m = [0.0, 0.5]\n", "world"),
        ("[imu]\nlowpass_hz = -2.0\n", "imu.lowpass_hz"),
    ],
)
def test_bad_scenario_names_the_key(tmp_path: Path, text: str, key: str) -> None:
    d = tmp_path / "scenarios"
    d.mkdir()
    f = d / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        check_file(f)
    assert f"{key}:" in str(err.value)
    with pytest.raises(ConfigError):
        load_file(f, ScenarioFile)


def test_hidden_section_message_names_the_problem(tmp_path: Path) -> None:
    f = tmp_path / "x.toml"
    f.write_text(
        "[[world.pipes]]\nwaypoints_m = [[0.0, 0.0], [3.0, 4.0]]\nhidden_m = [[1.0, 9.0]]\n"
    )
    with pytest.raises(ConfigError, match=r"hidden_m\[0\].*pipe length 5.00"):
        load_file(f, ScenarioFile)


def test_unknown_scenario_name_lists_the_known_ones() -> None:
    with pytest.raises(ConfigError, match="pool_lin1"):
        load_scenario("no_such_scenario")
