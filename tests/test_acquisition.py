"""Acquisition stage on synthetic robots: mapping (REP 117, growth), scan matching (mounting offset,
degeneracy), EKF (stamp rule, covariances) and acquire() end to end against ground truth."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from acquisition_helpers import MOUNT, drive, raycast, synthetic_robot, wheel_odometry

from msotool.acquisition import Acquired, acquire, monotonic_indices
from msotool.acquisition.ekf import LaserMatches, Wheels, run_ekf, sane_variances
from msotool.acquisition.mapping import LogOddsMap, crop_grid
from msotool.acquisition.scanmatch import (
    between,
    compose,
    free_space,
    icp,
    laser_odometry,
    make_keyframe,
    scan_points,
    sensor_offset,
    transform_points,
    without_moving,
)
from msotool.acquisition.wheels import (
    NOISE_FLOOR,
    calibrate_odometry,
    keyframe_noise,
    long_yaw_rate,
    scan_time_offset_s,
)
from msotool.acquisition.window import OCCUPANCY_GRID_OVERHEAD_BYTES
from msotool.config import AcquisitionSettings, EkfSettings, MappingSettings, ScanMatchSettings
from msotool.errors import InputError
from msotool.metrics.trajectory import ate_m
from msotool.model import Grid, RecordedMap, RobotLog, RobotTopics, Scans, Trajectory, Transform2D


def _cell(m: LogOddsMap, x: float, y: float) -> float:
    res = m.resolution_m
    ox, oy = m.origin_xy
    return float(m.logodds[math.floor((y - oy) / res), math.floor((x - ox) / res)])


# -- mapping ------------------------------------------------------------------------------------------
def test_rep117_beams() -> None:
    """A hit marks its cell occupied and the way to it free; +inf clears to range_max without a hit;
    NaN, -inf and out-of-range beams change nothing."""
    st = MappingSettings()
    m = LogOddsMap(0.05, st)
    angles = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2, math.pi / 4, -math.pi / 4])
    ranges = np.array([2.0, np.inf, np.nan, -np.inf, 0.05, 9.0])  # min 0.1, max 4
    m.integrate((0.0, 0.0, 0.0), ranges, angles, 0.1, 4.0)
    assert _cell(m, 2.01, 0.01) == pytest.approx(st.logodds_hit)
    assert _cell(m, 1.0, 0.01) == pytest.approx(st.logodds_miss)
    assert _cell(m, 2.3, 0.01) == 0.0  # beyond the return: unknown
    assert _cell(m, 0.01, 3.8) == pytest.approx(st.logodds_miss)  # +inf: free up to range_max
    assert _cell(m, 0.01, 4.3) == 0.0
    assert np.all(m.logodds <= st.logodds_hit)
    assert _cell(m, -1.5, 0.01) == 0.0  # NaN
    assert _cell(m, 0.01, -1.5) == 0.0  # -inf
    assert _cell(m, 3.0 * math.cos(-math.pi / 4), 3.0 * math.sin(-math.pi / 4)) == 0.0  # > range_max
    g = m.grid()
    assert g.cells.dtype == np.int8
    r, c = g.world_to_cell(np.array([2.01]), np.array([0.01]))
    assert g.cells[r[0], c[0]] == 100
    assert (g.cells == -1).sum() > (g.cells >= 0).sum()


def test_log_odds_clamped_and_repeated_scans_converge() -> None:
    st = MappingSettings()
    m = LogOddsMap(0.05, st)
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    for _ in range(20):
        m.integrate((0.0, 0.0, 0.0), np.full(360, 1.5), angles, 0.1, 4.0)
    assert float(m.logodds.max()) == pytest.approx(st.logodds_max)
    assert float(m.logodds.min()) == pytest.approx(st.logodds_min)
    g = m.grid()
    # a ring of occupied cells just beyond 1.5 m (the cells mostly inside it) and free inside it
    r, c = g.world_to_cell(np.array([0.0, 1.52, 0.0, 1.3]), np.array([0.0, 0.0, -1.52, 0.0]))
    assert g.cells[r[0], c[0]] == 0 and g.cells[r[3], c[3]] == 0
    assert g.cells[r[1], c[1]] == 100 and g.cells[r[2], c[2]] == 100


@pytest.mark.parametrize("surface_m", [2.0, 2.01, 2.024, 2.026, 2.04])
def test_a_wall_is_marked_in_the_cells_mostly_behind_its_surface(surface_m: float) -> None:
    """A wall at a sub-cell offset, seen with 1 cm range noise: the first occupied cell is the one mostly
    behind the surface (to within the noise), never one mostly in front of it, and free cells are all in
    front of it. So a wall on a cell boundary is not thickened by a cell into free space (cells behind
    the surface may be: that is inside the wall)."""
    st = MappingSettings()
    m = LogOddsMap(0.05, st)
    angles = np.linspace(-0.2, 0.2, 41)
    rng = np.random.default_rng(0)
    for _ in range(50):
        ranges = surface_m / np.cos(angles) + rng.normal(0.0, 0.01, len(angles))
        m.integrate((0.0, 0.0, 0.0), ranges, angles, 0.1, 8.0)
    g = m.grid()
    cols = np.arange(int(1.5 / 0.05), int(2.3 / 0.05))
    centres = (cols + 0.5) * 0.05
    r, c = g.world_to_cell(centres, np.zeros_like(centres))
    occupied = centres[g.cells[r, c] == 100]
    assert surface_m - 0.01 < occupied.min() < surface_m + 0.05  # mostly behind the surface
    free = centres[g.cells[r, c] == 0]
    assert surface_m - 0.075 < free.max() < surface_m


def test_grid_grows_and_keeps_what_it_knew() -> None:
    m = LogOddsMap(0.05, MappingSettings())
    angles = np.linspace(-math.pi, math.pi, 360, endpoint=False)
    m.integrate((0.0, 0.0, 0.0), np.full(360, 1.0), angles, 0.1, 4.0)
    before = _cell(m, 1.01, 0.01)
    origin0 = m.origin_xy
    for x in (10.0, -12.0):
        m.integrate((x, -7.0, 0.3), np.full(360, 1.0), angles, 0.1, 4.0)
    assert m.origin_xy[0] < origin0[0] and m.origin_xy[1] < origin0[1]
    assert _cell(m, 1.01, 0.01) == before
    assert _cell(m, 10.0, -7.0) < 0 and _cell(m, -12.0, -7.0) < 0
    g = m.grid()
    assert g.origin[:2] == pytest.approx(m.origin_xy)


# -- scan matching ------------------------------------------------------------------------------------
def test_sensor_offset_chains_static_transforms() -> None:
    tfs = (Transform2D("base_footprint", "base_link", 0.0, 0.0, 0.0), MOUNT)
    off = sensor_offset(tfs, "laser", "base_footprint")
    assert off == pytest.approx((MOUNT.x, MOUNT.y, MOUNT.yaw))
    tfs2 = (
        Transform2D("/tb3_0/base_link", "tb3_0/mid", 0.1, 0.0, math.pi / 2),
        Transform2D("tb3_0/mid", "tb3_0/base_scan", 0.2, 0.0, 0.0),
    )
    off2 = sensor_offset(tfs2, "tb3_0/base_scan")
    assert off2 == pytest.approx((0.1, 0.2, math.pi / 2))
    assert sensor_offset(tfs, "camera") is None


def _room_scan(pose: np.ndarray, beams: int = 360, segments: np.ndarray | None = None) -> np.ndarray:
    angles = -np.pi + (2 * np.pi / beams) * np.arange(beams)
    sensor = compose(pose, np.array([MOUNT.x, MOUNT.y, MOUNT.yaw]))
    return raycast(sensor, angles) if segments is None else raycast(sensor, angles, segments)


def test_icp_recovers_a_known_motion_with_the_mount_offset() -> None:
    angles = -np.pi + (2 * np.pi / 360) * np.arange(360)
    off = (MOUNT.x, MOUNT.y, MOUNT.yaw)
    a = np.array([3.0, 2.5, 0.4])
    true_rel = np.array([0.12, -0.03, 0.08])
    b = compose(a, true_rel)
    kf = make_keyframe(_room_scan(a), angles, 0.1, 8.0, off)
    pts = scan_points(_room_scan(b), angles, 0.1, 8.0, off)
    m = icp(kf, pts, np.zeros(3), ScanMatchSettings())
    assert m.ok and not m.degenerate
    assert m.pose == pytest.approx(true_rel, abs=2e-3)
    assert np.sqrt(np.diag(m.cov)).max() < 0.05


def test_icp_in_a_corridor_is_degenerate_along_its_axis() -> None:
    corridor = np.array([[-50, -1, 50, -1], [-50, 1, 50, 1]], dtype=np.float64)
    angles = -np.pi + (2 * np.pi / 360) * np.arange(360)
    off = (MOUNT.x, MOUNT.y, MOUNT.yaw)
    a = np.array([0.0, 0.0, 0.0])
    b = np.array([0.3, 0.05, 0.02])
    kf = make_keyframe(_room_scan(a, segments=corridor), angles, 0.1, 8.0, off)
    pts = scan_points(_room_scan(b, segments=corridor), angles, 0.1, 8.0, off)
    guess = np.array([0.25, 0.0, 0.0])  # e.g. the wheels' motion
    m = icp(kf, pts, guess, ScanMatchSettings())
    assert m.degenerate
    assert m.pose[0] == pytest.approx(guess[0], abs=0.02)  # along the axis: the guess, not a drift
    assert m.pose[1] == pytest.approx(0.05, abs=0.01)  # across it: measured
    assert m.cov[0, 0] > 1.0 and m.cov[1, 1] < 0.01


def _box(cx: float, cy: float, half_m: float) -> np.ndarray:
    """A square obstacle (a person, another robot) as four wall segments."""
    x0, y0, x1, y1 = cx - half_m, cy - half_m, cx + half_m, cy + half_m
    return np.array([[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]])


def _inside(pts: np.ndarray, cx: float, cy: float, half_m: float) -> np.ndarray:
    return (np.abs(pts[:, 0] - cx) <= half_m + 0.01) & (np.abs(pts[:, 1] - cy) <= half_m + 0.01)


CORRIDOR = np.array([[-50, -1, 50, -1], [-50, 1, 1.0, 1], [1.8, 1, 50, 1], [1, 1, 1, 2], [1.8, 1, 1.8, 2]])


@pytest.mark.parametrize("step_m", [0.3, -0.3])
def test_returns_of_a_person_who_moved_are_left_out_of_the_match(step_m: float) -> None:
    """A person who walked on (away from the keyframe's view: their old returns are now free space) or
    back (toward the robot: their new returns are in the keyframe's free space) between two scans is left
    out on both sides; every wall return is kept."""
    angles = -np.pi + (2 * np.pi / 360) * np.arange(360)
    off = (0.0, 0.0, 0.0)
    a, b = np.zeros(3), np.array([0.06, 0.0, 0.0])
    p0, p1 = 0.6, 0.6 + step_m
    ra = raycast(a, angles, np.vstack([CORRIDOR, _box(p0, 0.5, 0.25)]))
    rb = raycast(b, angles, np.vstack([CORRIDOR, _box(p1, 0.5, 0.25)]))
    kf = make_keyframe(ra, angles, 0.1, 8.0, off)
    pts = scan_points(rb, angles, 0.1, 8.0, off)
    kf2, pts2 = without_moving(
        kf, free_space(ra, angles, 0.1, 8.0, off), pts, free_space(rb, angles, 0.1, 8.0, off), [b], 0.15
    )
    gone = np.isfinite(kf.usable_xy[0]) & ~np.isfinite(kf2.usable_xy[0])
    assert gone.sum() + len(pts) - len(pts2) >= 10
    # what went is on the person only, where they were (keyframe) or are (scan)
    assert _inside(kf.points[gone], p0, 0.5, 0.25).all()
    kept = {tuple(p) for p in pts2.round(9)}
    went = np.array([p for p in pts if tuple(p.round(9)) not in kept]).reshape(-1, 2)
    assert _inside(transform_points(b, went), p1, 0.5, 0.25).all()
    if step_m < 0:  # walking toward the robot, into the keyframe's free space
        assert len(went) >= 10
    else:  # walking on, out of the scan's sight of their old place
        assert gone.sum() >= 10
    assert kf2.count == kf.count - int(gone.sum())


def test_a_slipped_seed_does_not_make_the_walls_look_moved() -> None:
    """Seen from a seed 6 degrees off (a wheel slip), static walls seem to move: judged from the other
    seed (steady motion) nothing is left out, and from the slipped one alone everything is kept."""
    angles = -np.pi + (2 * np.pi / 360) * np.arange(360)
    off = (0.0, 0.0, 0.0)
    a, b = np.array([3.0, 2.5, 0.4]), compose(np.array([3.0, 2.5, 0.4]), np.array([0.06, 0.0, 0.0]))
    ra, rb = raycast(a, angles), raycast(b, angles)
    kf = make_keyframe(ra, angles, 0.1, 8.0, off)
    pts = scan_points(rb, angles, 0.1, 8.0, off)
    fa, fb = free_space(ra, angles, 0.1, 8.0, off), free_space(rb, angles, 0.1, 8.0, off)
    slipped, steady = np.array([0.06, 0.0, 0.1]), np.array([0.06, 0.0, 0.0])
    assert fa.violated_by(transform_points(slipped, pts), 0.15).sum() > 5  # the slip fools one seed
    kf2, pts2 = without_moving(kf, fa, pts, fb, [slipped, steady], 0.15)
    assert len(pts2) == len(pts) and kf2.count == kf.count


def test_building7_person_walking_beside_a_robot_does_not_drag_its_laser_odometry() -> None:
    """In building7 a person walks beside the drift-free tb3_1 along a corridor (scans 980-983): matched
    with their returns, the keyframe match was 0.43 m off with a 1 cm standard deviation."""
    from msotool.acquisition import monotonic_indices
    from msotool.acquisition.scanmatch import between, laser_odometry
    from msotool.io.recordings import open_session

    path = Path(__file__).resolve().parents[1] / "sample_logs" / "building7" / "tb3_1.mcap"
    log = open_session([str(path)]).robots["tb3_1"]
    assert log.scans is not None and log.odom is not None and log.ground_truth is not None
    scans = replace(log.scans, stamps=log.scans.stamps[980:990], ranges=log.scans.ranges[980:990])
    si = monotonic_indices(scans.stamps, "scan", Counter())
    gt, od = log.ground_truth.trajectory(), log.odom

    def at(t: np.ndarray, s: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(t, s, x), np.interp(t, s, y), np.interp(t, s, np.unwrap(yaw))])

    truth = at(scans.stamps, gt.stamps, gt.x, gt.y, gt.yaw)
    wheels = at(scans.stamps, od.stamps, od.x, od.y, od.yaw)
    for margin, worst in ((0.15, 0.1), (None, 0.3)):
        st = replace(ScanMatchSettings(), moving_margin_m=margin)
        lo = laser_odometry(scans, si, (0.0, 0.0, 0.0), st, wheels, Counter())
        err = between(between(truth[lo.keyframe], truth), lo.relative)
        e = np.hypot(err[:, 0], err[:, 1])[lo.ok & ~lo.degenerate]
        if margin is None:
            assert e.max() > worst  # the person, matched: the failure this guards against
        else:
            assert e.max() < worst


# -- EKF ----------------------------------------------------------------------------------------------
def test_stamps_older_than_the_previous_are_dropped_and_counted() -> None:
    w: Counter[str] = Counter()
    idx = monotonic_indices(np.array([1.0, 2.0, 1.5, 3.0, 3.0, 2.9, 4.0]), "odom", w)
    assert idx.tolist() == [0, 1, 3, 6]
    assert w["odom: stamp older than the previous one, dropped"] == 2
    assert w["odom: repeated stamp, dropped"] == 1


def test_odometry_with_non_finite_poses_is_dropped_counted_and_survived() -> None:
    """A driver's glitch (NaN or inf in a pose) used to reach the grid's growth and stop the run."""
    log = synthetic_robot(seed=0, duration_s=30.0)
    assert log.odom is not None and log.ground_truth is not None
    x, yaw = log.odom.x.copy(), log.odom.yaw.copy()
    x[100:103] = np.nan
    yaw[200] = np.inf
    bad = replace(log, odom=replace(log.odom, x=x, yaw=yaw))
    clean, glitched = _acquire(log), _acquire(bad)
    assert glitched.warnings["odom: non-finite pose, dropped"] == 4
    assert glitched.odom is not None and np.isfinite(glitched.odom.x).all()
    assert np.isfinite(glitched.ekf.x).all() and np.isfinite(glitched.ekf.yaw).all()
    gt = log.ground_truth.trajectory()
    assert ate_m(glitched.ekf, gt) < ate_m(clean.ekf, gt) + 0.005


def test_insane_covariances_fall_back_to_settings() -> None:
    cov = np.zeros((4, 2, 2))
    cov[1] = np.diag([0.01, 0.02])
    cov[2] = np.diag([1e9, 0.02])
    cov[3] = np.diag([np.nan, 0.1])
    v = sane_variances(cov, np.array([0.5, 0.6]))
    assert v.tolist() == [[0.5, 0.6], [0.01, 0.02], [0.5, 0.6], [0.5, 0.6]]


def _straight(t: np.ndarray, v: float = 0.2) -> np.ndarray:
    return np.column_stack([v * t, np.zeros_like(t), np.zeros_like(t)])


def _wheels(t: np.ndarray, poses: np.ndarray, std_per_sqrt_s: float = 1e-3) -> Wheels:
    return Wheels(t, poses, np.full((len(t) - 1, 3), std_per_sqrt_s**2) * np.diff(t)[:, None])


def _keyframe_matches(ms: np.ndarray, truth: np.ndarray, every: int = 5) -> LaserMatches:
    """Exact matches of each scan against the last of every ``every``-th scan before it."""
    kf = np.maximum((np.arange(len(ms)) - 1) // every * every, 0)
    rel = between(truth[kf], truth)
    cov = np.tile(np.diag([1e-6, 1e-6, 1e-6]), (len(ms), 1, 1))
    return LaserMatches(ms, kf, rel, cov, np.ones(len(ms), dtype=bool))


def test_ekf_odometry_alone_follows_it_and_drops_a_match_that_moved_too_far() -> None:
    t = np.arange(0.0, 10.0, 0.05)
    poses = _straight(t)
    w: Counter[str] = Counter()
    res = run_ekf(EkfSettings(), w, _wheels(t, poses))
    assert res.poses[-1] == pytest.approx(poses[-1], abs=1e-9)
    # matches agreeing with the odometry, but one 1 m to the side: more motion than the wheels saw, so
    # not a slip but a wrong match; dropped, the rest taken
    ms = t[::4] + 0.01
    laser = _keyframe_matches(ms, _straight(ms))
    laser.relative[20, 1] = 1.0
    w2: Counter[str] = Counter()
    res2 = run_ekf(EkfSettings(), w2, _wheels(t, poses), laser)
    assert w2["ekf: laser match dropped, more motion than the wheels"] == 1
    assert np.abs(res2.poses[:, 1]).max() < 0.01


def test_ekf_follows_the_laser_through_a_wheel_slip() -> None:
    # the wheels report 0.2 m/s throughout; the robot stood still from 4 s to 5 s
    t = np.arange(0.0, 10.0, 0.05)
    wheel = _straight(t)
    true_x = 0.2 * t - 0.2 * np.clip(t - 4.0, 0.0, 1.0)
    ms = t[::4] + 0.01
    truth = np.column_stack([np.interp(ms, t, true_x), np.zeros_like(ms), np.zeros_like(ms)])
    w: Counter[str] = Counter()
    res = run_ekf(EkfSettings(), w, _wheels(t, wheel, 0.01), _keyframe_matches(ms, truth))
    at = np.isin(res.stamps, ms)
    assert w["ekf: prediction disagreed with laser again: prior widened"] >= 1
    assert np.abs(res.poses[at, 0] - truth[:, 0])[-10:].max() < 0.02  # wheels alone: 0.2 m off
    # the slip's first scan too (its match was dropped once): reported, and mapped, where the laser saw it
    assert np.abs(res.poses[at, 0] - truth[:, 0]).max() < 0.01


def test_ekf_stands_through_a_wheel_slip_along_a_corridor() -> None:
    """Along a corridor's axis the matches are degenerate: they carry the wheels' motion, so only the
    yaw shows the slip (the wheels turned 0.1 rad while the robot stood). A slipping robot stands:
    the EKF drops the wheels' motion along the axis too."""
    t = np.arange(0.0, 10.0, 0.05)
    wheel = _straight(t)
    wheel[:, 2] = 0.1 * np.clip(t - 4.0, 0.0, 1.0)
    true_x = 0.2 * t - 0.2 * np.clip(t - 4.0, 0.0, 1.0)
    ms = t[::4] + 0.01
    truth = np.column_stack([np.interp(ms, t, true_x), np.zeros_like(ms), np.zeros_like(ms)])
    laser = _keyframe_matches(ms, truth)
    kf = laser.keyframe
    wheel_x = np.interp(ms, t, wheel[:, 0])
    rel = laser.relative.copy()
    rel[:, 0] = wheel_x - wheel_x[kf]  # the degenerate axis takes the wheels' motion
    cov = laser.relative_cov.copy()
    cov[:, 0, 0] = 100.0
    w: Counter[str] = Counter()
    res = run_ekf(EkfSettings(), w, _wheels(t, wheel, 0.01), replace(laser, relative=rel, relative_cov=cov))
    at = np.isin(res.stamps, ms)
    assert w["ekf: prediction disagreed with laser again: prior widened"] >= 1
    assert np.abs(res.poses[at, 2])[-10:].max() < 0.01  # the yaw is the laser's
    assert np.abs(res.poses[at, 0] - truth[:, 0])[-10:].max() < 0.06  # the wheels' along the axis: 0.2 m off


def _drifting_map(ms: np.ndarray, truth: np.ndarray, drift_m: float, laser: LaserMatches) -> LaserMatches:
    """Map matches whose frame drifts sideways linearly to ``drift_m`` at the end."""
    pose = truth.copy()
    pose[:, 1] += drift_m * (ms - ms[0]) / (ms[-1] - ms[0])
    cov = np.tile(np.diag([1e-6, 1e-6, 1e-6]), (len(ms), 1, 1))
    ok = np.ones(len(ms), dtype=bool)
    ok[0] = False
    return replace(laser, map_pose=pose, map_cov=cov, map_ok=ok)


def test_ekf_keeps_wheels_that_do_not_drift_and_puts_the_map_drift_in_its_drift_state() -> None:
    t = np.arange(0.0, 60.0, 0.05)
    truth_t = _straight(t, 0.1)
    ms = t[::4] + 0.01
    truth = _straight(ms, 0.1)
    laser = _drifting_map(ms, truth, 0.1, _keyframe_matches(ms, truth))
    res = run_ekf(EkfSettings(), Counter(), _wheels(t, truth_t, 1e-4), laser)
    at = np.isin(res.stamps, ms)
    assert np.abs(res.poses[at, 1]).max() < 0.01  # the map's path ends 0.1 m to the side


def test_ekf_puts_a_map_built_turned_into_the_drift_not_into_the_pose_yaw() -> None:
    # a map built with a yaw error growing to 10 mrad over a 6 m drive: the map's path bends 3 cm to
    # the side. Wheels as the noise fit leaves good ones (3 mm/√s, 0.25 mrad/√s) keep the pose: the
    # drift's yaw turns the robot's motion through the map (with independent drift x, y and yaw, 4-6 mm
    # of it went into the pose)
    t = np.arange(0.0, 60.0, 0.05)
    ms = t[::4] + 0.01
    truth = _straight(ms, 0.1)
    th = 0.01 * (ms - ms[0]) / (ms[-1] - ms[0])
    step = np.diff(truth[:, 0], prepend=truth[0, 0])
    pose = np.column_stack([np.cumsum(np.cos(th) * step), np.cumsum(np.sin(th) * step), th])
    ok = np.ones(len(ms), dtype=bool)
    ok[0] = False
    cov = np.tile(np.diag([1e-6, 1e-6, 1e-6]), (len(ms), 1, 1))
    laser = replace(_keyframe_matches(ms, truth), map_pose=pose, map_cov=cov, map_ok=ok)
    wheels = Wheels(t, _straight(t, 0.1), np.array([3e-3, 3e-3, 2.5e-4]) ** 2 * np.diff(t)[:, None])
    res = run_ekf(EkfSettings(), Counter(), wheels, laser)
    at = np.isin(res.stamps, ms)
    assert pose[-1, 1] > 0.029
    assert np.abs(res.poses[at, 1]).max() < 0.003
    assert np.abs(res.poses[at, 2]).max() < 7e-4


def test_ekf_follows_the_map_where_the_wheels_drift() -> None:
    # wheels with a yaw bias of 2 degrees/s; exact map matches: the EKF stays on them
    t = np.arange(0.0, 30.0, 0.05)
    yaw = np.radians(2.0) * t
    wheel = np.column_stack([np.cumsum(0.1 * np.cos(yaw) * 0.05), np.cumsum(0.1 * np.sin(yaw) * 0.05), yaw])
    ms = t[::4] + 0.01
    truth = _straight(ms, 0.1)
    laser = _drifting_map(ms, truth, 0.0, _keyframe_matches(ms, truth))
    res = run_ekf(EkfSettings(), Counter(), _wheels(t, wheel, 0.03), laser)
    at = np.isin(res.stamps, ms)
    assert np.hypot(*(res.poses[at, :2] - truth[:, :2]).T).max() < 0.01


def _straight_drive(duration_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, LaserMatches]:
    """20 Hz odometry stamps and poses of a straight 0.2 m/s drive, 5 Hz scan stamps, exact matches."""
    t = np.arange(0.0, duration_s, 0.05)
    ms = t[::4] + 0.01
    return t, _straight(t, 0.2), ms, _keyframe_matches(ms, _straight(ms, 0.2))


def _yaw_random_walk(poses: np.ndarray, std_per_sqrt_s: float, rng: np.random.Generator) -> np.ndarray:
    """The 20 Hz ``poses`` with a yaw that random-walks by ``std_per_sqrt_s``."""
    out = poses.copy()
    out[:, 2] = np.cumsum(rng.normal(0.0, std_per_sqrt_s * math.sqrt(0.05), len(poses)))
    return out


def test_wheel_noise_is_measured_within_keyframe_spans() -> None:
    rng = np.random.default_rng(1)
    t, truth, ms, laser = _straight_drive(120.0)
    rel = laser.relative + rng.normal(0.0, 1e-3, laser.relative.shape)  # match noise, 1 mm / 1 mrad
    usable = np.ones(len(ms), dtype=bool)
    # exact wheels: no drift, and the disagreement at no elapsed time is the match noise
    exact = keyframe_noise(t, truth, ms, laser.keyframe, rel, usable)
    assert exact is not None and math.sqrt(exact.wheel_rates[2]) < 1e-3
    assert np.sqrt(exact.wheel_rates[:2]) == pytest.approx(NOISE_FLOOR[:2])  # no better than the floor
    assert np.sqrt(exact.match_var) == pytest.approx(1e-3, rel=0.3)
    # wheels whose yaw random-walks by 10 mrad/√s
    q = keyframe_noise(t, _yaw_random_walk(truth, 0.01, rng), ms, laser.keyframe, rel, usable)
    assert q is not None and 0.005 < math.sqrt(q.wheel_rates[2]) < 0.02


def _traj(t: np.ndarray, poses: np.ndarray) -> Trajectory:
    return Trajectory(t, poses[:, 0], poses[:, 1], poses[:, 2])


def test_calibration_corrects_wrong_wheels_and_leaves_exact_ones_alone() -> None:
    rng = np.random.default_rng(5)
    t, truth = drive(180.0)
    ms = t[::4] + 0.01
    laser = np.column_stack([np.interp(ms, t, truth[:, k]) for k in range(3)])
    laser = between(laser[0], laser)  # exact laser odometry, in its own frame
    ok = np.ones(len(ms), dtype=bool)
    warnings: Counter[str] = Counter()
    # a wheel 3% too large and a track width that adds 10 mrad/s of yaw while driving
    wrong = wheel_odometry(truth, 0.03, 0.0, 0.01, 0.05, rng, noise_m=1e-4, noise_rad=1e-4)
    fixed = calibrate_odometry(t, wrong, ms, laser, ok, 30.0, warnings)
    gt = _traj(t, truth)
    before, after = ate_m(_traj(t, wrong), gt), ate_m(_traj(t, fixed), gt)
    assert after < 0.1 * before and after < 0.05
    assert warnings["odometry recalibrated against laser odometry"] == 1
    # exact wheels: what the laser shows is no reason to change them
    quiet: Counter[str] = Counter()
    exact = wheel_odometry(truth, 0.0, 0.0, 0.0, 0.05, rng, noise_m=1e-4, noise_rad=1e-4)
    assert np.array_equal(calibrate_odometry(t, exact, ms, laser, ok, 30.0, quiet), exact)
    assert not quiet


def test_laser_odometry_holds_still_through_a_slip_turning_in_place() -> None:
    """The robot stands while its wheels report turning 0.8 rad a scan (out of the matcher's reach
    from their guess): the laser odometry stays put, retried from standing still."""
    angles = -np.pi + (2 * np.pi / 360) * np.arange(360)
    pose = np.array([3.0, 2.5, 0.4])
    n = 12
    ranges = np.tile(_room_scan(pose).astype(np.float32), (n, 1))
    scans = Scans(
        np.arange(n) * 0.2,
        np.arange(n, dtype=np.int64),
        ranges,
        float(angles[0]),
        float(angles[1] - angles[0]),
        0.1,
        8.0,
        "laser",
    )
    seed = np.zeros((n, 3))
    seed[:, 2] = 0.8 * np.arange(n)
    warnings: Counter[str] = Counter()
    lo = laser_odometry(
        scans, np.arange(n), (MOUNT.x, MOUNT.y, MOUNT.yaw), ScanMatchSettings(), seed, warnings
    )
    assert lo.ok.all()
    assert np.abs(lo.poses).max() < 0.01
    assert warnings["scanmatch: the wheels' guess was off, matched from the laser's own motion"] >= n - 1


def test_a_slow_wheel_yaw_drift_is_measured_over_long_windows() -> None:
    rng = np.random.default_rng(2)
    t, truth, ms, laser = _straight_drive(200.0)
    chain = _straight(ms, 0.2)  # an exact keyframe chain
    assert long_yaw_rate(t, truth, ms, chain, laser.keyframe, 1e-6) < 1e-6
    # wheels whose yaw random-walks by 5 mrad/√s: found over 10 s windows
    q = long_yaw_rate(t, _yaw_random_walk(truth, 0.005, rng), ms, chain, laser.keyframe, 1e-6)
    assert 0.0025 < math.sqrt(q) < 0.01


def test_late_scan_stamps_are_found_from_the_turns() -> None:
    # the robot weaves (yaw rate changing sign); the scans are stamped 80 ms after they were taken
    t = np.arange(0.0, 60.0, 0.05)
    yaw = 0.5 * np.sin(0.5 * t)
    wheels = np.column_stack([np.zeros_like(t), np.zeros_like(t), yaw])
    taken = t[::4] + 0.01
    poses = np.column_stack([np.zeros_like(taken), np.zeros_like(taken), 0.5 * np.sin(0.5 * taken)])
    laser = _keyframe_matches(taken, poses)
    usable = np.ones(len(taken), dtype=bool)
    late = scan_time_offset_s(t, wheels, taken + 0.08, laser.keyframe, laser.relative, usable)
    assert late == pytest.approx(-0.08, abs=0.011)
    assert scan_time_offset_s(t, wheels, taken, laser.keyframe, laser.relative, usable) == 0.0


# -- acquire end to end -------------------------------------------------------------------------------
TICKS = np.arange(0.0, 45.0, 1.0)


def _acquire(log: RobotLog, settings: AcquisitionSettings | None = None) -> Acquired:
    return acquire(log, settings or AcquisitionSettings(), TICKS, log.start_ns * 1e-9)


@pytest.mark.parametrize(
    ("seed", "scale", "yaw_scale", "bias"),
    [(11, 0.05, 0.03, 0.01), (12, -0.04, -0.05, -0.02), (13, 0.08, 0.0, 0.0)],
)
def test_ekf_beats_drifting_wheel_odometry(seed: int, scale: float, yaw_scale: float, bias: float) -> None:
    log = synthetic_robot(
        seed=seed, duration_s=40.0, scale_err=scale, yaw_scale_err=yaw_scale, yaw_bias_rad_s=bias
    )
    a = _acquire(log)
    assert log.ground_truth is not None and a.odom is not None and a.laser is not None
    gt = log.ground_truth.trajectory()
    odom, laser, ekf = ate_m(a.odom, gt), ate_m(a.laser, gt), ate_m(a.ekf, gt)
    assert ekf <= 0.6 * odom
    # the laser (the map matches) is the better sensor here: the fusion must not lose it; it may stray by
    # the few millimetres the map-drift state allows (ekf.map_drift_std_m: the map is not assumed perfect)
    assert ekf <= laser + 3e-3
    assert ekf < 0.02


def test_ekf_no_worse_than_good_odometry() -> None:
    log = synthetic_robot(seed=14, duration_s=40.0, scale_err=0.0, yaw_scale_err=0.0, yaw_bias_rad_s=0.0)
    a = _acquire(log)
    assert log.ground_truth is not None and a.odom is not None
    gt = log.ground_truth.trajectory()
    assert ate_m(a.ekf, gt) <= ate_m(a.odom, gt) + 0.02


def test_laser_alone_without_odometry() -> None:
    log = synthetic_robot(seed=15, duration_s=30.0, with_odom=False)
    a = _acquire(log)
    assert a.odom is None and a.laser is not None
    assert log.ground_truth is not None
    gt = log.ground_truth.trajectory()
    assert ate_m(a.laser, gt) < 0.03 and ate_m(a.ekf, gt) < 0.03
    assert a.scans == len(log.scans or ())


def test_outputs_frames_windows_and_sizes() -> None:
    log = synthetic_robot(seed=16, duration_s=20.0)
    st = AcquisitionSettings(window_m=3.0)
    a = acquire(log, st, TICKS, log.start_ns * 1e-9)
    for tr in (a.ekf, a.odom, a.laser):
        assert tr is not None
        assert (tr.x[0], tr.y[0], tr.yaw[0]) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
        assert np.all(np.diff(tr.stamps) > 0)
    # ticks from the first scan (t = 0) to the end of the data (19.95 s): 0..19
    assert [w.t_s for w in a.windows] == [float(t) for t in range(1, 20)]
    last = None
    for w in a.windows:
        assert w.robot == log.name
        assert w.grid.cells.shape[0] <= 61 and w.grid.cells.shape[1] <= 61
        assert w.nbytes == OCCUPANCY_GRID_OVERHEAD_BYTES + w.grid.cells.size
        assert w.full_map_nbytes >= w.nbytes
        # the window is centred on the fused pose (unless clipped at the map's edge)
        cx = w.grid.origin[0] + 0.5 * w.grid.width * w.grid.resolution
        assert abs(cx - w.pose[0]) < 1.6
        last = w
    assert last is not None and a.grid.known_cells > last.grid.known_cells
    # a window's known cells agree with the final map where nothing changed much: most are known there
    assert a.grid.resolution == 0.05


def test_recorded_maps_that_grow_and_move_their_origin() -> None:
    log = synthetic_robot(seed=17, duration_s=10.0)
    t0 = log.start_ns
    small = Grid(np.zeros((40, 40), np.int8), 0.05, (-1.0, -1.0, 0.0))
    big = Grid(np.full((80, 120), 100, np.int8), 0.05, (-3.0, -2.0, 0.0))
    maps = (RecordedMap(0.0, t0 + 1_000_000_000, small), RecordedMap(0.0, t0 + 5_000_000_000, big))
    rlog = replace(log, maps=maps, topics=RobotTopics(scan=None, odom="/odom", map="/map"), scans=None)
    a = _acquire(rlog)
    assert a.grid is big
    ts = [w.t_s for w in a.windows]
    assert ts[0] == 1.0
    for w in a.windows:
        src = small if w.t_s < 5.0 else big
        assert np.all(w.grid.cells == src.cells[0, 0])
        assert w.full_map_nbytes == OCCUPANCY_GRID_OVERHEAD_BYTES + src.cells.size
    with pytest.raises(InputError):
        _acquire(rlog, AcquisitionSettings(map_source="scans"))
    # with scans and map_source recorded, the recorded maps are used
    b = _acquire(replace(log, maps=maps), AcquisitionSettings(map_source="recorded"))
    assert b.grid is big


def test_crop_grid_honours_origin() -> None:
    g = Grid(np.arange(100 * 100, dtype=np.int64).reshape(100, 100).astype(np.int8), 0.1, (-5.0, -5.0, 0.0))
    w = crop_grid(g, 0.0, 0.0, 2.0)
    assert w.cells.shape == (21, 21) or w.cells.shape == (20, 20)
    assert w.origin[0] == pytest.approx(-1.0) and w.origin[1] == pytest.approx(-1.0)
    assert w.cells[0, 0] == g.cells[40, 40]


def test_deterministic() -> None:
    log = synthetic_robot(seed=18, duration_s=10.0)
    a, b = _acquire(log), _acquire(log)
    assert np.array_equal(a.ekf.x, b.ekf.x) and np.array_equal(a.grid.cells, b.grid.cells)


def test_batched_map_update_equals_scan_by_scan() -> None:
    log = synthetic_robot(seed=19, duration_s=8.0)
    scans = log.scans
    gt = log.ground_truth
    assert scans is not None and gt is not None
    i = np.searchsorted(gt.stamps, scans.stamps) - 1
    sensor = compose(np.column_stack([gt.x[i], gt.y[i], gt.yaw[i]]), np.array([MOUNT.x, MOUNT.y, MOUNT.yaw]))
    one, many = LogOddsMap(0.05, MappingSettings()), LogOddsMap(0.05, MappingSettings())
    for m in (one, many):  # the same first scan: the same allocation
        m.integrate(tuple(sensor[0]), scans.ranges[0], scans.angles, scans.range_min, scans.range_max)
    for j in range(1, len(scans)):
        p = sensor[j]
        one.integrate((p[0], p[1], p[2]), scans.ranges[j], scans.angles, scans.range_min, scans.range_max)
    many.integrate_batch(sensor[1:], scans.ranges[1:], scans.angles, scans.range_min, scans.range_max)
    assert one.origin_xy == many.origin_xy
    assert np.array_equal(one.logodds, many.logodds)
    assert one.scans == many.scans == len(scans)


# -- scan-to-map refinement ---------------------------------------------------------------------------
def test_scan_map_view_pairs_points_with_the_wall_they_hit() -> None:
    from msotool.acquisition.scanmap import ScanMap

    sm = ScanMap(0.05, MappingSettings())
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    pose = np.array([3.0, 4.6, 0.1])
    for k in range(3):  # the grid grows between scans: the per-cell sums must move with it
        p = pose + np.array([2.0 * k, 0.0, 0.0])
        sm.add(p[None, :], raycast(p, angles)[None, :], angles, 0.1, 8.0)
    view = sm.view(5.0, 4.6, 5.0, 0.3)
    assert view is not None and view.count > 100
    # the room's walls (helpers' ROOM) are where the points are: a point 4 cm off a wall pairs with it
    pts = view.points
    far = np.abs(view.normals @ np.array([1.0, 0.0])) > 0.99  # points of walls normal to x
    q = pts[far][0]
    rows, k = view.associate(np.array([q[0] + 0.04]), np.array([q[1]]), 0.3)
    assert len(rows) == 1 and abs(view.points[k[0], 0] - q[0]) < 0.06
    rows, _ = view.associate(np.array([q[0] + 0.04]), np.array([q[1]]), 0.01)
    assert len(rows) == 0
    # clearly free space (a person standing where the robot saw through) is told from walls and from
    # space next to them; without a margin nothing is judged
    third = pose + np.array([2.0, 0.0, 0.0])
    for _ in range(2):  # seen free three times over: clearly free
        sm.add(third[None, :], raycast(third, angles)[None, :], angles, 0.1, 8.0)
    clear = sm.view(5.0, 4.6, 5.0, 0.3, moving_margin_m=0.15)
    assert clear is not None and view.clear is None
    toward = np.array([np.sign(5.0 - q[0]), 0.0])  # from the wall into the room
    probe = np.array([pose[:2] + np.array([1.0, 0.0]), q, q + 0.04 * toward, q + 0.4 * toward])
    assert clear.in_clear(probe).tolist() == [True, False, False, True]


def test_a_degenerate_match_from_the_wheels_seed_does_not_replace_the_chains() -> None:
    """Where the wheels slip and the map constrains only part of the pose, the match seeded by the wheels
    keeps the slip along the rest: more inliers must not make it win (building7 tb3_6 turned 0.09 rad
    in two scans so, and its map with it)."""
    from msotool.acquisition.scanmap import wheel_seed_wins
    from msotool.acquisition.scanmatch import Match

    def match(ok: bool, inliers: int, degenerate: bool) -> Match:
        return Match(np.zeros(3), np.eye(3), ok, inliers, degenerate)

    chain = match(True, 200, True)
    # the keyframe matches measured the chain's motion fully: a degenerate wheel match has the slip in it
    assert not wheel_seed_wins(chain, match(True, 300, True), chain_measured=True)
    assert wheel_seed_wins(chain, match(True, 300, False), chain_measured=True)  # fully measured, more
    assert not wheel_seed_wins(chain, match(True, 210, False), chain_measured=True)  # not clearly more
    # the keyframe matches were degenerate too (the chain may have followed a person walking past)
    assert wheel_seed_wins(chain, match(True, 300, True), chain_measured=False)
    assert wheel_seed_wins(match(False, 10, False), match(True, 100, True), chain_measured=True)
    assert not wheel_seed_wins(match(False, 10, False), match(False, 20, False), chain_measured=False)


@pytest.mark.parametrize("with_odom", [True, False])
def test_scan_to_map_reduces_drift_of_the_keyframe_chain(with_odom: bool) -> None:
    log = synthetic_robot(seed=0, duration_s=60.0, with_odom=with_odom)
    assert log.ground_truth is not None
    gt = log.ground_truth.trajectory()
    base = _acquire(log, AcquisitionSettings(scanmatch=ScanMatchSettings(scan_to_map=False)))
    on = _acquire(log, AcquisitionSettings(scanmatch=ScanMatchSettings(scan_to_map=True)))
    assert on.laser is not None and base.laser is not None
    assert ate_m(on.laser, gt) < ate_m(base.laser, gt)
    assert ate_m(on.ekf, gt) < ate_m(base.ekf, gt)
    assert ate_m(on.ekf, gt) < 0.01  # the wheels drift by decimetres
