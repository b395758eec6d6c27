"""Fixtures for the GigE tests: real ``arv-fake-gv-camera-0.8`` peers on loopback."""

from __future__ import annotations

import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from gige_peers import FAKE_CAMERA, FakeCamera


@pytest.fixture
def fake_camera_binary() -> str:
    path = shutil.which(FAKE_CAMERA)
    if path is None:
        pytest.skip(f"{FAKE_CAMERA} is not installed (apt-get install aravis-tools)")
    return path


@pytest.fixture
def fake_camera(fake_camera_binary: str, tmp_path: Path) -> Iterator[Callable[..., FakeCamera]]:
    """Factory: ``fake_camera(ip="127.0.0.1", serial="GV01")`` starts a peer, killed at the end."""
    started: list[FakeCamera] = []

    def make(ip: str = "127.0.0.1", serial: str = "GV01") -> FakeCamera:
        cam = FakeCamera(fake_camera_binary, ip, serial, tmp_path).start()
        started.append(cam)
        return cam

    yield make
    for cam in started:
        cam.kill()


@pytest.fixture(scope="session", autouse=True)
def _second_loopback_cleanup():
    """Remove the 127.0.0.2 address a two-camera test may have added to lo."""
    yield
    from gige_peers import drop_second_loopback

    drop_second_loopback()
