"""CARMEN logs (``.log``, ``.clf``, gzipped) → one robot's recording (scans, odometry, ground truth).

Lines read (CARMEN 0.7 logger formats; every line ends ``timestamp host logger_timestamp``):

- ``FLASER n r1..rn x y theta odom_x odom_y odom_theta ...`` (``RLASER`` the same for the rear laser):
  ``x y theta`` is the laser's pose, ``odom_*`` the robot's. No angle fields: the beams start at -90° and
  are spaced as CARMEN spaces a SICK's (180/181 beams 1°, 360/361 beams 0.5°, 400/401 beams 0.25°, other
  counts 180° over n-1 steps).
- ``ROBOTLASER1 type start fov resolution max_range accuracy remission_mode n r.. m rem.. laser_x laser_y
  laser_theta robot_x robot_y robot_theta tv rv forward_safety side_safety turn_axis ...`` (``ROBOTLASER2``).
- ``RAWLASER1..4 type start fov resolution max_range accuracy remission_mode n r.. m rem.. ...`` (no pose).
- ``ODOM x y theta tv rv accel ...``, and ``PARAM name value ...`` (the laser offsets).

Other lines (NEFF, SYNC, TRUEPOS, comments) are counted and skipped. The parser is strict: a line of a known
kind that does not have the fields its own counts announce is a :class:`CarmenError` naming the line.
"""

from __future__ import annotations

import gzip
import math
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import InputError, UsageError
from ..model import Pose2D, Scans, Trajectory, wrap_angle
from .writer import Laser, RobotRecording, write_robot_mcap

LASER_KINDS = ("FLASER", "RLASER", "ROBOTLASER1", "ROBOTLASER2", *(f"RAWLASER{i}" for i in range(1, 5)))
_TAIL = 3  # timestamp host logger_timestamp


class CarmenError(InputError):
    """A CARMEN log that cannot be read (exit 3)."""


@dataclass(frozen=True)
class LaserLine:
    """One laser reading as the log gives it."""

    line: int  # 1-based line number in the file
    kind: str  # FLASER, RLASER, ROBOTLASERk, RAWLASERk
    laser: int  # which laser: 1 front, 2 rear, 3, 4
    ranges: np.ndarray  # float64 [n] m, as logged (sentinels included)
    angle_min: float  # rad
    angle_increment: float  # rad
    max_range: float | None  # the line's own maximum range (ROBOTLASER, RAWLASER)
    laser_pose: Pose2D | None
    robot_pose: Pose2D | None
    stamp: float  # ipc timestamp s


@dataclass(frozen=True)
class OdomLine:
    """One ODOM line."""

    line: int
    pose: Pose2D
    tv: float  # m/s
    rv: float  # rad/s
    stamp: float


@dataclass(frozen=True)
class CarmenLog:
    """The readings of one log, in line order."""

    path: str
    lasers: tuple[LaserLine, ...]
    odom: tuple[OdomLine, ...]
    params: dict[str, str]
    skipped: Counter[str]  # line kind -> count of lines not read


def flaser_angles(n: int) -> tuple[float, float]:
    """(start, increment) rad of an n-beam FLASER/RLASER line: CARMEN's SICK convention."""
    step_deg = {180: 1.0, 181: 1.0, 360: 0.5, 361: 0.5, 400: 0.25, 401: 0.25}.get(n)
    if step_deg is None:
        return -math.pi / 2, (math.pi / (n - 1) if n > 1 else 0.0)
    return -math.pi / 2, math.radians(step_deg)


class _Line:
    """Cursor over one line's fields, with errors that name the line."""

    def __init__(self, path: str, number: int, fields: list[str]) -> None:
        self.path, self.number, self.fields, self.pos = path, number, fields, 1

    def fail(self, problem: str) -> CarmenError:
        return CarmenError(f"line {self.number}: {self.fields[0]}: {problem}", self.path)

    def floats(self, n: int) -> np.ndarray:
        if n < 0 or self.pos + n > len(self.fields):
            raise self.fail(f"{len(self.fields)} fields, too few for the counts it gives")
        try:
            out = np.array(self.fields[self.pos : self.pos + n], dtype=np.float64)
        except ValueError:
            bad = next(f for f in self.fields[self.pos : self.pos + n] if not _is_number(f))
            raise self.fail(f"not a number: {bad!r}") from None
        self.pos += n
        return out

    def number_(self) -> float:
        return float(self.floats(1)[0])

    def count(self) -> int:
        v = self.number_()
        if v != int(v) or v < 0:
            raise self.fail(f"not a reading count: {v!r}")
        return int(v)

    def pose(self) -> Pose2D:
        x, y, th = self.floats(3)
        return (float(x), float(y), float(th))

    def stamp(self) -> float:
        """The ipc timestamp, checking that exactly the tail (timestamp host logger_timestamp) is left."""
        if len(self.fields) - self.pos != _TAIL:
            raise self.fail(f"{len(self.fields)} fields, expected {self.pos + _TAIL}")
        return self.number_()


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _flaser(c: _Line) -> LaserLine:
    n = c.count()
    ranges = c.floats(n)
    laser_pose, robot_pose = c.pose(), c.pose()
    start, inc = flaser_angles(n)
    kind = c.fields[0]
    return LaserLine(
        c.number,
        kind,
        1 if kind == "FLASER" else 2,
        ranges,
        start,
        inc,
        None,
        laser_pose,
        robot_pose,
        c.stamp(),
    )


def _config_laser(c: _Line) -> LaserLine:
    """ROBOTLASERk and RAWLASERk: the line carries its own angles and maximum range."""
    kind = c.fields[0]
    c.number_()  # laser type
    start, _fov, res, max_range, _accuracy, _remission_mode = (float(v) for v in c.floats(6))
    ranges = c.floats(c.count())
    c.floats(c.count())  # remissions
    laser_pose = robot_pose = None
    if kind.startswith("ROBOTLASER"):
        laser_pose, robot_pose = c.pose(), c.pose()
        c.floats(5)  # tv rv forward_safety_dist side_safety_dist turn_axis
    laser = int(kind[-1])
    return LaserLine(c.number, kind, laser, ranges, start, res, max_range, laser_pose, robot_pose, c.stamp())


def _odom(c: _Line) -> OdomLine:
    pose = c.pose()
    tv, rv, _accel = (float(v) for v in c.floats(3))
    return OdomLine(c.number, pose, tv, rv, c.stamp())


def _open_lines(path: Path) -> list[str]:
    if path.exists() and not path.is_file():  # a FIFO or device would block read_bytes forever
        raise CarmenError("not a regular file (a folder, device, FIFO or socket)", str(path))
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise CarmenError("no such file", str(path)) from None
    except OSError as exc:
        raise CarmenError(f"cannot read: {exc.strerror}", str(path)) from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise CarmenError(f"broken gzip data: {exc}", str(path)) from None
    return raw.decode("latin-1").splitlines()


def read_log(path: str | Path) -> CarmenLog:
    """Parse a CARMEN log (plain or gzipped)."""
    p = Path(path)
    lasers: list[LaserLine] = []
    odom: list[OdomLine] = []
    params: dict[str, str] = {}
    skipped: Counter[str] = Counter()
    for number, text in enumerate(_open_lines(p), start=1):
        fields = text.split()
        if not fields:
            continue
        kind = fields[0]
        c = _Line(str(p), number, fields)
        if kind in ("FLASER", "RLASER"):
            lasers.append(_flaser(c))
        elif kind in LASER_KINDS:
            lasers.append(_config_laser(c))
        elif kind == "ODOM":
            odom.append(_odom(c))
        elif kind == "PARAM" and len(fields) >= 3:
            params[fields[1]] = fields[2]
        else:
            skipped["comment" if kind.startswith("#") else kind] += 1
    if not lasers:
        raise CarmenError("no laser lines (FLASER, RLASER, ROBOTLASER1/2, RAWLASER1-4)", str(p))
    return CarmenLog(str(p), tuple(lasers), tuple(odom), params, skipped)


# -- a log as a robot's recording ---------------------------------------------------------------------


@dataclass(frozen=True)
class ConvertOptions:
    """How ``convert carmen`` turns a log into a recording."""

    robot: str = "r0"
    poses_as: str = "odom"  # "odom": the pose fields are wheel odometry; "ground_truth": SLAM-corrected
    max_range_m: float | None = None  # readings at or above are no-returns (+inf); None: detected
    odom_noise: tuple[float, float] | None = None  # (scale, yaw bias deg/s): odometry made from the poses
    seed: int = 0
    rate_hz: float = 1.0  # scan rate assumed where the log's stamps are broken
    no_return_fraction: float = 0.99  # detection: readings >= this fraction of the log's largest one


KIND_PRIORITY = {"ROBOTLASER": 0, "FLASER": 1, "RLASER": 1, "RAWLASER": 2}
FRONT, REAR = 1, 2


def _priority(kind: str) -> int:
    return KIND_PRIORITY[kind.rstrip("1234")]


def lasers_by_number(log: CarmenLog, warnings: list[str]) -> dict[int, list[LaserLine]]:
    """The lines of each laser (1..4). Where one laser is logged in several kinds (a ROBOTLASER1 and a
    RAWLASER1 of every scan), the kind with a pose wins and the others are skipped with a warning."""
    out: dict[int, list[LaserLine]] = {}
    for number in sorted({ln.laser for ln in log.lasers}):
        lines = [ln for ln in log.lasers if ln.laser == number]
        best = min(_priority(ln.kind) for ln in lines)
        kept = [ln for ln in lines if _priority(ln.kind) == best]
        if len(kept) < len(lines):
            dropped = sorted({ln.kind for ln in lines} - {ln.kind for ln in kept})
            warnings.append(f"laser {number}: {len(lines) - len(kept)} {'/'.join(dropped)} lines skipped")
        counts = {ln.ranges.size for ln in kept}
        if len(counts) > 1:
            raise CarmenError(f"laser {number} changes its number of readings: {sorted(counts)}", log.path)
        out[number] = kept
    return out


def stamps_usable(stamps: np.ndarray) -> bool:
    """A laser's stamps can be trusted when they are finite, positive and strictly increasing."""
    s = np.asarray(stamps, dtype=np.float64)
    return bool(s.size and np.isfinite(s).all() and (s > 0).all() and (np.diff(s) > 0).all())


def line_order_stamps(
    laser_lines: np.ndarray, other_lines: np.ndarray, rate_hz: float
) -> tuple[np.ndarray, np.ndarray]:
    """Synthesized stamps (scans, other records) from line order: the scans (file lines ``laser_lines``,
    sorted) at ``rate_hz`` from 1 s + one period on; the other records (``other_lines``, sorted) evenly in
    the gap between the scans around them (before the first scan: in the period before it; after the
    last: in the period after it)."""
    period = 1.0 / rate_hz
    scan_t = 1.0 + period * (1.0 + np.arange(laser_lines.size))
    gap = np.searchsorted(laser_lines, other_lines)  # gap g lies between scans g-1 and g
    size = np.bincount(gap, minlength=laser_lines.size + 1)
    first = np.concatenate([[0], np.cumsum(size)[:-1]])
    rank = np.arange(other_lines.size) - first[gap] + 1  # 1..size within the gap
    bounds = np.concatenate([[1.0], scan_t, [scan_t[-1] + period]])
    lo, hi = bounds[gap], bounds[gap + 1]
    return scan_t, lo + (hi - lo) * rank / (size[gap] + 1)


def _repair(lines: np.ndarray, stamps: np.ndarray, fixable: np.ndarray) -> tuple[np.ndarray, int]:
    """Stamps of the records at ``lines`` where a ``fixable`` record stamped zero, non-finite or earlier
    than a record above it takes the latest stamp seen above it (gmapping logs an ODOM stamped 0 after
    every corrected scan); returns (stamps, number repaired)."""
    order = np.argsort(lines, kind="stable")
    s = stamps[order].copy()
    fix = fixable[order]
    latest = -np.inf
    repaired = 0
    for i in range(s.size):
        bad = not (math.isfinite(s[i]) and s[i] > 0 and s[i] >= latest)
        if bad and fix[i] and math.isfinite(latest):
            s[i] = latest
            repaired += 1
        elif math.isfinite(s[i]):
            latest = max(latest, s[i])
    out = np.empty_like(s)
    out[order] = s
    return out, repaired


def record_stamps(
    log: CarmenLog, groups: dict[int, list[LaserLine]], rate_hz: float, warnings: list[str]
) -> tuple[dict[int, np.ndarray], np.ndarray]:
    """Stamps of each laser's lines and of the ODOM lines. The log's own where the main laser's are usable;
    otherwise synthesized from line order at ``rate_hz``, with a warning."""
    main = min(groups)
    lines = {k: np.array([ln.line for ln in v]) for k, v in groups.items()}
    odom_lines = np.array([o.line for o in log.odom], dtype=np.int64)
    own = np.array([ln.stamp for ln in groups[main]])
    if not stamps_usable(own):
        warnings.append(
            f"{log.path}: the laser stamps are broken (zero, repeated or going backwards); stamps are "
            f"synthesized from line order at {rate_hz:g} Hz"
        )
        others = np.concatenate([v for k, v in lines.items() if k != main] + [odom_lines]).astype(np.int64)
        order = np.argsort(others, kind="stable")
        scan_t, other_t = line_order_stamps(lines[main], others[order], rate_hz)
        t = np.empty(others.size)
        t[order] = other_t
        out, pos = {main: scan_t}, 0
        for k in sorted(k for k in lines if k != main):
            out[k] = t[pos : pos + lines[k].size]
            pos += lines[k].size
        return out, t[pos:]
    keys = sorted(lines)
    all_lines = np.concatenate([lines[k] for k in keys] + [odom_lines])
    all_stamps = np.concatenate(
        [[ln.stamp for ln in groups[k]] for k in keys] + [[o.stamp for o in log.odom]]
    )
    fixable = np.concatenate(
        [np.full(lines[k].size, k != main) for k in keys] + [np.ones(odom_lines.size, bool)]
    )
    fixed, repaired = _repair(all_lines, np.asarray(all_stamps, dtype=np.float64), fixable)
    if repaired:
        warnings.append(
            f"{log.path}: {repaired} records stamped zero or out of order took the stamp before them"
        )
    out, pos = {}, 0
    for k in keys:
        out[k] = fixed[pos : pos + lines[k].size]
        pos += lines[k].size
    return out, fixed[pos:]


def no_return_threshold(lines: list[LaserLine], options: ConvertOptions) -> float:
    """Readings at or above this are no-returns: ``--max-range`` if given; else the lines' own maximum
    range (ROBOTLASER, RAWLASER); else ``no_return_fraction`` of the largest reading in the log (the
    sentinel, 50 to 81.91 m, lies a little above every real return)."""
    if options.max_range_m is not None:
        return float(options.max_range_m)
    own = [ln.max_range for ln in lines if ln.max_range is not None and ln.max_range > 0]
    if own:
        return float(min(own))
    top = max(float(ln.ranges.max()) for ln in lines)
    return options.no_return_fraction * top


def scans_of(lines: list[LaserLine], stamps: np.ndarray, threshold: float, frame: str) -> Scans:
    """REP 117 scans: no-returns +inf, zero or negative readings NaN (no information)."""
    ranges = np.stack([ln.ranges for ln in lines]).astype(np.float32)
    ranges[ranges >= threshold] = np.inf
    ranges[ranges <= 0.0] = np.nan
    first = lines[0]
    return Scans(
        stamps=np.asarray(stamps, dtype=np.float64),
        log_ns=np.rint(np.asarray(stamps) * 1e9).astype(np.int64),
        ranges=ranges,
        angle_min=first.angle_min,
        angle_increment=first.angle_increment,
        range_min=0.0,
        range_max=float(np.nextafter(np.float32(threshold), np.float32(0))),
        frame_id=frame,
    )


def _relative(a: Pose2D, b: Pose2D) -> Pose2D:
    """Pose ``b`` in the frame of pose ``a``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy, math.remainder(b[2] - a[2], 2 * math.pi))


def laser_mount(lines: list[LaserLine], params: dict[str, str]) -> Pose2D:
    """Base -> laser: from ROBOTLASER's two poses, else the robot_frontlaser/rearlaser_offset PARAMs
    (the rear laser looks backwards)."""
    first = lines[0]
    if first.kind.startswith("ROBOTLASER") and first.laser_pose and first.robot_pose:
        return _relative(first.robot_pose, first.laser_pose)
    key = {FRONT: "robot_frontlaser_offset", REAR: "robot_rearlaser_offset"}.get(first.laser)
    try:
        offset = float(params.get(key, 0.0)) if key else 0.0
    except ValueError:
        offset = 0.0
    return (offset, 0.0, math.pi if first.laser == REAR else 0.0)


def robot_poses(lines: list[LaserLine], stamps: np.ndarray) -> Trajectory | None:
    """The robot's pose fields of laser lines (FLASER odom_x.., ROBOTLASER robot pose); None for RAWLASER."""
    if any(ln.robot_pose is None for ln in lines):
        return None
    p = np.array([ln.robot_pose for ln in lines], dtype=np.float64)
    return Trajectory(np.asarray(stamps, dtype=np.float64), p[:, 0], p[:, 1], wrap_angle(p[:, 2]))


def odom_lines(log: CarmenLog, stamps: np.ndarray) -> Trajectory | None:
    if not log.odom:
        return None
    p = np.array([o.pose for o in log.odom], dtype=np.float64)
    return Trajectory(np.asarray(stamps, dtype=np.float64), p[:, 0], p[:, 1], wrap_angle(p[:, 2]))


def drifting_odometry(truth: Trajectory, scale: float, yaw_bias_dps: float, seed: int) -> Trajectory:
    """Wheel odometry made from true poses with the simulator's error model: distance scaled by
    ``1 + scale``, ``yaw_bias_dps`` added to the yaw rate while moving, and each step's distance and yaw
    rate perturbed (1 % and 0.01 rad/s, drawn from ``seed``). Starts at (0, 0, 0)."""
    from ..sim.robot import DriftProfile, integrate, odom_increment

    profile = DriftProfile(scale, yaw_bias_dps, 0.0, 0.01, 0.01)
    rng = np.random.default_rng(seed)
    n = len(truth)
    out = np.zeros((n, 3), dtype=np.float64)
    x = y = yaw = 0.0
    for i in range(1, n):
        c, s = math.cos(truth.yaw[i - 1]), math.sin(truth.yaw[i - 1])
        dx, dy = truth.x[i] - truth.x[i - 1], truth.y[i] - truth.y[i - 1]
        forward = c * dx + s * dy
        ds = math.copysign(math.hypot(dx, dy), forward)
        dyaw = math.remainder(float(truth.yaw[i] - truth.yaw[i - 1]), 2 * math.pi)
        dt = max(float(truth.stamps[i] - truth.stamps[i - 1]), 0.0)
        ods, odyaw = odom_increment(profile, ds, dyaw, dt, rng)
        x, y, yaw = integrate(x, y, yaw, ods, odyaw)
        out[i] = (x, y, yaw)
    return Trajectory(truth.stamps.copy(), out[:, 0], out[:, 1], out[:, 2])


def _range_key(ranges: np.ndarray) -> bytes:
    return np.rint(ranges * 1000.0).astype(np.int64).tobytes()  # readings are logged to the cm or mm


def match_truth(raw: list[LaserLine], raw_stamps: np.ndarray, corrected: CarmenLog) -> Trajectory:
    """The corrected log's robot poses at the stamps of the raw scans with the same readings: each
    corrected scan takes the first raw scan after the previous match whose ranges equal its own."""
    where: dict[bytes, list[int]] = {}
    for i, ln in enumerate(raw):
        where.setdefault(_range_key(ln.ranges), []).append(i)
    lines = lasers_by_number(corrected, [])
    ref = lines[min(lines)]
    idx: list[int] = []
    poses: list[Pose2D] = []
    last = -1
    for ln in ref:
        later = [i for i in where.get(_range_key(ln.ranges), []) if i > last]
        if not later or ln.robot_pose is None:
            continue
        last = later[0]
        idx.append(last)
        poses.append(ln.robot_pose)
    if not idx:
        raise CarmenError("no scan has the readings of a scan of the raw log", corrected.path)
    if len(idx) < len(ref):
        raise CarmenError(f"only {len(idx)} of {len(ref)} scans match a raw scan's readings", corrected.path)
    p = np.array(poses, dtype=np.float64)
    return Trajectory(np.asarray(raw_stamps, dtype=np.float64)[idx], p[:, 0], p[:, 1], wrap_angle(p[:, 2]))


def convert_log(
    log: CarmenLog, options: ConvertOptions, truth: CarmenLog | None = None
) -> tuple[RobotRecording, list[str]]:
    """A parsed log as one robot's recording, and the warnings met on the way."""
    if options.poses_as not in ("odom", "ground_truth"):
        raise UsageError(f"--poses-as must be odom or ground_truth, got {options.poses_as!r}")
    if truth is not None and options.poses_as == "ground_truth":
        raise UsageError("--truth and --poses-as ground_truth both give ground truth: use one")
    warnings: list[str] = []
    groups = lasers_by_number(log, warnings)
    stamps, odom_stamps = record_stamps(log, groups, options.rate_hz, warnings)
    main = min(groups)
    name = options.robot
    lasers = tuple(
        Laser(
            "scan" if k == main else f"scan_{k}",
            scans_of(groups[k], stamps[k], no_return_threshold(groups[k], options), ""),
            laser_mount(groups[k], log.params),
        )
        for k in sorted(groups)
    )
    lasers = tuple(
        replace(la, scans=replace(la.scans, frame_id=f"{name}/laser" + la.suffix[4:])) for la in lasers
    )
    poses = robot_poses(groups[main], stamps[main])
    logged_odom = odom_lines(log, odom_stamps) or poses
    odom: Trajectory | None = logged_odom
    gt: Trajectory | None = None
    if options.poses_as == "ground_truth":
        if poses is None:
            raise CarmenError("--poses-as ground_truth: the laser lines carry no robot pose", log.path)
        gt = poses
        if options.odom_noise is not None:
            odom = drifting_odometry(poses, *options.odom_noise, seed=options.seed)
        else:
            odom = odom_lines(log, odom_stamps)
    elif options.odom_noise is not None:
        raise UsageError("--odom-noise makes odometry from ground-truth poses: give --poses-as ground_truth")
    if truth is not None:
        gt = match_truth(groups[main], stamps[main], truth)
    if odom is None:
        warnings.append(f"{log.path}: no odometry (no ODOM lines and no pose fields)")
    return RobotRecording(name, lasers, odom, gt), warnings


def convert_file(
    log_path: str | Path, out_path: str | Path, options: ConvertOptions, truth_path: str | Path | None = None
) -> tuple[RobotRecording, list[str]]:
    """``msotool convert carmen``: read, convert and write one log as an MCAP file."""
    out = Path(out_path)
    if out.suffix != ".mcap":
        raise UsageError("the output must be an .mcap file", str(out))
    log = read_log(log_path)
    truth = read_log(truth_path) if truth_path is not None else None
    rec, warnings = convert_log(log, options, truth)
    write_robot_mcap(out, rec)
    return rec, warnings
