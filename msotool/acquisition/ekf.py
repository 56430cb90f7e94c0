"""EKF over the planar state (x, y, yaw, v, w), built on filterpy's ExtendedKalmanFilter.

Predict: from the wheel odometry's pose increment between two event times (its twist covariance, when
sane, sets the noise), or by constant velocity where there is no odometry. Correct: laser odometry, as a
pose measurement ``z = fused pose at the reference scan ⊕ matched relative pose`` (the keyframe scheme:
drift only grows when the keyframe changes), yaw wrapped in the innovation, Mahalanobis-gated.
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

GATE_RESET_AFTER = 1  # this many gated corrections in a row: the next one is taken (the prior widened)
SANE_VAR_MAX = 1e6
LASER_SHARE = (
    0.0  # share of the predicted laser variance taken off the disagreement (0: the wheels take it all)
)


def sane_variances(cov: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Diagonals of covariance matrices [N, k, k], with the fallback where the message's are not usable
    (all zero, non-finite, negative or ≥ 1e6, which ROS uses for 'unknown')."""
    d = np.diagonal(cov, axis1=1, axis2=2).astype(np.float64)
    bad = ~np.isfinite(d).all(axis=1) | (d <= 0).any(axis=1) | (d >= SANE_VAR_MAX).any(axis=1)
    out = d.copy()
    out[bad] = fallback
    return out


class _Filter(ExtendedKalmanFilter):  # type: ignore[misc]
    """filterpy's EKF with our nonlinear motion model in ``predict_x``."""

    def __init__(self) -> None:
        super().__init__(dim_x=5, dim_z=3)
        self.increment: np.ndarray | None = None
        self.dt = 0.0

    def predict_x(self, u: object = 0) -> None:
        x = self.x[:, 0]
        if self.increment is not None:
            dx, dy, dth = self.increment
            c, s = math.cos(x[2]), math.sin(x[2])
            x[0] += c * dx - s * dy
            x[1] += s * dx + c * dy
            x[2] = float(wrap_angle(x[2] + dth))
            if self.dt > 0:
                x[3] = math.hypot(dx, dy) / self.dt * (1.0 if dx >= 0 else -1.0)
                x[4] = dth / self.dt
        else:
            c, s = math.cos(x[2]), math.sin(x[2])
            x[0] += x[3] * c * self.dt
            x[1] += x[3] * s * self.dt
            x[2] = float(wrap_angle(x[2] + x[4] * self.dt))


def _h(x: np.ndarray) -> np.ndarray:
    return x[:3]


_H = np.hstack([np.eye(3), np.zeros((3, 2))])


def _hj(x: np.ndarray) -> np.ndarray:
    return _H


@dataclass(frozen=True)
class EkfResult:
    stamps: np.ndarray  # [K] every event time (odometry and measurements), ascending, unique
    poses: np.ndarray  # [K, 3]
    accepted: int
    gated: int


def run_ekf(
    settings: EkfSettings,
    warnings: Counter[str],
    odom_stamps: np.ndarray | None = None,
    odom_poses: np.ndarray | None = None,
    odom_var: np.ndarray | None = None,
    meas_stamps: np.ndarray | None = None,
    meas_ref: np.ndarray | None = None,
    meas_rel: np.ndarray | None = None,
    meas_cov: np.ndarray | None = None,
    odom_inc_var: np.ndarray | None = None,
) -> EkfResult:
    """Fuse wheel odometry (poses [N, 3] at ascending stamps, twist variances [N, 2] of (v, w)) with
    pose measurements j: ``fused(meas_ref[j]) ⊕ meas_rel[j]`` with covariance meas_cov[j] (in the
    reference's frame). ``meas_ref[j] == j`` marks a measurement that only anchors (no correction)."""
    have_odom = odom_stamps is not None and odom_poses is not None and len(odom_stamps) >= 2
    have_meas = meas_stamps is not None and meas_rel is not None and len(meas_stamps) > 0
    times: list[np.ndarray] = []
    if have_odom:
        assert odom_stamps is not None
        times.append(odom_stamps)
    if have_meas:
        assert meas_stamps is not None
        times.append(meas_stamps)
    if not times:
        return EkfResult(np.zeros(0), np.zeros((0, 3)), 0, 0)
    all_t = np.unique(np.concatenate(times))
    # odometry poses at every event time inside its span (yaw interpolated unwrapped)
    odom_at = None
    inside = np.zeros(len(all_t), dtype=bool)
    var_at = None
    if have_odom:
        assert odom_stamps is not None and odom_poses is not None
        yaw_u = np.unwrap(odom_poses[:, 2])
        odom_at = np.column_stack(
            [
                np.interp(all_t, odom_stamps, odom_poses[:, 0]),
                np.interp(all_t, odom_stamps, odom_poses[:, 1]),
                np.interp(all_t, odom_stamps, yaw_u),
            ]
        )
        inside = (all_t >= odom_stamps[0]) & (all_t <= odom_stamps[-1])
        ov = (
            odom_var
            if odom_var is not None
            else np.tile([settings.odom_std_v**2, settings.odom_std_w**2], (len(odom_stamps), 1))
        )
        var_at = np.column_stack(
            [np.interp(all_t, odom_stamps, ov[:, 0]), np.interp(all_t, odom_stamps, ov[:, 1])]
        )
    meas_slot = np.full(len(all_t), -1, dtype=np.int64)
    if have_meas:
        assert meas_stamps is not None
        # several measurements cannot share a stamp after the caller's filtering; keep the last
        meas_slot[np.searchsorted(all_t, meas_stamps)] = np.arange(len(meas_stamps))
    n_meas = len(meas_stamps) if have_meas and meas_stamps is not None else 0
    post = np.zeros((n_meas, 3))

    f = _Filter()
    f.x = np.zeros((5, 1))
    f.P = np.diag([1e-9, 1e-9, 1e-9, 1.0, 1.0])
    out = np.zeros((len(all_t), 3))
    accepted = gated = 0
    gated_run = 0
    qxy, qyaw = settings.process_std_xy_m**2, settings.process_std_yaw_rad**2
    for i, t in enumerate(all_t):
        blind = True  # the prediction had no odometry (constant velocity): no evidence to gate with
        if i > 0:
            dt = float(t - all_t[i - 1])
            yaw = float(f.x[2, 0])
            c, s = math.cos(yaw), math.sin(yaw)
            F = np.eye(5)
            Q = np.zeros((5, 5))
            if odom_at is not None and var_at is not None and inside[i] and inside[i - 1]:
                inc = between(odom_at[i - 1], odom_at[i])
                f.increment, f.dt = inc, dt
                blind = False
                F[0, 2] = -s * inc[0] - c * inc[1]
                F[1, 2] = c * inc[0] - s * inc[1]
                F[3, 3] = F[4, 4] = 0.0
                vv, vw = var_at[i]
                rot = np.array([[c, -s], [s, c]])
                if odom_inc_var is not None and odom_stamps is not None:
                    # the (adaptive) variance of the odometry increment this step is part of
                    k = min(
                        max(int(np.searchsorted(odom_stamps, t, side="left")) - 1, 0), len(odom_inc_var) - 1
                    )
                    frac = dt / max(float(odom_stamps[k + 1] - odom_stamps[k]), 1e-9)
                    var = odom_inc_var[k] * frac
                    body = np.diag([var[0], var[1]])
                    Q[2, 2] = var[2]
                else:
                    # the increment's noise (body frame: along-track from v, a little lateral), rotated
                    body = np.diag([vv * dt * dt + qxy * dt, 0.25 * vv * dt * dt + qxy * dt])
                    Q[2, 2] = vw * dt * dt + qyaw * dt
                Q[:2, :2] = rot @ body @ rot.T
                Q[3, 3] = vv
                Q[4, 4] = vw
            else:
                f.increment, f.dt = None, dt
                v = float(f.x[3, 0])
                F[0, 2], F[0, 3] = -s * v * dt, c * dt
                F[1, 2], F[1, 3] = c * v * dt, s * dt
                F[2, 4] = dt
                Q[0, 0] = Q[1, 1] = qxy * dt
                Q[2, 2] = qyaw * dt
                Q[3, 3] = settings.process_std_v**2 * dt
                Q[4, 4] = settings.process_std_w**2 * dt
            if dt > 0:
                f.F, f.Q = F, Q
                f.predict()
        j = int(meas_slot[i])
        if j >= 0 and meas_ref is not None and meas_rel is not None and meas_cov is not None:
            ref = int(meas_ref[j])
            if 0 <= ref < j:
                z = compose(post[ref], meas_rel[j])
                cr, sr = math.cos(post[ref, 2]), math.sin(post[ref, 2])
                J = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
                R = J @ meas_cov[j] @ J.T
                y = z - f.x[:3, 0]
                y[2] = float(wrap_angle(y[2]))
                S = f.P[:3, :3] + R
                d2 = float(y @ np.linalg.solve(S, y))
                if not blind and d2 > settings.gate_chi2 and gated_run < GATE_RESET_AFTER:
                    # one outlying match is dropped ...
                    gated += 1
                    gated_run += 1
                    warnings["ekf: laser correction gated"] += 1
                    # later matches against this scan are then read relative to the laser's view of it:
                    # if the wheels slipped, they agree with it and the next correction is taken; had
                    # the fused (slipped) pose been kept, its error would stay in every later reference
                    gated_z = z
                else:
                    if not blind and d2 > settings.gate_chi2:
                        # ... but when the laser keeps disagreeing, the prediction is what is wrong (a wheel
                        # slip): widen the prior by the innovation and take the measurement
                        warnings["ekf: prediction disagreed with laser again: prior widened"] += 1
                        f.P[:3, :3] += np.outer(y, y)
                    gated_run = 0
                    f.update(z.reshape(3, 1), _hj, _h, R=R, residual=_residual_col)
                    accepted += 1
                    gated_z = None
                post[j] = f.x[:3, 0] if gated_z is None else gated_z
            else:
                post[j] = f.x[:3, 0]
        f.x[2, 0] = float(wrap_angle(f.x[2, 0]))
        out[i] = f.x[:3, 0]
    return EkfResult(all_t, out, accepted, gated)


def _residual_col(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    y = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    y[2] = wrap_angle(y[2])
    return y


def _integrate(start: np.ndarray, inc: np.ndarray) -> np.ndarray:
    """Poses [N+1, 3] from a start pose and body-frame increments [N, 3] (vectorised cumulative sums)."""
    yaw = start[2] + np.concatenate([[0.0], np.cumsum(inc[:, 2])])
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    dx = c * inc[:, 0] - s * inc[:, 1]
    dy = s * inc[:, 0] + c * inc[:, 1]
    x = start[0] + np.concatenate([[0.0], np.cumsum(dx)])
    y = start[1] + np.concatenate([[0.0], np.cumsum(dy)])
    return np.column_stack([x, y, wrap_angle(yaw)])


def _interval_increments(
    scan_stamps: np.ndarray, odom_stamps: np.ndarray, odom_poses: np.ndarray, laser_poses: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wheel and laser increments (body frame) over each scan interval, and the intervals' lengths (s)."""
    yaw_u = np.unwrap(odom_poses[:, 2])
    w_at = np.column_stack(
        [
            np.interp(scan_stamps, odom_stamps, odom_poses[:, 0]),
            np.interp(scan_stamps, odom_stamps, odom_poses[:, 1]),
            np.interp(scan_stamps, odom_stamps, yaw_u),
        ]
    )
    return between(w_at[:-1], w_at[1:]), between(laser_poses[:-1], laser_poses[1:]), np.diff(scan_stamps)


def calibrate_odometry(
    odom_stamps: np.ndarray,
    odom_poses: np.ndarray,
    scan_stamps: np.ndarray,
    laser_poses: np.ndarray,
    laser_ok: np.ndarray,
    memory_s: float,
    warnings: Counter[str],
) -> np.ndarray:
    """Wheel odometry corrected online (causally) against laser odometry: a distance scale and a yaw
    model ``dyaw_laser = a dyaw_wheel + b dt``, fitted by exponentially forgetting least squares over the
    laser intervals seen so far (ridge-regularised toward no correction) and applied to the increments
    of the next interval. A drifting odometry (wrong wheel radius or track width, a gyro bias) then
    predicts well between scans and across failed matches."""
    if len(scan_stamps) < 3 or len(odom_stamps) < 2:
        return odom_poses
    dw, dl, dt = _interval_increments(scan_stamps, odom_stamps, odom_poses, laser_poses)
    inside = (scan_stamps[:-1] >= odom_stamps[0]) & (scan_stamps[1:] <= odom_stamps[-1])
    use = laser_ok[:-1] & laser_ok[1:] & inside & (dt > 0)
    n = len(dw)
    scale = np.ones(n)
    ab = np.tile([1.0, 0.0], (n, 1))
    # priors (ridge): worth a few metres / radians of evidence toward no correction
    sxx, sxy = 1.0, 1.0
    A = np.diag([0.5, 20.0])
    bvec = np.array([0.5, 0.0])
    for k in range(n):
        scale[k] = float(np.clip(sxy / sxx, 0.7, 1.3))
        sol = np.linalg.solve(A, bvec)
        ab[k] = (float(np.clip(sol[0], 0.7, 1.3)), float(np.clip(sol[1], -0.2, 0.2)))
        if (
            not use[k]
            or abs(dw[k, 0] - dl[k, 0]) > 0.02 + 0.2 * abs(dl[k, 0])
            or abs(dw[k, 2] - dl[k, 2]) > (0.02 + 0.2 * abs(dl[k, 2]))
        ):
            continue  # no match, or a wheel slip: no evidence about the calibration
        lam = math.exp(-dt[k] / memory_s)
        sxx = lam * sxx + dw[k, 0] ** 2 + (1 - lam) * 1.0
        sxy = lam * sxy + dw[k, 0] * dl[k, 0] + (1 - lam) * 1.0
        u = np.array([dw[k, 2], dt[k]])
        A = lam * A + np.outer(u, u) + (1 - lam) * np.diag([0.5, 20.0])
        bvec = lam * bvec + u * dl[k, 2] + (1 - lam) * np.array([0.5, 0.0])
    # each odometry increment takes the parameters of the scan interval it ends in
    inc = between(odom_poses[:-1], odom_poses[1:])
    k_of = np.clip(np.searchsorted(scan_stamps, odom_stamps[1:], side="left") - 1, 0, n - 1)
    before = odom_stamps[1:] <= scan_stamps[0]
    k_of[before] = 0
    inc[:, 0] *= scale[k_of]
    inc[:, 1] *= scale[k_of]
    inc[:, 2] = ab[k_of, 0] * inc[:, 2] + ab[k_of, 1] * np.diff(odom_stamps)
    if abs(scale[-1] - 1.0) > 0.02 or abs(ab[-1, 0] - 1.0) > 0.02 or abs(ab[-1, 1]) > 0.005:
        warnings["odometry recalibrated against laser odometry"] += 1
    return _integrate(odom_poses[0], inc)


def wheel_noise(
    odom_stamps: np.ndarray,
    odom_poses: np.ndarray,
    scan_stamps: np.ndarray,
    laser_poses: np.ndarray,
    laser_ok: np.ndarray,
    laser_var: np.ndarray,
    prior_var_per_s2: np.ndarray,
    memory_s: float,
) -> np.ndarray:
    """Variances [N-1, 3] (body x, body y, yaw) of each odometry increment, estimated online (causally)
    from how much the wheel increments disagreed with the laser's over the past scan intervals, less the
    laser's own variance (Sage-Husa-style adaptive process noise). ``prior_var_per_s2`` (x, y, yaw
    variance rates, per s²) starts the estimate."""
    dw, dl, dt = _interval_increments(scan_stamps, odom_stamps, odom_poses, laser_poses)
    n = len(dw)
    inside = (scan_stamps[:-1] >= odom_stamps[0]) & (scan_stamps[1:] <= odom_stamps[-1])
    use = laser_ok[:-1] & laser_ok[1:] & inside & (dt > 0)
    floor = np.array([1e-4, 1e-4, 1e-4]) ** 2  # per interval
    rate = np.asarray(prior_var_per_s2, dtype=np.float64).copy()  # variance per s of interval (random walk)
    per_interval_rate = np.zeros((n, 3))
    for k in range(n):
        per_interval_rate[k] = rate
        if not use[k]:
            continue
        e = dw[k] - dl[k]
        e[2] = float(wrap_angle(e[2]))
        sample = np.maximum(e * e - LASER_SHARE * laser_var[k + 1], floor) / dt[k]
        lam = math.exp(-dt[k] / memory_s)
        rate = lam * rate + (1 - lam) * sample
    k_of = np.clip(np.searchsorted(scan_stamps, odom_stamps[1:], side="left") - 1, 0, max(n - 1, 0))
    odt = np.diff(odom_stamps)
    if n == 0:
        return np.tile(prior_var_per_s2, (len(odt), 1)) * odt[:, None]
    return per_interval_rate[k_of] * odt[:, None]
