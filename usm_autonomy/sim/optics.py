"""Water optics for the revised underwater image-formation model (Akkaynak & Treibitz 2018).

For colour channel c and range z along the line of sight

    I_c = J_c exp(-beta^D_c z) + B^inf_c (1 - exp(-beta^B_c z)),

with J_c the radiance leaving the surface, beta^D the attenuation of the direct signal,
beta^B the backscatter coefficient (the revised model keeps them apart) and B^inf the veiling
light. Daylight reaching a surface at depth d is attenuated by the diffuse downwelling
coefficient K_d: E_c(d) = E_0 exp(-K_d,c d). Coefficients per Jerlov water type are the UWCNN
transmittances quoted in ``shared/reference/detection.md`` (beta = -ln N); the pool and harbour
presets are our own (clear fresh water; silty green harbour water).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usm_autonomy.sim.scenarios import LightsSection, WaterSection

__all__ = [
    "JERLOV_TRANSMITTANCE",
    "VEILING_LIGHT",
    "WaterOptics",
    "water_optics",
    "transmission",
    "formation",
]

#: per-metre transmittance N_c (R, G, B) per water type; beta = -ln N
JERLOV_TRANSMITTANCE: dict[str, tuple[float, float, float]] = {
    "I": (0.85, 0.961, 0.982),
    "II": (0.80, 0.925, 0.94),
    "III": (0.75, 0.885, 0.89),
    "1C": (0.75, 0.885, 0.875),
    "3C": (0.71, 0.82, 0.80),
    "5C": (0.67, 0.73, 0.67),
    "7C": (0.62, 0.61, 0.50),
    "9C": (0.55, 0.46, 0.29),
    "pool": (0.72, 0.94, 0.965),  # clear fresh water: red absorbed ~0.33 /m
    "harbour": (0.50, 0.64, 0.45),  # silty harbour water, green-brown
}

#: veiling-light colour B^inf at the surface for unit daylight (linear RGB)
VEILING_LIGHT: dict[str, tuple[float, float, float]] = {
    "I": (0.02, 0.16, 0.36),
    "II": (0.03, 0.18, 0.34),
    "III": (0.04, 0.20, 0.32),
    "1C": (0.04, 0.22, 0.30),
    "3C": (0.05, 0.24, 0.26),
    "5C": (0.06, 0.26, 0.20),
    "7C": (0.08, 0.25, 0.14),
    "9C": (0.10, 0.22, 0.09),
    "pool": (0.22, 0.45, 0.55),
    "harbour": (0.05, 0.16, 0.10),
}

_GREEN = np.array([0.08, 0.32, 0.14])


@dataclass(frozen=True)
class WaterOptics:
    """Per-channel coefficients (R, G, B) in 1/m and the daylight/lamp settings."""

    beta_d: np.ndarray  # (3,) direct-signal attenuation
    beta_b: np.ndarray  # (3,) backscatter coefficient
    k_d: np.ndarray  # (3,) diffuse downwelling attenuation
    b_inf: np.ndarray  # (3,) veiling light at the surface for unit daylight
    surface_irradiance: float
    ambient_fraction: float
    caustics: float
    caustic_blur_m: float
    snow_per_m3: float
    max_range_m: float
    lights_on: bool
    light_power: float
    light_cos_outer: float
    light_cos_inner: float
    light_offset_c: np.ndarray  # (3,) lamp position in the left-camera frame

    def daylight(self, depth_m: float) -> np.ndarray:
        """Downwelling irradiance (3,) at ``depth_m``."""
        return self.surface_irradiance * np.exp(-self.k_d * max(depth_m, 0.0))


def water_optics(water: WaterSection, lights: LightsSection) -> WaterOptics:
    """Coefficients for a scenario's water and lamps, with turbidity and green-shift applied."""
    n = np.array(JERLOV_TRANSMITTANCE[water.preset], dtype=float)
    beta = -np.log(n)
    b_inf = np.array(VEILING_LIGHT[water.preset], dtype=float)
    g = water.green_shift
    beta = beta * np.array([1.0 + 0.8 * g, 1.0, 1.0 + 0.6 * g])
    b_inf = (1.0 - g) * b_inf + g * _GREEN
    tau = water.turbidity
    beta_d = beta * (1.0 + 0.5 * (tau - 1.0))
    # revised model: backscatter coefficient differs from the direct attenuation
    beta_b = beta * np.array([0.85, 0.95, 1.0]) * tau
    k_d = 0.9 * beta_d
    b_inf = np.clip(b_inf * (0.8 + 0.2 * min(tau, 4.0)), 0.0, 1.0)
    outer = np.radians(lights.cone_half_angle_deg)
    inner = max(outer - np.radians(lights.edge_softness_deg), 0.0)
    return WaterOptics(
        beta_d=beta_d,
        beta_b=beta_b,
        k_d=k_d,
        b_inf=b_inf,
        surface_irradiance=water.surface_irradiance,
        ambient_fraction=water.ambient_fraction,
        caustics=water.caustics,
        caustic_blur_m=water.caustic_blur_m,
        snow_per_m3=water.marine_snow_per_m3,
        max_range_m=water.max_range_m,
        lights_on=lights.on,
        light_power=lights.power if lights.on else 0.0,
        light_cos_outer=float(np.cos(outer)),
        light_cos_inner=float(np.cos(inner)),
        light_offset_c=np.asarray(lights.offset_m, dtype=float),
    )


def transmission(beta: np.ndarray, range_m: np.ndarray | float) -> np.ndarray:
    """exp(-beta z) for every range (..., 3)."""
    z = np.asarray(range_m, dtype=float)[..., None]
    return np.exp(-np.asarray(beta) * z)


def formation(
    j: np.ndarray, range_m: np.ndarray | float, optics: WaterOptics, veiling: np.ndarray
) -> np.ndarray:
    """Revised formation model: I = J exp(-beta^D z) + B (1 - exp(-beta^B z)).

    ``veiling`` is the veiling light at the camera (3,), i.e. B^inf scaled by the daylight.
    Reference implementation used by tests and by analyses of rendered frames.
    """
    direct = np.asarray(j, dtype=float) * transmission(optics.beta_d, range_m)
    back = np.asarray(veiling) * (1.0 - transmission(optics.beta_b, range_m))
    return direct + back
