"""Sensor drivers of the stereo-visual-inertial rig (thesis part II, chapters 4-5).

- ``stim300``: STIM300 IMU serial codec and asyncio driver (pressure sensor on the AUX input);
- ``depth``: AUX voltage to depth, section 4.3.3;
- ``calibration``: Allan deviation, stereo calibration and camera-IMU time offset tools;
- ``syncboard`` and ``gige``: Teensy sync board host side and GigE Vision cameras.
"""

from __future__ import annotations

__all__: list[str] = []
