"""``msotool split``: one robot's long run as a multi-robot session with ground truth.

The run is cut into overlapping stretches (fractions of its scan time span); stretch k becomes robot
``r<k>`` with its own recording, as if k robots had driven those stretches at once:

- every stretch's stamps are shifted so that all robots start at the first stretch's first scan (the
  robots explore in parallel; the stretches were driven one after the other);
- each robot's wheel odometry restarts at (0, 0, 0) at its first scan (interpolated there);
- ground truth stays in the world frame (only its stamps shift);
- each stretch starts at its first scan that has a ground-truth pose of its own, so that
  ``initial_poses.yaml`` holds each robot's true pose at its first scan (where no scan of the stretch has
  one, it is interpolated linearly — x, y and the yaw the short way round — or the nearest pose used);
- ``reference.pgm``/``.yaml``: a log-odds map of the whole run's scans at their ground-truth poses
  (msotool's own mapper), with every beam cleared no further than ``map_range_m``.

A tool, not a stage: it reads a recording through :mod:`msotool.io` and writes a session folder.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml

from ..acquisition.mapping import LogOddsMap
from ..acquisition.mount import sensor_placement, upright
from ..config import MappingSettings
from ..errors import InputError, UsageError
from ..io.atomic import write_text
from ..io.mapfile import save_map
from ..io.outdir import check_out, replace_dir
from ..io.recordings import open_session
from ..io.sidecars import save_initial_poses
from ..io.writer import Laser, RobotRecording, write_robot_mcap
from ..model import Grid, Odometry, Pose2D, RobotLog, Scans, Trajectory
from ..se2 import between, compose, interpolate

Segment = tuple[float, float]


@dataclass(frozen=True)
class SplitOptions:
    """How a run is split."""

    segments: tuple[Segment, ...]
    resolution_m: float = 0.05  # reference map
    map_range_m: float = 10.0  # reference map: beams clear free space no further than this
    prefix: str = "r"  # robot names r0, r1, ...


def even_segments(robots: int, overlap: float) -> tuple[Segment, ...]:
    """``robots`` stretches of equal length, each sharing ``overlap`` of its length with the next."""
    if robots < 1:
        raise UsageError(f"--robots must be at least 1, got {robots}")
    if not 0.0 <= overlap < 1.0:
        raise UsageError(f"--overlap must be in [0, 1), got {overlap}")
    length = 1.0 / (robots - (robots - 1) * overlap)
    step = length * (1.0 - overlap)
    return tuple((round(k * step, 9), round(min(k * step + length, 1.0), 9)) for k in range(robots))


def parse_segments(text: str) -> tuple[Segment, ...]:
    """``0:0.42,0.30:0.72,0.60:1.0`` → ((0, 0.42), (0.3, 0.72), (0.6, 1.0)), validated."""
    out = []
    for part in text.split(","):
        try:
            a, b = (float(v) for v in part.split(":"))
        except ValueError:
            raise UsageError(f"--segments: expected start:end fractions, got {part!r}") from None
        if not 0.0 <= a < b <= 1.0:
            raise UsageError(f"--segments: need 0 <= start < end <= 1, got {part!r}")
        out.append((a, b))
    return tuple(out)


def interpolate_pose(traj: Trajectory, t: float) -> tuple[Pose2D, bool]:
    """The pose at ``t``: linear in x, y and (unwrapped) yaw between the samples around it; outside the
    samples, the nearest one. Second value: whether ``t`` was inside."""
    inside = bool(traj.stamps[0] <= t <= traj.stamps[-1])
    x, y, yaw = interpolate(t, traj.stamps, _poses(traj))[0]
    return (float(x), float(y), float(yaw)), inside


def _poses(traj: Trajectory) -> np.ndarray:
    return np.column_stack([traj.x, traj.y, traj.yaw])


def _traj(stamps: np.ndarray, poses: np.ndarray) -> Trajectory:
    return Trajectory(np.asarray(stamps, dtype=np.float64), poses[:, 0], poses[:, 1], poses[:, 2])


def _window(traj: Trajectory, t0: float, t1: float) -> Trajectory:
    keep = (traj.stamps >= t0) & (traj.stamps <= t1)
    return Trajectory(traj.stamps[keep], traj.x[keep], traj.y[keep], traj.yaw[keep])


def restarted_odometry(odom: Trajectory, t0: float, t1: float) -> Trajectory:
    """Odometry over [t0, t1] re-expressed from its pose at ``t0`` (interpolated there): starts at zero."""
    start, _ = interpolate_pose(odom, t0)
    part = _window(odom, t0, t1)
    stamps, poses = part.stamps, _poses(part)
    if not stamps.size or stamps[0] > t0:
        stamps = np.concatenate([[t0], stamps])
        poses = np.vstack([np.asarray(start)[None, :], poses])
    return _traj(stamps, between(np.asarray(start), poses))


def _scans_window(scans: Scans, t0: float, t1: float, shift_s: float) -> Scans:
    keep = (scans.stamps >= t0) & (scans.stamps <= t1)
    stamps = scans.stamps[keep] + shift_s
    return replace(
        scans, stamps=stamps, log_ns=np.rint(stamps * 1e9).astype(np.int64), ranges=scans.ranges[keep]
    )


def _shifted(traj: Trajectory, shift_s: float) -> Trajectory:
    return Trajectory(traj.stamps + shift_s, traj.x, traj.y, traj.yaw)


def _the_robot(path: str) -> tuple[RobotLog, Scans, Odometry, Odometry]:
    session = open_session([path])
    if len(session.robots) != 1:
        raise InputError(f"split needs a recording of one robot, found {sorted(session.robots)}", path)
    log = next(iter(session.robots.values()))
    if log.scans is None or len(log.scans) < 2:
        raise InputError("split needs laser scans", path)
    if log.odom is None or len(log.odom) < 2:
        raise InputError("split needs wheel odometry", path)
    if log.ground_truth is None or len(log.ground_truth) < 2:
        raise InputError("split needs ground truth (convert with --truth or --poses-as ground_truth)", path)
    return log, log.scans, log.odom, log.ground_truth


def reference_map(
    scans: Scans, truth: Trajectory, mount: Pose2D, resolution_m: float, map_range_m: float
) -> Grid:
    """The map of the scans taken where the ground truth has a pose (within 1 ms), at those poses.
    Readings beyond ``map_range_m`` (and no-returns) clear free space up to it and mark no wall."""
    idx = np.searchsorted(truth.stamps, scans.stamps).clip(1, len(truth) - 1)
    near = np.where(
        np.abs(truth.stamps[idx - 1] - scans.stamps) <= np.abs(truth.stamps[idx] - scans.stamps), idx - 1, idx
    )
    keep = np.abs(truth.stamps[near] - scans.stamps) <= 1e-3
    if not keep.any():
        raise InputError("no scan has a ground-truth pose at its stamp: cannot build the reference map")
    base = _poses(truth)[near[keep]]
    sensor = compose(base, np.asarray(mount, dtype=np.float64)[None, :])
    ranges = scans.ranges[keep].astype(np.float64)
    ranges[ranges > map_range_m] = np.inf  # includes the no-returns: free up to map_range_m
    m = LogOddsMap(resolution_m, MappingSettings())
    m.integrate_batch(sensor, ranges, scans.angles, scans.range_min, map_range_m)
    return m.grid()


@dataclass(frozen=True)
class Stretch:
    """One robot made of a stretch of the run."""

    robot: str
    segment: Segment
    start_s: float  # first scan's stamp in the run
    end_s: float  # last scan's stamp in the run
    shift_s: float  # added to every stamp of the stretch
    scans: int
    initial_pose: Pose2D
    initial_pose_interpolated: bool  # the first scan had no ground-truth pose of its own


def _stretch(
    k: int,
    seg: Segment,
    log: RobotLog,
    parts: tuple[Scans, Odometry, Odometry],
    opts: SplitOptions,
    t0: float,
) -> tuple[Stretch, RobotRecording, list[str]]:
    scans, odom, gt = parts
    span = scans.stamps[-1] - scans.stamps[0]
    lo, hi = scans.stamps[0] + seg[0] * span, scans.stamps[0] + seg[1] * span
    truth = gt.trajectory()
    inside = _from_first_truth(scans.stamps[(scans.stamps >= lo) & (scans.stamps <= hi)], truth.stamps)
    if inside.size < 2:
        raise InputError(f"segment {seg[0]}:{seg[1]} holds fewer than 2 scans", log.name)
    first, last = float(inside[0]), float(inside[-1])
    shift = (t0 if k else first) - first
    name = f"{opts.prefix}{k}"
    pose, had_it = interpolate_pose(truth, first)
    exact = bool(np.any(np.abs(truth.stamps - first) <= 1e-3))
    warnings = [] if had_it else [f"{name}: first scan outside the ground truth; its nearest pose used"]
    mount, _ = _mount(log, scans)
    rec = RobotRecording(
        name,
        (Laser("scan", _scans_window(scans, first, last, shift), mount),),
        _shifted(restarted_odometry(odom.trajectory(), first, last), shift),
        _shifted(_window(truth, first, last), shift),
    )
    info = Stretch(name, seg, first, last, shift, int(inside.size), pose, not exact)
    return info, rec, warnings


def _from_first_truth(stamps: np.ndarray, truth_stamps: np.ndarray) -> np.ndarray:
    """The stretch's scan stamps from its first one with a ground-truth pose of its own (within 1 ms):
    a robot's frame starts at its first scan, and its initial pose must be where it truly was then; a
    pose interpolated over a second of turning is a few degrees off, which turns the robot's whole map
    (the MIT CSAIL log's corrected poses come about once a second). All of them where none has one."""
    j = np.searchsorted(truth_stamps, stamps).clip(1, max(len(truth_stamps) - 1, 1))
    near = np.minimum(np.abs(truth_stamps[j - 1] - stamps), np.abs(truth_stamps[j] - stamps))
    exact = np.flatnonzero(near <= 1e-3)
    return stamps[exact[0] :] if exact.size else stamps


def _mount(log: RobotLog, scans: Scans) -> tuple[Pose2D, bool]:
    """The lidar's planar pose on the base, and whether it is mounted upside down."""
    base = log.odom.child_frame_id if log.odom is not None else None
    placed = sensor_placement(log.static_tf, scans.frame_id, base) if scans.frame_id else None
    if placed is None:
        return (0.0, 0.0, 0.0), False
    (x, y, yaw), flipped = placed
    return (float(x), float(y), float(yaw)), flipped


def split_recording(
    path: str, out_dir: str | Path, options: SplitOptions, force: bool = False
) -> tuple[list[Stretch], list[str]]:
    """Write the session folder: ``r<k>.mcap`` per stretch, ``initial_poses.yaml``, ``reference.pgm/yaml``
    and ``split.yaml`` (what was done). Returns the stretches and warnings."""
    out = check_out(out_dir, [path], force=force)
    log, scans, odom, gt = _the_robot(path)
    mount, flipped = _mount(log, scans)
    if flipped:  # the stretches are written with a planar mount: as an upright lidar there sees them
        scans = upright(scans)
    stretches: list[Stretch] = []
    warnings: list[str] = []

    def build(tmp: Path) -> None:
        t0 = 0.0
        for k, seg in enumerate(options.segments):
            info, rec, w = _stretch(k, seg, log, (scans, odom, gt), options, t0)
            t0 = info.start_s if k == 0 else t0
            write_robot_mcap(tmp / f"{info.robot}.mcap", rec)
            stretches.append(info)
            warnings.extend(w)
        save_initial_poses(tmp / "initial_poses.yaml", {s.robot: s.initial_pose for s in stretches})
        grid = reference_map(scans, gt.trajectory(), mount, options.resolution_m, options.map_range_m)
        save_map(grid, tmp / "reference.yaml")
        write_text(tmp / "split.yaml", split_yaml(path, options, stretches))

    replace_dir(out, build)  # built whole in .partial, swapped in: --force replaces only our folder
    return stretches, warnings


def split_yaml(path: str, options: SplitOptions, stretches: list[Stretch]) -> str:
    """What split did: the source, the options and each stretch (stamps of the source run)."""
    doc = {
        "source": str(path),
        "reference_map": {"resolution_m": options.resolution_m, "map_range_m": options.map_range_m},
        "robots": {
            s.robot: {
                "segment": [s.segment[0], s.segment[1]],
                "source_start_s": round(s.start_s, 9),
                "source_end_s": round(s.end_s, 9),
                "shift_s": round(s.shift_s, 9),
                "scans": s.scans,
                "initial_pose": [round(v, 9) for v in s.initial_pose],
                "initial_pose_interpolated": s.initial_pose_interpolated,
            }
            for s in stretches
        },
    }
    return "# written by msotool split\n" + yaml.safe_dump(doc, sort_keys=False)


__all__ = ["SplitOptions", "Stretch", "even_segments", "parse_segments", "split_recording"]
