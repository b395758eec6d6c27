"""SE(3) pose-graph optimisation over the essential graph (Levenberg-Marquardt, sparse).

Nodes are keyframe poses ``T_i = (R_i, t_i)`` (camera in map). An edge ``(i, j)`` holds the
measured relative pose ``Z_ij`` (odometry before correction for tree and covisibility edges,
the verified PnP transform for loop edges) and the residual of ``E = Z_ij^-1 T_i^-1 T_j``

    r_rot = Log(R_z^T R_i^T R_j),     r_t = R_z^T (R_i^T (t_j - t_i) - t_z),

weighted by ``1 / sigma_rot`` and ``1 / sigma_t`` (ORB-SLAM weighs every essential-graph edge
alike; in stereo the scale is fixed, so this is the SE(3) form of the Sim(3) graph of section
8.1.6). Increments are ``R_i <- R_i Exp(a_i)``, ``t_i <- t_i + b_i``; the Jacobians are the
first-order ones (``d r_rot / d a_j = I``, ``d r_rot / d a_i = -R_ij^T``, ``d r_t / d a_i =
R_z^T [R_i^T (t_j - t_i)]_x``, ``d r_t / d b_j = -d r_t / d b_i = R_z^T R_i^T``). The normal
equations are assembled with :mod:`scipy.sparse` and solved directly (dense below a few
thousand variables, SuperLU above); one node is held fixed (the gauge).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial.transform import Rotation

__all__ = ["PoseGraphConfig", "PoseGraphResult", "optimise_pose_graph", "edge_residuals"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class PoseGraphConfig:
    """Edge noise and solver limits."""

    sigma_rot_rad: float = 0.005
    sigma_t_m: float = 0.01
    max_iters: int = 20
    lambda_init: float = 1e-4
    tol: float = 1e-9
    dense_max_vars: int = 0  # dense solve below this size (multi-threaded BLAS: off)


@dataclass(frozen=True)
class PoseGraphResult:
    """Optimised poses (N, 4, 4), initial and final cost, iterations."""

    T: FloatArray
    cost0: float
    cost: float
    iters: int


def _skew(v: FloatArray) -> FloatArray:
    """Batch of cross-product matrices (M, 3, 3)."""
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def edge_residuals(
    R: FloatArray, t: FloatArray, ij: npt.NDArray[np.int64], Z: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Unweighted residuals (M, 6) plus ``R_ij`` and ``R_i^T (t_j - t_i)`` for the Jacobians."""
    Ri, Rj = R[ij[:, 0]], R[ij[:, 1]]
    Rz, tz = Z[:, :3, :3], Z[:, :3, 3]
    Rij = np.einsum("mba,mbc->mac", Ri, Rj)
    tij = np.einsum("mba,mb->ma", Ri, t[ij[:, 1]] - t[ij[:, 0]])
    RE = np.einsum("mba,mbc->mac", Rz, Rij)
    r_rot = Rotation.from_matrix(RE).as_rotvec()
    r_t = np.einsum("mba,mb->ma", Rz, tij - tz)
    return np.hstack([r_rot, r_t]), Rij, tij


def optimise_pose_graph(
    T0: FloatArray,
    ij: npt.ArrayLike,
    Z: FloatArray,
    fixed: int = 0,
    cfg: PoseGraphConfig | None = None,
    edge_weight: npt.ArrayLike | None = None,
) -> PoseGraphResult:
    """Minimise the weighted edge residuals over all poses except ``fixed``."""
    c = cfg or PoseGraphConfig()
    T0 = np.asarray(T0, dtype=np.float64)
    n = T0.shape[0]
    e = np.asarray(ij, dtype=np.int64).reshape(-1, 2)
    Z = np.asarray(Z, dtype=np.float64).reshape(-1, 4, 4)
    if e.shape[0] != Z.shape[0]:
        raise ValueError(f"{e.shape[0]} edges but {Z.shape[0]} measurements")
    if n == 0 or e.size == 0:
        return PoseGraphResult(T0.copy(), 0.0, 0.0, 0)
    if e.min() < 0 or e.max() >= n or not 0 <= fixed < n:
        raise ValueError("edge or fixed node index out of range")
    m = e.shape[0]
    w_e = np.ones(m) if edge_weight is None else np.asarray(edge_weight, dtype=np.float64)
    wv = np.concatenate([np.full(3, 1.0 / c.sigma_rot_rad), np.full(3, 1.0 / c.sigma_t_m)])
    W = (w_e[:, None] * wv[None, :]) ** 2  # (M, 6) diagonal information
    R, t = T0[:, :3, :3].copy(), T0[:, :3, 3].copy()
    # column index of each node's 6 variables (-1 for the fixed node)
    col = np.full(n, -1, dtype=np.int64)
    free = np.flatnonzero(np.arange(n) != fixed)
    col[free] = np.arange(free.size) * 6
    nv = 6 * free.size

    def cost_of(R_: FloatArray, t_: FloatArray) -> float:
        r, _, _ = edge_residuals(R_, t_, e, Z)
        return float(0.5 * np.sum(W * r * r))

    r, Rij, tij = edge_residuals(R, t, e, Z)
    cost = cost0 = float(0.5 * np.sum(W * r * r))
    lam = c.lambda_init
    it = 0
    eye3 = np.broadcast_to(np.eye(3), (m, 3, 3))
    while it < c.max_iters:
        it += 1
        Rz = Z[:, :3, :3]
        RzT_RiT = np.einsum("mba,mcb->mac", Rz, R[e[:, 0]])  # R_z^T R_i^T
        Ji = np.zeros((m, 6, 6))
        Jj = np.zeros((m, 6, 6))
        Ji[:, :3, :3] = -np.transpose(Rij, (0, 2, 1))
        Jj[:, :3, :3] = eye3
        Ji[:, 3:, :3] = np.einsum("mba,mbc->mac", Rz, _skew(tij))
        Ji[:, 3:, 3:] = -RzT_RiT
        Jj[:, 3:, 3:] = RzT_RiT
        rows_base = (np.arange(m) * 6)[:, None, None] + np.arange(6)[None, :, None]
        data, rr, cc = [], [], []
        for J, nodes in ((Ji, e[:, 0]), (Jj, e[:, 1])):
            keep = col[nodes] >= 0
            cols = col[nodes][keep][:, None, None] + np.arange(6)[None, None, :]
            data.append(J[keep].reshape(-1))
            rr.append(np.broadcast_to(rows_base[keep], (int(keep.sum()), 6, 6)).reshape(-1))
            cc.append(np.broadcast_to(cols, (int(keep.sum()), 6, 6)).reshape(-1))
        J = sp.csr_matrix(
            (np.concatenate(data), (np.concatenate(rr), np.concatenate(cc))), shape=(6 * m, nv)
        )
        Wd = sp.diags(W.reshape(-1))
        H = (J.T @ Wd @ J).tocsr()
        g = J.T @ (W.reshape(-1) * r.reshape(-1))
        improved = False
        for _ in range(10):
            A = H + sp.diags(lam * (H.diagonal() + 1e-9))
            if nv <= c.dense_max_vars:
                dx = -np.linalg.solve(A.toarray(), g)
            else:
                dx = -spla.spsolve(A.tocsc(), g, permc_spec="MMD_AT_PLUS_A")
            d = dx.reshape(-1, 6)
            Rn, tn = R.copy(), t.copy()
            Rn[free] = R[free] @ Rotation.from_rotvec(d[:, :3]).as_matrix()
            tn[free] = t[free] + d[:, 3:]
            cn = cost_of(Rn, tn)
            if cn < cost:
                R, t = Rn, tn
                lam = max(lam / 10.0, 1e-12)
                improved = cost - cn > c.tol * max(cost, 1e-12)
                cost = cn
                break
            lam *= 10.0
        if not improved:
            break
        r, Rij, tij = edge_residuals(R, t, e, Z)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, t
    return PoseGraphResult(T, cost0, cost, it)
