"""Local mapping: windowed bundle adjustment, covisibility graph, culling, worker thread."""

from __future__ import annotations

import numpy as np
import pytest

from usm_autonomy.slam.local_mapping import (
    KeyframeObs,
    LocalMap,
    LocalMapper,
    LocalMappingConfig,
    local_bundle_adjustment,
)
from usm_autonomy.slam.so3 import exp_so3

FX, FY, CX, CY, B = 400.0, 400.0, 322.0, 241.0, 0.12


def _world(seed: int = 0, n_kf: int = 6, n_pts: int = 150, stereo: bool = True):
    rng = np.random.default_rng(seed)
    P = np.column_stack(
        [rng.uniform(-2, 2, n_pts), rng.uniform(-1.5, 1.5, n_pts), rng.uniform(3, 7, n_pts)]
    )
    poses = [(exp_so3([0.0, 0.02 * k, 0.01 * k]), np.array([0.15 * k, 0.02 * k, 0.05 * k]))
             for k in range(n_kf)]  # fmt: skip
    kfs = []
    for k, (R_wc, p_wc) in enumerate(poses):
        pc = (P - p_wc) @ R_wc
        u = FX * pc[:, 0] / pc[:, 2] + CX
        v = FY * pc[:, 1] / pc[:, 2] + CY
        ur = u - FX * B / pc[:, 2] if stereo else np.full(n_pts, np.nan)
        uv = np.column_stack([u, v]) + rng.normal(0, 0.3, (n_pts, 2))
        kfs.append(KeyframeObs(k, k, R_wc, p_wc, np.arange(n_pts), uv, ur))
    return P, poses, kfs


@pytest.mark.parametrize("stereo", [True, False])
def test_bundle_adjustment_recovers_perturbed_window(stereo: bool) -> None:
    P, poses, kfs = _world(stereo=stereo)
    lm = LocalMap(LocalMappingConfig(window=6))
    rng = np.random.default_rng(3)
    n_fixed = 1 if stereo else 2
    for k, kf in enumerate(kfs):
        if k >= n_fixed:  # perturb the free poses
            kf.R_wc = exp_so3(rng.normal(0, 0.01, 3)) @ kf.R_wc
            kf.p_wc = kf.p_wc + rng.normal(0, 0.03, 3)
        lm.add_keyframe(kf)
    pts = {i: P[i] + rng.normal(0, 0.05, 3) for i in range(P.shape[0])}
    job = lm.job(pts, n_fixed)
    assert job is not None and len(job.kfs) == 6
    res = local_bundle_adjustment(job, FX, FY, CX, CY, B, LocalMappingConfig(max_nfev=10))
    assert res.cost1 < 0.05 * res.cost0
    for k, (R_true, p_true) in enumerate(poses):
        assert np.linalg.norm(res.p_wc[k] - p_true) < 0.01
        assert np.linalg.norm(res.R_wc[k] - R_true) < 0.005
    err = np.median([np.linalg.norm(res.points[i] - P[i]) for i in range(P.shape[0])])
    assert err < 0.02


def test_covisibility_spanning_tree_and_culling() -> None:
    _, _, kfs = _world(n_kf=8)
    cfg = LocalMappingConfig(window=8)
    lm = LocalMap(cfg)
    kfs[7].pids = kfs[7].pids[:40]  # fewer shared points
    kfs[7].uv, kfs[7].ur = kfs[7].uv[:40], kfs[7].ur[:40]
    for kf in kfs:
        lm.add_keyframe(kf)
    assert lm.parent[0] is None and lm.parent[1] == 0
    assert lm.covisibility[7][0] == 40 and lm.covisibility[3][1] == 150
    # found in < 25 % of the frames it was predicted in -> culled
    lm.count_frame(np.array([5, 6]), np.array([6]))
    for _ in range(4):
        lm.count_frame(np.array([5, 6]), np.array([6]))
    assert 5 in lm.points_to_cull({5, 6}) and 6 not in lm.points_to_cull({5, 6})
    # seen by < 3 keyframes, 3 keyframes after its creation -> culled
    lm.point_kfs[7] = {6}
    lm.point_born[7] = 2
    assert 7 in lm.points_to_cull({7})
    # every point of the middle keyframes is seen by >= 3 others: redundant, culled
    culled = lm.cull_keyframes()
    assert culled and all(k not in lm.order for k in culled)
    assert 0 in lm.order and 6 in lm.order and 7 in lm.order
    assert all(k not in lm.covisibility for k in culled)


def test_local_mapper_thread_returns_result_once() -> None:
    P, _, kfs = _world()
    lm = LocalMap()
    for kf in kfs:
        lm.add_keyframe(kf)
    job = lm.job({i: P[i] for i in range(P.shape[0])}, 1)
    assert job is not None
    mapper = LocalMapper(FX, FY, CX, CY, B, LocalMappingConfig(threaded=True))
    assert mapper.submit(job)
    mapper.join(30.0)
    res = mapper.poll()
    assert res is not None and res.n_obs == 6 * 150 and mapper.poll() is None
    assert len(mapper.seconds) == 1
