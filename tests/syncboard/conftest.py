"""Fixtures for the sync-board tests: the firmware host build (make + g++)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

FIRMWARE = Path(__file__).resolve().parents[2] / "firmware" / "syncboard"


def _missing_tools() -> str | None:
    missing = [t for t in ("make", "g++") if shutil.which(t) is None]
    if not missing:
        return None
    return f"firmware host build needs {' and '.join(missing)} (apt: build-essential make)"


@pytest.fixture(scope="session")
def firmware_dir() -> Path:
    return FIRMWARE


@pytest.fixture(scope="session")
def emulator_bin() -> Path:
    """Builds build/syncboard-emulator once per session."""
    reason = _missing_tools()
    if reason:
        pytest.skip(reason)
    r = subprocess.run(
        ["make", "-C", str(FIRMWARE), "emulator"], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, f"emulator build failed:\n{r.stdout}\n{r.stderr}"
    path = FIRMWARE / "build" / "syncboard-emulator"
    assert path.is_file()
    return path
