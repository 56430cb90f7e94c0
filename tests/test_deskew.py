"""Deskewing a rotating lidar's sweep: scans cast beam by beam from a moving robot in a walled room."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msotool import se2
from msotool.acquisition.deskew import (
    Deskewing,
    Sweep,
    beam_times,
    direction_vote,
    sign_test_p,
    sweep_velocities,
)
from msotool.acquisition.laser_odometry import sweep_direction
from msotool.acquisition.submap import scan_points
from msotool.config import AcquisitionSettings
from msotool.model import Scans

BEAMS = 360
SWEEP_S = 0.2  # an LDS-01 at 5 Hz: one turn of the head per scan
DT = SWEEP_S / BEAMS
ANGLES = np.arange(BEAMS) * (2 * math.pi / BEAMS)
# an 8 x 5 m room with a pillar and a cupboard (segments x0 y0 x1 y1): no two poses see the same
WALLS = np.array(
    [
        [0, 0, 8, 0], [8, 0, 8, 5], [8, 5, 0, 5], [0, 5, 0, 0],
        [5, 1, 5.6, 1], [5.6, 1, 5.6, 1.6], [5.6, 1.6, 5, 1.6], [5, 1.6, 5, 1],
        [1, 4, 2.5, 4], [2.5, 4, 2.5, 4.6],
    ],
    dtype=np.float64,
)  # fmt: skip


def _cast(origins: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """Range of each beam [B] from its own origin [B, 2] along its own heading [B] to the nearest wall."""
    d = np.column_stack([np.cos(headings), np.sin(headings)])[:, None, :]
    a, b = WALLS[None, :, :2], WALLS[None, :, 2:]
    e = b - a
    w = a - origins[:, None, :]
    den = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[..., 1] - w[..., 1] * e[..., 0]) / den
        u = (w[..., 0] * d[..., 1] - w[..., 1] * d[..., 0]) / den
    hit = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    return np.where(hit, t, np.inf).min(axis=1)


def _pose(t: float, v: float, w: float) -> np.ndarray:
    """The robot on a circle from (4, 2.5, 0): forward ``v`` m/s, turning ``w`` rad/s."""
    if abs(w) < 1e-12:
        return np.array([4.0 + v * t, 2.5, 0.0])
    return np.array([4.0 + v / w * math.sin(w * t), 2.5 - v / w * (math.cos(w * t) - 1.0), w * t])


def _scan(mid_s: float, v: float, w: float, direction: int) -> np.ndarray:
    """One sweep centred on ``mid_s``, its beams taken from the first up (+1) or from the last down."""
    times = mid_s + beam_times(BEAMS, DT, direction)
    poses = np.array([_pose(t, v, w) for t in times])
    return _cast(poses[:, :2], poses[:, 2] + ANGLES).astype(np.float32)


def _wandering(turn_rad_s: float) -> tuple[np.ndarray, np.ndarray]:
    """A robot's true poses every millisecond for 10 s: 0.15 m/s forward, turning one way then the other
    (``turn_rad_s`` at most), from (4, 2.5, 0)."""
    t = np.arange(0.0, 10.0, 0.001)
    yaw = turn_rad_s / 1.1 * (1.0 - np.cos(1.1 * t))
    x = 4.0 + np.concatenate([[0.0], np.cumsum(0.15 * np.cos(yaw[:-1]) * 0.001)])
    y = 2.5 + np.concatenate([[0.0], np.cumsum(0.15 * np.sin(yaw[:-1]) * 0.001)])
    return t, np.column_stack([x, y, yaw])


def _sweep(truth: tuple[np.ndarray, np.ndarray], mid_s: float, direction: int) -> np.ndarray:
    poses = se2.interpolate(mid_s + beam_times(BEAMS, DT, direction), *truth)
    return _cast(poses[:, :2], poses[:, 2] + ANGLES).astype(np.float32)


def _off_the_walls(xy: np.ndarray, pose: np.ndarray) -> float:
    """Mean distance (m) of base-frame points, placed at ``pose``, to the nearest wall."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    p = np.column_stack([pose[0] + c * xy[:, 0] - s * xy[:, 1], pose[1] + s * xy[:, 0] + c * xy[:, 1]])
    a, e = WALLS[None, :, :2], WALLS[None, :, 2:] - WALLS[None, :, :2]
    u = np.clip(((p[:, None, :] - a) * e).sum(-1) / (e * e).sum(-1), 0.0, 1.0)
    return float(np.linalg.norm(a + u[..., None] * e - p[:, None, :], axis=-1).min(axis=1).mean())


def _points(ranges: np.ndarray, sweep: Sweep | None) -> np.ndarray:
    return scan_points(ranges, ANGLES, 0.1, 20.0, np.zeros(3), 0.01, sweep).xy


def test_a_turning_sweep_is_put_back_where_the_walls_are() -> None:
    v, w = 0.2, 1.0  # 11° of turn over the sweep
    ranges = _scan(1.0, v, w, direction=-1)
    mid = _pose(1.0, v, w)
    velocity = np.array([v, 0.0, w])
    skewed = _off_the_walls(_points(ranges, None), mid)
    right = _off_the_walls(_points(ranges, Sweep(beam_times(BEAMS, DT, -1), velocity)), mid)
    wrong = _off_the_walls(_points(ranges, Sweep(beam_times(BEAMS, DT, 1), velocity)), mid)
    assert skewed > 0.04  # 6 cm on average, 0.3 m at the far end of the room
    assert right < 0.002  # the constant-velocity model is exact on a circle, up to its first order
    assert wrong > 1.8 * skewed  # the wrong order doubles the warp


def _told(turn_rad_s: float, direction: int) -> int:
    """The direction ``sweep_direction`` tells from 40 scans at 5 Hz of a wandering robot, stamped at their
    sweeps' middles and declared taken first to last, the wheels exact."""
    truth = _wandering(turn_rad_s)
    stamps = 0.5 + 0.2 * np.arange(40)
    ranges = np.stack([_sweep(truth, t, direction) for t in stamps])
    scans = Scans(stamps, (stamps * 1e9).astype(np.int64), ranges, 0.0, 2 * math.pi / BEAMS, 0.1, 20.0,
                  time_increment_s=DT)  # fmt: skip
    wheels = se2.interpolate(stamps, *truth)
    velocities = sweep_velocities(stamps, SWEEP_S, *truth)
    s = AcquisitionSettings()
    order = np.arange(len(scans))
    return sweep_direction(scans, order, (0.0, 0.0, 0.0), s.scanmatch, s.resolution_m, wheels, velocities)


@pytest.mark.parametrize("direction", [1, -1])
def test_the_beams_order_in_time_is_told_by_the_matches(direction: int) -> None:
    assert _told(1.2, direction) == direction


def test_a_robot_that_never_turns_leaves_the_order_untold() -> None:
    assert _told(0.0, -1) == 0


def test_the_vote_needs_more_than_chance() -> None:
    assert sign_test_p(8, 8) < 0.01 and sign_test_p(7, 8) > 0.01
    better, worse = np.ones(30), np.zeros(30)
    assert direction_vote(better, worse) == 1 and direction_vote(worse, better) == -1
    split = np.arange(30) % 2 == 0
    assert direction_vote(split.astype(float), (~split).astype(float)) == 0
    assert direction_vote(better, better) == 0  # ties tell nothing


def test_the_map_sees_a_deskewed_sweep_from_its_middle() -> None:
    v, w = 0.2, 1.0
    ranges = _scan(1.0, v, w, direction=-1)
    ranges[::7] = np.inf  # no-returns turn with the base, and keep their range
    deskewing = Deskewing(beam_times(BEAMS, DT, -1), np.array([[v, 0.0, w]]))
    mount = np.array([0.0, 0.0, 0.0])
    r, a = deskewing.polar(0, ranges[None, :], ANGLES, mount)
    ok = np.isfinite(r[0])
    xy = np.column_stack([r[0] * np.cos(a[0]), r[0] * np.sin(a[0])])[ok]
    assert _off_the_walls(xy, _pose(1.0, v, w)) < 0.002
    assert np.all(np.isinf(r[0, ::7]))
    np.testing.assert_allclose(a[0, ::7], ANGLES[::7] + w * beam_times(BEAMS, DT, -1)[::7])
