"""Acquisition stage (paper §3.2): laser odometry + wheel odometry → EKF → occupancy grid → windows.

:func:`acquire` takes one robot's arrays and returns its fused trajectory, its own map (in its map frame:
the first fused pose is (0, 0, 0)) and one window per transmission tick at which it has data.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from .. import se2
from ..config import AcquisitionSettings
from ..errors import InputError
from ..model import Grid, Odometry, Pose2D, RobotLog, Scans, Trajectory, Window, wrap_angle
from ..se2 import between, compose
from .ekf import LaserMatches, Wheels, run_ekf, sane_variances
from .laser_odometry import laser_odometry, plausible_increments
from .mapping import LogOddsMap, crop_grid
from .mount import BASE_FRAMES, sensor_offset
from .wheels import SLIP_LEVER_M, calibrate_odometry, measured_noise, scan_time_offset_s, twist_noise
from .window import make_window

__all__ = ["Acquired", "acquire"]

MAP_BATCH = 64  # scans whose map-update geometry is computed together
CLOCK_MISMATCH_S = 1.0  # header stamps this far from log times run on another clock (e.g. sim time)


@dataclass(frozen=True)
class Acquired:
    """What acquisition made of one robot (TEAM.md interface)."""

    name: str
    ekf: Trajectory
    odom: Trajectory | None
    laser: Trajectory | None
    grid: Grid
    windows: tuple[Window, ...]
    scans: int
    warnings: Counter[str] = field(default_factory=Counter)


def monotonic_indices(stamps: np.ndarray, topic: str, warnings: Counter[str]) -> np.ndarray:
    """Indices (in arrival order) of the messages kept by robot_localization's rule: a stamp older than
    the previous kept one is dropped (and counted); a repeated stamp is dropped too (it adds nothing)."""
    keep = np.ones(len(stamps), dtype=bool)
    if len(stamps):
        prev_max = np.maximum.accumulate(stamps)
        older = np.zeros(len(stamps), dtype=bool)
        older[1:] = stamps[1:] < prev_max[:-1]
        same = np.zeros(len(stamps), dtype=bool)
        same[1:] = (stamps[1:] == prev_max[:-1]) & ~older[1:]
        keep = ~older & ~same
        if older.any():
            warnings[f"{topic}: stamp older than the previous one, dropped"] += int(older.sum())
        if same.any():
            warnings[f"{topic}: repeated stamp, dropped"] += int(same.sum())
    return np.flatnonzero(keep)


def usable_odometry(od: Odometry, topic: str, warnings: Counter[str]) -> np.ndarray:
    """Indices (arrival order) of the odometry messages kept: a non-finite pose (a driver's glitch) is
    dropped and counted, then :func:`monotonic_indices` applies."""
    finite = np.flatnonzero(np.isfinite(od.x) & np.isfinite(od.y) & np.isfinite(od.yaw))
    if len(finite) < len(od.stamps):
        warnings[f"{topic}: non-finite pose, dropped"] += len(od.stamps) - len(finite)
    return finite[monotonic_indices(od.stamps[finite], topic, warnings)]


def _odom_poses(od: Odometry, idx: np.ndarray) -> np.ndarray:
    return np.column_stack([od.x[idx], od.y[idx], od.yaw[idx]]).astype(np.float64)


def _traj(stamps: np.ndarray, poses: np.ndarray) -> Trajectory:
    return Trajectory(
        np.asarray(stamps, dtype=np.float64).copy(),
        poses[:, 0].copy(),
        poses[:, 1].copy(),
        np.asarray(wrap_angle(poses[:, 2]), dtype=np.float64),
    )


def _interp_poses(t: np.ndarray, stamps: np.ndarray, poses: np.ndarray) -> np.ndarray:
    yaw = np.unwrap(poses[:, 2])
    return np.column_stack(
        [
            np.interp(t, stamps, poses[:, 0]),
            np.interp(t, stamps, poses[:, 1]),
            wrap_angle(np.interp(t, stamps, yaw)),
        ]
    )


def _clock_offset_s(stamps: np.ndarray, log_ns: np.ndarray, warnings: Counter[str]) -> float:
    """Header clock minus log clock, when they differ by more than CLOCK_MISMATCH_S (else 0)."""
    if len(stamps) == 0:
        return 0.0
    off = float(np.median(stamps - log_ns.astype(np.float64) * 1e-9))
    if abs(off) > CLOCK_MISMATCH_S:
        warnings["header stamps on another clock than log times: ticks shifted"] += 1
        return off
    return 0.0


def _mount_offset(log: RobotLog, scans: Scans, warnings: Counter[str]) -> Pose2D:
    frame = scans.frame_id.strip().lstrip("/")
    base = log.odom.child_frame_id if log.odom is not None and log.odom.child_frame_id else None
    if not frame or frame.split("/")[-1] in BASE_FRAMES or (base and frame == base.strip().lstrip("/")):
        return (0.0, 0.0, 0.0)
    off = sensor_offset(log.static_tf, frame, base)
    if off is None:
        warnings[f"no static transform from the base frame to {frame}: scans taken at the base"] += 1
        return (0.0, 0.0, 0.0)
    return off


def acquire(log: RobotLog, settings: AcquisitionSettings, tick_times_s: np.ndarray, t0_s: float) -> Acquired:
    """Run the acquisition stage for one robot; ``tick_times_s`` are session-relative tick times."""
    warnings: Counter[str] = Counter()
    ekf_s = settings.ekf
    # --- wheel odometry --------------------------------------------------------------------------
    odom_traj: Trajectory | None = None
    od_stamps = od_poses = od_var = od_plausible = None
    if log.odom is not None and len(log.odom) >= 2:
        oi = usable_odometry(log.odom, "odom", warnings)
        if len(oi) >= 2:
            od_stamps = log.odom.stamps[oi].astype(np.float64)
            raw = _odom_poses(log.odom, oi)
            od_poses = between(raw[0], raw)  # the first odometry pose is the map frame's origin
            # a driver's twist covariance is its claim; real wheels stall, slip and glitch, so the
            # settings' std is a floor, not only a fallback
            floor = np.array([ekf_s.odom_std_v**2, ekf_s.odom_std_w**2])
            od_var = np.maximum(sane_variances(log.odom.twist_cov[oi], floor), floor)
            odom_traj = _traj(od_stamps, od_poses)
            od_plausible = plausible_increments(od_stamps, od_poses, settings.scanmatch)

    # --- scans and laser odometry ----------------------------------------------------------------
    scans = log.scans if log.scans is not None and len(log.scans) > 0 else None
    if settings.map_source == "scans" and scans is None:
        raise InputError(f"robot {log.name}: acquisition.map_source is 'scans' but it has no laser scans")
    si = monotonic_indices(scans.stamps, "scan", warnings) if scans is not None else np.zeros(0, np.int64)
    offset: Pose2D = (0.0, 0.0, 0.0)
    scan_delay_s = 0.0  # what the scan stamps are late by, against the odometry's
    od_poses_fused = od_poses
    od_inc_var = None
    matches: LaserMatches | None = None
    laser_traj: Trajectory | None = None
    use_recorded_lo = settings.laser_odometry == "recorded"
    if use_recorded_lo and (log.laser_odom is None or len(log.laser_odom) < 2):
        warnings["no recorded laser odometry: scan matching instead"] += 1
        use_recorded_lo = False
    if use_recorded_lo and log.laser_odom is not None:
        lo = log.laser_odom
        li = usable_odometry(lo, "laser_odom", warnings)
        raw = _odom_poses(lo, li)
        rel_chain = between(raw[0], raw)
        n = len(li)
        ref = np.maximum(np.arange(n) - 1, 0)  # each message measures the motion since the previous one
        sm = settings.scanmatch
        pv = sane_variances(lo.pose_cov[li], np.array([sm.std_xy_m**2, sm.std_xy_m**2, sm.std_yaw_rad**2]))
        # a recorded pose covariance grows along the path; the increment's is the difference (at least
        # the settings' per-match floor)
        inc_var = np.maximum(
            np.diff(pv, axis=0, prepend=pv[:1]), [sm.std_xy_m**2, sm.std_xy_m**2, sm.std_yaw_rad**2]
        )
        cov = np.zeros((n, 3, 3))
        cov[:, [0, 1, 2], [0, 1, 2]] = inc_var
        ok = np.ones(n, dtype=bool)
        matches = LaserMatches(
            lo.stamps[li].astype(np.float64), ref, between(rel_chain[ref], rel_chain), cov, ok
        )
        laser_traj = _traj(lo.stamps[li], rel_chain)
        if scans is not None:
            offset = _mount_offset(log, scans, warnings)
    elif scans is not None and len(si) >= 1:
        offset = _mount_offset(log, scans, warnings)
        sc_stamps = scans.stamps[si].astype(np.float64)
        seed = None
        if od_stamps is not None and od_poses is not None:
            seed = _interp_poses(sc_stamps, od_stamps, od_poses)
        lodo = laser_odometry(scans, si, offset, settings.scanmatch, settings.resolution_m, seed, warnings)
        usable = lodo.ok & ~lodo.degenerate
        if od_stamps is not None and od_poses is not None:
            scan_delay_s = scan_time_offset_s(
                od_stamps, od_poses, sc_stamps, lodo.keyframe, lodo.relative, usable
            )
            if scan_delay_s != 0.0:
                late = "late" if scan_delay_s < 0 else "early"
                warnings[
                    f"scan stamps {abs(scan_delay_s) * 1e3:.0f} ms {late} against the odometry's: shifted"
                ] += 1
                sc_stamps = sc_stamps + scan_delay_s
        matches = LaserMatches(sc_stamps, lodo.keyframe, lodo.relative, lodo.cov, lodo.ok)
        laser_traj = _traj(sc_stamps, lodo.poses)
        # the wheels are calibrated and their noise measured against the keyframe matches (on real scans
        # nearly every map match is degenerate, which would leave too little to fit)
        if ekf_s.calibrate_odometry and od_stamps is not None and od_poses is not None:
            od_poses_fused = calibrate_odometry(
                od_stamps, od_poses, sc_stamps, lodo.poses, usable, ekf_s.calibration_memory_s, warnings
            )
        if (
            ekf_s.adaptive_noise
            and od_stamps is not None
            and od_poses_fused is not None
            and od_plausible is not None
        ):
            noise = measured_noise(od_stamps, od_poses_fused, sc_stamps, lodo.poses, usable, od_plausible)
            if noise is not None:
                step = se2.between(od_poses_fused[:-1], od_poses_fused[1:])
                travel = np.hypot(step[:, 0], step[:, 1]) + SLIP_LEVER_M * np.abs(step[:, 2])
                od_inc_var = noise[0][None, :] * (travel + np.diff(od_stamps))[:, None]

    # --- fusion ----------------------------------------------------------------------------------
    wheels = None
    if od_stamps is not None and od_poses_fused is not None and od_var is not None:
        if od_inc_var is None:
            od_inc_var = twist_noise(od_stamps, od_var, ekf_s)
        wheels = Wheels(od_stamps, od_poses_fused, od_inc_var, od_plausible)
    res = run_ekf(ekf_s, warnings, wheels, matches)
    if len(res.stamps) == 0:
        raise InputError(f"robot {log.name}: no odometry and no laser scans to locate it with")
    # the fused trajectory is reported at the laser measurements (the poses the map is built at) when
    # there are any: between them it is only the wheel odometry's short-term extrapolation
    at_meas = (
        np.isin(res.stamps, matches.stamps) if matches is not None else np.ones(len(res.stamps), dtype=bool)
    )
    # the map frame: where the first reported fused pose is (0, 0, 0)
    ekf_poses = between(res.poses[at_meas][0], res.poses)
    ekf_traj = _traj(res.stamps[at_meas], ekf_poses[at_meas])
    # wheel and laser odometry start at (0, 0, 0) too (their first stamps are within a message of it)
    if odom_traj is not None and od_poses is not None and od_stamps is not None:
        odom_traj = _traj(od_stamps, od_poses)
    if laser_traj is not None:
        lp = np.column_stack([laser_traj.x, laser_traj.y, laser_traj.yaw])
        laser_traj = _traj(laser_traj.stamps, between(lp[0], lp))

    # --- mapping and windows ---------------------------------------------------------------------
    ticks = np.sort(np.asarray(tick_times_s, dtype=np.float64))
    use_scans = (
        scans is not None
        and len(si) > 0
        and (settings.map_source == "scans" or (settings.map_source == "auto"))
    )
    if settings.map_source == "recorded" and not log.maps:
        if scans is None:
            raise InputError(f"robot {log.name}: acquisition.map_source is 'recorded' but it has no /map")
        warnings["no recorded map: mapped from scans"] += 1
        use_scans = True
    elif settings.map_source == "recorded":
        use_scans = False
    data_end = float(res.stamps[-1])
    windows: list[Window] = []
    n_scans = 0
    if use_scans and scans is not None:
        sc_stamps = scans.stamps[si].astype(np.float64)
        off = _clock_offset_s(sc_stamps, scans.log_ns[si], warnings)
        sc_stamps = sc_stamps + scan_delay_s
        tick_stamps = t0_s + ticks + off
        base = _interp_poses(sc_stamps, res.stamps, ekf_poses)
        sensor = compose(base, np.asarray(offset))
        m = LogOddsMap(settings.resolution_m, settings.mapping)
        angles = scans.angles
        done = 0

        def feed(upto: int) -> None:
            """Integrate scans [done, upto) in batches (their geometry vectorised together)."""
            nonlocal done
            for c in range(done, upto, MAP_BATCH):
                e = min(c + MAP_BATCH, upto)
                m.integrate_batch(
                    sensor[c:e], scans.ranges[si[c:e]], angles, scans.range_min, scans.range_max
                )
            done = max(done, upto)

        # no window before the first scan nor after the robot's data ends; scans up to a tick's stamp are
        # in its window
        for k in range(int(np.searchsorted(tick_stamps, sc_stamps[0], side="left")), len(ticks)):
            if tick_stamps[k] > data_end:
                break
            feed(int(np.searchsorted(sc_stamps, tick_stamps[k], side="right")))
            windows.append(
                _snapshot(log.name, m, ticks[k], tick_stamps[k], res.stamps, ekf_poses, settings.window_m)
            )
        feed(len(si))
        grid = m.grid()
        n_scans = len(si)
    elif log.maps:
        maps = sorted(log.maps, key=lambda rm: rm.log_ns)
        map_t = np.array([rm.log_ns * 1e-9 for rm in maps])
        stamp_off = 0.0
        if log.odom is not None and len(log.odom):
            stamp_off = _clock_offset_s(log.odom.stamps, log.odom.log_ns, warnings)
        last_s = max(float(map_t[-1]), data_end - stamp_off)
        for t in ticks:
            tl = t0_s + t  # recorded maps are timed by log time
            j = int(np.searchsorted(map_t, tl, side="right")) - 1
            if j < 0 or tl > last_s:
                continue
            g = maps[j].grid
            pose = _interp_poses(np.array([tl + stamp_off]), res.stamps, ekf_poses)[0]
            win = crop_grid(g, float(pose[0]), float(pose[1]), settings.window_m)
            windows.append(make_window(log.name, float(t), win, (pose[0], pose[1], pose[2]), g.cells.size))
        grid = maps[-1].grid
        n_scans = len(si)
    else:
        warnings["no scans and no recorded map: empty grid"] += 1
        grid = Grid(np.full((1, 1), -1, dtype=np.int8), settings.resolution_m, (0.0, 0.0, 0.0))
    return Acquired(log.name, ekf_traj, odom_traj, laser_traj, grid, tuple(windows), n_scans, warnings)


def _snapshot(
    name: str, m: LogOddsMap, t_s: float, stamp: float, stamps: np.ndarray, poses: np.ndarray, side_m: float
) -> Window:
    pose = _interp_poses(np.array([stamp]), stamps, poses)[0]
    win = m.crop(float(pose[0]), float(pose[1]), side_m)
    return make_window(name, float(t_s), win, (pose[0], pose[1], pose[2]), m.logodds.size)
