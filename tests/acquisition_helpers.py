"""Synthetic robots for the acquisition tests: a room of wall segments, vectorised ray casting, a smooth
drive through it and wheel odometry with chosen drift."""

from __future__ import annotations

import numpy as np

from msotool.model import Odometry, RobotLog, RobotTopics, Scans, Transform2D, wrap_angle

# a 12 x 9 m room with a few obstacles off the drive's path, as segments (x1, y1, x2, y2)
ROOM = np.array(
    [
        [0, 0, 12, 0],
        [12, 0, 12, 9],
        [12, 9, 0, 9],
        [0, 9, 0, 0],  # walls
        [5.7, 3.3, 6.3, 3.3],
        [6.3, 3.3, 6.3, 3.9],
        [6.3, 3.9, 5.7, 3.9],
        [5.7, 3.9, 5.7, 3.3],  # a pillar
        [1, 7.5, 3, 7.5],
        [7, 7, 7, 9],
        [10.5, 1, 11, 3],
        [9.5, 6.5, 11, 6.5],
        [1, 1, 1, 2.5],  # furniture
    ],
    dtype=np.float64,
)


def raycast(
    pose: np.ndarray, angles: np.ndarray, segments: np.ndarray = ROOM, range_max_m: float = 8.0
) -> np.ndarray:
    """Ranges from sensor pose (x, y, yaw) along ``angles`` to the nearest segment (+inf if none)."""
    x, y, yaw = pose
    d = np.stack([np.cos(angles + yaw), np.sin(angles + yaw)], axis=1)  # [B, 2]
    p1 = segments[:, :2]
    e = segments[:, 2:] - p1  # [S, 2]
    w = p1 - np.array([x, y])  # [S, 2]
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # [B, S]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[None, :, 0] * e[None, :, 1] - w[None, :, 1] * e[None, :, 0]) / den
        u = (w[None, :, 0] * d[:, None, 1] - w[None, :, 1] * d[:, None, 0]) / den
    ok = (np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    t = np.where(ok, t, np.inf).min(axis=1)
    return np.where(t <= range_max_m, t, np.inf)


def drive(duration_s: float, rate_hz: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth stamps and poses of a smooth loop through the room (x, y, yaw in the world)."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    w = 2 * np.pi / 60.0
    x = 6.0 + 3.5 * np.sin(w * t)
    y = 4.5 + 2.2 * np.sin(2 * w * t) * 0.5 + 1.5 * np.cos(w * t) - 1.5
    dx, dy = np.gradient(x, t), np.gradient(y, t)
    yaw = np.unwrap(np.arctan2(dy, dx))
    return t, np.column_stack([x, y, yaw])


def wheel_odometry(
    poses: np.ndarray,
    scale_err: float,
    yaw_scale_err: float,
    yaw_bias_rad_s: float,
    dt_s: float,
    rng: np.random.Generator,
    noise_m: float = 0.001,
    noise_rad: float = 0.001,
) -> np.ndarray:
    """Odometry poses integrated from ground-truth increments with scale, yaw-scale and yaw-rate errors."""
    c, s = np.cos(poses[:-1, 2]), np.sin(poses[:-1, 2])
    gx, gy = np.diff(poses[:, 0]), np.diff(poses[:, 1])
    bx, by = c * gx + s * gy, -s * gx + c * gy
    dth = np.diff(poses[:, 2])
    bx = bx * (1 + scale_err) + rng.normal(0, noise_m, len(bx))
    by = by * (1 + scale_err) + rng.normal(0, noise_m * 0.2, len(by))
    dth = dth * (1 + yaw_scale_err) + yaw_bias_rad_s * dt_s + rng.normal(0, noise_rad, len(dth))
    out = np.zeros_like(poses)
    out[0] = (1.0, -2.0, 0.5)  # odometry does not start at the origin (as on the TurtleBot4)
    for i in range(len(bx)):
        yw = out[i, 2]
        out[i + 1, 0] = out[i, 0] + np.cos(yw) * bx[i] - np.sin(yw) * by[i]
        out[i + 1, 1] = out[i, 1] + np.sin(yw) * bx[i] + np.cos(yw) * by[i]
        out[i + 1, 2] = yw + dth[i]
    out[:, 2] = wrap_angle(out[:, 2])
    return out


def _odometry(stamps: np.ndarray, poses: np.ndarray, t0_ns: int, child: str = "base_link") -> Odometry:
    n = len(stamps)
    v = np.hypot(np.gradient(poses[:, 0]), np.gradient(poses[:, 1])) / np.gradient(stamps)
    w = np.gradient(np.unwrap(poses[:, 2])) / np.gradient(stamps)
    return Odometry(
        stamps=stamps.copy(),
        log_ns=(t0_ns + np.round((stamps - stamps[0]) * 1e9)).astype(np.int64),
        x=poses[:, 0].copy(),
        y=poses[:, 1].copy(),
        yaw=wrap_angle(poses[:, 2]),
        vx=v,
        wz=w,
        pose_cov=np.zeros((n, 3, 3)),
        twist_cov=np.zeros((n, 2, 2)),
        frame_id="odom",
        child_frame_id=child,
    )


MOUNT = Transform2D("base_link", "laser", 0.12, -0.03, 0.35)


def synthetic_robot(
    seed: int = 0,
    duration_s: float = 60.0,
    scale_err: float = 0.05,
    yaw_scale_err: float = 0.03,
    yaw_bias_rad_s: float = 0.01,
    with_odom: bool = True,
    beams: int = 360,
    scan_hz: float = 5.0,
    range_noise_m: float = 0.01,
    name: str = "tb3_0",
) -> RobotLog:
    """A RobotLog of a robot driving the room: scans (mounted with MOUNT), odometry, ground truth."""
    rng = np.random.default_rng(seed)
    t_start = 1000.0
    stamps, gt = drive(duration_s)
    stamps = stamps + t_start
    t0_ns = int(t_start * 1e9)
    angles = -np.pi + (2 * np.pi / beams) * np.arange(beams)
    every = round(20.0 / scan_hz)
    scan_idx = np.arange(0, len(stamps), every)
    ranges = np.empty((len(scan_idx), beams), dtype=np.float32)
    for k, i in enumerate(scan_idx):
        c, s = np.cos(gt[i, 2]), np.sin(gt[i, 2])
        sensor = (
            gt[i, 0] + c * MOUNT.x - s * MOUNT.y,
            gt[i, 1] + s * MOUNT.x + c * MOUNT.y,
            gt[i, 2] + MOUNT.yaw,
        )
        r = raycast(np.array(sensor), angles)
        r = r + rng.normal(0, range_noise_m, beams)
        r[rng.random(beams) < 0.03] = np.nan
        ranges[k] = r
    sc_stamps = stamps[scan_idx] + 0.003  # scans are not stamped with the odometry's stamps
    scans = Scans(
        stamps=sc_stamps,
        log_ns=(t0_ns + np.round((sc_stamps - t_start) * 1e9)).astype(np.int64),
        ranges=ranges,
        angle_min=float(angles[0]),
        angle_increment=float(2 * np.pi / beams),
        range_min=0.12,
        range_max=8.0,
        frame_id="laser",
    )
    odom = None
    if with_odom:
        od = wheel_odometry(gt, scale_err, yaw_scale_err, yaw_bias_rad_s, 0.05, rng)
        odom = _odometry(stamps, od, t0_ns)
    return RobotLog(
        name=name,
        topics=RobotTopics(
            scan=f"/{name}/scan",
            odom=f"/{name}/odom" if with_odom else None,
            ground_truth=f"/{name}/ground_truth",
        ),
        scans=scans,
        odom=odom,
        ground_truth=_odometry(stamps, gt, t0_ns),
        static_tf=(Transform2D("base_footprint", "base_link", 0.0, 0.0, 0.0), MOUNT),
        start_ns=t0_ns,
        end_ns=int(t0_ns + duration_s * 1e9),
    )
