"""EKF over (x, y, yaw, v, w), the map's drift and a keyframe clone, on filterpy's ExtendedKalmanFilter.

Predict: the wheel odometry's pose increment between two event times (or constant velocity where there
is none). Correct, per scan, with up to two laser measurements:

- the keyframe match: the scan's pose relative to its keyframe. The keyframe's fused pose is a clone in
  the state (stochastic cloning), so the match measures the motion since the keyframe with the right
  cross-covariances, and drift grows only where the keyframe changes;
- the map match (scan-to-map), an absolute pose in the map frame, read through a map-drift state: the
  robot's own map drifts slowly as it is built, so a map match tells the pose plus that drift. The drift
  is a random walk (``map_drift_std_*``) of a rigid error of the map where the robot is: its yaw also
  turns the robot's motion through the map, so the drift's x, y move by (R(drift yaw) - I) times each
  displacement (a map built turned by a few mrad puts the robot off sideways as it drives, as a chained
  odometry's yaw error does). Wheels that do not drift then keep the pose, and a turned map goes into the
  drift state as one yaw rather than into the pose's yaw, the one other explanation of both its yaw and
  its growing sideways offset.

A measurement beyond the Mahalanobis gate is judged by the third opinion: where the map match sides with
the keyframe match, the wheels slipped (the prior is widened and both are taken); where it sides with
the wheels, the keyframe match is wrong (dropped). Without a map match, a match showing less motion than
the wheels is a slip candidate (dropped once, taken the next time with the prior widened), one showing
more is dropped (at most ``MAX_REJECTED`` in a row).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from ..config import EkfSettings
from ..model import wrap_angle
from .scanmatch import between, compose

SANE_VAR_MAX = 1e6
DIM = 11  # x y yaw v w | map drift x y yaw | keyframe clone x y yaw
POSE, DRIFT, CLONE = slice(0, 3), slice(5, 8), slice(8, 11)
MAX_REJECTED = 5  # matches in a row dropped for showing more motion than the wheels; then one is taken
UNOBSERVED_STD = 1.0  # m or rad: a measurement direction this uncertain tells nothing
SLIP_LEVER_M = 0.2  # a rotation counts as this much travel when comparing laser and wheel motion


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


@dataclass(frozen=True)
class LaserMatches:
    """Per scan: its keyframe match and (optionally) its map match."""

    stamps: np.ndarray  # [M] ascending, unique
    keyframe: np.ndarray  # int [M]: the scan matched against (itself: no keyframe measurement)
    relative: np.ndarray  # [M, 3] pose in the keyframe's base frame
    relative_cov: np.ndarray  # [M, 3, 3] in the keyframe's frame
    relative_ok: np.ndarray  # bool [M]
    map_pose: np.ndarray | None = None  # [M, 3] map frame
    map_cov: np.ndarray | None = None  # [M, 3, 3]
    map_ok: np.ndarray | None = None  # bool [M]


@dataclass(frozen=True)
class EkfResult:
    stamps: np.ndarray  # [K] every event time (odometry and measurements), ascending, unique
    poses: np.ndarray  # [K, 3]
    accepted: int
    gated: int


class _Filter(ExtendedKalmanFilter):  # type: ignore[misc]
    """filterpy's EKF with our motion model in ``predict_x`` (the drift and the clone stay put)."""

    def __init__(self) -> None:
        super().__init__(dim_x=DIM, dim_z=3)
        self.increment: np.ndarray | None = None
        self.dt = 0.0

    def predict_x(self, u: object = 0) -> None:
        x = self.x[:, 0]
        before = x[0:2].copy()
        self._move(x)
        # the map is rotated by the drift's yaw where the robot is: moving through it, the robot's map
        # position drifts off its own by that rotation of its motion (as a chained odometry's does)
        x[5:7] += (_rotation(float(x[7]))[:2, :2] - np.eye(2)) @ (x[0:2] - before)

    def _move(self, x: np.ndarray) -> None:
        c, s = math.cos(x[2]), math.sin(x[2])
        if self.increment is not None:
            dx, dy, dth = self.increment
            x[0] += c * dx - s * dy
            x[1] += s * dx + c * dy
            x[2] = float(wrap_angle(x[2] + dth))
            if self.dt > 0:
                x[3] = math.hypot(dx, dy) / self.dt * (1.0 if dx >= 0 else -1.0)
                x[4] = dth / self.dt
        else:
            x[0] += x[3] * c * self.dt
            x[1] += x[3] * s * self.dt
            x[2] = float(wrap_angle(x[2] + x[4] * self.dt))

    def clone_pose(self) -> None:
        """The current pose becomes the keyframe clone (with its covariances)."""
        self.x[CLONE] = self.x[POSE]
        self.P[CLONE, :] = self.P[POSE, :]
        self.P[:, CLONE] = self.P[:, POSE]
        self.P[CLONE, CLONE] = self.P[POSE, POSE]

    def clone_as_matched(self, rel: np.ndarray, cov: np.ndarray) -> None:
        """The clone moved by a match: the keyframe where the laser saw it (old clone ⊕ rel)."""
        k = self.x[CLONE, 0]
        c, s = math.cos(k[2]), math.sin(k[2])
        a = np.eye(DIM)
        a[8, 10] = -s * rel[0] - c * rel[1]
        a[9, 10] = c * rel[0] - s * rel[1]
        jr = _rotation(float(k[2]))
        p = self.P
        p[:] = a @ p @ a.T
        p[CLONE, CLONE] += jr @ cov @ jr.T
        self.x[CLONE, 0] = compose(k, rel)


def _couple_drift(x: np.ndarray, F: np.ndarray, disp: np.ndarray) -> None:
    """The drift rows of the motion Jacobian ``F`` (whose pose rows are set) for a displacement ``disp``
    [2] of the robot: the drift's x, y move by (R(drift yaw) - I) times it (see ``_Filter.predict_x``)."""
    th = float(x[7])
    c, s = math.cos(th), math.sin(th)
    disp_j = F[0:2, :].copy()
    disp_j[0, 0] -= 1.0
    disp_j[1, 1] -= 1.0
    F[5:7, :] += (_rotation(th)[:2, :2] - np.eye(2)) @ disp_j
    F[5:7, 7] += np.array([[-s, -c], [c, -s]]) @ disp


def _h_relative(x: np.ndarray) -> np.ndarray:
    return between(x[CLONE, 0], x[POSE, 0]).reshape(3, 1)


def _hj_relative(x: np.ndarray) -> np.ndarray:
    k, p = x[CLONE, 0], x[POSE, 0]
    c, s = math.cos(k[2]), math.sin(k[2])
    dx, dy = p[0] - k[0], p[1] - k[1]
    h = np.zeros((3, DIM))
    h[0, 0], h[0, 1], h[1, 0], h[1, 1] = c, s, -s, c
    h[0, 8], h[0, 9], h[1, 8], h[1, 9] = -c, -s, s, -c
    h[0, 10] = -s * dx + c * dy
    h[1, 10] = -c * dx - s * dy
    h[2, 2], h[2, 10] = 1.0, -1.0
    return h


_H_POSE = np.zeros((3, DIM))
_H_POSE[:, POSE] = np.eye(3)
_H_MAP = _H_POSE.copy()
_H_MAP[:, DRIFT] = np.eye(3)


def _h_pose(x: np.ndarray) -> np.ndarray:
    return x[POSE]  # a state column [DIM, 1] gives [3, 1], a flat state [3]


def _h_map(x: np.ndarray) -> np.ndarray:
    return x[POSE] + x[DRIFT]


def _residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    y = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    y[2] = wrap_angle(y[2])
    return y


def _mahalanobis2(y: np.ndarray, s: np.ndarray) -> float:
    return float(y.ravel() @ np.linalg.solve(s, y.ravel()))


def _rotation(yaw: float) -> np.ndarray:
    """The planar pose rotation by ``yaw`` ([3, 3]: x, y rotated, yaw kept)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _observed(y: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """The part of an innovation [3] that a measurement with covariance ``cov`` observes: its components
    along directions the measurement leaves unconstrained (a corridor's axis, std ≥ UNOBSERVED_STD) are
    removed, so a degenerate match cannot widen the prior along what it never measured."""
    evals, evecs = np.linalg.eigh(cov)
    seen = evecs[:, evals < UNOBSERVED_STD**2]
    return np.asarray(seen @ (seen.T @ np.asarray(y, dtype=np.float64).ravel()))


def _less_motion(rel: np.ndarray, wheel_rel: np.ndarray, cov: np.ndarray) -> bool:
    """Whether the laser saw less motion than the wheels report (what a slip looks like: the wheels
    turn, the robot does not move), along the directions the match (covariance ``cov``) observes: along
    a corridor's axis a degenerate match took the wheels' own motion."""
    rel, wheel_rel = _observed(rel, cov), _observed(wheel_rel, cov)
    laser = math.hypot(rel[0], rel[1]) + SLIP_LEVER_M * abs(rel[2])
    wheels = math.hypot(wheel_rel[0], wheel_rel[1]) + SLIP_LEVER_M * abs(wheel_rel[2])
    return laser < wheels


def _increment_var(wheels: Wheels, t: float, dt: float) -> np.ndarray:
    """The variance (body x, body y, yaw) of the wheels' increment over the ``dt`` before ``t``: the
    share ``dt`` is of the odometry interval it falls in."""
    k = int(np.searchsorted(wheels.stamps, t, side="left")) - 1
    k = min(max(k, 0), len(wheels.inc_var) - 1)
    frac = dt / max(float(wheels.stamps[k + 1] - wheels.stamps[k]), 1e-9)
    return np.asarray(wheels.inc_var[k] * frac)


def _predict(
    f: _Filter, dt: float, inc: np.ndarray | None, inc_var: np.ndarray | None, settings: EkfSettings
) -> None:
    """Move the filter over ``dt`` by the wheels' increment ``inc`` (body x, y, yaw, with variances
    ``inc_var``), or at constant velocity where there is none (None)."""
    yaw = float(f.x[2, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    rot = _rotation(yaw)[:2, :2]
    F = np.eye(DIM)
    Q = np.zeros((DIM, DIM))
    drift_q = np.array([settings.map_drift_std_m**2] * 2 + [settings.map_drift_std_rad**2])
    Q[DRIFT, DRIFT] = np.diag(drift_q * dt)
    f.increment, f.dt = inc, dt
    if inc is not None and inc_var is not None:
        F[0, 2] = -s * inc[0] - c * inc[1]
        F[1, 2] = c * inc[0] - s * inc[1]
        F[3, 3] = F[4, 4] = 0.0
        Q[:2, :2] = rot @ np.diag(inc_var[:2]) @ rot.T
        Q[2, 2] = inc_var[2]
        Q[3, 3] = settings.odom_std_v**2
        Q[4, 4] = settings.odom_std_w**2
    else:
        v = float(f.x[3, 0])
        F[0, 2], F[0, 3] = -s * v * dt, c * dt
        F[1, 2], F[1, 3] = c * v * dt, s * dt
        F[2, 4] = dt
        Q[0, 0] = Q[1, 1] = settings.process_std_xy_m**2 * dt
        Q[2, 2] = settings.process_std_yaw_rad**2 * dt
        Q[3, 3] = settings.process_std_v**2 * dt
        Q[4, 4] = settings.process_std_w**2 * dt
    if dt > 0:
        # the robot's displacement in the map frame, which the map's drift turns
        disp = rot @ inc[:2] if inc is not None else float(f.x[3, 0]) * dt * np.array([c, s])
        _couple_drift(f.x[:, 0], F, disp)
        f.F, f.Q = F, Q
        f.predict()


def _stand(f: _Filter, slip: np.ndarray, match_cov: np.ndarray) -> None:
    """Take back the wheels' motion since a slip began (``slip``, map frame) along what a match with
    covariance ``match_cov`` cannot see (a corridor's axis): no sensor says the robot moved there, and a
    slipping robot stands. The yaw is the match's to correct."""
    step = np.array([slip[0], slip[1], 0.0])
    unseen = step - _observed(step, match_cov)
    f.x[0:2, 0] -= unseen[:2]


def _third_opinion(
    f: _Filter,
    z_world: np.ndarray,
    rel_r: np.ndarray,
    map_pose: np.ndarray,
    map_cov: np.ndarray,
    settings: EkfSettings,
) -> str | None:
    """The map match's verdict on a keyframe match beyond the gate (seen at ``z_world``, covariance
    ``rel_r``): "slip" where the map sides with the laser, "bad match" where it sides with the wheels
    (the prediction), None where it sides with neither."""
    m = _residual(map_pose - f.x[DRIFT, 0], z_world)
    sm = rel_r + map_cov + f.P[DRIFT, DRIFT] + f.P[CLONE, CLONE]
    if _mahalanobis2(m, sm) <= settings.gate_chi2:
        return "slip"
    ya = _residual(map_pose, _h_map(f.x[:, 0]))
    if _mahalanobis2(ya, _H_MAP @ f.P @ _H_MAP.T + map_cov) <= settings.gate_chi2:
        return "bad match"
    return None


def run_ekf(
    settings: EkfSettings,
    warnings: Counter[str],
    wheels: Wheels | None = None,
    laser: LaserMatches | None = None,
) -> EkfResult:
    """Fuse wheel odometry with laser matches (see the module docstring)."""
    have_wheels = wheels is not None and len(wheels.stamps) >= 2
    times = [a.stamps for a in (wheels if have_wheels else None, laser) if a is not None and len(a.stamps)]
    if not times:
        return EkfResult(np.zeros(0), np.zeros((0, 3)), 0, 0)
    all_t = np.unique(np.concatenate(times))
    odom_at = None
    inside = np.zeros(len(all_t), dtype=bool)
    if have_wheels:
        assert wheels is not None
        yaw_u = np.unwrap(wheels.poses[:, 2])
        odom_at = np.column_stack(
            [np.interp(all_t, wheels.stamps, wheels.poses[:, k]) for k in (0, 1)]
            + [np.interp(all_t, wheels.stamps, yaw_u)]
        )
        inside = (all_t >= wheels.stamps[0]) & (all_t <= wheels.stamps[-1])
    n_scans = len(laser.stamps) if laser is not None else 0
    slot = np.full(len(all_t), -1, dtype=np.int64)
    is_keyframe = np.zeros(n_scans, dtype=bool)
    if laser is not None and n_scans:
        slot[np.searchsorted(all_t, laser.stamps)] = np.arange(n_scans)
        is_keyframe[laser.keyframe[laser.relative_ok]] = True
        is_keyframe[0] = True
    post = np.zeros((n_scans, 3))  # fused pose at each scan (the fallback reference)
    wheels_at = np.full((n_scans, 3), np.nan)  # the wheel odometry at each scan, where it has one

    f = _Filter()
    f.x = np.zeros((DIM, 1))
    f.P = np.diag([1e-9] * 3 + [1.0, 1.0] + [1e-12] * 3 + [1e-9] * 3)
    out = np.zeros((len(all_t), 3))
    accepted = gated = 0
    gated_run = map_gated_run = rejected_run = 0
    slipping = False
    last_agreed = -1  # the last scan whose keyframe match agreed with the wheels
    gated_event = -1  # the event index of a scan whose match was dropped as a slip candidate
    clone = 0
    for i, t in enumerate(all_t):
        blind = True  # the prediction had no odometry (constant velocity): no evidence to gate with
        if i > 0:
            dt = float(t - all_t[i - 1])
            if odom_at is not None and wheels is not None and inside[i] and inside[i - 1]:
                blind = False
                _predict(f, dt, between(odom_at[i - 1], odom_at[i]), _increment_var(wheels, t, dt), settings)
            else:
                _predict(f, dt, None, None, settings)
        j = int(slot[i])
        if j >= 0 and laser is not None:
            laser_view = None  # the pose the laser saw, kept as the reference when its match is gated
            ref = int(laser.keyframe[j])
            rel_z = rel_h = rel_hj = rel_r = None
            rel_bad = False
            z_world = None
            if laser.relative_ok[j] and 0 <= ref < j:
                if ref == clone:
                    rel_z, rel_h, rel_hj = laser.relative[j].reshape(3, 1), _h_relative, _hj_relative
                    rel_r = laser.relative_cov[j]
                    z_world = compose(f.x[CLONE, 0], laser.relative[j])
                else:  # an older reference (not the clone): read through its fused pose
                    z_world = compose(post[ref], laser.relative[j])
                    jr = _rotation(float(post[ref, 2]))
                    rel_z, rel_h, rel_hj = z_world.reshape(3, 1), _h_pose, lambda x: _H_POSE
                    rel_r = jr @ laser.relative_cov[j] @ jr.T
                hj = rel_hj(f.x)
                y = _residual(rel_z[:, 0], rel_h(f.x).ravel())
                rel_bad = not blind and _mahalanobis2(y, hj @ f.P @ hj.T + rel_r) > settings.gate_chi2
            map_here = laser.map_ok is not None and bool(laser.map_ok[j])
            verdict = None
            if rel_bad and map_here and laser.map_pose is not None and laser.map_cov is not None:
                assert z_world is not None and rel_r is not None
                verdict = _third_opinion(f, z_world, rel_r, laser.map_pose[j], laser.map_cov[j], settings)
            if rel_z is not None:
                assert rel_h is not None and rel_hj is not None and rel_r is not None and z_world is not None
                less = True
                if rel_bad and verdict is None and ref == clone and odom_at is not None and inside[i]:
                    # over the last scan interval where it can be: a slip starts between two scans,
                    # while the motion since the keyframe may have turned back and forth
                    p = j - 1
                    if laser.keyframe[p] == ref and laser.relative_ok[p] and np.isfinite(wheels_at[p, 0]):
                        laser_step = between(laser.relative[p], laser.relative[j])
                        less = _less_motion(laser_step, between(wheels_at[p], odom_at[i]), rel_r)
                    elif np.isfinite(wheels_at[ref, 0]):  # since the keyframe
                        less = _less_motion(laser.relative[j], between(wheels_at[ref], odom_at[i]), rel_r)
                if rel_bad and verdict == "bad match":
                    warnings["ekf: laser match dropped, the map sides with the wheels"] += 1
                elif rel_bad and verdict is None and not less and rejected_run < MAX_REJECTED:
                    rejected_run += 1
                    warnings["ekf: laser match dropped, more motion than the wheels"] += 1
                elif rel_bad and verdict is None and gated_run < 1 and not slipping:
                    # a slip candidate: dropped once; later matches against this scan are read relative to
                    # the laser's view of it, so if the wheels slipped they agree with it next time
                    gated += 1
                    gated_run += 1
                    warnings["ekf: laser correction gated"] += 1
                    laser_view = z_world
                    gated_event = i
                else:
                    if rel_bad:
                        # the laser keeps disagreeing (or the map agrees with it): the wheels slipped
                        warnings["ekf: prediction disagreed with laser again: prior widened"] += 1
                        # the keyframe match's innovation and covariance are in the keyframe's frame
                        to_world = _rotation(float(f.x[10, 0])) if ref == clone else np.eye(3)
                        yw = to_world @ _observed(y, rel_r)
                        f.P[POSE, POSE] += np.diag(yw * yw)
                        if gated_event >= 0 and not slipping:
                            # the dropped scan before this one was the slip's start: the laser saw it
                            # right, and the map is built at what is reported there
                            out[gated_event] = post[j - 1]
                        start = j - 1 if slipping else last_agreed
                        if (
                            start >= 0
                            and odom_at is not None
                            and inside[i]
                            and np.isfinite(wheels_at[start, 0])
                        ):
                            step = _rotation(float(post[start, 2])) @ between(wheels_at[start], odom_at[i])
                            _stand(f, step, to_world @ rel_r @ to_world.T)
                    slipping = rel_bad  # until a match agrees with the wheels again, they still slip
                    gated_event = -1
                    gated_run = rejected_run = 0
                    f.update(rel_z, rel_hj, rel_h, R=rel_r, residual=_residual)
                    accepted += 1
                    if not rel_bad:
                        last_agreed = j
            if map_here and laser.map_pose is not None and laser.map_cov is not None:
                zm, rm = laser.map_pose[j], laser.map_cov[j]
                ya = _residual(zm, _h_map(f.x[:, 0]))
                bad = _mahalanobis2(ya, _H_MAP @ f.P @ _H_MAP.T + rm) > settings.gate_chi2
                if bad and map_gated_run < 1 and verdict is None:
                    map_gated_run += 1
                    warnings["ekf: map match gated"] += 1
                else:
                    if bad:
                        # the map keeps disagreeing with a pose the keyframe matches agree with: the map
                        # drifted (a part built at other poses came into view)
                        warnings["ekf: map match disagreed again: map drift widened"] += 1
                        f.P[DRIFT, DRIFT] += np.outer(ya, ya)
                    map_gated_run = 0
                    f.update(zm.reshape(3, 1), lambda x: _H_MAP, _h_map, R=rm, residual=_residual)
                    accepted += 1
            if odom_at is not None and inside[i]:
                wheels_at[j] = odom_at[i]
            f.x[2, 0] = float(wrap_angle(f.x[2, 0]))
            post[j] = f.x[POSE, 0] if laser_view is None else laser_view
            if is_keyframe[j]:
                if laser_view is None:
                    f.clone_pose()
                else:
                    f.clone_as_matched(laser.relative[j], laser.relative_cov[j])
                clone = j
        f.x[2, 0] = float(wrap_angle(f.x[2, 0]))
        out[i] = f.x[POSE, 0]
    return EkfResult(all_t, out, accepted, gated)
