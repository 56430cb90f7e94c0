"""Loop closure on a robot's own trajectory: the pose graph, the loop checks, and what it does to real
and simulated robots."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from acquisition_helpers import synthetic_robot
from real_helpers import csail_split_session

from msotool import config, se2
from msotool.acquisition import acquire
from msotool.acquisition.loop_closure import Nodes, consistent, select_nodes
from msotool.config import LoopClosureSettings, ScanMatchSettings
from msotool.io.recordings import open_session
from msotool.metrics.trajectory import ate_m
from msotool.model import RobotLog
from msotool.pose_graph import Edge, agree, chi2_bound, solve, travel


def square(n_side: int = 10, step: float = 1.0) -> np.ndarray:
    """Poses around a square of side ``n_side * step`` m, back at the start after 4 n_side steps."""
    poses = [np.zeros(3)]
    for k in range(4 * n_side):
        turn = math.pi / 2 if (k + 1) % n_side == 0 else 0.0
        poses.append(se2.compose(poses[-1], np.array([step, 0.0, turn])))
    return np.array(poses)


def odometry(truth: np.ndarray, yaw_bias: float) -> tuple[np.ndarray, list[Edge]]:
    """Dead reckoning with a yaw bias per step, and the edges it measures."""
    steps = se2.between(truth[:-1], truth[1:]) + np.array([0.0, 0.0, yaw_bias])
    est = [truth[0]]
    for s in steps:
        est.append(se2.compose(est[-1], s))
    cov = np.diag([0.01**2, 0.01**2, 0.01**2])
    return np.array(est), [Edge(k, k + 1, s, cov) for k, s in enumerate(steps)]


def test_a_loop_edge_brings_a_drifted_square_back_to_its_start() -> None:
    truth = square()
    drifted, edges = odometry(truth, yaw_bias=0.01)
    n = len(truth) - 1
    assert np.hypot(*(drifted[n, :2] - truth[n, :2])) > 1.0  # 0.4 rad of drift over 40 m
    loop = Edge(0, n, se2.between(truth[0], truth[n]), np.diag([0.01**2, 0.01**2, 0.005**2]))
    sol = solve(drifted, edges, [loop])
    assert sol.kept == (loop,) and not sol.rejected
    assert np.hypot(*(sol.poses[n, :2] - truth[n, :2])) < 0.05
    mid = n // 2  # the far corner moves too: the error is spread over the path, not put on its end
    assert np.hypot(*(sol.poses[mid, :2] - truth[mid, :2])) < np.hypot(*(drifted[mid, :2] - truth[mid, :2]))


def test_a_loop_the_others_contradict_is_rejected() -> None:
    truth = square()
    drifted, edges = odometry(truth, yaw_bias=0.01)
    n = len(truth) - 1
    cov = np.diag([0.01**2, 0.01**2, 0.005**2])
    good = [Edge(a, n - a, se2.between(truth[a], truth[n - a]), cov) for a in (0, 1, 2)]
    wrong = Edge(10, 30, se2.compose(se2.between(truth[10], truth[30]), np.array([2.0, 0.0, 0.3])), cov)
    sol = solve(drifted, edges, [*good, wrong])
    assert sol.rejected == (wrong,)
    assert set(sol.kept) == set(good)
    assert np.hypot(*(sol.poses[n, :2] - truth[n, :2])) < 0.05


def test_loops_that_the_trajectory_already_meets_show_no_drift() -> None:
    truth = square()
    n = len(truth) - 1
    cov = np.diag([0.01**2, 0.01**2, 0.005**2])
    noisy = [
        Edge(a, n - a, se2.compose(se2.between(truth[a], truth[n - a]), np.array([0.01, -0.01, 0.004])), cov)
        for a in (0, 1, 2)
    ]
    assert agree(truth, noisy)  # each within about 1 σ
    drifted, _ = odometry(truth, yaw_bias=0.01)
    assert not agree(drifted, noisy)
    assert chi2_bound(3) == pytest.approx(11.34, rel=0.01) and chi2_bound(60) == pytest.approx(
        88.38, rel=0.01
    )


def test_two_loops_confirm_each_other_only_around_a_consistent_cycle() -> None:
    truth = square()
    n = len(truth) - 1
    every = np.arange(len(truth))
    nodes = Nodes(every, travel(truth), every, travel(truth))
    cov = np.diag([0.02**2, 0.02**2, 0.01**2])
    first = Edge(0, n, se2.between(truth[0], truth[n]), cov)
    second = Edge(1, n - 1, se2.between(truth[1], truth[n - 1]), cov)
    settings = LoopClosureSettings()
    assert consistent(first, second, truth, nodes, settings)
    off = Edge(1, n - 1, se2.compose(second.z, np.array([0.3, 0.0, 0.0])), cov)  # a look-alike 0.3 m away
    assert not consistent(first, off, truth, nodes, settings)


def test_nodes_are_spaced_by_travel_and_turn() -> None:
    line = np.column_stack([np.linspace(0, 10, 101), np.zeros(101), np.zeros(101)])
    nodes = select_nodes(line, LoopClosureSettings(node_spacing_m=0.5), ScanMatchSettings())
    assert list(nodes.scan[:3]) == [0, 5, 10] and len(nodes.scan) == 21
    spin = np.column_stack([np.zeros(50), np.zeros(50), np.linspace(0, 3.0, 50)])
    assert len(select_nodes(spin, LoopClosureSettings(node_spacing_rad=0.5), ScanMatchSettings()).scan) >= 6


def test_a_submap_is_bounded_by_travel_not_by_time_standing_still() -> None:
    def near_last_node(stand: int) -> np.ndarray:
        go = np.column_stack([np.linspace(0, 2, 41), np.zeros(41), np.zeros(41)])  # 5 cm per scan
        still = np.tile(go[-1], (stand, 1))
        nodes = select_nodes(np.vstack([go, still]), LoopClosureSettings(), ScanMatchSettings())
        return nodes.near(len(nodes.scan) - 1, 1.0)

    short, long = near_last_node(10), near_last_node(10_000)
    # every moving scan of the metre behind the last node (at 2.0 m), and of those standing there as many
    # as the local map holds (the first of them is the last moving one)
    kept = ScanMatchSettings().local_map_scans - 1
    assert list(short) == list(range(20, 51))
    assert list(long) == list(range(20, 41 + kept))


@pytest.fixture(scope="module")
def csail_split(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return csail_split_session(tmp_path_factory.mktemp("csail"))


def test_loop_closure_corrects_the_csail_robot_that_comes_back_most(csail_split: Path) -> None:
    """r1 of the CSAIL split passes its earlier corridors again after 10–80 m: closing those loops must
    beat the laser odometry the EKF fuses, where without them the EKF is no better than it."""
    results = {}
    for enabled in (False, True):
        settings = config.load([], [f"acquisition.loop_closure.enabled={str(enabled).lower()}"])
        session = open_session([str(csail_split)], settings)
        log = session.robots["r1"]
        a = acquire(log, settings.acquisition, np.array([0.0]), session.start_ns * 1e-9)
        assert log.ground_truth is not None and a.laser is not None
        gt = log.ground_truth.trajectory()
        results[enabled] = (ate_m(a.laser, gt), ate_m(a.ekf, gt), a.warnings)
    laser, open_ekf, _ = results[False]
    _, closed_ekf, warnings = results[True]
    assert warnings["loop closure: loops closed"] >= 5
    assert closed_ekf <= 0.6 * laser, (closed_ekf, laser)
    assert closed_ekf <= 0.6 * open_ekf, (closed_ekf, open_ekf)


def _acquired(log: RobotLog, enabled: bool) -> tuple[float, np.ndarray, Counter[str]]:
    settings = config.load([], [f"acquisition.loop_closure.enabled={str(enabled).lower()}"])
    a = acquire(log, settings.acquisition, np.array([0.0]), 1000.0)
    assert log.ground_truth is not None
    poses = np.column_stack([a.ekf.x, a.ekf.y, a.ekf.yaw])
    return ate_m(a.ekf, log.ground_truth.trajectory()), poses, a.warnings


def test_a_robot_that_never_comes_back_is_left_as_the_ekf_made_it() -> None:
    log = synthetic_robot(seed=3, duration_s=30.0)  # half a lap of the room: nothing seen twice
    _, open_poses, _ = _acquired(log, False)
    _, closed_poses, warnings = _acquired(log, True)
    assert warnings["loop closure: loops closed"] == 0
    np.testing.assert_array_equal(open_poses, closed_poses)


def test_laps_of_a_room_close_loops_and_do_not_make_the_trajectory_worse() -> None:
    log = synthetic_robot(seed=3, duration_s=150.0, scan_hz=2.0)  # two and a half laps
    open_ate, _, _ = _acquired(log, False)
    closed_ate, _, warnings = _acquired(log, True)
    assert warnings["loop closure: loops closed"] > 0
    assert closed_ate <= open_ate + 0.005, (closed_ate, open_ate)
