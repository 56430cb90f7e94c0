"""ATE/RPE agree with evo's own code on the same TUM files; TUM files round-trip."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from evo.core import metrics, sync
from evo.tools import file_interface

from msotool.config import MetricsSettings
from msotool.errors import InputError
from msotool.io.tum import load_tum, save_tum
from msotool.metrics import robot_metrics
from msotool.metrics.trajectory import ate_m, rpe_m
from msotool.model import Frame, Grid, RobotResult, Trajectory


def _pair(seed: int) -> tuple[Trajectory, Trajectory]:
    """A reference path and a drifting, noisy, rotated estimate with its own (jittered) stamps."""
    rng = np.random.default_rng(seed)
    t = 100.0 + np.arange(0.0, 60.0, 0.05)
    x = 3.0 * np.sin(0.1 * t) + 0.2 * t
    y = 2.0 * np.cos(0.07 * t)
    yaw = np.unwrap(np.arctan2(np.gradient(y), np.gradient(x)))
    ref = Trajectory(t, x, y, (yaw + np.pi) % (2 * np.pi) - np.pi)
    # estimate: every other stamp, jittered by < 10 ms, some beyond the association window
    te = t[::2] + rng.uniform(-0.008, 0.008, len(t[::2]))
    te[::17] += 0.03
    th = 0.7
    c, s = math.cos(th), math.sin(th)
    drift = 0.002 * np.arange(len(te))
    xe = np.interp(te, t, x) + rng.normal(0, 0.02, len(te)) + drift
    ye = np.interp(te, t, y) + rng.normal(0, 0.02, len(te))
    est_yaw = np.interp(te, t, yaw) + th + rng.normal(0, 0.01, len(te))
    est = Trajectory(
        te, c * xe - s * ye + 5.0, s * xe + c * ye - 2.0, (est_yaw + np.pi) % (2 * np.pi) - np.pi
    )
    return ref, est


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ate_and_rpe_match_evo(tmp_path: Path, seed: int) -> None:
    ref, est = _pair(seed)
    rp, ep = tmp_path / "ref.tum", tmp_path / "est.tum"
    save_tum(rp, ref)
    save_tum(ep, est)
    ours_ate = ate_m(load_tum(ep), load_tum(rp))
    ours_rpe = rpe_m(load_tum(ep), load_tum(rp), delta_m=1.0)

    e_ref = file_interface.read_tum_trajectory_file(str(rp))
    e_est = file_interface.read_tum_trajectory_file(str(ep))
    e_ref, e_est = sync.associate_trajectories(e_ref, e_est, max_diff=0.01)
    e_est_aligned = e_est.__class__(
        timestamps=e_est.timestamps.copy(), poses_se3=[p.copy() for p in e_est.poses_se3]
    )
    e_est_aligned.align(e_ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((e_ref, e_est_aligned))
    rpe = metrics.RPE(
        metrics.PoseRelation.translation_part, delta=1.0, delta_unit=metrics.Unit.meters, all_pairs=False
    )
    rpe.process_data((e_ref, e_est))
    assert ours_ate == pytest.approx(ape.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)
    assert ours_rpe == pytest.approx(rpe.get_statistic(metrics.StatisticsType.rmse), abs=1e-6)
    assert ours_ate > 0.01  # the drift is really there


def test_ate_is_zero_for_a_rigidly_moved_copy() -> None:
    ref, _ = _pair(3)
    c, s = math.cos(1.0), math.sin(1.0)
    moved = Trajectory(ref.stamps, c * ref.x - s * ref.y + 4.0, s * ref.x + c * ref.y - 1.0, ref.yaw + 1.0)
    assert ate_m(moved, ref) < 1e-9
    assert rpe_m(moved, ref) < 1e-9


def test_ate_needs_matching_stamps() -> None:
    ref, est = _pair(4)
    far = Trajectory(est.stamps + 1000.0, est.x, est.y, est.yaw)
    with pytest.raises(ValueError):
        ate_m(far, ref)


def test_ate_of_an_estimate_stamped_apart_is_computed_where_they_overlap() -> None:
    """A laser track shifted by a found clock offset (0.18 s) no longer meets a 1 Hz ground truth's
    stamps: it is interpolated at them rather than left uncomputed."""
    t = np.arange(0.0, 60.0, 0.2)
    ref = Trajectory(t[::5], np.cos(0.1 * t[::5]), np.sin(0.1 * t[::5]), 0.1 * t[::5])
    est = Trajectory(t + 0.18, np.cos(0.1 * (t + 0.18)), np.sin(0.1 * (t + 0.18)), 0.1 * (t + 0.18))
    assert ate_m(est, ref) < 2e-4
    sparse = Trajectory(t[::25], ref.x[::5], ref.y[::5], ref.yaw[::5])  # a decimated estimate: evo's pairs
    assert ate_m(sparse, ref) < 1e-12


def test_robot_metrics_scores_each_trajectory_against_ground_truth() -> None:
    ref, est = _pair(6)
    far = Trajectory(est.stamps + 1000.0, est.x, est.y, est.yaw)
    grid = Grid(np.zeros((2, 2), np.int8), 0.05, (0.0, 0.0, 0.0))
    robot = RobotResult("r", ekf=est, grid=grid, frame=Frame.unplaced(), odom=far, ground_truth=ref)
    errors = robot_metrics(robot, MetricsSettings(rpe_delta_m=2.0))
    # the laser trajectory is absent: left out; the odometry shares no stamp with ground truth: None
    assert errors == {
        "ate_m": {"odom": None, "ekf": ate_m(est, ref)},
        "rpe_m": {"odom": None, "ekf": rpe_m(est, ref, 2.0)},
    }
    assert errors["rpe_m"]["ekf"] != rpe_m(est, ref, 1.0)  # the settings' RPE distance is the one used
    no_gt = RobotResult("r", ekf=est, grid=grid, frame=Frame.unplaced())
    assert robot_metrics(no_gt) == {}


def test_tum_round_trip_and_errors(tmp_path: Path) -> None:
    ref, _ = _pair(5)
    p = tmp_path / "a.tum"
    save_tum(p, ref)
    back = load_tum(p)
    assert np.allclose(back.stamps, ref.stamps, atol=1e-9)
    assert np.allclose(back.x, ref.x, atol=1e-9) and np.allclose(back.y, ref.y, atol=1e-9)
    assert np.allclose(np.angle(np.exp(1j * (back.yaw - ref.yaw))), 0.0, atol=1e-8)
    bad = tmp_path / "bad.tum"
    bad.write_text("1 2 3\n")
    with pytest.raises(InputError, match="line 1"):
        load_tum(bad)
    with pytest.raises(InputError):
        load_tum(tmp_path / "missing.tum")


def test_tum_text_is_each_value_formatted_alone() -> None:
    """tum_text's rows are f"{v:.9f}" of each value, z, qx and qy +0 (NaN, inf and -0 yaws included)."""
    from msotool.io.tum import tum_text

    rng = np.random.default_rng(5)
    yaw = rng.uniform(-10, 10, 50)
    yaw[:4] = [np.nan, np.inf, -0.0, 0.0]
    traj = Trajectory(
        np.cumsum(rng.uniform(0, 1, 50)) + 1.7e9, rng.normal(size=50) * 1e3, -rng.normal(size=50), yaw
    )
    with np.errstate(invalid="ignore"):  # sin and cos of inf: NaN, as the file says
        qz, qw = np.sin(0.5 * yaw).tolist(), np.cos(0.5 * yaw).tolist()
        text = tum_text(traj)
    cols = (traj.stamps.tolist(), traj.x.tolist(), traj.y.tolist(), qz, qw)
    rows = [(t, x, y, 0.0, 0.0, 0.0, z, w) for t, x, y, z, w in zip(*cols, strict=True)]
    want = "# timestamp tx ty tz qx qy qz qw\n" + "".join(
        " ".join(f"{v:.9f}" for v in r) + "\n" for r in rows
    )
    assert text == want
