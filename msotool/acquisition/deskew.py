"""Motion compensation of a rotating lidar's sweep (deskewing).

A spinning lidar takes its beams one after another over a sweep (0.1-0.2 s for an RPLIDAR or an LDS-01),
so a robot turning at 1 rad/s warps a scan by up to 8° between its first and last beam. Each beam's point
is moved to where the sensor was at the middle of the sweep, with the wheels' motion over it (constant
velocity across one sweep). The beams' order in time is not reliable: REP 117's LaserScan takes them from
``angle_min`` up, but some drivers publish them reversed (the TurtleBot4 bag's RPLIDAR driver does, with a
positive ``time_increment``), so the direction is taken from the data where the settings leave it to
``auto``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import se2

MIN_WARP_CHANGE_RAD = math.radians(0.5)  # a change of warp less than this says nothing about the direction
DIRECTION_PAIRS = 30  # scan pairs compared, those whose warp changes most
# a direction is taken where chance would split the pairs so unevenly less often than this
DIRECTION_SIGNIFICANCE = 0.01


@dataclass(frozen=True)
class Sweep:
    """How one scan's beams were taken: each beam's time from the sweep's middle, and the base's velocity
    over the sweep (vx, vy m/s, w rad/s, in its own frame)."""

    beam_times_s: np.ndarray  # [B]
    velocity: np.ndarray  # [3]


def beam_times(beams: int, time_increment_s: float, direction: int) -> np.ndarray:
    """Each beam's time (s) from the middle of the sweep, ``direction`` +1 if the beams were taken from
    ``angle_min`` up (REP 117), -1 if from the last down."""
    return direction * time_increment_s * (np.arange(beams, dtype=np.float64) - 0.5 * (beams - 1))


def deskew(xy: np.ndarray, times_s: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """Points [..., B, 2] (base frame, one per beam) moved to the base's pose at the sweep's middle, the
    base moving at ``velocity`` [..., 3] (vx, vy m/s, w rad/s in its own frame; one per scan): each point
    goes through the motion from the middle to its own beam's time."""
    v = np.asarray(velocity)[..., None, :]
    th = v[..., 2] * times_s
    c, s = np.cos(th), np.sin(th)
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([c * x - s * y + v[..., 0] * times_s, s * x + c * y + v[..., 1] * times_s], axis=-1)


@dataclass(frozen=True)
class Deskewing:
    """How a topic's scans are deskewed: each beam's time from its sweep's middle, and the base's velocity
    over each scan's sweep [N, 3]."""

    beam_times_s: np.ndarray  # [B]
    velocities: np.ndarray  # [N, 3]

    def sweep(self, i: int) -> Sweep:
        return Sweep(self.beam_times_s, self.velocities[i])

    def polar(
        self, first: int, ranges: np.ndarray, angles: np.ndarray, mount: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Scans ``first``, ``first`` + 1, ... (ranges [n, B] at ``angles`` [B], in the frame of a lidar at
        ``mount`` on the base) as seen from the lidar's pose at their sweeps' middles: (ranges, angles)
        [n, B] each. A beam without a return keeps its range and turns with the base."""
        r = np.asarray(ranges, dtype=np.float64)
        v = self.velocities[first : first + len(r)]
        finite = np.isfinite(r)
        rr = np.where(finite, r, 0.0)
        c, s = math.cos(mount[2]), math.sin(mount[2])
        ex, ey = rr * np.cos(angles), rr * np.sin(angles)  # the returns in the lidar's frame, then the base's
        base = np.stack([mount[0] + c * ex - s * ey, mount[1] + s * ex + c * ey], axis=-1)
        moved = deskew(base, self.beam_times_s, v)
        mx, my = moved[..., 0] - mount[0], moved[..., 1] - mount[1]
        lx, ly = c * mx + s * my, -s * mx + c * my  # back in the lidar's frame at the sweep's middle
        seen = angles[None, :] + se2.wrap(np.arctan2(ly, lx) - angles[None, :])
        out_r = np.where(finite, np.hypot(lx, ly), r).astype(np.asarray(ranges).dtype)
        return out_r, np.where(finite, seen, angles[None, :] + v[:, 2:3] * self.beam_times_s[None, :])


def sweep_velocities(
    middles_s: np.ndarray, sweep_s: float, wheel_stamps: np.ndarray, wheel_poses: np.ndarray
) -> np.ndarray:
    """The base's velocity [N, 3] (own frame) over each sweep, centred on ``middles_s`` (the scans' times on
    the wheels' clock): the wheels' motion over the sweep's span (at least 20 ms, against the encoders'
    ticks)."""
    half = 0.5 * max(sweep_s, 0.02)
    before = se2.interpolate(middles_s - half, wheel_stamps, wheel_poses)
    after = se2.interpolate(middles_s + half, wheel_stamps, wheel_poses)
    return se2.between(before, after) / (2.0 * half)


def warp_changes(velocities: np.ndarray, sweep_s: float) -> np.ndarray:
    """How much (rad) the warp of each scan's sweep differs from the previous scan's [N-1]: the change in the
    turn over a sweep. Two scans warped alike (a robot spinning at a steady rate) fit each other either
    way, turned as a whole; only a change in the turn rate tells the directions apart."""
    return np.abs(np.diff(velocities[:, 2])) * sweep_s


def direction_vote(forward: np.ndarray, reverse: np.ndarray) -> int:
    """+1 or -1 where the scan pairs agree on which direction fits them better (the match scores of each
    pair deskewed both ways) beyond chance (a two-sided sign test), 0 where they do not."""
    decided = forward != reverse
    n = int(decided.sum())
    wins = int((forward[decided] > reverse[decided]).sum())
    if n == 0 or sign_test_p(wins, n) >= DIRECTION_SIGNIFICANCE:
        return 0
    return 1 if 2 * wins > n else -1


def sign_test_p(wins: int, n: int) -> float:
    """Two-sided p-value of ``wins`` of ``n`` under a fair coin."""
    k = min(wins, n - wins)
    return min(1.0, 2.0 * sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n)
