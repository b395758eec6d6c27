"""Allan deviation of inertial rate signals and the noise parameters of the IMU model.

Thesis section 4.2.1-4.2.3: the sensor model eq. (4.1)-(4.3) has white noise (angle / velocity
random walk, sigma_gamma) and a Brownian bias (rate random walk, sigma_w). On the overlapping
Allan deviation AD(tau):

- white noise is the slope -1/2 line, read at tau = 1 s (N, "random walk" of angle/velocity);
- bias instability is the minimum of AD, eq. (4.4);
- the bias random walk is the slope +1/2 line, read at tau = 3 s (K).

Table 4.2 gives the values the thesis estimated for its STIM300 (4 h at 125 Hz, 16 Hz filter).
Everything here is NumPy on arrays; ``plot_allan`` writes a PNG with matplotlib's Agg canvas.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

__all__ = [
    "AllanError",
    "AllanResult",
    "TABLE_4_2",
    "overlapping_allan_deviation",
    "allan_parameters",
    "analyse_imu",
    "compare_with_table_4_2",
    "plot_allan",
]

F64 = npt.NDArray[np.float64]

#: Table 4.2 (thesis): STIM300 noise estimated with the Allan variance at 20 degC.
#: gyro: rad/s/sqrt(Hz) (white) and rad/s^2/sqrt(Hz) (random walk);
#: acc: m/s^2/sqrt(Hz) (white) and m/s^3/sqrt(Hz) (random walk).
TABLE_4_2: dict[str, dict[str, float]] = {
    "gyro": {"white_noise": 4e-5, "random_walk": 1e-6},
    "acc": {"white_noise": 4.7e-4, "random_walk": 3e-5},
}

_SLOPE_TOL = 0.15


class AllanError(ValueError):
    """Input that an Allan analysis cannot use (too short, non-uniform, non-finite)."""


def overlapping_allan_deviation(
    rate: npt.ArrayLike, fs_hz: float, n_taus: int = 100, max_fraction: float = 0.5
) -> tuple[F64, F64]:
    """Overlapping Allan deviation of rate samples ``rate`` (N,) or (N, k) at ``fs_hz``.

    AVAR(tau = m tau0) = sum_k (theta_{k+2m} - 2 theta_{k+m} + theta_k)^2 / (2 tau^2 (L - 2m))
    with theta the integrated signal (L = N + 1 points), for ``n_taus`` log-spaced m up to
    ``max_fraction`` of the record. Returns (tau (T,), adev (T,) or (T, k)).
    """
    y = np.asarray(rate, dtype=np.float64)
    squeeze = y.ndim == 1
    if squeeze:
        y = y[:, None]
    if y.ndim != 2:
        raise AllanError(f"rate must be (N,) or (N, k), got shape {y.shape}")
    if not fs_hz > 0:
        raise AllanError(f"sample rate must be > 0, got {fs_hz}")
    n = y.shape[0]
    if n < 8:
        raise AllanError(f"an Allan deviation needs at least 8 samples, got {n}")
    if not np.isfinite(y).all():
        raise AllanError("rate samples must be finite")
    tau0 = 1.0 / fs_hz
    # Removing the mean leaves the AVAR unchanged and keeps theta small (no cancellation).
    theta = np.concatenate([np.zeros((1, y.shape[1])), np.cumsum(y - y.mean(axis=0), axis=0)])
    theta *= tau0
    big_l = theta.shape[0]
    m_max = max(1, int((big_l - 1) * max_fraction / 2))
    ms = np.unique(np.round(np.logspace(0, np.log10(m_max), n_taus)).astype(np.int64))
    adev = np.empty((ms.size, y.shape[1]))
    for i, m in enumerate(ms.tolist()):
        d = theta[2 * m :] - 2.0 * theta[m:-m] + theta[: big_l - 2 * m]
        tau = m * tau0
        adev[i] = np.sqrt(np.einsum("ij,ij->j", d, d) / (2.0 * tau * tau * (big_l - 2 * m)))
    taus: F64 = ms.astype(np.float64) * tau0
    return taus, adev[:, 0] if squeeze else adev


@dataclass(frozen=True, slots=True)
class AllanResult:
    """The Allan deviation of one channel and the model parameters read from it."""

    name: str
    tau_s: F64
    adev: F64
    white_noise: float  # N: slope -1/2 line at tau = 1 s (unit * sqrt(s))
    bias_instability: float  # B = min AD, eq. (4.4)
    tau_bias_instability_s: float
    random_walk: float  # K: slope +1/2 line at tau = 3 s (unit / sqrt(s)); nan if unseen
    n_samples: int
    fs_hz: float


def _log_slopes(tau: F64, adev: F64) -> F64:
    return np.gradient(np.log(adev), np.log(tau))


def allan_parameters(name: str, tau: F64, adev: F64, n_samples: int, fs_hz: float) -> AllanResult:
    """Read N, B and K off one Allan deviation curve the way section 4.2.3 does."""
    tau = np.asarray(tau, dtype=np.float64)
    adev = np.asarray(adev, dtype=np.float64)
    if tau.shape != adev.shape or tau.ndim != 1 or tau.size < 3:
        raise AllanError("tau and adev must be 1-D arrays of the same length (>= 3)")
    if not (adev > 0).all():
        raise AllanError(f"{name}: the Allan deviation must be positive (constant signal?)")
    i_min = int(np.argmin(adev))
    slopes = _log_slopes(tau, adev)
    # White noise: points left of the minimum on the -1/2 slope; N = AD(tau) sqrt(tau).
    left = np.arange(i_min + 1)
    near = left[np.abs(slopes[left] + 0.5) < _SLOPE_TOL]
    if near.size == 0:
        near = left[[int(np.argmin(np.abs(slopes[left] + 0.5)))]]
    white = float(np.exp(np.median(np.log(adev[near]) + 0.5 * np.log(tau[near]))))
    # Rate random walk: points right of the minimum on the +1/2 slope; K = AD(tau) sqrt(3/tau).
    right = np.arange(i_min, tau.size)
    near_rw = right[np.abs(slopes[right] - 0.5) < _SLOPE_TOL]
    if near_rw.size:
        rw = float(np.exp(np.median(np.log(adev[near_rw]) + 0.5 * np.log(3.0 / tau[near_rw]))))
    else:
        rw = float("nan")
    return AllanResult(
        name=name,
        tau_s=tau,
        adev=adev,
        white_noise=white,
        bias_instability=float(adev[i_min]),
        tau_bias_instability_s=float(tau[i_min]),
        random_walk=rw,
        n_samples=int(n_samples),
        fs_hz=float(fs_hz),
    )


def _sample_rate(t_s: F64) -> float:
    if t_s.ndim != 1 or t_s.size < 8:
        raise AllanError("need at least 8 time stamps")
    dt = np.diff(t_s)
    if not (dt > 0).all():
        k = int(np.flatnonzero(dt <= 0)[0])
        raise AllanError(f"time stamps must increase (row {k + 2} is not after row {k + 1})")
    med = float(np.median(dt))
    if np.abs(dt - med).max() > 0.5 * med:
        k = int(np.argmax(np.abs(dt - med)))
        raise AllanError(
            f"time stamps must be uniform: step {dt[k]:.6g} s after row {k + 1} against a "
            f"median of {med:.6g} s (gaps bias the Allan deviation)"
        )
    return 1.0 / med


def analyse_imu(
    t_s: npt.ArrayLike,
    gyro_rad_s: npt.ArrayLike | None = None,
    acc_m_s2: npt.ArrayLike | None = None,
    n_taus: int = 100,
) -> dict[str, AllanResult]:
    """Allan analysis of an IMU log: channels gx, gy, gz (rad/s) and ax, ay, az (m/s^2)."""
    t = np.asarray(t_s, dtype=np.float64)
    fs = _sample_rate(t)
    out: dict[str, AllanResult] = {}
    for prefix, data in (("g", gyro_rad_s), ("a", acc_m_s2)):
        if data is None:
            continue
        arr = np.asarray(data, dtype=np.float64)
        if arr.shape != (t.size, 3):
            raise AllanError(f"{prefix} data must have shape ({t.size}, 3), got {arr.shape}")
        tau, adev = overlapping_allan_deviation(arr, fs, n_taus)
        for k, axis in enumerate("xyz"):
            name = f"{prefix}{axis}"
            out[name] = allan_parameters(name, tau, adev[:, k], t.size, fs)
    return out


def compare_with_table_4_2(results: Mapping[str, AllanResult]) -> list[dict[str, object]]:
    """One row per channel: estimated N and K next to table 4.2 and their ratios."""
    rows: list[dict[str, object]] = []
    for name, r in results.items():
        ref = TABLE_4_2["gyro" if name.startswith("g") else "acc"]
        rows.append(
            {
                "channel": name,
                "white_noise": r.white_noise,
                "table_white_noise": ref["white_noise"],
                "white_ratio": r.white_noise / ref["white_noise"],
                "bias_instability": r.bias_instability,
                "tau_bias_instability_s": r.tau_bias_instability_s,
                "random_walk": r.random_walk,
                "table_random_walk": ref["random_walk"],
                "random_walk_ratio": r.random_walk / ref["random_walk"],
            }
        )
    return rows


def plot_allan(results: Mapping[str, AllanResult], path: str | Path, title: str = "") -> Path:
    """Allan deviation curves with the -1/2 and +1/2 lines and B marked (figures 4.2, 4.3)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    groups: list[tuple[str, Sequence[AllanResult], str]] = []
    gyro = [r for n, r in results.items() if n.startswith("g")]
    acc = [r for n, r in results.items() if n.startswith("a")]
    if gyro:
        groups.append(("angular rate", gyro, "AD [rad/s]"))
    if acc:
        groups.append(("acceleration", acc, "AD [m/s$^2$]"))
    if not groups:
        raise AllanError("nothing to plot")
    fig = Figure(figsize=(7.0, 4.0 * len(groups)), dpi=100)
    FigureCanvasAgg(fig)
    for gi, (label, rs, ylabel) in enumerate(groups):
        ax = fig.add_subplot(len(groups), 1, gi + 1)
        for r, color in zip(rs, ("tab:blue", "tab:orange", "tab:green"), strict=False):
            ax.loglog(r.tau_s, r.adev, color=color, label=f"{r.name}")
            tau = r.tau_s
            ax.loglog(tau, r.white_noise / np.sqrt(tau), ":", color=color, lw=0.8)
            if np.isfinite(r.random_walk):
                ax.loglog(tau, r.random_walk * np.sqrt(tau / 3.0), "--", color=color, lw=0.8)
            ax.plot([r.tau_bias_instability_s], [r.bias_instability], "o", color=color, ms=4)
        ax.set_title(f"{title} {label}: -1/2 slope (dotted), +1/2 slope (dashed), B (dot)".strip())
        ax.set_xlabel("tau [s]")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="best")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, format="png")
    return out
