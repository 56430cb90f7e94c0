"""The acquisition stage, phase by phase: wheels → laser (recorded or matched) → fusion → map → windows.

Each phase is one function from what the earlier phases made (the small frozen dataclasses below) to
what the next needs; :func:`acquire` only calls them in order. Every phase adds to the same warning
counter, in the order the phases run.
"""

from __future__ import annotations

from collections import Counter, OrderedDict
from dataclasses import dataclass, field, replace

import numpy as np

from .. import se2
from ..config import AcquisitionSettings
from ..errors import InputError
from ..model import Grid, Odometry, Pose2D, RecordedMap, RobotLog, Scans, Trajectory, Window, wrap_angle
from ..pose_graph import Tie
from ..se2 import between, compose
from .deskew import Deskewing, beam_times, sweep_velocities
from .ekf import LaserMatches, Wheels, run_ekf, sane_variances
from .laser_odometry import LaserOdometry, laser_odometry, plausible_increments, sweep_direction
from .loop_closure import CLOUD_CACHE, ScanCloud, close_loops
from .mapping import LogOddsMap, crop_grid
from .mount import BASE_FRAMES, ascending, sensor_placement, upright
from .submap import ScanPoints
from .wheels import SLIP_LEVER_M, calibrate_odometry, measured_noise, scan_time_offset_s, twist_noise
from .window import make_window, window_side_m

MAP_BATCH = 64  # scans whose map-update geometry is computed together
CLOCK_MISMATCH_S = 1.0  # header stamps this far from log times run on another clock (e.g. sim time)
AT_BASE: Pose2D = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Acquired:
    """What acquisition made of one robot."""

    name: str
    ekf: Trajectory
    odom: Trajectory | None
    laser: Trajectory | None
    grid: Grid
    windows: tuple[Window, ...]
    scans: int
    warnings: Counter[str] = field(default_factory=Counter)
    window_m: float = 0.0  # the side of its windows (acquisition.window_m, resolved)
    loops: tuple[Tie, ...] = ()  # the loops it closed on its own path (acquisition.loop_closure)


@dataclass(frozen=True)
class WheelOdometry:
    """The wheel odometry messages kept, their poses from the first one's (the map frame's origin)."""

    stamps: np.ndarray  # [N] ascending
    poses: np.ndarray  # [N, 3]
    twist_var: np.ndarray  # [N, 2] variances of (v, w), the settings' std as a floor
    plausible: np.ndarray  # bool [N-1]: increments a robot can make


@dataclass(frozen=True)
class KeptScans:
    """The laser scans kept (in time order; an upside-down lidar's turned upright), or none."""

    scans: Scans | None
    order: np.ndarray  # int indices into ``scans``
    mount: Pose2D = AT_BASE  # the lidar's pose on the base

    def stamps(self) -> np.ndarray:
        assert self.scans is not None
        return self.scans.stamps[self.order].astype(np.float64)


@dataclass(frozen=True)
class LaserTrack:
    """Laser odometry, recorded or matched: what the EKF takes, and how the scans relate to the base."""

    matches: LaserMatches
    poses: np.ndarray  # [M, 3] the laser's own trajectory, at ``matches.stamps``
    mount: Pose2D  # the lidar's pose on the base
    scan_delay_s: float  # added to the scan stamps to put them on the odometry's clock
    usable: np.ndarray | None  # bool [M]: matches to calibrate the wheels against (None: recorded, none)
    deskewing: Deskewing | None = None  # how the scans were deskewed (per kept scan), if they were
    # the first kept scans' points as matched (by index into the kept scans), for loop closure
    points: dict[int, ScanPoints] = field(default_factory=dict, compare=False, repr=False)


@dataclass(frozen=True)
class Fused:
    """The EKF's poses at every event time, in the map frame, and the trajectory it reports."""

    stamps: np.ndarray  # [K]
    poses: np.ndarray  # [K, 3]
    trajectory: Trajectory  # at the laser measurements (all events without a laser)
    loops: tuple[Tie, ...] = ()  # the loops closed on it (which it meets)


def acquire(log: RobotLog, settings: AcquisitionSettings, tick_times_s: np.ndarray, t0_s: float) -> Acquired:
    """Run the acquisition stage for one robot; ``tick_times_s`` are session-relative tick times."""
    warnings: Counter[str] = Counter()
    wheels = wheel_odometry(log, settings, warnings)
    kept = kept_scans(log, settings, warnings)
    track = laser_track(log, kept, wheels, settings, warnings)
    fused = fuse(log.name, fusion_wheels(wheels, track, settings, warnings), track, settings, warnings)
    if settings.loop_closure.enabled and track is not None and kept.scans is not None:
        fused = closed_loops(fused, kept, track, settings, warnings)
    ticks = np.sort(np.asarray(tick_times_s, dtype=np.float64))
    side = window_side_m(settings.window_m, kept.scans, settings.resolution_m)
    if maps_from_scans(log, kept, settings, warnings):
        grid, windows = scan_map(log.name, kept, track, fused, ticks, t0_s, settings, side, warnings)
    elif log.maps:
        grid, windows = recorded_map(log, fused, ticks, t0_s, side, warnings)
    else:
        warnings["no scans and no recorded map: empty grid"] += 1
        grid = Grid(np.full((1, 1), -1, dtype=np.int8), settings.resolution_m, AT_BASE)
        windows = ()
    # wheel and laser odometry start at (0, 0, 0) too (their first stamps are within a message of it)
    odom = _trajectory(wheels.stamps, wheels.poses) if wheels is not None else None
    laser = _from_first(_trajectory(track.matches.stamps, track.poses)) if track is not None else None
    return Acquired(
        log.name, fused.trajectory, odom, laser, grid, windows, len(kept.order), warnings, side, fused.loops
    )


# --- wheels ----------------------------------------------------------------------------------------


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


def usable_odometry(odom: Odometry, topic: str, warnings: Counter[str]) -> np.ndarray:
    """Indices (arrival order) of the odometry messages kept: a non-finite pose (a driver's glitch) is
    dropped and counted, then :func:`monotonic_indices` applies."""
    finite = np.flatnonzero(np.isfinite(odom.x) & np.isfinite(odom.y) & np.isfinite(odom.yaw))
    if len(finite) < len(odom.stamps):
        warnings[f"{topic}: non-finite pose, dropped"] += len(odom.stamps) - len(finite)
    return finite[monotonic_indices(odom.stamps[finite], topic, warnings)]


def wheel_odometry(
    log: RobotLog, settings: AcquisitionSettings, warnings: Counter[str]
) -> WheelOdometry | None:
    """The robot's wheel odometry, or None with fewer than two usable messages."""
    odom = log.odom
    if odom is None or len(odom) < 2:
        return None
    kept = usable_odometry(odom, "odom", warnings)
    if len(kept) < 2:
        return None
    stamps = odom.stamps[kept].astype(np.float64)
    raw = _odometry_poses(odom, kept)
    poses = between(raw[0], raw)  # the first odometry pose is the map frame's origin
    # a driver's twist covariance is its claim; real wheels stall, slip and glitch, so the settings' std
    # is a floor, not only a fallback
    ekf = settings.ekf
    floor = np.array([ekf.odom_std_v**2, ekf.odom_std_w**2])
    twist_var = np.maximum(sane_variances(odom.twist_cov[kept], floor), floor)
    return WheelOdometry(stamps, poses, twist_var, plausible_increments(stamps, poses, settings.scanmatch))


# --- laser -----------------------------------------------------------------------------------------


def kept_scans(log: RobotLog, settings: AcquisitionSettings, warnings: Counter[str]) -> KeptScans:
    """The scans in time order (an out-of-order or repeated stamp dropped)."""
    scans = log.scans if log.scans is not None and len(log.scans) > 0 else None
    if settings.map_source == "scans" and scans is None:
        raise InputError(f"robot {log.name}: acquisition.map_source is 'scans' but it has no laser scans")
    if scans is None:
        return KeptScans(None, np.zeros(0, np.int64))
    mount, flipped = _mount_offset(log, scans, warnings)
    scans = ascending(scans)  # the one place the beams' order and the mount's flip are applied
    if flipped:  # from here on the lidar is upright
        warnings["the lidar is mounted upside down: its scans mirrored"] += 1
        scans = upright(scans)
    return KeptScans(scans, monotonic_indices(scans.stamps, "scan", warnings), mount)


def laser_track(
    log: RobotLog,
    kept: KeptScans,
    wheels: WheelOdometry | None,
    settings: AcquisitionSettings,
    warnings: Counter[str],
) -> LaserTrack | None:
    """The recorded laser odometry if the settings ask for it and there is one, else the scans matched;
    None without either."""
    use_recorded = settings.laser_odometry == "recorded"
    if use_recorded and (log.laser_odom is None or len(log.laser_odom) < 2):
        warnings["no recorded laser odometry: scan matching instead"] += 1
        use_recorded = False
    if use_recorded and log.laser_odom is not None:
        return recorded_laser(log, log.laser_odom, kept, settings, warnings)
    if kept.scans is not None and len(kept.order) >= 1:
        return matched_laser(log, kept, wheels, settings, warnings)
    return None


def recorded_laser(
    log: RobotLog,
    laser_odom: Odometry,
    kept: KeptScans,
    settings: AcquisitionSettings,
    warnings: Counter[str],
) -> LaserTrack:
    """The recorded laser odometry as matches of each message against the previous one."""
    idx = usable_odometry(laser_odom, "laser_odom", warnings)
    raw = _odometry_poses(laser_odom, idx)
    chain = between(raw[0], raw)
    n = len(idx)
    previous = np.maximum(np.arange(n) - 1, 0)  # each message measures the motion since the previous one
    sm = settings.scanmatch
    floor = np.array([sm.std_xy_m**2, sm.std_xy_m**2, sm.std_yaw_rad**2])
    pose_var = sane_variances(laser_odom.pose_cov[idx], floor)
    # a recorded pose covariance grows along the path; the increment's is the difference (at least the
    # settings' per-match floor)
    inc_var = np.maximum(np.diff(pose_var, axis=0, prepend=pose_var[:1]), floor)
    cov = np.zeros((n, 3, 3))
    cov[:, [0, 1, 2], [0, 1, 2]] = inc_var
    stamps = laser_odom.stamps[idx].astype(np.float64)
    matches = LaserMatches(stamps, previous, between(chain[previous], chain), cov, np.ones(n, dtype=bool))
    return LaserTrack(matches, chain, kept.mount, 0.0, None)


def matched_laser(
    log: RobotLog,
    kept: KeptScans,
    wheels: WheelOdometry | None,
    settings: AcquisitionSettings,
    warnings: Counter[str],
) -> LaserTrack:
    """The scans registered scan-to-submap (seeded by the wheels), their stamps put on the wheels' clock."""
    assert kept.scans is not None
    mount = kept.mount
    stamps = kept.stamps()
    seed = se2.interpolate(stamps, wheels.stamps, wheels.poses) if wheels is not None else None
    sm, res = settings.scanmatch, settings.resolution_m
    first: Counter[str] = Counter()
    # loop closure matches the same points again: the first CLOUD_CACHE come along (its cache's bound)
    keep = CLOUD_CACHE if settings.loop_closure.enabled else 0
    odometry = laser_odometry(kept.scans, kept.order, mount, sm, res, seed, first, keep_points=keep)
    delay_s = _scan_delay_s(wheels, stamps, odometry)
    deskewing = None
    if wheels is not None and seed is not None:
        deskewing = _deskewing(kept, mount, wheels, stamps + delay_s, seed, settings, warnings)
    if deskewing is not None:  # matched again, each sweep moved to one pose by the wheels' motion over it
        odometry = laser_odometry(kept.scans, kept.order, mount, sm, res, seed, warnings, deskewing, keep)
        delay_s = _scan_delay_s(wheels, stamps, odometry)
    else:
        warnings.update(first)
    if delay_s != 0.0:
        late = "late" if delay_s < 0 else "early"
        warnings[f"scan stamps {abs(delay_s) * 1e3:.0f} ms {late} against the odometry's: shifted"] += 1
        stamps = stamps + delay_s
    usable = odometry.ok & ~odometry.degenerate
    matches = LaserMatches(stamps, odometry.keyframe, odometry.relative, odometry.cov, odometry.ok)
    return LaserTrack(matches, odometry.poses, mount, delay_s, usable, deskewing, odometry.points)


def _scan_delay_s(wheels: WheelOdometry | None, stamps: np.ndarray, odometry: LaserOdometry) -> float:
    """What the scan stamps are late by against the odometry's (0.0 without wheels)."""
    if wheels is None:
        return 0.0
    usable = odometry.ok & ~odometry.degenerate
    return scan_time_offset_s(
        wheels.stamps, wheels.poses, stamps, odometry.keyframe, odometry.relative, usable
    )


def _deskewing(
    kept: KeptScans,
    mount: Pose2D,
    wheels: WheelOdometry,
    middles_s: np.ndarray,
    seed: np.ndarray,
    settings: AcquisitionSettings,
    warnings: Counter[str],
) -> Deskewing | None:
    """How to deskew the scans (their sweeps centred on ``middles_s``, on the wheels' clock); None where the
    recording does not time its beams or the settings say not to."""
    scans, sm = kept.scans, settings.scanmatch
    if scans is None or scans.time_increment_s == 0.0 or not sm.deskew:
        return None
    beams = scans.ranges.shape[1]
    velocities = sweep_velocities(middles_s, abs(scans.time_increment_s) * beams, wheels.stamps, wheels.poses)
    direction = {"as_recorded": 1, "reversed": -1}.get(sm.beam_order)
    if direction is None:
        direction = sweep_direction(scans, kept.order, mount, sm, settings.resolution_m, seed, velocities)
        if direction == 0:
            warnings["laser odometry: the beams' order in time could not be told: scans not deskewed"] += 1
            return None
        if direction < 0:
            warnings["laser odometry: the beams were taken in the reverse order of time_increment's"] += 1
    return Deskewing(beam_times(beams, scans.time_increment_s, direction), velocities)


def _mount_offset(log: RobotLog, scans: Scans, warnings: Counter[str]) -> tuple[Pose2D, bool]:
    """The lidar's pose on the base, and whether it is upside down."""
    frame = scans.frame_id.strip().lstrip("/")
    base = log.odom.child_frame_id if log.odom is not None and log.odom.child_frame_id else None
    if not frame or frame.split("/")[-1] in BASE_FRAMES or (base and frame == base.strip().lstrip("/")):
        return AT_BASE, False
    placed = sensor_placement(log.static_tf, frame, base)
    if placed is None:
        warnings[f"no static transform from the base frame to {frame}: scans taken at the base"] += 1
        return AT_BASE, False
    return placed


# --- fusion ----------------------------------------------------------------------------------------


def fusion_wheels(
    wheels: WheelOdometry | None,
    track: LaserTrack | None,
    settings: AcquisitionSettings,
    warnings: Counter[str],
) -> Wheels | None:
    """The wheels as the EKF takes them: calibrated and their noise measured against matched laser
    odometry where the settings ask for it, else their noise from the twist covariances."""
    if wheels is None:
        return None
    ekf = settings.ekf
    poses, inc_var = wheels.poses, None
    # against the keyframe matches (on real scans nearly every map match is degenerate, which would leave
    # too little to fit); a recorded laser odometry is not used for this
    if track is not None and track.usable is not None:
        laser_stamps = track.matches.stamps
        if ekf.calibrate_odometry:
            poses = calibrate_odometry(
                wheels.stamps,
                poses,
                laser_stamps,
                track.poses,
                track.usable,
                ekf.calibration_memory_s,
                warnings,
            )
        if ekf.adaptive_noise:
            noise = measured_noise(
                wheels.stamps, poses, laser_stamps, track.poses, track.usable, wheels.plausible
            )
            if noise is not None:
                step = se2.between(poses[:-1], poses[1:])
                travel = np.hypot(step[:, 0], step[:, 1]) + SLIP_LEVER_M * np.abs(step[:, 2])
                inc_var = noise[0][None, :] * (travel + np.diff(wheels.stamps))[:, None]
    if inc_var is None:
        inc_var = twist_noise(wheels.stamps, wheels.twist_var, ekf)
    return Wheels(wheels.stamps, poses, inc_var, wheels.plausible)


def fuse(
    name: str,
    wheels: Wheels | None,
    track: LaserTrack | None,
    settings: AcquisitionSettings,
    warnings: Counter[str],
) -> Fused:
    """The EKF over the wheels and the laser, in the map frame (the first reported pose is (0, 0, 0))."""
    matches = track.matches if track is not None else None
    result = run_ekf(settings.ekf, warnings, wheels, matches)
    if len(result.stamps) == 0:
        raise InputError(f"robot {name}: no odometry and no laser scans to locate it with")
    # the fused trajectory is reported at the laser measurements (the poses the map is built at) when
    # there are any: between them it is only the wheel odometry's short-term extrapolation
    if matches is not None:
        reported = np.isin(result.stamps, matches.stamps)
    else:
        reported = np.ones(len(result.stamps), dtype=bool)
    poses = between(result.poses[reported][0], result.poses)
    return Fused(result.stamps, poses, _trajectory(result.stamps[reported], poses[reported]))


def closed_loops(
    fused: Fused, kept: KeptScans, track: LaserTrack, settings: AcquisitionSettings, warnings: Counter[str]
) -> Fused:
    """The fused poses corrected where the robot's own scans close a loop (acquisition.loop_closure)."""
    assert kept.scans is not None
    stamps = kept.stamps() + track.scan_delay_s
    at_scans = se2.interpolate(stamps, fused.stamps, fused.poses)
    mount = np.asarray(track.mount, dtype=np.float64)
    # seeded with laser odometry's points of the same scans (the same sweeps): not computed again
    cache = OrderedDict(sorted(track.points.items()))
    cloud = ScanCloud(kept.scans, kept.order, mount, settings.scanmatch, track.deskewing, cache)
    correction = close_loops(stamps, at_scans, cloud, settings.loop_closure, settings.resolution_m)
    if correction.loops:
        warnings["loop closure: loops closed"] += correction.loops
    if not correction.moved:
        if correction.loops:
            warnings["loop closure: the loops agree with the fused trajectory, not moved"] += 1
        return replace(fused, loops=correction.ties)
    poses = correction.apply(fused.stamps, fused.poses)
    reported = fused.trajectory.stamps  # some of the event stamps
    trajectory = _trajectory(reported, poses[np.isin(fused.stamps, reported)])
    return Fused(fused.stamps, poses, trajectory, correction.ties)


# --- map and windows -------------------------------------------------------------------------------


def maps_from_scans(
    log: RobotLog, kept: KeptScans, settings: AcquisitionSettings, warnings: Counter[str]
) -> bool:
    """Whether the map is built from the scans (else it is the recorded /map, or empty)."""
    if settings.map_source == "recorded":
        if log.maps:
            return False
        if kept.scans is None:
            raise InputError(f"robot {log.name}: acquisition.map_source is 'recorded' but it has no /map")
        warnings["no recorded map: mapped from scans"] += 1
        return True
    return kept.scans is not None and len(kept.order) > 0


def scan_map(
    name: str,
    kept: KeptScans,
    track: LaserTrack | None,
    fused: Fused,
    ticks: np.ndarray,
    t0_s: float,
    settings: AcquisitionSettings,
    window_m: float,
    warnings: Counter[str],
) -> tuple[Grid, tuple[Window, ...]]:
    """The map built from the scans at the fused poses, and a ``window_m`` window at each tick from the
    first scan to the robot's last data (the scans up to a tick's stamp are in its window)."""
    scans = kept.scans
    assert scans is not None
    stamps = kept.stamps()
    clock_offset = _clock_offset_s(stamps, scans.log_ns[kept.order], warnings)
    stamps = stamps + (track.scan_delay_s if track is not None else 0.0)
    tick_stamps = t0_s + ticks + clock_offset
    base = se2.interpolate(stamps, fused.stamps, fused.poses)
    sensor = compose(base, np.asarray(track.mount if track is not None else AT_BASE))
    grid = LogOddsMap(settings.resolution_m, settings.mapping)
    done = 0

    def feed(upto: int) -> None:
        """Integrate scans [done, upto) in batches (their geometry vectorised together)."""
        nonlocal done
        for start in range(done, upto, MAP_BATCH):
            end = min(start + MAP_BATCH, upto)
            ranges, angles = scans.ranges[kept.order[start:end]], scans.angles
            if track is not None and track.deskewing is not None:
                ranges, angles = track.deskewing.polar(start, ranges, angles, np.asarray(track.mount))
            grid.integrate_batch(sensor[start:end], ranges, angles, scans.range_min, scans.range_max)
        done = max(done, upto)

    windows = []
    data_end = float(fused.stamps[-1])
    for k in range(int(np.searchsorted(tick_stamps, stamps[0], side="left")), len(ticks)):
        if tick_stamps[k] > data_end:
            break
        feed(int(np.searchsorted(stamps, tick_stamps[k], side="right")))
        pose = se2.interpolate(np.array([tick_stamps[k]]), fused.stamps, fused.poses)[0]
        window = grid.crop(float(pose[0]), float(pose[1]), window_m)
        windows.append(make_window(name, float(ticks[k]), window, _pose(pose), grid.logodds.size))
    feed(len(kept.order))
    return grid.grid(), tuple(windows)


def recorded_map(
    log: RobotLog,
    fused: Fused,
    ticks: np.ndarray,
    t0_s: float,
    window_m: float,
    warnings: Counter[str],
) -> tuple[Grid, tuple[Window, ...]]:
    """The last recorded /map, and at each tick the latest one before it cropped (``window_m``) around
    the fused pose."""
    maps: list[RecordedMap] = sorted(log.maps, key=lambda m: m.log_ns)
    map_times = np.array([m.log_ns * 1e-9 for m in maps])
    stamp_offset = 0.0
    if log.odom is not None and len(log.odom):
        stamp_offset = _clock_offset_s(log.odom.stamps, log.odom.log_ns, warnings)
    last_s = max(float(map_times[-1]), float(fused.stamps[-1]) - stamp_offset)
    windows = []
    for t in ticks:
        log_t = t0_s + t  # recorded maps are timed by log time
        j = int(np.searchsorted(map_times, log_t, side="right")) - 1
        if j < 0 or log_t > last_s:
            continue
        full = maps[j].grid
        pose = se2.interpolate(np.array([log_t + stamp_offset]), fused.stamps, fused.poses)[0]
        window = crop_grid(full, float(pose[0]), float(pose[1]), window_m)
        windows.append(make_window(log.name, float(t), window, _pose(pose), full.cells.size))
    return maps[-1].grid, tuple(windows)


def _clock_offset_s(stamps: np.ndarray, log_ns: np.ndarray, warnings: Counter[str]) -> float:
    """Header clock minus log clock, when they differ by more than CLOCK_MISMATCH_S (else 0)."""
    if len(stamps) == 0:
        return 0.0
    offset = float(np.median(stamps - log_ns.astype(np.float64) * 1e-9))
    if abs(offset) > CLOCK_MISMATCH_S:
        warnings["header stamps on another clock than log times: ticks shifted"] += 1
        return offset
    return 0.0


# --- arrays ----------------------------------------------------------------------------------------


def _odometry_poses(odom: Odometry, idx: np.ndarray) -> np.ndarray:
    return np.column_stack([odom.x[idx], odom.y[idx], odom.yaw[idx]]).astype(np.float64)


def _trajectory(stamps: np.ndarray, poses: np.ndarray) -> Trajectory:
    return Trajectory(
        np.asarray(stamps, dtype=np.float64).copy(),
        poses[:, 0].copy(),
        poses[:, 1].copy(),
        np.asarray(wrap_angle(poses[:, 2]), dtype=np.float64),
    )


def _from_first(traj: Trajectory) -> Trajectory:
    """The trajectory moved so that its first pose is (0, 0, 0)."""
    poses = np.column_stack([traj.x, traj.y, traj.yaw])
    return _trajectory(traj.stamps, between(poses[0], poses))


def _pose(p: np.ndarray) -> Pose2D:
    return (p[0], p[1], p[2])
