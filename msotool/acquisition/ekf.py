"""EKF fusion of wheel odometry and laser odometry over the robot's pose, with a stochastic clone.

The state is the pose now and a clone of the pose at the last scan (:class:`Layout`). Predict: the wheels'
increment between two event times, with its measured variance; an increment no robot makes in that time (a
glitch: the MIT CSAIL log's raw odometry turns 85° in 0.2 s) predicts nothing and only widens the prior.
Correct, per scan: the laser's motion since the scan it was matched from (the previous one, unless that
one's match failed), which measures the pose against the clone with the right cross-covariances; then the
clone moves to the pose.

The EKF never follows a laser that disagrees with everything else (:class:`Consistency`): a match beyond
the Mahalanobis gate is dropped, and so is every match while the laser has disagreed with the wheels over
the last window of scans more than their covariances allow. A laser that keeps disagreeing with itself
consistent across several scans (the wheels slipping on a smooth floor) is taken with the prior widened.
And a single laser step that jumps where the wheels roll smoothly on is dropped (:func:`laser_jumps`): of
two sensors that disagree, the one whose own motion jumps is the wrong one.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from .. import se2
from ..config import EkfSettings

SANE_VAR_MAX = 1e6
GLITCH_STD = (1.0, 1.0, math.pi)  # m, m, rad: the prior's widening over an implausible wheel increment
JUMP_MIN_M = 0.05  # a laser step's jump smaller than a map cell bends no map
SPIKE = 0.5  # a step departs from both neighbours by this share of its disagreement: a spike
JUMP_TYPICAL = 10.0  # a jump disagrees with the wheels this many times more than the median step does


class Layout:
    """Where each part of the state sits: the pose now, and its clone at the last scan."""

    pose = slice(0, 3)
    clone = slice(3, 6)
    dim = 6


STATE = Layout()


def sane_variances(cov: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Diagonals of covariance matrices [N, k, k], with the fallback where the message's are not usable
    (all zero, non-finite, negative or ≥ 1e6, which ROS uses for 'unknown')."""
    d = np.diagonal(cov, axis1=1, axis2=2).astype(np.float64)
    bad = ~np.isfinite(d).all(axis=1) | (d <= 0).any(axis=1) | (d >= SANE_VAR_MAX).any(axis=1)
    out = d.copy()
    out[bad] = fallback
    return out


@dataclass(frozen=True)
class Wheels:
    """Wheel odometry as the EKF takes it."""

    stamps: np.ndarray  # [N] ascending
    poses: np.ndarray  # [N, 3]
    inc_var: np.ndarray  # [N-1, 3] variance of each increment: body x, body y, yaw
    plausible: np.ndarray | None = None  # bool [N-1]: increments a robot can make (None: all)


@dataclass(frozen=True)
class LaserMatches:
    """Per scan: its pose relative to an earlier scan's (``keyframe``), as laser odometry measured it."""

    stamps: np.ndarray  # [M] ascending, unique
    keyframe: np.ndarray  # int [M]: the scan matched against (itself: no measurement)
    relative: np.ndarray  # [M, 3] pose in the keyframe's base frame
    relative_cov: np.ndarray  # [M, 3, 3] in the keyframe's frame
    relative_ok: np.ndarray  # bool [M]


@dataclass(frozen=True)
class EkfResult:
    stamps: np.ndarray  # [K] every event time (odometry and measurements), ascending, unique
    poses: np.ndarray  # [K, 3]
    accepted: int
    gated: int


@dataclass(frozen=True)
class Relative:
    """The measurement of the pose against the clone: z = clone⁻¹ ⊕ pose."""

    z: np.ndarray
    R: np.ndarray

    def h(self, x: np.ndarray) -> np.ndarray:
        return se2.between(x[STATE.clone], x[STATE.pose])

    def H(self, x: np.ndarray) -> np.ndarray:
        c, p = x[STATE.clone], x[STATE.pose]
        ct, st = math.cos(c[2]), math.sin(c[2])
        rt = np.array([[ct, st], [-st, ct]])
        d = p[:2] - c[:2]
        jac = np.zeros((3, STATE.dim))
        jac[:2, 0:2] = rt
        jac[2, 2] = 1.0
        jac[:2, 3:5] = -rt
        jac[:2, 5] = [-st * d[0] + ct * d[1], -ct * d[0] - st * d[1]]
        jac[2, 5] = -1.0
        return jac


Innovation = tuple[np.ndarray, np.ndarray, np.ndarray]  # y, H, S: residual, Jacobian, its covariance


@dataclass
class Filter:
    """Mean and covariance over :data:`STATE`."""

    x: np.ndarray = field(default_factory=lambda: np.zeros(STATE.dim))
    P: np.ndarray = field(default_factory=lambda: np.eye(STATE.dim) * 1e-12)

    def predict(self, inc: np.ndarray, inc_var: np.ndarray) -> None:
        """Move the pose by a body-frame increment with variances (body x, body y, yaw)."""
        p = self.x[STATE.pose]
        c, s = math.cos(p[2]), math.sin(p[2])
        # P ← F P Fᵀ + Q written out: F is the identity but for d(x, y)/d(yaw), and Q = G diag(var) Gᵀ
        # with G the yaw's rotation; as 6 × 6 matrix products this was most of the filter's time
        a, b = -s * inc[0] - c * inc[1], c * inc[0] - s * inc[1]
        P = self.P
        P[0] += a * P[2]
        P[1] += b * P[2]
        P[:, 0] += a * P[:, 2]
        P[:, 1] += b * P[:, 2]
        vx, vy, vyaw = (float(v) for v in inc_var)
        cross = c * s * (vx - vy)
        P[0, 0] += c * c * vx + s * s * vy
        P[1, 1] += s * s * vx + c * c * vy
        P[0, 1] += cross
        P[1, 0] += cross
        P[2, 2] += vyaw
        self.x[STATE.pose] = se2.compose(p, inc)

    def innovation(self, m: Relative) -> Innovation:
        H = m.H(self.x)
        y = m.z - m.h(self.x)
        y[2] = float(se2.wrap(y[2]))
        return y, H, H @ self.P @ H.T + m.R

    def update(self, m: Relative, innovation: Innovation | None = None) -> None:
        """Correct with ``m`` (its :meth:`innovation`, if already computed at this state)."""
        y, H, S = innovation if innovation is not None else self.innovation(m)
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ y
        self.x[2] = float(se2.wrap(self.x[2]))
        ikh = np.eye(STATE.dim) - K @ H
        self.P = ikh @ self.P @ ikh.T + K @ m.R @ K.T  # Joseph form: stays symmetric positive

    def clone(self) -> None:
        """The clone becomes the current pose (with its covariance and cross-covariances)."""
        self.x[STATE.clone] = self.x[STATE.pose]
        self.P[STATE.clone, :] = self.P[STATE.pose, :]
        self.P[:, STATE.clone] = self.P[:, STATE.pose]

    def widen(self, std: np.ndarray) -> None:
        self.P[STATE.pose, STATE.pose] += np.diag(np.asarray(std, dtype=np.float64) ** 2)


@dataclass
class Consistency:
    """Which laser matches the EKF takes: the gate, the window test and the slip rule."""

    gate_chi2: float
    window: int
    window_chi2: float
    recent: deque[float] = field(default_factory=deque)
    disagreeing: int = 0

    def judge(self, d2: float) -> str:
        """'take', 'drop' or 'slip' (take it, the prior widened) for a match of squared distance d2."""
        self.recent.append(min(d2, 4 * self.gate_chi2))
        if len(self.recent) > self.window:
            self.recent.popleft()
        if d2 <= self.gate_chi2:
            self.disagreeing = 0
            # agreeing now, yet the window as a whole says the laser drifts away from the wheels
            if len(self.recent) == self.window and sum(self.recent) > self.window_chi2:
                return "drop"
            return "take"
        self.disagreeing += 1
        return "slip" if self.disagreeing >= SLIP_SCANS else "drop"


SLIP_SCANS = 3  # matches in a row beyond the gate, consistent among themselves: the wheels slipped


def _departures(steps: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """How far each planar step [N, 2] departs from each neighbour's at the same speed, [N, 2] (before,
    after; NaN at the ends and beside a missing step)."""
    v = steps / dt[:, None]
    change = np.hypot(*(v[1:] - v[:-1]).T)
    out = np.full((len(v), 2), np.nan)
    out[1:, 0] = change * dt[1:]
    out[:-1, 1] = change * dt[:-1]
    return out


def laser_jumps(
    laser: LaserMatches, wheels_at_scans: np.ndarray, inside: np.ndarray, horizon: int
) -> np.ndarray:
    """Scans whose laser step (from the scan before) is the odd one out in translation, bool [M]: it
    disagrees with the wheels' step over the same interval by far more than is usual for this robot
    (:data:`JUMP_TYPICAL` times the median, at least :data:`JUMP_MIN_M`), the wheels ran smoothly across
    it (their step departs from neither neighbour's by :data:`SPIKE` of the disagreement), and the laser
    spiked (its step departs from both by that much: where a wheel slip sets in, the laser's step is
    its next one's, and where the wheels stall and catch up, theirs jump).

    A match that locks onto a passing robot for one scan jumps where the wheels roll on; a bursty
    odometry (the MIT CSAIL log's stalls and catch-ups) jumps where the laser glides, and keeps its laser.
    Yaw is not judged: there the wheels are at their worst, and a laser snapping back onto the walls (a
    yaw jump the wheels do not show) is right on real logs. ``inside``: the scans within the wheels' span.
    """
    m = len(laser.stamps)
    jumps = np.zeros(m, dtype=bool)
    idx = np.arange(1, m)
    step_ok = laser.relative_ok[1:] & (laser.keyframe[1:] == idx - 1) & inside[1:] & inside[:-1]
    if m < 3 or not step_ok.any():
        return jumps
    dt = np.maximum(np.diff(laser.stamps), 1e-6)
    lsteps = np.where(step_ok[:, None], laser.relative[1:, :2], np.nan)
    wsteps = se2.between(wheels_at_scans[:-1], wheels_at_scans[1:])
    e = se2.between(wsteps, np.column_stack([lsteps, laser.relative[1:, 2]]))
    d = np.hypot(e[:, 0], e[:, 1])
    big = d > max(JUMP_MIN_M, JUMP_TYPICAL * float(np.nanmedian(d)))
    with np.errstate(invalid="ignore"):
        smooth = _departures(wsteps[:, :2], dt).max(axis=1) < SPIKE * d
        spike = _departures(lsteps, dt).min(axis=1) > SPIKE * d
        jumps[1:] = big & smooth & spike
    heading = wheels_at_scans[1:, 2]
    away = (
        np.column_stack([np.cos(heading), np.sin(heading)]) * e[:, :1]
        + np.column_stack([-np.sin(heading), np.cos(heading)]) * e[:, 1:2]
    )
    jumps[1:] &= ~_undone(jumps[1:], away, horizon)
    return jumps


def _undone(jumps: np.ndarray, away: np.ndarray, horizon: int) -> np.ndarray:
    """The jumps that the laser's disagreement over the ``horizon`` steps before or after takes back by
    half or more (bool [N]; ``away``: each step's disagreement in the world frame, [N, 2], NaN where
    unknown). A scan-to-map match errs in position against its map, not in motion: where it jumps off
    and comes back, in one step or in several, the steps between are right, and dropping the jump
    alone would keep the way back as an error of its own."""
    n = len(jumps)
    run = np.vstack([np.zeros((1, 2)), np.cumsum(np.nan_to_num(away), axis=0)])  # run[k]: away[:k] summed
    out = np.zeros(n, dtype=bool)
    for a in np.flatnonzero(jumps):
        end = min(int(a) + 1 + horizon, n)
        after = run[a + 2 : end + 1] - run[a + 1]  # away[a+1 : m] for each m
        before = run[a] - run[max(a - horizon, 0) : a]  # away[m : a] for each m
        taken_back = np.vstack([after, before]) @ away[a]
        out[a] = len(taken_back) > 0 and float(taken_back.min()) <= -0.5 * float(away[a] @ away[a])
    return out


@dataclass(frozen=True)
class WheelSteps:
    """The wheels' part of each prediction, per event interval i-1 → i (at index i; index 0 unused)."""

    inc: np.ndarray  # [K, 3] the wheels' body-frame increment
    var: np.ndarray  # [K, 3] its variance (body x, body y, yaw)
    plausible: np.ndarray  # bool [K]: an increment a robot can make
    inside: np.ndarray  # bool [K]: the interval lies within the wheels' span


def wheel_steps(wheels: Wheels, odom_at: np.ndarray, t: np.ndarray) -> WheelSteps:
    """Every interval's wheel increment, with its variance (the message interval's share of it) and
    whether every message interval it spans is plausible."""
    ws, n = wheels.stamps, len(t)
    inc = np.zeros((n, 3))
    inc[1:] = se2.between(odom_at[:-1], odom_at[1:])
    k = np.clip(np.searchsorted(ws, t, side="left") - 1, 0, len(wheels.inc_var) - 1)
    dt = np.diff(t, prepend=t[:1])
    var = wheels.inc_var[k] * (dt / np.maximum(ws[k + 1] - ws[k], 1e-9))[:, None]
    inside = np.zeros(n, dtype=bool)
    inside[1:] = (ws[0] <= t[:-1]) & (t[1:] <= ws[-1])
    plausible = np.ones(n, dtype=bool)
    if wheels.plausible is not None and n > 1:
        # the message intervals from the one holding t[i-1] to the one reaching t[i] (at least one)
        k0 = np.searchsorted(ws, t[:-1], side="right") - 1
        k1 = np.searchsorted(ws, t[1:], side="left")
        lo = np.clip(k0, 0, None)
        hi = np.clip(np.maximum(k1, k0 + 1), 0, len(wheels.plausible))
        bad = np.concatenate([[0], np.cumsum(~wheels.plausible)])
        plausible[1:] = (hi <= lo) | (bad[np.maximum(hi, lo)] == bad[lo])
    return WheelSteps(inc, var, plausible, inside)


def _laser_step(laser: LaserMatches, j: int, clone_of: int) -> Relative | None:
    """The laser's measurement at scan j, where it is against the scan the clone holds."""
    ref = int(laser.keyframe[j])
    if not laser.relative_ok[j] or ref != clone_of or ref == j:
        return None
    return Relative(laser.relative[j], laser.relative_cov[j])


def run_ekf(
    settings: EkfSettings,
    warnings: Counter[str],
    wheels: Wheels | None = None,
    laser: LaserMatches | None = None,
) -> EkfResult:
    """Fuse wheel odometry with laser matches: predict → laser update → clone, per event time."""
    have_wheels = wheels is not None and len(wheels.stamps) >= 2
    times = [a.stamps for a in (wheels if have_wheels else None, laser) if a is not None and len(a.stamps)]
    if not times:
        return EkfResult(np.zeros(0), np.zeros((0, 3)), 0, 0)
    t = np.unique(np.concatenate(times))
    odom_at = se2.interpolate(t, wheels.stamps, wheels.poses) if have_wheels and wheels else None
    slot = np.full(len(t), -1, dtype=np.int64)
    anchor = np.zeros(0, dtype=bool)
    if laser is not None and len(laser.stamps):
        slot[np.searchsorted(t, laser.stamps)] = np.arange(len(laser.stamps))
        # the scans later ones are measured against (a scan whose match failed is not one)
        anchor = np.append(laser.keyframe[1:] == np.arange(len(laser.stamps) - 1), True)
    jumps = np.zeros(len(slot), dtype=bool)
    if odom_at is not None and wheels is not None and laser is not None and len(laser.stamps):
        inside = (laser.stamps >= wheels.stamps[0]) & (laser.stamps <= wheels.stamps[-1])
        at_scans = odom_at[np.searchsorted(t, laser.stamps)]
        jumps = laser_jumps(laser, at_scans, inside, settings.consistency_scans)
    steps = wheel_steps(wheels, odom_at, t) if odom_at is not None and wheels is not None else None
    clone_of = -1
    f = Filter()
    judge = Consistency(settings.gate_chi2, settings.consistency_scans, settings.consistency_chi2)
    out = np.zeros((len(t), 3))
    accepted = gated = 0
    for i in range(len(t)):
        if i > 0:
            _predict(f, steps, float(t[i] - t[i - 1]), i, settings, warnings)
        j = int(slot[i])
        m = _laser_step(laser, j, clone_of) if laser is not None and j > 0 else None
        if m is not None:
            taken = _correct(f, m, judge if odom_at is not None else None, bool(jumps[j]), warnings)
            accepted += taken
            gated += not taken
        if j >= 0 and anchor[j]:
            f.clone()
            clone_of = j
        out[i] = f.x[STATE.pose]
    return EkfResult(t, out, accepted, gated)


def _correct(f: Filter, m: Relative, judge: Consistency | None, jumped: bool, warnings: Counter[str]) -> bool:
    """Update with one laser match unless the consistency rules drop it (no judge: no wheels to judge
    it against); whether it was taken."""
    y, H, S = f.innovation(m)
    verdict = judge.judge(float(y @ np.linalg.solve(S, y))) if judge is not None else "take"
    if verdict == "drop":
        warnings["ekf: laser match inconsistent with the wheels, dropped"] += 1
        return False
    if jumped:  # within the gate, but the odd one out of the two sensors' own motion
        warnings["ekf: laser step jumped where the wheels ran smoothly, dropped"] += 1
        return False
    if verdict == "slip":
        warnings["ekf: laser kept disagreeing with the wheels: they slipped, prior widened"] += 1
        f.widen(np.abs(y))
    f.update(m, None if verdict == "slip" else (y, H, S))  # a widened prior has its own
    return True


def _predict(
    f: Filter, steps: WheelSteps | None, dt: float, i: int, settings: EkfSettings, warnings: Counter[str]
) -> None:
    if steps is None or not steps.inside[i]:
        # no wheels here: stand still with a widening prior (the laser moves the pose)
        q = np.array(
            [settings.process_std_xy_m**2, settings.process_std_xy_m**2, settings.process_std_yaw_rad**2]
        )
        f.predict(np.zeros(3), q * max(dt, 0.0) + np.array([1.0, 1.0, 0.25]) * max(dt, 0.0))
        return
    if steps.plausible[i]:
        f.predict(steps.inc[i], steps.var[i])
    else:
        warnings["ekf: implausible wheel increment, not used"] += 1
        f.predict(np.zeros(3), np.asarray(GLITCH_STD) ** 2)
