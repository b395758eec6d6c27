"""STIM300 inertial model of section 4.2.1, eqs. (4.1)-(4.3), vectorised.

    omega_meas = omega_true + b_gyro + gamma_gyro                       (4.1)
    a_meas     = R_n^s (vdot^n - g^n) + b_acc + gamma_acc               (4.2)
    bdot       = w                                                      (4.3)

gamma and w are white noises with the continuous-time densities of table 4.2. The table's
exponents are garbled in the thesis text ("1 x e6"); we read them as 1e-6 rad/s^2/sqrt(Hz)
(gyro bias random walk), 4e-5 rad/s/sqrt(Hz) (angular random walk), 3e-5 m/s^3/sqrt(Hz)
(accelerometer bias random walk) and 4.7e-4 m/s^2/sqrt(Hz) (velocity random walk), which match
the STIM300 datasheet's orders of magnitude (0.15 deg/sqrt(h) = 4.4e-5 rad/s/sqrt(Hz)).

Discretisation at rate f = 1/dt (Kalibr convention): white noise per sample
sigma_d = sigma_gamma sqrt(f); bias increments per sample sigma_w sqrt(dt).

The STIM300's internal 16 Hz low-pass (section 4.2.2) is applied to the *true* signal only: the
table's densities were measured on the filtered output, so the noise is added after the filter.
NED navigation frame: g^n = [0, 0, +g]; an IMU at rest reads a = [0, 0, -g] in FRD.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, sosfilt, sosfilt_zi

from usm_autonomy.sim.scenarios import ImuModelSection

__all__ = ["ImuNoise", "ImuBatch", "ImuSimulator", "specific_force", "static_imu"]


@dataclass(frozen=True)
class ImuNoise:
    """Continuous-time noise parameters of table 4.2 and the sample rate."""

    gyro_noise_density: float
    gyro_bias_random_walk: float
    accel_noise_density: float
    accel_bias_random_walk: float
    gyro_bias_initial: float
    accel_bias_initial: float
    rate_hz: float

    @classmethod
    def from_section(cls, sec: ImuModelSection, rate_hz: float) -> ImuNoise:
        return cls(
            sec.gyro_noise_density,
            sec.gyro_bias_random_walk,
            sec.accel_noise_density,
            sec.accel_bias_random_walk,
            sec.gyro_bias_initial,
            sec.accel_bias_initial,
            rate_hz,
        )


@dataclass(frozen=True)
class ImuBatch:
    """Consecutive IMU samples: measurements and the biases that went into them."""

    t_s: np.ndarray  # (N,)
    omega_rad_s: np.ndarray  # (N, 3)
    accel_m_s2: np.ndarray  # (N, 3)
    gyro_bias: np.ndarray  # (N, 3)
    accel_bias: np.ndarray  # (N, 3)


def specific_force(R_wb: np.ndarray, a_w: np.ndarray, g: float) -> np.ndarray:
    """f_b = R_wb^T (a_w - g^n) for (N, 3, 3) attitudes and (N, 3) accelerations, eq. (4.2)."""
    g_n = np.array([0.0, 0.0, g])
    return np.einsum("nji,nj->ni", R_wb, np.asarray(a_w) - g_n)


class ImuSimulator:
    """Stateful IMU error generator: biases keep their random walk across calls."""

    def __init__(
        self,
        noise: ImuNoise,
        rng: np.random.Generator,
        lowpass_hz: float = 16.0,
        gravity_m_s2: float = 9.81,
    ) -> None:
        self.noise = noise
        self.rng = rng
        self.g = gravity_m_s2
        self.dt = 1.0 / noise.rate_hz
        self.b_gyro = rng.normal(0.0, noise.gyro_bias_initial, 3)
        self.b_acc = rng.normal(0.0, noise.accel_bias_initial, 3)
        self._sos: np.ndarray | None = None
        self._zi: np.ndarray | None = None
        if lowpass_hz > 0.0:
            nyq = 0.5 * noise.rate_hz
            if lowpass_hz >= nyq:
                raise ValueError(
                    f"imu.lowpass_hz {lowpass_hz} must be below the Nyquist rate {nyq} Hz"
                )
            self._sos = butter(2, lowpass_hz / nyq, output="sos")

    def _filter(self, x: np.ndarray) -> np.ndarray:
        """Causal 2nd-order Butterworth on the 6 true channels, state kept across calls."""
        if self._sos is None or x.shape[0] == 0:
            return x
        if self._zi is None:
            zi = sosfilt_zi(self._sos)  # (sections, 2) for a unit step
            self._zi = zi[:, :, None] * x[0][None, None, :]
        y, self._zi = sosfilt(self._sos, x, axis=0, zi=self._zi)
        return y

    def errors(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """White noise and bias sequences for ``n`` samples: (gamma_g, gamma_a, b_g, b_a)."""
        nz = self.noise
        f = nz.rate_hz
        r = self.rng.standard_normal((n, 12))
        gam_g = r[:, 0:3] * (nz.gyro_noise_density * np.sqrt(f))
        gam_a = r[:, 3:6] * (nz.accel_noise_density * np.sqrt(f))
        steps_g = r[:, 6:9] * (nz.gyro_bias_random_walk * np.sqrt(self.dt))
        steps_a = r[:, 9:12] * (nz.accel_bias_random_walk * np.sqrt(self.dt))
        b_g = self.b_gyro + np.cumsum(steps_g, axis=0)
        b_a = self.b_acc + np.cumsum(steps_a, axis=0)
        if n:
            self.b_gyro = b_g[-1].copy()
            self.b_acc = b_a[-1].copy()
        return gam_g, gam_a, b_g, b_a

    def measure(
        self, t_s: np.ndarray, omega_true: np.ndarray, f_true: np.ndarray
    ) -> ImuBatch:
        """Measurements of eqs. (4.1)-(4.2) from true rates and specific forces (N, 3)."""
        om = np.asarray(omega_true, float)
        fa = np.asarray(f_true, float)
        n = om.shape[0]
        true = self._filter(np.concatenate([om, fa], axis=1))
        gam_g, gam_a, b_g, b_a = self.errors(n)
        return ImuBatch(
            t_s=np.asarray(t_s, float),
            omega_rad_s=true[:, :3] + b_g + gam_g,
            accel_m_s2=true[:, 3:] + b_a + gam_a,
            gyro_bias=b_g,
            accel_bias=b_a,
        )


def static_imu(
    sec: ImuModelSection, rate_hz: float, duration_s: float, seed: int = 0
) -> ImuBatch:
    """A level IMU at rest for ``duration_s`` (the Allan-variance experiment of section 4.2.3)."""
    n = int(round(duration_s * rate_hz))
    sim = ImuSimulator(ImuNoise.from_section(sec, rate_hz), np.random.default_rng(seed),
                       sec.lowpass_hz, sec.gravity_m_s2)
    t = np.arange(n) / rate_hz
    f = np.tile([0.0, 0.0, -sec.gravity_m_s2], (n, 1))
    return sim.measure(t, np.zeros((n, 3)), f)
