"""What the wheel odometry is worth, measured against the laser's keyframe matches: its calibration
(distance scale, yaw model), its noise (random-walk rates), and the scan stamps' offset from its clock.
Pure functions over arrays; the EKF (``ekf.py``) takes what they give.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from .. import se2
from ..config import EkfSettings
from ..model import wrap_angle
from ..se2 import between

MAX_SCAN_OFFSET_S = 0.25  # the scan stamps' offset is searched within ±this
SCALE_TOLERANCE = 5e-3  # distance scale errors below this are not corrected
YAW_TOLERANCE = np.array([5e-3, 5e-4])  # nor yaw gain errors, nor yaw biases (rad/s) below these
NOISE_FLOOR = np.array([3e-3, 3e-3, 1e-4])  # std per √s (m, m, rad): no wheel noise estimate goes below
MIN_NOISE_INTERVALS = 20  # scan spans the noise is measured over, at least
NOISE_SPAN = 10  # scans per span
TRIM_SHARE = 0.05  # the worst share of spans left out of the noise
SLIP_LEVER_M = 0.2  # a turn counts as this much travel


def twist_noise(stamps: np.ndarray, twist_var: np.ndarray, settings: EkfSettings) -> np.ndarray:
    """Variances [N-1, 3] (body x, body y, yaw) of each odometry increment from the messages' twist
    variances [N, 2] of (v, w) (along-track from v, a quarter of it lateral), plus the process noise."""
    dt = np.diff(stamps)
    vv, vw = twist_var[1:, 0], twist_var[1:, 1]
    qxy, qyaw = settings.process_std_xy_m**2, settings.process_std_yaw_rad**2
    return np.column_stack(
        [vv * dt * dt + qxy * dt, 0.25 * vv * dt * dt + qxy * dt, vw * dt * dt + qyaw * dt]
    )


def _span_disagreement(
    odom_stamps: np.ndarray,
    odom_poses: np.ndarray,
    scan_stamps: np.ndarray,
    keyframe: np.ndarray,
    relative: np.ndarray,
    usable: np.ndarray,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Per usable keyframe match inside the odometry's span: the wheels' motion since the keyframe less
    the match's, [K, 3] (body x, body y, yaw), and the time since the keyframe, [K]. None where there
    are fewer than 20."""
    rows = np.flatnonzero(usable & (keyframe != np.arange(len(keyframe))))
    rows = rows[(scan_stamps[keyframe[rows]] >= odom_stamps[0]) & (scan_stamps[rows] <= odom_stamps[-1])]
    if len(rows) < 20:
        return None
    yaw_u = np.unwrap(odom_poses[:, 2])
    w = np.column_stack(
        [np.interp(scan_stamps, odom_stamps, odom_poses[:, k]) for k in (0, 1)]
        + [np.interp(scan_stamps, odom_stamps, yaw_u)]
    )
    kf = keyframe[rows]
    e = between(w[kf], w[rows]) - relative[rows]
    e[:, 2] = wrap_angle(e[:, 2])
    return e, scan_stamps[rows] - scan_stamps[kf]


def scan_time_offset_s(
    odom_stamps: np.ndarray,
    odom_poses: np.ndarray,
    scan_stamps: np.ndarray,
    keyframe: np.ndarray,
    relative: np.ndarray,
    usable: np.ndarray,
) -> float:
    """The shift (s) to add to the scan stamps so that the keyframe matches agree best with the wheels'
    yaw: a driver that stamps a scan at its end, or late, shows as a yaw disagreement proportional to
    the turn rate. 0 unless the best shift (searched in ±``MAX_SCAN_OFFSET_S``) halves the median
    squared disagreement, and 0 where the odometry was logged at the scans' own stamps (CARMEN's laser
    lines): the logger paired them, and a shift would only measure the wheels interpolated between scans.
    """
    if len(odom_stamps) < 2 or _logged_with_scans(odom_stamps, scan_stamps):
        return 0.0

    def cost(shift: float) -> float:
        spans = _span_disagreement(odom_stamps, odom_poses, scan_stamps + shift, keyframe, relative, usable)
        return float(np.median(spans[0][:, 2] ** 2)) if spans is not None else math.inf

    shifts = np.round(np.arange(-MAX_SCAN_OFFSET_S, MAX_SCAN_OFFSET_S + 1e-9, 0.01), 2)
    costs = np.array([cost(float(d)) for d in shifts])
    best = int(np.argmin(costs))
    at_zero = float(costs[np.flatnonzero(shifts == 0.0)[0]])
    return float(shifts[best]) if np.isfinite(costs[best]) and costs[best] < 0.5 * at_zero else 0.0


def _logged_with_scans(odom_stamps: np.ndarray, scan_stamps: np.ndarray) -> bool:
    """Whether nearly every scan has an odometry message at its very stamp, and there is no other."""
    at = np.searchsorted(odom_stamps, scan_stamps).clip(0, len(odom_stamps) - 1)
    paired = np.abs(odom_stamps[at] - scan_stamps) < 1e-6
    return bool(paired.mean() >= 0.9 and len(odom_stamps) <= 1.1 * len(scan_stamps))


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


def _significant(x: np.ndarray, y: np.ndarray, identity: np.ndarray, tolerance: np.ndarray) -> np.ndarray:
    """Which parameters of the least-squares fit ``y = x @ p`` over the whole recording differ from
    ``identity`` by more than 4 standard errors and by more than ``tolerance``: a correction is made
    only where the wheels are shown to need it (exact wheels stay exact: the laser has its own biases)."""
    if len(y) <= x.shape[1] + 2:
        return np.zeros(x.shape[1], dtype=bool)
    normal = x.T @ x
    if np.linalg.cond(normal) > 1e12:
        return np.zeros(x.shape[1], dtype=bool)
    p = np.linalg.solve(normal, x.T @ y)
    res = y - x @ p
    se = np.sqrt(np.diag(np.linalg.inv(normal)) * float(np.mean(res**2)))
    d = np.abs(p - identity)
    return np.asarray(d > np.maximum(4.0 * se, tolerance), dtype=bool)


def calibrate_odometry(
    odom_stamps: np.ndarray,
    odom_poses: np.ndarray,
    scan_stamps: np.ndarray,
    laser_poses: np.ndarray,
    laser_ok: np.ndarray,
    memory_s: float,
    warnings: Counter[str],
) -> np.ndarray:
    """Wheel odometry corrected against laser odometry: a distance scale and a yaw model
    ``dyaw_laser = a dyaw_wheel + b dt`` (b while the wheels move: a track-width error turns the robot
    only when it drives). A parameter is fitted only where the whole recording shows it off identity
    (:func:`_significant`); it is then fitted per scan interval by least squares over the other
    intervals, weighted by ``exp(-|Δt| / memory_s)`` on both sides (offline, the fit sees the future
    too). A drifting odometry (wrong wheel radius or track width, a gyro bias) then predicts well
    between scans and across failed matches."""
    if len(scan_stamps) < 3 or len(odom_stamps) < 2:
        return odom_poses
    dw, dl, dt = _interval_increments(scan_stamps, odom_stamps, odom_poses, laser_poses)
    inside = (scan_stamps[:-1] >= odom_stamps[0]) & (scan_stamps[1:] <= odom_stamps[-1])
    use = laser_ok[:-1] & laser_ok[1:] & inside & (dt > 0)
    # a wheel slip says nothing about the calibration
    use &= np.abs(dw[:, 0] - dl[:, 0]) <= 0.02 + 0.2 * np.abs(dl[:, 0])
    use &= np.abs(dw[:, 2] - dl[:, 2]) <= 0.02 + 0.2 * np.abs(dl[:, 2])
    mdt = np.where(np.hypot(dw[:, 0], dw[:, 1]) + np.abs(dw[:, 2]) > 1e-6, dt, 0.0)
    fit_scale = _significant(dw[use, :1], dl[use, 0], np.ones(1), np.array([SCALE_TOLERANCE]))[0]
    fit_yaw = _significant(
        np.column_stack([dw[use, 2], mdt[use]]), dl[use, 2], np.array([1.0, 0.0]), YAW_TOLERANCE
    )
    if not fit_scale and not fit_yaw.any():
        return odom_poses
    scale, gain, bias = _local_fit(dw, dl, mdt, use, scan_stamps[1:], memory_s, fit_scale, fit_yaw)
    # each odometry increment takes the parameters of the scan interval it ends in
    inc = between(odom_poses[:-1], odom_poses[1:])
    k_of = np.clip(np.searchsorted(scan_stamps, odom_stamps[1:], side="left") - 1, 0, len(dw) - 1)
    k_of[odom_stamps[1:] <= scan_stamps[0]] = 0
    moving = np.hypot(inc[:, 0], inc[:, 1]) + np.abs(inc[:, 2]) > 1e-9
    inc[:, :2] *= scale[k_of, None]
    inc[:, 2] = gain[k_of] * inc[:, 2] + bias[k_of] * np.diff(odom_stamps) * moving
    warnings["odometry recalibrated against laser odometry"] += 1
    return _integrate(odom_poses[0], inc)


def _local_fit(
    dw: np.ndarray,
    dl: np.ndarray,
    mdt: np.ndarray,
    use: np.ndarray,
    t_end: np.ndarray,
    memory_s: float,
    fit_scale: bool,
    fit_yaw: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per scan interval (ending at ``t_end``): the distance scale, yaw gain and yaw bias (rad/s) fitted
    over the other usable intervals, weighted by their closeness in time (identity where not fitted)."""
    u = use.astype(np.float64)
    # per-interval terms of the normal equations: scale (xx, xy); yaw (aa, ab, bb, ay, by)
    terms = np.column_stack(
        [
            dw[:, 0] ** 2,
            dw[:, 0] * dl[:, 0],
            dw[:, 2] ** 2,
            dw[:, 2] * mdt,
            mdt**2,
            dw[:, 2] * dl[:, 2],
            mdt * dl[:, 2],
        ]
    )
    s = _two_sided_sums(terms * u[:, None], t_end, memory_s)
    n = len(dw)
    scale = np.ones(n)
    if fit_scale:
        scale = np.clip(s[:, 1] / np.maximum(s[:, 0], 1e-12), 0.7, 1.3)
    gain, bias = np.ones(n), np.zeros(n)
    aa, ab, bb, ya, yb = s[:, 2], s[:, 3], s[:, 4], s[:, 5], s[:, 6]
    if fit_yaw.all():
        det = np.maximum(aa * bb - ab * ab, 1e-12)
        gain = (bb * ya - ab * yb) / det
        bias = (aa * yb - ab * ya) / det
    elif fit_yaw[0]:
        gain = ya / np.maximum(aa, 1e-12)
    else:
        bias = (yb - ab) / np.maximum(bb, 1e-12)  # dyaw_laser - dyaw_wheel = b dt
    gain, bias = np.clip(gain, 0.7, 1.3), np.clip(bias, -0.2, 0.2)
    return scale, gain, bias


def _two_sided_sums(rows: np.ndarray, t: np.ndarray, memory_s: float) -> np.ndarray:
    """``out[k] = sum over i != k of exp(-|t_k - t_i| / memory_s) rows[i]`` ([N, M] -> [N, M]): each
    interval is fitted on the others, so its own error does not fit itself away."""
    n = len(rows)
    fwd = np.zeros_like(rows)
    bwd = np.zeros_like(rows)
    decay = np.exp(-np.diff(t) / memory_s)
    for k in range(1, n):
        fwd[k] = decay[k - 1] * (fwd[k - 1] + rows[k - 1])
    for k in range(n - 2, -1, -1):
        bwd[k] = decay[k] * (bwd[k + 1] + rows[k + 1])
    return fwd + bwd


def measured_noise(
    odom_stamps: np.ndarray,
    odom_poses: np.ndarray,
    scan_stamps: np.ndarray,
    laser_poses: np.ndarray,
    usable: np.ndarray,
    plausible: np.ndarray,
) -> np.ndarray | None:
    """The wheels' noise (variance per metre travelled and per second: body x, body y, yaw — [2, 3]) as
    their disagreement with the laser over each scan interval, robustly (a trimmed mean square):
    stalls, glitches and slips are the wheels' real noise too, but must not set its scale alone."""
    n = len(scan_stamps) - NOISE_SPAN
    if n < MIN_NOISE_INTERVALS:
        return None
    a, b = np.arange(n), np.arange(n) + NOISE_SPAN
    # over spans of several scans: a bias (a yaw drift while turning) shows as the noise it is to the EKF
    cum_bad = np.concatenate([[0], np.cumsum(~usable)])
    ok = (cum_bad[b + 1] - cum_bad[a]) == 0
    w = se2.interpolate(scan_stamps, odom_stamps, odom_poses)
    wheel = se2.between(w[a], w[b])
    laser = se2.between(laser_poses[a], laser_poses[b])
    k = np.searchsorted(odom_stamps, scan_stamps[b], side="left")
    j = np.searchsorted(odom_stamps, scan_stamps[a], side="right") - 1
    bad_inc = np.concatenate([[0], np.cumsum(~plausible)])
    ok &= (bad_inc[np.clip(k, 0, len(plausible))] - bad_inc[np.clip(j, 0, len(plausible))]) == 0
    if int(ok.sum()) < MIN_NOISE_INTERVALS:
        return None
    err = se2.between(laser[ok], wheel[ok])
    steps = se2.between(laser_poses[:-1], laser_poses[1:])
    travel = np.concatenate(
        [[0], np.cumsum(np.hypot(steps[:, 0], steps[:, 1]) + SLIP_LEVER_M * np.abs(steps[:, 2]))]
    )
    dist = (travel[b] - travel[a])[ok]
    dt = (scan_stamps[b] - scan_stamps[a])[ok]
    # error std grows with the square root of travel and time: per-interval variance = a·dist + b·dt,
    # fitted as the robust spread of err / sqrt(dist + dt·1 m/s)
    scale = np.sqrt(dist + dt * 1.0)
    e2 = (err / scale[:, None]) ** 2
    # the mean square of all but the worst share: heavy tails (stalls) kept, single wild errors not
    keep = e2 <= np.quantile(e2, 1.0 - TRIM_SHARE, axis=0)
    var = np.maximum((e2 * keep).sum(axis=0) / np.maximum(keep.sum(axis=0), 1), NOISE_FLOOR**2)
    return np.vstack([var, var])
