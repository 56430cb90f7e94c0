"""Drift correction across robots (merging/drift.py): one pose graph over the robots' paths, linked where
their maps meet, on hand-built office maps."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from merging_helpers import office_plan, robot_map

from msotool.config import LoopClosureSettings
from msotool.merging.drift import RobotPath, correct_drift, corrected_windows, disagreeing_cells
from msotool.merging.geometry import box_of, warp_cells
from msotool.model import Grid, Window
from msotool.pose_graph import Tie
from msotool.se2 import compose

WORLD = (0.0, 0.0, 0.0)


def _corridor(x0: float, x1: float, shift_from_x: float = math.inf, shift_y: float = 0.0) -> np.ndarray:
    """Poses along the corridor (y = 6 m) from x0 to x1 every 0.1 m, heading along it; beyond
    ``shift_from_x`` the robot believes itself ``shift_y`` further up than it is."""
    x = np.linspace(x0, x1, round(abs(x1 - x0) / 0.1) + 1)
    y = 6.0 + np.where(x >= shift_from_x, shift_y, 0.0)
    return np.column_stack([x, y, np.full_like(x, 0.0 if x1 > x0 else math.pi)])


def _bent(grid: Grid, from_x: float, shift_y: float) -> Grid:
    """A world-frame map whose part beyond ``from_x`` is drawn ``shift_y`` further up (its robot's drift)."""
    cells = grid.cells.copy()
    col = round((from_x - grid.origin[0]) / grid.resolution)
    cells[:, col:] = np.roll(cells[:, col:], round(shift_y / grid.resolution), axis=0)
    return Grid(cells, grid.resolution, grid.origin)


def _drifted(plan: Grid, shift_y: float) -> RobotPath:
    """A robot driving the corridor east from x = 1.5 m that, past x = 8 m, believes itself (and draws
    its walls) ``shift_y`` further up than it is."""
    grid = _bent(robot_map(plan, WORLD, 0.4, 0.4, 15.6, 11.6), 8.0, shift_y)
    return _robot(_corridor(1.5, 14.5, 8.0, shift_y), grid)


def _robot(poses: np.ndarray, grid: Grid) -> RobotPath:
    return RobotPath(np.arange(len(poses), dtype=np.float64), poses, grid, WORLD, 4.0)


def test_a_robot_drifted_far_from_its_start_moves_onto_the_map_of_a_robot_near_its_own() -> None:
    """b drives the corridor east from x = 1.5 m and, past x = 8 m, believes itself (and draws its walls)
    0.3 m further up than it is; a starts at the east end and drives west to x = 8.5 m. Where their maps
    meet, the offset closes (the links pull against the drift model); where b is further along its path
    than a, it takes the larger share (the drift model lets it have drifted more); the starts stay."""
    plan = office_plan()
    a = _robot(_corridor(14.5, 8.5), robot_map(plan, WORLD, 8.0, 0.4, 15.6, 11.6))
    b = _drifted(plan, 0.3)
    corrections, links = correct_drift({"a": a, "b": b}, LoopClosureSettings())
    assert links > 0 and corrections["b"].moved
    da, db = corrections["a"].delta, corrections["b"].delta
    assert np.allclose(da[0], 0.0, atol=1e-3) and np.allclose(db[0], 0.0, atol=1e-3)
    assert -0.32 < db[-1, 1] < -0.12, db  # b's last node, beside a's first (x = 13.5 and 14.5 m)
    # at x = 10.5-11.5 m, b is 9 m along its path and a 3 m: b moves more
    assert abs(da[1, 1]) < abs(db[3, 1]), (da, db)
    assert abs(db[-1, 0]) < 0.03 and abs(db[-1, 2]) < math.radians(1.0), db[-1]


def test_a_robots_own_loop_holds_its_shape_against_the_links() -> None:
    """As above, but b closed a loop between its start and its east end, as if it had seen one from the
    other: its own loop says its path's shape is right, so b bends far less where the maps meet, and a
    (its short path stiff too) takes up no less than before."""
    plan = office_plan()
    a = _robot(_corridor(14.5, 8.5), robot_map(plan, WORLD, 8.0, 0.4, 15.6, 11.6))
    b = _drifted(plan, 0.3)
    tie = Tie(float(b.stamps[0]), float(b.stamps[-1]), np.diag([0.02**2, 0.02**2, math.radians(0.2) ** 2]))
    looped = dataclasses.replace(b, loops=(tie,))
    free, _ = correct_drift({"a": a, "b": b}, LoopClosureSettings())
    held, links = correct_drift({"a": a, "b": looped}, LoopClosureSettings())
    assert links > 0 and held["a"].moved
    assert abs(held["b"].delta[-1, 1]) < 0.05 < abs(free["b"].delta[-1, 1]), (
        held["b"].delta,
        free["b"].delta,
    )
    assert np.abs(held["b"].delta[:, :2]).max() < 0.6 * np.abs(free["b"].delta[:, :2]).max()
    assert abs(held["a"].delta[1:, 1]).max() >= abs(free["a"].delta[1:, 1]).max()
    assert np.allclose(held["a"].delta[0], 0.0, atol=1e-3)  # a's start stays where its frame puts it


def test_maps_drifted_apart_beyond_icps_reach_are_matched_by_a_search_within_the_drift() -> None:
    """b's walls past x = 8 m lie 0.7 m up, beyond ICP's 0.3 m gate. Where the drift model lets the two
    paths drift that far apart (0.06 m per √m: 3 σ ≈ 0.8 m), a correlative search finds the offset and
    the graph closes most of it; where it does not (0.03 m per √m: 3 σ ≈ 0.4 m), nothing moves."""
    plan = office_plan()
    a = _robot(_corridor(14.5, 8.5), robot_map(plan, WORLD, 8.0, 0.4, 15.6, 11.6))
    b = _drifted(plan, 0.7)
    wide, links = correct_drift({"a": a, "b": b}, LoopClosureSettings(odometry_std_m_per_m=0.06))
    assert links > 0 and wide["b"].moved
    closed = wide["a"].delta[:, 1].max() - wide["b"].delta[:, 1].min()  # a moved up, b down
    assert 0.5 < closed < 0.8, (wide["a"].delta, wide["b"].delta)
    narrow, _ = correct_drift({"a": a, "b": b}, LoopClosureSettings(odometry_std_m_per_m=0.03))
    assert not any(c.moved for c in narrow.values())


def test_an_offset_the_links_cannot_tell_from_their_noise_moves_nothing() -> None:
    """0.15 m over three links, each no more precise than two cells: the robots are left as they were."""
    plan = office_plan()
    a = _robot(_corridor(14.5, 8.5), robot_map(plan, WORLD, 8.0, 0.4, 15.6, 11.6))
    corrections, links = correct_drift({"a": a, "b": _drifted(plan, 0.15)}, LoopClosureSettings())
    assert links > 0
    assert not any(c.moved for c in corrections.values())


def test_robots_whose_maps_do_not_meet_are_left_as_they_are() -> None:
    plan = office_plan()
    a = _robot(_corridor(14.5, 9.5), robot_map(plan, WORLD, 9.0, 0.4, 15.6, 11.6))
    b = _robot(_corridor(1.5, 6.0), robot_map(plan, WORLD, 0.4, 0.4, 7.0, 11.6))
    corrections, links = correct_drift({"a": a, "b": b}, LoopClosureSettings())
    assert links == 0
    assert not any(c.moved for c in corrections.values())
    assert all(not c.delta.any() for c in corrections.values())


def test_a_window_is_placed_where_the_correction_at_its_time_puts_it() -> None:
    """The window's cells land in the world as if its robot's frame had been moved by the correction
    interpolated at the window's time."""
    plan = office_plan()
    a = _robot(_corridor(14.5, 8.5), robot_map(plan, WORLD, 8.0, 0.4, 15.6, 11.6))
    b = _drifted(plan, 0.3)
    frame = (0.5, -0.3, math.radians(10.0))
    b = RobotPath(b.stamps, b.poses, b.grid, frame, b.half_m)
    a = RobotPath(a.stamps, a.poses, a.grid, frame, a.half_m)
    correction = correct_drift({"a": a, "b": b}, LoopClosureSettings())[0]["b"]
    window = Window("b", 120.0, b.grid, (1.0, 2.0, 0.3), 0, 0)
    (moved,) = corrected_windows((window,), frame, correction, start_s=0.0)
    delta = correction.apply(np.array([120.0]), np.array([frame]))[0]  # the moved frame: c ∘ F
    box = box_of(b.grid, tuple(delta), b.grid.resolution)
    assert np.array_equal(warp_cells(moved.unpacked(), frame, box), warp_cells(b.grid, tuple(delta), box))
    assert np.allclose(compose(frame, moved.pose), compose(delta, (1.0, 2.0, 0.3)))


def test_disagreeing_cells_are_one_robots_wall_on_anothers_free_space() -> None:
    """What decides whether a correction is applied: cells one robot's windows hold occupied and another's
    free, each robot by the majority of its own windows; none where the maps do not overlap."""
    free = np.zeros((10, 10), dtype=np.int8)
    wall = free.copy()
    wall[:, 4] = 100
    a = Window("a", 0.0, Grid(wall, 0.05, WORLD), WORLD, 0, 0)
    b = Window("b", 0.0, Grid(free, 0.05, WORLD), WORLD, 0, 0)
    frames = {"a": WORLD, "b": WORLD}
    assert disagreeing_cells({"a": (a,), "b": (b,)}, frames, 0.05) == 10
    # a's own later window sees the wall free: by a's majority (1 : 2) it is free, and nobody disagrees
    again = Window("a", 1.0, Grid(free, 0.05, WORLD), WORLD, 0, 0)
    assert disagreeing_cells({"a": (a, again, again), "b": (b,)}, frames, 0.05) == 0
    apart = {"a": WORLD, "b": (5.0, 0.0, 0.0)}
    assert disagreeing_cells({"a": (a,), "b": (b,)}, apart, 0.05) == 0
