"""Acquisition on real recordings (../shared/data/real) and on the simulated sample sessions."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
import yaml
from skimage.transform import hough_line

from msotool.acquisition import Acquired, acquire
from msotool.config import AcquisitionSettings, ScanMatchSettings
from msotool.metrics.trajectory import ate_m
from msotool.model import Grid, Trajectory

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
TB4 = SHARED / "data" / "real" / "olin_mac_turtlebot4" / "macfirst_floor_take_2"
DEMO = SHARED / "data" / "real" / "laser_scan_matcher_demo" / "demo.bag"
SAMPLES = ROOT / "sample_logs"


def _need(path: Path) -> None:
    if not path.exists():
        pytest.skip(f"{path} is absent (the shared real recordings are not mounted)")


@functools.lru_cache(maxsize=2)
def _acquire_only_robot(path: Path, settings: AcquisitionSettings | None = None) -> Acquired:
    """The recording's one robot, acquired (cached: several tests look at the same acquisition)."""
    from msotool.io.recordings import open_session

    ses = open_session([str(path)])
    assert len(ses.robots) == 1
    log = next(iter(ses.robots.values()))
    ticks = np.arange(0.0, ses.duration_s, 1.0)
    return acquire(log, settings or AcquisitionSettings(), ticks, ses.start_ns * 1e-9)


def main_wall_directions_deg(grid: Grid) -> tuple[float, float]:
    """The two strongest line directions (deg) of the occupied cells by a Hough transform, the second at
    least 30° from the first; returns (first, separation)."""
    occ = grid.cells >= 65
    theta = np.linspace(-np.pi / 2, np.pi / 2, 720, endpoint=False)
    acc, angles, _ = hough_line(occ, theta=theta)
    strength = acc.max(axis=0).astype(np.float64)  # the longest line at each angle
    i1 = int(np.argmax(strength))
    d = np.abs(np.degrees(angles - angles[i1]))
    d = np.minimum(d, 180.0 - d)
    i2 = int(np.argmax(np.where(d > 30.0, strength, 0.0)))
    return float(np.degrees(angles[i1])), float(d[i2])


def test_turtlebot4_fused_path_and_straight_walls() -> None:
    # on the real scans' noise the walls must come out perpendicular (a fusion pinned to degenerate
    # matches once left them 66-84 deg apart)
    _need(TB4)
    a = _acquire_only_robot(TB4)
    assert a.odom is not None and a.laser is not None
    wheel = a.odom.path_length_m()
    assert wheel == pytest.approx(8.35, abs=0.05)
    assert abs(a.ekf.path_length_m() - wheel) <= 0.10 * wheel
    _, separation = main_wall_directions_deg(a.grid)
    assert abs(separation - 90.0) <= 3.0
    assert a.scans == 357
    assert len(a.windows) >= 40
    # the rplidar is mounted a quarter turn round: matched and mapped in the base frame regardless
    assert "no static transform" not in " ".join(a.warnings)
    # its driver stamps a scan at the sweep's end, ~0.1 s after the odometry saw the robot mid-sweep
    late = [int(w.split()[2]) for w in a.warnings if w.startswith("scan stamps ") and "ms late" in w]
    assert len(late) == 1 and 60 <= late[0] <= 140
    # its RPLIDAR driver publishes the beams in the reverse of the order they were taken in
    assert "laser odometry: the beams were taken in the reverse order of time_increment's" in a.warnings
    # the laser's track is right at a second's resolution: its excess path is per-scan jitter
    every = np.arange(0, len(a.laser), 8)
    at_scans = np.searchsorted(a.odom.stamps, a.laser.stamps[every])
    assert abs(_path(a.laser, every) - _path(a.odom, at_scans)) < 0.03 * wheel


def _path(traj: Trajectory, idx: np.ndarray) -> float:
    idx = idx.clip(0, len(traj) - 1)
    return float(np.hypot(np.diff(traj.x[idx]), np.diff(traj.y[idx])).sum())


def test_turtlebot4_laser_path() -> None:
    # the rplidar turns its head in 0.13 s, the robot up to 1 rad/s: taken at once, the scans are warped by
    # up to 8° and the matches jitter by 11-12 mm per scan (laser path +10.3 %, EKF +8.7 %); deskewed
    # by the wheels' motion over each sweep, +2.9 % and +2.6 %
    _need(TB4)
    a = _acquire_only_robot(TB4)
    assert a.odom is not None and a.laser is not None
    wheel = a.odom.path_length_m()
    assert abs(a.laser.path_length_m() - wheel) <= 0.05 * wheel
    skewed = _acquire_only_robot(TB4, AcquisitionSettings(scanmatch=ScanMatchSettings(deskew=False)))
    assert skewed.laser is not None
    assert skewed.laser.path_length_m() - wheel > 2 * (a.laser.path_length_m() - wheel)


def test_ros1_demo_maps_from_laser_odometry_alone() -> None:
    _need(DEMO)
    a = _acquire_only_robot(DEMO)
    assert a.odom is None and a.laser is not None
    assert a.scans == 360
    assert a.laser.path_length_m() > 3.0
    # a room: many free cells, walls, and the walls are perpendicular
    assert (a.grid.cells == 0).sum() > 5000 and (a.grid.cells >= 65).sum() > 300
    _, separation = main_wall_directions_deg(a.grid)
    assert abs(separation - 90.0) <= 3.0
    # no jumps in the fused path: 10 Hz scans of a walking-speed motion
    steps = np.hypot(np.diff(a.ekf.x), np.diff(a.ekf.y))
    assert steps.max() < 0.1


def test_sample_session_targets() -> None:
    """Issue 4's targets on the simulated sample session office3 (ground truth, drifting and drift-free
    robots)."""
    from msotool.io.recordings import open_session

    session = SAMPLES / "office3"
    if not (session / "simulation.yaml").exists():
        pytest.skip(f"{session} is absent (msotool simulate office3 writes it)")
    truth = yaml.safe_load((session / "simulation.yaml").read_text())
    ses = open_session([str(session)])
    ticks = np.arange(0.0, ses.duration_s, 1.0)
    for name, log in ses.robots.items():
        if log.ground_truth is None or log.odom is None:
            continue
        a = acquire(log, AcquisitionSettings(), ticks, ses.start_ns * 1e-9)
        assert a.odom is not None and a.laser is not None
        gt = log.ground_truth.trajectory()
        odom, laser, ekf = ate_m(a.odom, gt), ate_m(a.laser, gt), ate_m(a.ekf, gt)
        if truth["robots"][name]["odometry_error"]["drift_free"]:
            assert ekf <= odom + 0.02, name
        else:
            assert ekf <= 0.6 * odom, name
        assert ekf <= laser + 0.005, name


def _radish_acquired(name: str, tmp_path: Path) -> tuple[Acquired, Trajectory]:
    """A Radish log acquired with wheels made from its corrected poses as the bench makes them (3 % scale,
    0.5°/s of yaw drift, seed 0; broken stamps at 0.5 Hz), and its corrected poses."""
    from msotool.io.carmen import ConvertOptions, convert_file
    from msotool.io.recordings import open_session

    log = SHARED / "data" / "real" / "radish_corrected_logs" / f"{name}-corrected.log.gz"
    _need(log)
    opts = ConvertOptions(poses_as="ground_truth", odom_noise=(0.03, 0.5), seed=0, rate_hz=0.5)
    convert_file(log, tmp_path / f"{name}.mcap", opts)
    ses = open_session([str(tmp_path / f"{name}.mcap")])
    robot = ses.robots["r0"]
    assert robot.ground_truth is not None
    a = acquire(robot, AcquisitionSettings(), np.array([0.0]), ses.start_ns * 1e-9)
    return a, robot.ground_truth.trajectory()


def test_radish_fhw_is_searched_past_its_wheels_yaw_glitches(tmp_path: Path) -> None:
    """fhw (a real SICK in a Radish log of gmapping's keyed scans, ~1 m and up to 80° apart) with wheels made
    from its corrected poses as the bench makes them: across the log's pauses (up to 229 s) a step's wheel
    yaw is 47-107° off, a turn the plausibility test lets through. The search past a glitch finds the
    right turns, and the fused path stays far under the wheels' error (it was 1.2 × the wheels')."""
    a, truth = _radish_acquired("fhw", tmp_path)
    assert a.warnings["laser odometry: no match around the prediction, searched every turn"] > 0
    assert ate_m(a.ekf, truth) <= 0.2 * ate_m(a.odom, truth)


def test_radish_infinite_corridor_is_never_turned_round(tmp_path: Path) -> None:
    """The Radish MIT infinite corridor (1.9 km, a 180° SICK, mostly corridor), wheels made from its
    corrected poses as the bench makes them. Three quarters of the way through, the window around the
    wheels' prediction scored low and the search over every turn found the corridor turned round (1.6 ×
    the window's score), which the search past a glitch took: the rest of the path ran backwards
    (EKF ATE 100 m, 0.78 × the wheels'). A turn that far from the wheels' needs more evidence than that."""
    a, truth = _radish_acquired("infinite-corridor", tmp_path)
    assert a.laser is not None and a.odom is not None
    at = np.searchsorted(truth.stamps, a.laser.stamps).clip(0, len(truth) - 1)
    turned = np.diff(np.unwrap(a.laser.yaw)) - np.diff(np.unwrap(truth.yaw[at]))
    assert np.degrees(np.abs(turned)).max() < 45.0
    assert ate_m(a.ekf, truth) <= 0.1 * ate_m(a.odom, truth)
