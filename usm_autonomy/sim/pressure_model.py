"""Pressure sensor of section 4.3 (Honeywell PX3 on the STIM300 AUX input).

Eq. (4.5): P = rho g D + v_pressure, with v_pressure white noise of standard deviation
sigma_pressure. The sensor reports a ratiometric voltage; the rig's calibration (section 4.3.3)
maps it back to depth as D = 8.86 V - 14.29 (slope and offset from the sensors file). The model
therefore outputs the voltage that this calibration maps to the noisy depth P / (rho g),
clipped to the 0.5-4.5 V output range of the PX3 (a depth beyond the 50 psi range saturates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usm_autonomy.config.schema import DepthSection
from usm_autonomy.sim.scenarios import PressureModelSection

__all__ = ["PressureModel", "G0"]

G0 = 9.80665  # standard gravity in eq. (4.5)


@dataclass
class PressureModel:
    """Depth to output voltage with eq. (4.5) noise."""

    sec: PressureModelSection
    calibration: DepthSection
    density_kg_m3: float
    rng: np.random.Generator

    def pressure_pa(self, depth_m: np.ndarray) -> np.ndarray:
        """Gauge pressure of eq. (4.5), with its white noise."""
        d = np.asarray(depth_m, float)
        return self.density_kg_m3 * G0 * d + self.rng.normal(0.0, self.sec.noise_pa, d.shape)

    def voltage(self, depth_m: np.ndarray) -> np.ndarray:
        """Sensor output voltage for true depths (positive down)."""
        measured = self.pressure_pa(depth_m) / (self.density_kg_m3 * G0)
        v = (measured - self.calibration.offset_m) / self.calibration.slope_m_per_v
        return np.clip(v, self.sec.voltage_min_v, self.sec.voltage_max_v)

    def depth_from_voltage(self, voltage_v: np.ndarray) -> np.ndarray:
        """The calibration of section 4.3.3: D = slope V + offset."""
        return self.calibration.slope_m_per_v * np.asarray(voltage_v) + self.calibration.offset_m

    @property
    def depth_sigma_m(self) -> float:
        return self.sec.noise_pa / (self.density_kg_m3 * G0)
