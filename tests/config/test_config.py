from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from usm_autonomy.cli.main import main
from usm_autonomy.config.loader import ConfigError, check_file, load_config
from usm_autonomy.config.params import iter_params
from usm_autonomy.config.schema import FILE_KINDS


def test_default_config_loads(repo: Path) -> None:
    cfg = load_config(repo / "configs" / "daemon.toml")
    assert cfg.daemon.daemon.source == "sim"
    assert len(cfg.vehicle.link_lengths_m) == len(cfg.vehicle.joint_axes) + 1
    assert cfg.sensors.depth.slope_m_per_v == pytest.approx(8.86)


@pytest.mark.parametrize("kind", sorted(FILE_KINDS))
def test_every_key_has_unit_and_description(kind: str) -> None:
    """Like python-control's docstring test: no undocumented parameter."""
    docs = list(iter_params(FILE_KINDS[kind]))
    assert docs
    for p in docs:
        assert p.unit, f"{kind}: {p.key} has no unit"
        assert len(p.description) > 10, f"{kind}: {p.key} has no description"


def _write(tmp_path: Path, rel: str, text: str) -> Path:
    p = tmp_path / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


BAD_CASES = {
    "wrong type": ("[daemon]\nworkers = 'two'\n", ["daemon.workers", "'two'", "integer"]),
    "out of range": ("[clock]\nsim_rate = -3.0\n", ["clock.sim_rate", "-3.0", ">= 0.0"]),
    "unknown key": ("[daemon]\nwrokers = 2\n", ["daemon.wrokers", "unknown key", "workers"]),
    "unknown section": ("[deamon]\nworkers = 2\n", ["deamon", "unknown key"]),
    "bad enum": ("[clock]\nkind = 'fast'\n", ["clock.kind", "'fast'", "'sim'"]),
    "toml syntax": ("[daemon\nworkers = 2\n", ["TOML syntax error"]),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_check_rejects_bad_daemon_files(
    tmp_path: Path, case: str, capsys: pytest.CaptureFixture[str]
) -> None:
    text, needles = BAD_CASES[case]
    path = _write(tmp_path, "daemon.toml", text)
    with pytest.raises(ConfigError) as err:
        check_file(path)
    for needle in needles:
        assert needle in str(err.value), f"{case}: {needle!r} not in {err.value}"
    assert main(["config", "check", str(path)]) == 2
    assert str(path) in capsys.readouterr().err


def test_check_rejects_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "nope.toml"
    assert main(["config", "check", str(missing)]) == 2
    assert "file not found" in capsys.readouterr().err


def test_vehicle_file_errors_name_list_elements(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        "vehicle/bad.toml",
        "link_lengths_m = [0.6, -0.2, 0.6]\njoint_axes = ['yaw', 'pitch']\n",
    )
    with pytest.raises(ConfigError, match=r"link_lengths_m\[1\].*greater than 0"):
        check_file(path)


def test_vehicle_joint_count_must_match(tmp_path: Path) -> None:
    path = _write(
        tmp_path, "vehicle/bad.toml", "link_lengths_m = [0.6, 0.6, 0.6]\njoint_axes = ['yaw']\n"
    )
    with pytest.raises(ConfigError, match="joint_axes has 1 entries but 3 links need 2"):
        check_file(path)


def test_problems_in_referenced_files_name_the_reference(tmp_path: Path) -> None:
    _write(tmp_path, "vehicle/v.toml", "max_speed_m_s = 50.0\n")
    _write(tmp_path, "sensors/s.toml", "")
    _write(tmp_path, "missions/m.toml", "")
    path = _write(
        tmp_path,
        "daemon.toml",
        "[files]\nvehicle = 'vehicle/v.toml'\nsensors = 'sensors/s.toml'\n"
        "mission = 'missions/m.toml'\n",
    )
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert "max_speed_m_s" in msg and "files.vehicle" in msg and "<= 5.0" in msg


def test_valid_files_pass_the_cli(repo: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for rel in (
        "daemon.toml",
        "vehicle/usm_10link.toml",
        "sensors/stereo_rig.toml",
        "missions/pipe_inspection.toml",
        "missions/pipe_following.toml",
        "missions/exploration.toml",
        "daemon_exploration.toml",
    ):
        assert main(["config", "check", str(repo / "configs" / rel)]) == 0
    assert "valid" in capsys.readouterr().out


def test_config_show_lists_keys_with_units(usm_cmd: list[str], cli_env: dict[str, str]) -> None:
    out = subprocess.run(
        [*usm_cmd, "config", "show", "--kind", "vehicle"],
        capture_output=True,
        text=True,
        env={**cli_env, "COLUMNS": "200"},
        check=True,
    ).stdout
    assert "joint_rate_limit_rad_s" in out and "rad/s" in out and "1.5" in out
