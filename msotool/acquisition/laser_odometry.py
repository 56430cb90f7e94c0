"""Laser odometry: each scan registered against a local map of the last scans (scan-to-submap).

``register_scan`` is the whole step: predict the pose from the wheels (or the laser's own steady motion),
search the window the prediction's uncertainty spans by correlative matching, refine by point-to-line ICP,
and add the scan to the local map once the robot has moved. The window widens with the motion since the
last scan, and where the wheels report a turn or a speed no robot makes in one scan interval (a yaw step
of 85° in 0.2 s in the MIT CSAIL log), their motion is replaced by the laser's own and the window spans
every turn the robot could have made.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from .. import se2
from ..config import ScanMatchSettings
from ..model import Pose2D, Scans
from . import kernels
from .correlative import SearchWindow, search
from .submap import LocalMap, ScanPoints, scan_points

HUBER_M = 0.05
ICP_ITERATIONS = 12
CONVERGED = 1e-5


@dataclass(frozen=True)
class Match:
    pose: np.ndarray  # [3]
    cov: np.ndarray  # [3, 3]
    ok: bool
    inliers: int
    degenerate: bool


@dataclass(frozen=True)
class LaserOdometry:
    """Per scan: the pose in the odometry frame (first = (0, 0, 0)), its match's covariance, and the
    same as a motion since the previous scan (``keyframe`` is that scan's index)."""

    stamps: np.ndarray  # [N]
    keyframe: np.ndarray  # int [N]
    relative: np.ndarray  # [N, 3]
    cov: np.ndarray  # [N, 3, 3]
    ok: np.ndarray  # bool [N]
    poses: np.ndarray  # [N, 3]
    degenerate: np.ndarray  # bool [N]


@dataclass
class Tracker:
    """What carries from one scan to the next."""

    local_map: LocalMap
    pose: np.ndarray  # last registered pose
    velocity: np.ndarray  # per second, base frame: the laser's own steady motion
    last_added: np.ndarray | None = None  # pose of the last scan added to the local map


def plausible_increments(stamps: np.ndarray, poses: np.ndarray, settings: ScanMatchSettings) -> np.ndarray:
    """bool [N-1]: which odometry increments a robot can make (see :func:`plausible`)."""
    return _plausible(se2.between(poses[:-1], poses[1:]), np.diff(stamps), settings)


def plausible(motion: np.ndarray, dt: float, settings: ScanMatchSettings) -> bool:
    """Whether a wheel increment is one a robot can make in ``dt`` (a glitch or a slip is not)."""
    return bool(_plausible(np.asarray(motion)[None, :], np.array([dt]), settings)[0])


def _plausible(motion: np.ndarray, dt: np.ndarray, settings: ScanMatchSettings) -> np.ndarray:
    dt = np.maximum(dt, 1e-3)
    return (np.hypot(motion[:, 0], motion[:, 1]) <= settings.max_speed_m_s * dt + 0.05) & (
        np.abs(motion[:, 2]) <= settings.max_turn_rate_rad_s * dt + 0.05
    )


def predict(
    tracker: Tracker, wheel_motion: np.ndarray | None, dt: float, settings: ScanMatchSettings
) -> tuple[np.ndarray, SearchWindow, bool]:
    """The pose guess, the window to search around it, and whether the wheels' motion was used."""
    steady = tracker.velocity * dt
    use_wheels = wheel_motion is not None and plausible(wheel_motion, dt, settings)
    motion = wheel_motion if use_wheels and wheel_motion is not None else steady
    lin = settings.search_linear_m + settings.search_motion_fraction * math.hypot(motion[0], motion[1])
    ang = settings.search_angular_rad + settings.search_motion_fraction * abs(motion[2])
    if not use_wheels:
        # no trusted motion: every turn and move the robot could have made in dt
        lin = max(lin, settings.max_speed_m_s * dt)
        ang = max(ang, settings.max_turn_rate_rad_s * dt)
    guess = se2.compose(tracker.pose, motion)
    return guess, SearchWindow(lin, min(ang, math.pi)), use_wheels


def icp(
    local_map: LocalMap, scan: ScanPoints, init: np.ndarray, guess: np.ndarray, settings: ScanMatchSettings
) -> Match:
    """Point-to-line ICP of the scan's points against the local map's, from ``init``; covariance
    σ² H⁻¹ scaled, and the motion along directions the scene does not constrain taken from ``init``
    (``guess``, the prediction, is kept for the caller's record)."""
    tree, mxy, mnor = local_map.tree()
    x = np.array(init, dtype=np.float64)
    fail = Match(x, np.eye(3) * settings.failure_std_m**2, False, 0, False)
    if len(scan) < settings.min_inliers or len(mxy) < settings.min_inliers:
        return fail
    max_d = settings.max_correspondence_m
    for it in range(ICP_ITERATIONS):
        p = se2.transform_points(x, scan.xy)
        d, j = tree.query(p, distance_upper_bound=max_d)
        ok = np.isfinite(d)
        if int(ok.sum()) < settings.min_inliers:
            return fail
        r, w, pk, hess, grad = kernels.point_to_line(p, j, ok, mxy, mnor, x, HUBER_M)
        step = -np.linalg.solve(hess + 1e-9 * np.eye(3), grad)
        x += step
        if np.abs(step).max() < CONVERGED:
            break
        if it == 3:
            max_d = max(0.5 * max_d, 2 * local_map.resolution_m)
    inl = int(ok.sum())
    if inl < settings.min_inlier_ratio * len(scan):
        return Match(x, fail.cov, False, inl, False)
    return _covariance(x, init, hess, r, w, pk, settings)


def _covariance(
    x: np.ndarray,
    init: np.ndarray,
    hess: np.ndarray,
    r: np.ndarray,
    w: np.ndarray,
    pts: np.ndarray,
    settings: ScanMatchSettings,
) -> Match:
    # rotation in metres at the points' RMS distance, so eigenvalues compare across directions
    lever = max(float(np.sqrt(np.mean(np.sum((pts - x[:2]) ** 2, axis=1)))), 0.1)
    scale = np.array([1.0, 1.0, 1.0 / lever])
    ev, vec = np.linalg.eigh(hess * np.outer(scale, scale))
    ev = np.maximum(ev, 1e-12)
    sigma2 = max(float(np.sum(w * r * r) / max(np.sum(w), 1e-12)), settings.match_noise_m**2)
    var = settings.covariance_scale * sigma2 / ev
    keep = (ev / max(float(np.sum(w)), 1e-12) >= settings.degenerate_ratio) & (
        np.sqrt(var) <= settings.degenerate_std_m
    )
    degenerate = bool((~keep).any())
    if degenerate:  # solution remapping: what the scene cannot tell comes from the guess
        dlt = (x - init) / scale
        dlt[2] = float(se2.wrap(x[2] - init[2])) / scale[2]
        good = vec[:, keep]
        x = init + scale * (good @ (good.T @ dlt))
    # the unconstrained directions keep the correlative search's answer (remapped to the ICP start), which
    # the search resolves to about its window: not the failure variance, which would hand them to the wheels
    var = np.where(keep, var, np.maximum(var, settings.degenerate_std_m**2))
    cov = (vec * var) @ vec.T * np.outer(scale, scale)
    cov += np.diag([settings.std_xy_m**2, settings.std_xy_m**2, settings.std_yaw_rad**2])
    x[2] = float(se2.wrap(x[2]))
    return Match(x, cov, True, len(r), degenerate)


def register_scan(
    tracker: Tracker,
    scan: ScanPoints,
    wheel_motion: np.ndarray | None,
    dt: float,
    settings: ScanMatchSettings,
    warnings: Counter[str],
) -> Match:
    """Register one scan: predict, correlative search, ICP, update the local map."""
    guess, window, used_wheels = predict(tracker, wheel_motion, dt, settings)
    if wheel_motion is not None and not used_wheels:
        warnings["laser odometry: implausible wheel motion, searched around the laser's own"] += 1
    if len(tracker.local_map) == 0:
        m = Match(guess, np.eye(3) * settings.failure_std_m**2, False, 0, False)
    else:
        best = search(tracker.local_map.field(), scan.xy, guess, window)
        m = icp(tracker.local_map, scan, best.pose, guess, settings)
        if not m.ok:
            warnings["laser odometry: match failed"] += 1
        elif m.degenerate:
            warnings["laser odometry: degenerate geometry (the wheels' motion kept along it)"] += 1
    pose = m.pose if m.ok else guess
    if dt > 0:
        tracker.velocity = se2.between(tracker.pose, pose) / dt
    tracker.pose = pose
    if _moved(tracker.last_added, pose, settings) and len(scan) >= settings.min_inliers:
        tracker.local_map.add(scan.moved(pose))
        tracker.last_added = pose
    return m


def _moved(last: np.ndarray | None, pose: np.ndarray, settings: ScanMatchSettings) -> bool:
    if last is None:
        return True
    d = se2.between(last, pose)
    return bool(
        math.hypot(d[0], d[1]) >= settings.keyframe_distance_m or abs(d[2]) >= settings.keyframe_angle_rad
    )


def laser_odometry(
    scans: Scans,
    order: np.ndarray,
    offset: Pose2D,
    settings: ScanMatchSettings,
    resolution_m: float,
    seed_motion: np.ndarray | None,
    warnings: Counter[str],
) -> LaserOdometry:
    """Register the scans ``order`` (indices, time order); ``seed_motion`` [len(order), 3]: the wheel
    odometry's base pose at each scan (any frame), or None (the laser's own steady motion)."""
    n = len(order)
    stamps = scans.stamps[order].astype(np.float64)
    angles = scans.angles
    rmax = min(scans.range_max, settings.match_range_max_m)
    tracker = Tracker(
        LocalMap(resolution_m, settings.local_map_scans, settings.field_sigma_m), np.zeros(3), np.zeros(3)
    )
    poses, cov = np.zeros((n, 3)), np.zeros((n, 3, 3))
    ok, degenerate = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    off = np.asarray(offset, dtype=np.float64)
    for j, si in enumerate(order):
        pts = scan_points(scans.ranges[si], angles, scans.range_min, rmax, off, settings.voxel_m)
        dt = float(stamps[j] - stamps[j - 1]) if j else 0.0
        motion = se2.between(seed_motion[j - 1], seed_motion[j]) if seed_motion is not None and j else None
        if j == 0:
            motion = np.zeros(3)
        m = register_scan(tracker, pts, motion, dt, settings, warnings)
        poses[j], cov[j], ok[j], degenerate[j] = tracker.pose, m.cov, m.ok or j == 0, m.degenerate
    keyframe = np.maximum(np.arange(n) - 1, 0)
    relative = se2.between(poses[keyframe], poses)
    return LaserOdometry(stamps, keyframe, relative, cov, ok, poses, degenerate)
