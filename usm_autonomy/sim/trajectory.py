"""Scripted trajectories of the hand-held sensor rig (the thesis pool datasets, section 9.1.1).

The rig was walked through the pool on a stick. A trajectory here is a sequence of straight
legs between stops, each with a minimum-jerk profile s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5
(zero speed and acceleration at both ends, so position is C2), plus a walking bob that scales
with the leg's speed and a small hand tremor in attitude. Attitude is ZYX Euler angles
(eq. (2.6)), each a sum of minimum-jerk turns. Position and attitude are analytic; velocity,
acceleration and body rates come from central differences with h = 1 ms, accurate to ~1e-7.

Sequence kinds (table 9.1): ``lin`` walks the inset perimeter of the pool with a fixed heading
(translation only); ``rot`` does the same with one rotation about a body axis at a given peak
rate in mid-sequence; ``map`` sweeps lanes along x, then along y, then the perimeter (full
coverage), with a fixed heading. The path is cut at the configured length, so lengths and
durations match the table by construction (the bob adds well under 1 %).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from usm_autonomy.sim.scenarios import ScenarioFile

__all__ = [
    "MotionSamples",
    "RigTrajectory",
    "rig_trajectory",
    "so3_log",
    "path_length",
    "euler_to_matrix",
]

_H = 1e-3  # central-difference step


@dataclass(frozen=True)
class MotionSamples:
    """True motion of the IMU/body frame at sample times (NED, FRD)."""

    t_s: np.ndarray  # (N,)
    p_w: np.ndarray  # (N, 3)
    R_wb: np.ndarray  # (N, 3, 3)
    v_w: np.ndarray  # (N, 3)
    a_w: np.ndarray  # (N, 3)
    omega_b: np.ndarray  # (N, 3)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of (N, 3, 3) rotation matrices."""
    return Rotation.from_matrix(R).as_rotvec()


def euler_to_matrix(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """(N, 3, 3) R_wb from ZYX Euler angles, eq. (2.6)."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    R = np.empty(np.shape(phi) + (3, 3))
    R[..., 0, 0] = cp * ct
    R[..., 0, 1] = -sp * cf + cp * st * sf
    R[..., 0, 2] = sp * sf + cp * cf * st
    R[..., 1, 0] = sp * ct
    R[..., 1, 1] = cp * cf + sp * st * sf
    R[..., 1, 2] = -cp * sf + sp * cf * st
    R[..., 2, 0] = -st
    R[..., 2, 1] = ct * sf
    R[..., 2, 2] = ct * cf
    return R


def path_length(p: np.ndarray) -> float:
    """Length of a sampled path (N, 3)."""
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def _minjerk(tau: np.ndarray) -> np.ndarray:
    t = np.clip(tau, 0.0, 1.0)
    return t**3 * (10.0 - 15.0 * t + 6.0 * t * t)


@dataclass(frozen=True)
class _Turns:
    """Sum of minimum-jerk steps: value(t) = v0 + sum_k delta_k s((t - t_k) / T_k)."""

    v0: float
    t0: np.ndarray
    dur: np.ndarray
    delta: np.ndarray

    def __call__(self, t: np.ndarray) -> np.ndarray:
        out = np.full(np.shape(t), self.v0, float)
        for a, d, dv in zip(self.t0, self.dur, self.delta, strict=True):
            out += dv * _minjerk((t - a) / d)
        return out


@dataclass(frozen=True)
class RigTrajectory:
    """Analytic rig trajectory: legs between stops, attitude turns, bob and tremor."""

    leg_t0: np.ndarray  # (K,) start time of each leg
    leg_dur: np.ndarray  # (K,)
    leg_p0: np.ndarray  # (K, 3)
    leg_dp: np.ndarray  # (K, 3)
    phi: _Turns
    theta: _Turns
    psi: _Turns
    bob_m: float
    bob_hz: float
    tremor_rad: float
    tremor_hz: np.ndarray  # (3, 2) two frequencies per Euler angle
    tremor_phase: np.ndarray  # (3, 2)
    duration_s: float

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float)
        k = np.clip(np.searchsorted(self.leg_t0, t, side="right") - 1, 0, len(self.leg_t0) - 1)
        tau = (t - self.leg_t0[k]) / self.leg_dur[k]
        p = self.leg_p0[k] + self.leg_dp[k] * _minjerk(tau)[:, None]
        tc = np.clip(tau, 0.0, 1.0)
        speed_shape = (16.0 * tc * tc * (1.0 - tc) ** 2) ** 2  # 1 at mid-leg, C3 at the ends
        moving = np.linalg.norm(self.leg_dp[k], axis=1) > 0
        p[:, 2] += self.bob_m * speed_shape * moving * np.sin(2 * np.pi * self.bob_hz * t)
        return p

    def euler(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        ang = [self.phi(t), self.theta(t), self.psi(t)]
        for i in range(3):
            for j in range(2):
                ang[i] = ang[i] + self.tremor_rad * 0.5 * np.sin(
                    2 * np.pi * self.tremor_hz[i, j] * t + self.tremor_phase[i, j]
                )
        return ang[0], ang[1], ang[2]

    def attitude(self, t: np.ndarray) -> np.ndarray:
        return euler_to_matrix(*self.euler(t))

    def motion(self, t: np.ndarray) -> MotionSamples:
        """Pose and derivatives at times ``t`` (central differences on the analytic curves)."""
        t = np.asarray(t, float)
        pm, p0, pp = self.position(t - _H), self.position(t), self.position(t + _H)
        v = (pp - pm) / (2 * _H)
        a = (pp - 2 * p0 + pm) / (_H * _H)
        Rm, R0, Rp = self.attitude(t - _H), self.attitude(t), self.attitude(t + _H)
        omega = so3_log(np.einsum("nji,njk->nik", Rm, Rp)) / (2 * _H)
        return MotionSamples(t, p0, R0, v, a, omega)


def _perimeter(lx: float, ly: float, m: float) -> np.ndarray:
    return np.array([[m, m], [lx - m, m], [lx - m, ly - m], [m, ly - m]])


def _lanes(x0: float, x1: float, y0: float, y1: float, n: int) -> list[list[float]]:
    ys = np.linspace(y0, y1, n)
    pts: list[list[float]] = []
    for i, y in enumerate(ys):
        xa, xb = (x0, x1) if i % 2 == 0 else (x1, x0)
        pts += [[xa, y], [xb, y]]
    return pts


def _truncate(poly: np.ndarray, length: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] < length:
        raise ValueError(f"rig.length_m {length} longer than the scripted path {cum[-1]:.1f} m")
    k = int(np.searchsorted(cum, length))
    frac = (length - cum[k - 1]) / seg[k - 1]
    end = poly[k - 1] + frac * (poly[k] - poly[k - 1])
    out = np.vstack([poly[:k], end])
    keep = np.concatenate([[True], np.linalg.norm(np.diff(out, axis=0), axis=1) > 1e-9])
    return out[keep]


def rig_trajectory(scn: ScenarioFile) -> RigTrajectory:
    """The scripted trajectory of a rig scenario (pool sequences of table 9.1)."""
    rs = scn.rig
    rng = np.random.default_rng([scn.seed, 3])
    if scn.world.kind == "pool":
        lx, ly, depth = scn.world.pool.size_m
        ox, oy = 0.0, 0.0
    else:
        x0, x1 = scn.world.extent_x_m
        y0, y1 = scn.world.extent_y_m
        lx, ly, depth = x1 - x0, y1 - y0, scn.world.seabed.depth_m
        ox, oy = x0, y0
    m = rs.margin_m
    z = depth - rs.height_m
    if rs.trajectory == "static" or rs.length_m <= 0.0:
        poly = np.array([[m, m]])
    elif rs.trajectory == "map":
        n_x = max(int((ly - 2 * m) / 0.45) + 1, 2)
        n_y = max(int((lx - 2 * m) / 0.45) + 1, 2)
        pts = _lanes(m, lx - m, m, ly - m, n_x)
        sweep_y = [[p[1], p[0]] for p in _lanes(m, ly - m, lx - m, m, n_y)]
        pts += sweep_y
        per = _perimeter(lx, ly, m)
        pts += list(per) * int(rs.length_m / (2 * (lx + ly - 4 * m)) + 2)
        poly = _truncate(np.asarray(pts, float), rs.length_m)
    else:
        per = _perimeter(lx, ly, m)
        laps = int(rs.length_m / (2 * (lx + ly - 4 * m))) + 2
        poly = _truncate(np.vstack([per] * laps + [per[:1]]), rs.length_m)
    poly = poly + np.array([ox, oy])
    n_legs = max(len(poly) - 1, 0)
    T = rs.duration_s
    moving_share = min(0.88 / rs.speed_factor, 0.95)
    if n_legs == 0:
        leg_len = np.zeros(0)
        move_t = np.zeros(0)
        pause = T
    else:
        leg_len = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        w = leg_len**0.8
        move_t = T * moving_share * w / w.sum()
        pause = T * (1.0 - moving_share) / (n_legs + 1)
    t0s, durs, p0s, dps = [], [], [], []
    t = 0.0
    p3 = np.column_stack([poly, np.full(len(poly), z)])
    # a leading pause (standing still) as an explicit zero-length leg
    t0s.append(0.0)
    durs.append(max(pause, 1e-3))
    p0s.append(p3[0])
    dps.append(np.zeros(3))
    t = pause
    for k in range(n_legs):
        t0s.append(t)
        durs.append(move_t[k])
        p0s.append(p3[k])
        dps.append(p3[k + 1] - p3[k])
        t += move_t[k]
        t0s.append(t)
        durs.append(max(pause, 1e-3))
        p0s.append(p3[k + 1])
        dps.append(np.zeros(3))
        t += pause
    # attitude
    look = -np.radians(rs.look_down_deg)
    psi_t0: list[float] = []
    psi_d: list[float] = []
    psi_dv: list[float] = []
    psi0 = 0.0
    phi_t0: list[float] = []
    phi_d: list[float] = []
    phi_dv: list[float] = []
    th_t0: list[float] = []
    th_d: list[float] = []
    th_dv: list[float] = []
    if rs.trajectory == "rot" and rs.rotation_deg > 0:
        ang = np.radians(rs.rotation_deg)
        dur = 1.875 * ang / rs.peak_rate_rad_s  # peak of the minimum-jerk rate profile
        start = 0.5 * (T - dur)
        if rs.rotation_axis == "yaw":
            psi_t0.append(start)
            psi_d.append(dur)
            psi_dv.append(ang)
        elif rs.rotation_axis == "pitch":
            th_t0.append(start)
            th_d.append(dur)
            th_dv.append(ang)
        else:
            phi_t0.append(start)
            phi_d.append(dur)
            phi_dv.append(ang)

    def turns(v0: float, a: list[float], d: list[float], dv: list[float]) -> _Turns:
        return _Turns(v0, np.asarray(a, float), np.asarray(d, float), np.asarray(dv, float))

    return RigTrajectory(
        leg_t0=np.asarray(t0s),
        leg_dur=np.asarray(durs),
        leg_p0=np.asarray(p0s),
        leg_dp=np.asarray(dps),
        phi=turns(0.0, phi_t0, phi_d, phi_dv),
        theta=turns(look, th_t0, th_d, th_dv),
        psi=turns(psi0, psi_t0, psi_d, psi_dv),
        bob_m=rs.shake_m,
        bob_hz=1.8,
        tremor_rad=rs.shake_rad,
        tremor_hz=rng.uniform(1.2, 3.5, (3, 2)),
        tremor_phase=rng.uniform(0, 2 * np.pi, (3, 2)),
        duration_s=T,
    )
