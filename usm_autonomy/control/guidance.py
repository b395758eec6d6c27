"""Base-link guidance: 3-D LOS / ILOS on the adapted path frame (thesis section 15.2.3).

Errors of the base link are taken in the rotation-minimising frame F_f' = (t, u, v) at the path
parameter s (the thesis' varpi): ``e = [x, y, z] = R_f'^T (p_b - X(s))`` (along-track, cross-track,
vertical; the thesis writes x_{f/b} = -x etc.). Then

- guidance angles, eq. (15.2):   psi_los = -atan(Y / sqrt(D^2 + x^2 + z^2)),
                                  theta_los = atan(Z / sqrt(D^2 + y^2)),
  with Y = y, Z = z for proportional LOS and Y = y + sigma y_int, Z = z + sigma z_int for integral
  LOS (ILOS, Borhaug, Pavlov, Pettersen, CDC 2008), y_int' = D y / (D^2 + Y^2) (same for z), which
  limits wind-up far from the path; sigma y_int is further clamped to D tan(max crab angle);
- path-parameter propagation, eq. (15.3): s' = U cos(psi_los) cos(theta_los) + U x / |(D, e)|
  (raw errors), so the frame runs ahead of a lagging vehicle and waits for a leading one;
- velocity reference, eq. (15.4): the desired velocity U along the LOS direction
  d = R_f' [c(th)c(ps), c(th)s(ps), -s(th)]. ``velocity_mode="los"`` commands it as is (fully
  actuated base); ``"surge"`` assumes the body already has the desired attitude, R_d = R_b, and
  commands surge U only (the underactuated form whose attitude/position coupling shapes
  figures 15.7-15.8);
- yaw/pitch-rate references, eq. (15.13): Euler-rate references psi_d' + k_p (psi_d - psi) and
  theta_d' + k_p (theta_d - theta), where psi_d, theta_d are the azimuth and elevation of d and the
  feed-forward psi_d', theta_d' is the exact rate of d: path-frame rotation (the kappa v_f terms)
  plus the LOS-angle rates, from the commanded velocity and s'. Roll is driven to zero
  (assumption 15.2.2). The Euler rates are mapped to body rates (eq. (2.7)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from usm_autonomy.control.path import ROW_D2, ROW_POS, ROW_TAN, ROW_U, ROW_V, SplinePath

__all__ = [
    "GuidanceOutput",
    "GuidanceParams",
    "GuidanceState",
    "base_guidance",
    "euler_rates_to_body",
    "los_angles",
    "los_direction",
    "path_speed",
    "wrap_angle",
]

FloatArray = NDArray[np.float64]
_LAWS = ("los", "ilos")
_VELOCITY_MODES = ("surge", "los")


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class GuidanceParams:
    """Tuning of the base-link guidance (defaults tuned in ``tests/control``)."""

    speed_m_s: float = 0.5
    lookahead_m: float = 0.5
    k_p_att: float = 2.0
    law: str = "los"
    ilos_gain: float = 0.25
    ilos_max_crab_rad: float = 1.0
    velocity_mode: str = "surge"
    max_body_rate_rad_s: float = 1.5
    k_roll: float = 1.0

    def __post_init__(self) -> None:
        if self.law not in _LAWS:
            raise ValueError(f"guidance law must be one of {_LAWS}, got {self.law!r}")
        if self.velocity_mode not in _VELOCITY_MODES:
            raise ValueError(
                f"velocity mode must be one of {_VELOCITY_MODES}, got {self.velocity_mode!r}"
            )
        for name in ("speed_m_s", "lookahead_m", "k_p_att", "max_body_rate_rad_s"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"{name} must be finite and positive, got {val}")
        for name in ("ilos_gain", "k_roll"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val >= 0.0):
                raise ValueError(f"{name} must be finite and non-negative, got {val}")
        if not 0.0 < self.ilos_max_crab_rad < 0.5 * math.pi:
            raise ValueError("ilos_max_crab_rad must lie in (0, pi/2)")
        vec = np.array(
            [
                self.speed_m_s, self.lookahead_m, self.k_p_att, self.ilos_gain,
                self.ilos_max_crab_rad, 1.0 if self.velocity_mode == "los" else 0.0,
                self.max_body_rate_rad_s, self.k_roll, 1.0 if self.law == "ilos" else 0.0,
            ]
        )
        vec.setflags(write=False)
        object.__setattr__(self, "_vector", vec)

    @property
    def vector(self) -> FloatArray:
        """Parameters packed for the Numba kernel."""
        return self._vector  # type: ignore[attr-defined,no-any-return]


@dataclass
class GuidanceState:
    """Integrator states: path parameter (and its last rate) and the ILOS integrals."""

    s_m: float
    s_dot_m_s: float = 0.0
    y_int_m: float = 0.0
    z_int_m: float = 0.0
    y_int_dot: float = 0.0
    z_int_dot: float = 0.0


@dataclass(frozen=True, eq=False)
class GuidanceOutput:
    """Base-link references and errors of one guidance step."""

    twist_b: FloatArray
    s_m: float
    s_dot_m_s: float
    error_path_m: FloatArray
    psi_los_rad: float
    theta_los_rad: float
    psi_d_rad: float
    theta_d_rad: float
    psi_err_rad: float
    theta_err_rad: float
    los_direction_w: FloatArray
    velocity_w: FloatArray


@numba.njit(cache=True, nogil=True)
def los_angles(
    x: float, y: float, z: float, lookahead_m: float, y_int: float = 0.0, z_int: float = 0.0
) -> tuple[float, float]:
    """Guidance angles (psi_los, theta_los) of eq. (15.2) for errors in the path frame."""
    d = lookahead_m
    big_y, big_z = y + y_int, z + z_int
    psi = -math.atan2(big_y, math.sqrt(d * d + x * x + z * z))
    theta = math.atan2(big_z, math.sqrt(d * d + y * y))
    return psi, theta


def los_direction(psi_los: float, theta_los: float) -> FloatArray:
    """Unit LOS direction in the path frame (t, u, v) for the angles of eq. (15.2)."""
    ct = math.cos(theta_los)
    return np.array([ct * math.cos(psi_los), ct * math.sin(psi_los), -math.sin(theta_los)])


@numba.njit(cache=True, nogil=True)
def path_speed(x: float, y: float, z: float, lookahead_m: float, speed_m_s: float) -> float:
    """Path-parameter rate of eq. (15.3)."""
    d2 = lookahead_m * lookahead_m
    a = math.sqrt(d2 + y * y) / math.sqrt(d2 + y * y + z * z)
    full = math.sqrt(d2 + x * x + y * y + z * z)
    b = math.sqrt(d2 + x * x + z * z) / full
    return speed_m_s * a * b + speed_m_s * x / full


@numba.njit(cache=True, nogil=True)
def euler_rates_to_body(
    phi: float, theta: float, phi_dot: float, theta_dot: float, psi_dot: float
) -> tuple[float, float, float]:
    """Body rates (p, q, r) realising ZYX Euler-angle rates (inverse of eq. (2.7))."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    p = phi_dot - psi_dot * st
    q = theta_dot * cf + psi_dot * ct * sf
    r = -theta_dot * sf + psi_dot * ct * cf
    return p, q, r


# Layout of the parameter vector and of the kernel output.
_P_U, _P_DELTA, _P_KP, _P_SIGMA, _P_CRAB, _P_LOSVEL, _P_RATE, _P_KROLL, _P_ILOS = range(9)
_O_TWIST, _O_S, _O_SDOT, _O_E, _O_ANG, _O_D, _O_V, _O_INT = 0, 6, 7, 8, 11, 17, 20, 23
_O_SIZE = 27


@numba.njit(cache=True, nogil=True)
def _guidance_kernel(
    prm: FloatArray,
    state: FloatArray,
    R: FloatArray,
    p: FloatArray,
    dt: float,
    frame_roll_rate: float,
    g: FloatArray,
) -> FloatArray:
    """Core of :func:`base_guidance`; ``g`` is the path evaluation (6, 3) at the new s."""
    out = np.zeros(_O_SIZE)
    delta = prm[_P_DELTA]
    big_u = prm[_P_U]
    ilos = prm[_P_ILOS] > 0.0
    sigma = prm[_P_SIGMA] if ilos else 0.0
    tan, uu, vv, d2 = g[ROW_TAN], g[ROW_U], g[ROW_V], g[ROW_D2]
    x = y = z = 0.0
    for i in range(3):
        dp = p[i] - g[ROW_POS, i]
        x += tan[i] * dp
        y += uu[i] * dp
        z += vv[i] * dp
    yi = sigma * state[2]
    zi = sigma * state[3]
    psi_l, theta_l = los_angles(x, y, z, delta, yi, zi)
    cp, sp = math.cos(psi_l), math.sin(psi_l)
    ct, st = math.cos(theta_l), math.sin(theta_l)
    df0, df1, df2 = ct * cp, ct * sp, -st
    d_w = df0 * tan + df1 * uu + df2 * vv
    v_b = np.zeros(3)
    if prm[_P_LOSVEL] > 0.0:
        for i in range(3):
            v_b[i] = big_u * (R[0, i] * d_w[0] + R[1, i] * d_w[1] + R[2, i] * d_w[2])
    else:
        v_b[0] = big_u
    v_w = np.zeros(3)
    for i in range(3):
        v_w[i] = R[i, 0] * v_b[0] + R[i, 1] * v_b[1] + R[i, 2] * v_b[2]
    s_dot = path_speed(x, y, z, delta, big_u)
    # Angular velocity of the adapted frame (world), eq. (15.11), and the error rate.
    om = np.empty(3)
    om[0] = (tan[1] * d2[2] - tan[2] * d2[1] + frame_roll_rate * tan[0]) * s_dot
    om[1] = (tan[2] * d2[0] - tan[0] * d2[2] + frame_roll_rate * tan[1]) * s_dot
    om[2] = (tan[0] * d2[1] - tan[1] * d2[0] + frame_roll_rate * tan[2]) * s_dot
    rel = v_w - tan * s_dot
    # e_dot = R_f^T rel - (R_f^T om) x e  ==  R_f^T (rel - om x (R_f e)), with R_f e = p - X.
    ex = p - g[ROW_POS]
    oxe0 = om[1] * ex[2] - om[2] * ex[1]
    oxe1 = om[2] * ex[0] - om[0] * ex[2]
    oxe2 = om[0] * ex[1] - om[1] * ex[0]
    w0, w1, w2 = rel[0] - oxe0, rel[1] - oxe1, rel[2] - oxe2
    xd = tan[0] * w0 + tan[1] * w1 + tan[2] * w2
    yd = uu[0] * w0 + uu[1] * w1 + uu[2] * w2
    zd = vv[0] * w0 + vv[1] * w1 + vv[2] * w2
    y_int_dot = z_int_dot = 0.0
    if ilos:
        y_int_dot = delta * y / (delta * delta + (y + yi) ** 2)
        z_int_dot = delta * z / (delta * delta + (z + zi) ** 2)
    big_y, big_z = y + yi, z + zi
    dd = math.sqrt(delta * delta + x * x + z * z)
    ee = math.sqrt(delta * delta + y * y)
    psi_l_dot = (-dd * (yd + sigma * y_int_dot) + big_y * (x * xd + z * zd) / dd) / (
        dd * dd + big_y * big_y
    )
    theta_l_dot = (ee * (zd + sigma * z_int_dot) - big_z * y * yd / ee) / (ee * ee + big_z * big_z)
    a0 = -ct * sp * psi_l_dot - st * cp * theta_l_dot
    a1 = ct * cp * psi_l_dot - st * sp * theta_l_dot
    a2 = -ct * theta_l_dot
    dd_w = a0 * tan + a1 * uu + a2 * vv
    dd_w[0] += om[1] * d_w[2] - om[2] * d_w[1]
    dd_w[1] += om[2] * d_w[0] - om[0] * d_w[2]
    dd_w[2] += om[0] * d_w[1] - om[1] * d_w[0]
    hx, hy, hz = d_w[0], d_w[1], d_w[2]
    horiz2 = hx * hx + hy * hy
    psi_d = math.atan2(hy, hx)
    theta_d = math.asin(max(-1.0, min(1.0, -hz)))
    psi_d_dot = 0.0
    theta_d_dot = 0.0
    if horiz2 > 1e-9:
        psi_d_dot = (hx * dd_w[1] - hy * dd_w[0]) / horiz2
        theta_d_dot = -dd_w[2] / math.sqrt(horiz2)
    phi = math.atan2(R[2, 1], R[2, 2])
    theta = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    psi = math.atan2(R[1, 0], R[0, 0])
    psi_err = (psi_d - psi + math.pi) % (2.0 * math.pi) - math.pi
    theta_err = theta_d - theta
    k_p = prm[_P_KP]
    p_r, q_r, r_r = euler_rates_to_body(
        phi, theta, -prm[_P_KROLL] * phi, theta_d_dot + k_p * theta_err,
        psi_d_dot + k_p * psi_err,
    )
    rate = math.sqrt(p_r * p_r + q_r * q_r + r_r * r_r)
    if rate > prm[_P_RATE]:
        sc = prm[_P_RATE] / rate
        p_r, q_r, r_r = p_r * sc, q_r * sc, r_r * sc
    out[0:3] = v_b
    out[3], out[4], out[5] = p_r, q_r, r_r
    out[_O_SDOT] = s_dot
    out[_O_E], out[_O_E + 1], out[_O_E + 2] = x, y, z
    out[_O_ANG : _O_ANG + 6] = np.array([psi_l, theta_l, psi_d, theta_d, psi_err, theta_err])
    out[_O_D : _O_D + 3] = d_w
    out[_O_V : _O_V + 3] = v_w
    out[_O_INT], out[_O_INT + 1] = y_int_dot, z_int_dot
    return out


def base_guidance(
    path: SplinePath,
    params: GuidanceParams,
    state: GuidanceState,
    R_wb: FloatArray,
    p_w: FloatArray,
    dt_s: float,
    buf: FloatArray | None = None,
) -> GuidanceOutput:
    """One guidance step for the base link; advances ``state`` by ``dt_s`` first (Euler)."""
    delta = params.lookahead_m
    ilos = params.law == "ilos"
    sigma = params.ilos_gain if ilos else 0.0
    if dt_s > 0.0:
        state.s_m += state.s_dot_m_s * dt_s
        if ilos:
            state.y_int_m += state.y_int_dot * dt_s
            state.z_int_m += state.z_int_dot * dt_s
            if sigma > 0.0:
                lim = delta * math.tan(params.ilos_max_crab_rad) / sigma
                state.y_int_m = min(max(state.y_int_m, -lim), lim)
                state.z_int_m = min(max(state.z_int_m, -lim), lim)
    g = np.zeros((6, 3)) if buf is None else buf
    path.evaluate_into(state.s_m, g)
    prm = params.vector
    st = np.array([state.s_m, state.s_dot_m_s, state.y_int_m, state.z_int_m])
    out = _guidance_kernel(
        prm, st, np.ascontiguousarray(R_wb, dtype=float), np.ascontiguousarray(p_w, dtype=float),
        float(dt_s), path.frame_roll_rate, g,
    )
    state.s_dot_m_s = float(out[_O_SDOT])
    state.y_int_dot = float(out[_O_INT])
    state.z_int_dot = float(out[_O_INT + 1])
    ang = out[_O_ANG : _O_ANG + 6]
    return GuidanceOutput(
        twist_b=out[_O_TWIST : _O_TWIST + 6],
        s_m=state.s_m,
        s_dot_m_s=state.s_dot_m_s,
        error_path_m=out[_O_E : _O_E + 3],
        psi_los_rad=float(ang[0]),
        theta_los_rad=float(ang[1]),
        psi_d_rad=float(ang[2]),
        theta_d_rad=float(ang[3]),
        psi_err_rad=float(ang[4]),
        theta_err_rad=float(ang[5]),
        los_direction_w=out[_O_D : _O_D + 3],
        velocity_w=out[_O_V : _O_V + 3],
    )
