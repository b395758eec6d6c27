"""SE(3) pose-graph optimisation."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.slam.loop.keyframe import se3, se3_inv
from usm_autonomy.slam.loop.pose_graph import edge_residuals, optimise_pose_graph
from usm_autonomy.slam.so3 import exp_so3


def _circle(n: int) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        a = 2 * np.pi * i / n
        T[i] = se3(exp_so3(np.array([0.0, 0.0, a])), np.array([3 * np.cos(a), 3 * np.sin(a), 0]))
    return T


def test_exact_measurements_have_zero_residual() -> None:
    T = _circle(10)
    ij = np.array([(i, i + 1) for i in range(9)])
    Z = np.array([se3_inv(T[i]) @ T[j] for i, j in ij])
    r, _, _ = edge_residuals(T[:, :3, :3], T[:, :3, 3], ij, Z)
    assert np.abs(r).max() < 1e-12
    res = optimise_pose_graph(T, ij, Z)
    assert res.cost < 1e-20 and np.allclose(res.T, T)


def test_loop_edge_removes_drift_and_keeps_gauge() -> None:
    rng = np.random.default_rng(1)
    n = 80
    Tg = _circle(n)
    ij, Z = [], []
    for i in range(n - 1):
        noise = se3(exp_so3(rng.normal(0, 0.003, 3)), rng.normal(0, 0.01, 3))
        Z.append(se3_inv(Tg[i]) @ Tg[i + 1] @ noise)
        ij.append((i, i + 1))
    T0 = [Tg[0]]
    for z in Z:
        T0.append(T0[-1] @ z)
    T0 = np.array(T0)
    ij.append((0, n - 1))
    Z.append(se3_inv(Tg[0]) @ Tg[n - 1])
    res = optimise_pose_graph(T0, np.array(ij), np.array(Z), fixed=0)
    assert res.cost < 0.01 * res.cost0
    end_before = np.linalg.norm(T0[-1, :3, 3] - Tg[-1, :3, 3])
    end_after = np.linalg.norm(res.T[-1, :3, 3] - Tg[-1, :3, 3])
    assert end_after < 0.1 * end_before
    assert np.allclose(res.T[0], T0[0])
    for R in res.T[:, :3, :3]:
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)


def test_bad_edges_raise() -> None:
    T = _circle(4)
    with pytest.raises(ValueError, match="measurements"):
        optimise_pose_graph(T, [(0, 1)], np.tile(np.eye(4), (2, 1, 1)))
    with pytest.raises(ValueError, match="out of range"):
        optimise_pose_graph(T, [(0, 9)], np.eye(4)[None])
