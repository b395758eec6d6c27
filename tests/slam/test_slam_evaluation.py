"""Evaluation tools: TUM I/O, association, Umeyama, ATE/RPE, end-pose score, CLI, evo parity."""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
import pytest

from usm_autonomy.core.geometry import quat_to_rot, rot_to_quat
from usm_autonomy.slam.cli import register
from usm_autonomy.slam.evaluation import (
    EvaluationError,
    align_trajectory,
    associate,
    associate_trajectories,
    ate,
    end_pose_score,
    evaluate,
    format_table,
    quat_to_rot_batch,
    rpe,
    umeyama,
)
from usm_autonomy.slam.trajectory_io import (
    Trajectory,
    TrajectoryFormatError,
    parse_tum,
    read_euroc_groundtruth,
    read_tum,
    write_tum,
)


def _random_rot(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return quat_to_rot(q / np.linalg.norm(q))


def _smooth_traj(n: int = 400, seed: int = 0, dt: float = 0.05) -> Trajectory:
    rng = np.random.default_rng(seed)
    t = 100.0 + dt * np.arange(n)
    f = rng.uniform(0.05, 0.3, size=3)
    p = np.stack(
        [
            3 * np.sin(2 * np.pi * f[0] * (t - 100)),
            2 * np.cos(2 * np.pi * f[1] * t),
            0.5 * np.sin(2 * np.pi * f[2] * t),
        ],
        axis=1,
    )
    yaw = 0.3 * (t - 100)
    roll = 0.2 * np.sin(t)
    q = []
    for y, r in zip(yaw, roll, strict=True):
        Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
        Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
        q.append(rot_to_quat(Rz @ Rx))
    return Trajectory(t, p, np.array(q))


def _perturbed(ref: Trajectory, seed: int, scale: float = 1.0) -> Trajectory:
    """A noisy estimate of ``ref`` expressed in another frame (and optionally another scale)."""
    rng = np.random.default_rng(seed)
    R = _random_rot(rng)
    t = rng.normal(size=3) * 5
    p = scale * (ref.p_m + rng.normal(scale=0.03, size=ref.p_m.shape)) @ R.T + t
    Rb = np.einsum("ij,njk->nik", R, quat_to_rot_batch(ref.q_wb))
    noise = [quat_to_rot(np.r_[1.0, rng.normal(scale=0.01, size=3)]) for _ in range(len(ref))]
    q = np.array([rot_to_quat(a @ b) for a, b in zip(Rb, noise, strict=True)])
    ts = ref.t_s + rng.uniform(-0.004, 0.004, size=len(ref))
    return Trajectory(ts, p, q)


def test_tum_round_trip(tmp_path: Path) -> None:
    tr = _smooth_traj(50)
    write_tum(tmp_path / "a" / "t.txt", tr)
    back = read_tum(tmp_path / "a" / "t.txt")
    np.testing.assert_allclose(back.t_s, tr.t_s, atol=1e-9)
    np.testing.assert_allclose(back.p_m, tr.p_m, atol=1e-15)
    np.testing.assert_allclose(back.q_wb, tr.q_wb, atol=1e-15)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("1 0 0 0 0 0 0\n", "expected 8 fields"),
        ("1 0 0 0 0 0 0 1\n2 0 0 x 0 0 0 1\n", ":2: not a number"),
        ("1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", "not strictly increasing"),
        ("1 0 0 0 0 0 0 0\n", "zero quaternion"),
        ("1 0 0 nan 0 0 0 1\n", "NaN"),
        ("# only a comment\n", "no poses"),
    ],
)
def test_tum_malformed(text: str, needle: str) -> None:
    with pytest.raises(TrajectoryFormatError, match=needle):
        parse_tum(text, source="f.txt")


def test_euroc_groundtruth(tmp_path: Path) -> None:
    p = tmp_path / "data.csv"
    p.write_text(
        "#timestamp, p_x, p_y, p_z, q_w, q_x, q_y, q_z, v...\n"
        "1000000000,1,2,3,1,0,0,0,0,0,0\n2000000000,1,2,4,0,1,0,0,0,0,0\n"
    )
    tr = read_euroc_groundtruth(p)
    np.testing.assert_allclose(tr.t_s, [1.0, 2.0])
    np.testing.assert_allclose(tr.q_wb[1], [0, 1, 0, 0])
    p.write_text("1000000000,1,2,3\n")
    with pytest.raises(TrajectoryFormatError, match="at least 8 columns"):
        read_euroc_groundtruth(p)


def test_associate_nearest_within_tolerance() -> None:
    a = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    b = np.array([0.004, 0.098, 0.25, 0.401, 0.5, 0.6])
    ia, ib = associate(a, b, max_diff_s=0.01)
    assert ia.tolist() == [0, 1, 4] and ib.tolist() == [0, 1, 3]
    ia, ib = associate(a, b - 0.1, max_diff_s=0.01, offset_b_s=0.1)
    assert ia.tolist() == [0, 1, 4]
    with pytest.raises(EvaluationError):
        associate(a, b, max_diff_s=-1)


@pytest.mark.parametrize("with_scale", [False, True])
def test_umeyama_recovers_transform(with_scale: bool) -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(30, 3))
    R, t, s = _random_rot(rng), rng.normal(size=3), (2.5 if with_scale else 1.0)
    y = s * x @ R.T + t
    R_e, t_e, s_e = umeyama(x, y, with_scale)
    np.testing.assert_allclose(R_e, R, atol=1e-10)
    np.testing.assert_allclose(t_e, t, atol=1e-10)
    assert s_e == pytest.approx(s, rel=1e-12)
    with pytest.raises(EvaluationError, match="at least 3"):
        umeyama(x[:2], y[:2])


def test_ate_rpe_zero_for_rigidly_moved_copy() -> None:
    ref = _smooth_traj(200)
    rng = np.random.default_rng(1)
    R, t = _random_rot(rng), rng.normal(size=3)
    p = ref.p_m @ R.T + t
    q = np.array([rot_to_quat(R @ r) for r in quat_to_rot_batch(ref.q_wb)])
    est = Trajectory(ref.t_s, p, q)
    e_al, _ = align_trajectory(est, ref, "se3")
    assert ate(e_al, ref).rmse < 1e-9
    assert rpe(est, ref, 5, "frames").max < 1e-9  # RPE needs no alignment
    assert end_pose_score(est, ref).error_m < 1e-9


def test_end_pose_score_known_offset() -> None:
    ref = _smooth_traj(100)
    p = ref.p_m.copy()
    p[-1] += np.array([0.3, -0.4, 0.0])  # last pose off by 0.5 m
    est = Trajectory(ref.t_s, p, ref.q_wb)
    sc = end_pose_score(est, ref)
    assert sc.error_m == pytest.approx(0.5, abs=1e-12)
    assert sc.drift_percent == pytest.approx(50.0 / ref.path_length_m())
    # a half-scale estimate scores perfectly once its scale is fitted ("GT scaled")
    half = Trajectory(ref.t_s, ref.p_m[0] + 0.5 * (ref.p_m - ref.p_m[0]), ref.q_wb)
    assert end_pose_score(half, ref).error_m > 0.1
    sc2 = end_pose_score(half, ref, scale_frames=30)
    assert sc2.scale == pytest.approx(2.0) and sc2.error_m < 1e-9


def test_rpe_metres_matches_manual() -> None:
    ref = _smooth_traj(300)
    est = _perturbed(ref, 5)
    e, r = associate_trajectories(est, ref)
    stats = rpe(e, r, 1.0, "m", all_pairs=True)
    cum = np.r_[0, np.cumsum(np.linalg.norm(np.diff(r.p_m, axis=0), axis=1))]
    errs = []
    for i in range(len(r)):
        j = int(np.searchsorted(cum, cum[i] + 1.0))
        if j >= len(r):
            break
        Te, Tr = np.eye(4), np.eye(4)
        for T, tr in ((Te, e), (Tr, r)):
            Ri, Rj = quat_to_rot(tr.q_wb[i]), quat_to_rot(tr.q_wb[j])
            Ai, Aj = np.eye(4), np.eye(4)
            Ai[:3, :3], Ai[:3, 3] = Ri, tr.p_m[i]
            Aj[:3, :3], Aj[:3, 3] = Rj, tr.p_m[j]
            T[:] = np.linalg.inv(Ai) @ Aj
        errs.append(np.linalg.norm((np.linalg.inv(Tr) @ Te)[:3, 3]))
    assert stats.n == len(errs)
    assert stats.rmse == pytest.approx(float(np.sqrt(np.mean(np.square(errs)))), abs=1e-12)


def test_evaluate_rejects_disjoint() -> None:
    ref = _smooth_traj(50)
    late = Trajectory(ref.t_s + 1000.0, ref.p_m, ref.q_wb)
    with pytest.raises(EvaluationError, match="no matching timestamps"):
        evaluate(late, ref)


def test_format_table_marks_failures() -> None:
    txt = format_table(["lin 1", "lin 3"], ["VI"], {("lin 1", "VI"): 0.931, ("lin 3", "VI"): None})
    assert "0.93" in txt and txt.splitlines()[-1].endswith("X")


@pytest.mark.parametrize(("mode", "scale"), [("se3", 1.0), ("sim3", 1.7), ("none", 1.0)])
def test_ape_agrees_with_evo(tmp_path: Path, mode: str, scale: float) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        evo_fi = pytest.importorskip("evo.tools.file_interface")
        from evo.core import metrics, sync
    ref = _smooth_traj(500, seed=2)
    est = _perturbed(ref, 7, scale=scale)
    write_tum(tmp_path / "est.txt", est)
    write_tum(tmp_path / "gt.txt", ref)

    t_ref = evo_fi.read_tum_trajectory_file(str(tmp_path / "gt.txt"))
    t_est = evo_fi.read_tum_trajectory_file(str(tmp_path / "est.txt"))
    t_ref, t_est = sync.associate_trajectories(t_ref, t_est, max_diff=0.01)
    if mode != "none":
        t_est.align(t_ref, correct_scale=(mode == "sim3"))
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((t_ref, t_est))
    evo_stats = ape.get_all_statistics()

    ours = evaluate(read_tum(tmp_path / "est.txt"), read_tum(tmp_path / "gt.txt"), align=mode)
    assert ours.n_matched == t_est.num_poses
    for key, val in (
        ("rmse", ours.ate.rmse),
        ("mean", ours.ate.mean),
        ("median", ours.ate.median),
        ("max", ours.ate.max),
        ("std", ours.ate.std),
    ):
        assert val == pytest.approx(evo_stats[key], abs=1e-6), key

    rpe_evo = metrics.RPE(
        metrics.PoseRelation.translation_part,
        delta=10,
        delta_unit=metrics.Unit.frames,
        all_pairs=True,
    )
    rpe_evo.process_data((t_ref, t_est))
    e, r = associate_trajectories(read_tum(tmp_path / "est.txt"), read_tum(tmp_path / "gt.txt"))
    e_al, _ = align_trajectory(e, r, mode)  # type: ignore[arg-type]
    ours_rpe = rpe(e_al, r, 10, "frames", all_pairs=True)
    assert ours_rpe.rmse == pytest.approx(
        rpe_evo.get_statistic(metrics.StatisticsType.rmse), abs=1e-6
    )


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers(dest="cmd"))
    return ap


def test_cli_eval_single(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ref = _smooth_traj(300)
    write_tum(tmp_path / "gt.txt", ref)
    write_tum(tmp_path / "est.txt", _perturbed(ref, 4))
    args = _parser().parse_args(
        ["slam", "eval", str(tmp_path / "est.txt"), str(tmp_path / "gt.txt"), "--align", "se3"]
    )
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "ATE [m]" in out and "RPE [m]" in out and "end-pose error" in out
    ate_rmse = float(out.split("ATE [m]")[1].split()[0])
    assert 0.02 < ate_rmse < 0.08  # 3 cm per-axis noise -> ~5 cm


def test_cli_eval_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gt_dir, est_dir = tmp_path / "gt", tmp_path / "est"
    for k, name in enumerate(["lin1", "rot1"]):
        ref = _smooth_traj(200, seed=k)
        write_tum(gt_dir / f"{name}.txt", ref)
        write_tum(est_dir / "VI" / f"{name}.txt", _perturbed(ref, k + 10))
    write_tum(est_dir / "Visual" / "lin1.txt", _perturbed(_smooth_traj(200, seed=0), 20))
    args = _parser().parse_args(["slam", "eval", str(est_dir), str(gt_dir)])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "End-pose error [m]" in out and "ATE RMSE" in out
    rot_line = [ln for ln in out.splitlines() if ln.startswith("rot1")][0]
    assert rot_line.split()[1] != "X" and rot_line.split()[2] == "X"  # columns VI, Visual


def test_cli_eval_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    write_tum(tmp_path / "gt.txt", _smooth_traj(20))
    args = _parser().parse_args(
        ["slam", "eval", str(tmp_path / "bad.txt"), str(tmp_path / "gt.txt")]
    )
    assert args.func(args) == 2
    assert "expected 8 fields" in capsys.readouterr().err
    args = _parser().parse_args(
        ["slam", "eval", str(tmp_path / "nope.txt"), str(tmp_path / "gt.txt")]
    )
    assert args.func(args) == 2
