"""The firmware core's own unit tests (make test) and the Cortex-M4 cross-build (make cross)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest


def test_firmware_unit_tests_pass(firmware_dir: Path) -> None:
    missing = [t for t in ("make", "g++") if shutil.which(t) is None]
    if missing:
        pytest.skip(f"firmware host build needs {' and '.join(missing)} (apt: build-essential)")
    r = subprocess.run(
        ["make", "-C", str(firmware_dir), "test"], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, f"make test failed:\n{r.stdout}\n{r.stderr}"
    assert "0 failed tests" in r.stdout
    assert "FAIL" not in r.stdout


def test_firmware_cross_compiles_for_cortex_m4(firmware_dir: Path) -> None:
    if shutil.which("make") is None or shutil.which("arm-none-eabi-g++") is None:
        pytest.skip("cross-build needs make and arm-none-eabi-g++ (apt: gcc-arm-none-eabi)")
    r = subprocess.run(
        ["make", "-C", str(firmware_dir), "cross"], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, f"make cross failed:\n{r.stdout}\n{r.stderr}"
    lib = firmware_dir / "build" / "cross" / "libsyncboard_teensy32.a"
    assert lib.is_file()
    nm = subprocess.run(
        ["arm-none-eabi-nm", "-C", "--defined-only", str(lib)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert nm.returncode == 0
    for symbol in ("setup()", "loop()", "syncboard::SyncBoard::isr_tov_edge"):
        assert symbol in nm.stdout
    hdr = subprocess.run(
        ["arm-none-eabi-readelf", "-h", str(firmware_dir / "build/cross/core/sync_board.o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "ARM" in hdr.stdout
