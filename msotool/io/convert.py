"""Message → numpy rows, as messages are read: per-topic accumulators that never keep message objects."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..model import Odometry, PackedGrid, RecordedMap, Scans, Transform2D
from .cdr_odometry import OdometryCdr
from .topics import GRID, GROUND_TRUTH_NAMES, LASER_ODOM_NAMES, ODOM, SCAN, TF, is_static_tf

# Covariance entries kept from the 6x6 ROS row-major matrices, over (x, y, yaw) and (vx, wz).
_POSE_IDX = np.array([0, 1, 5, 6, 7, 11, 30, 31, 35])
_TWIST_IDX = np.array([0, 5, 30, 35])
_ODOM_COLS = 6 + 9 + 4  # stamp, x, y, yaw, vx, wz, pose cov, twist cov
# what a message may say and still be believed (beyond these it is dropped and counted)
MIN_TIME_S, MAX_TIME_S = 0.0, 4_102_444_800.0  # 1970 .. 2100
MAX_BEAMS = 100_000  # real 2-D lidars give up to a few thousand beams
MAX_POSE_M = 1e6  # an odometry pose 1000 km from its origin is a bad message
MAX_SPEED = 1e3  # m/s and rad/s
MAX_CELLS = 25_000_000  # limits.max_cells' default: the cells of one OccupancyGrid message
FAR_STAMP_S = 3600.0  # see far_from_others
MAPS_KEPT_CELLS = 8  # a recorded map topic keeps at most this many max_cells' worth of distinct maps


Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # (x, y, z, w), as geometry_msgs/Quaternion
Rigid = tuple[Vec3, Quat]  # a 3-D transform: translation, rotation
MAX_TILT_DEG = 5.0  # a lidar's plane this far from level (up or down) does not scan a plane of the floor's


def yaw_of(q: Any) -> float:
    """Yaw (rad) of a geometry_msgs/Quaternion: the heading of the rotated x axis, also when upside down."""
    return quat_yaw((q.x, q.y, q.z, q.w))


def quat_yaw(q: Quat) -> float:
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_of(q: Any) -> Quat:
    """A geometry_msgs/Quaternion as a unit (x, y, z, w); NaN where it has no length."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0.0:
        return (math.nan, math.nan, math.nan, math.nan)
    return (x / n, y / n, z / n, w / n)


def quat_mul(a: Quat, b: Quat) -> Quat:
    """The rotation ``a`` then ``b`` in ``a``'s frame (Hamilton product a·b)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def rotate(q: Quat, v: Vec3) -> Vec3:
    """``v`` rotated by the unit quaternion ``q``."""
    x, y, z, _w = quat_mul(quat_mul(q, (v[0], v[1], v[2], 0.0)), (-q[0], -q[1], -q[2], q[3]))
    return (x, y, z)


def compose_rigid(a: Rigid, b: Rigid) -> Rigid:
    """a ∘ b: ``b`` (given in ``a``'s child frame) in ``a``'s parent frame."""
    (ta, qa), (tb, qb) = a, b
    tr = rotate(qa, tb)
    return (ta[0] + tr[0], ta[1] + tr[1], ta[2] + tr[2]), quat_mul(qa, qb)


def up_axis_z(q: Quat) -> float:
    """The z component of the rotated z axis: 1 level, -1 upside down, 0 on its side."""
    x, y, _z, _w = q
    return 1.0 - 2.0 * (x * x + y * y)


def planar(parent: str, child: str, rigid: Rigid) -> Transform2D:
    """A 3-D transform projected to the plane: (x, y, the heading of the child's x axis), flipped where the
    child's z axis points down (its angles then turn the other way in the parent's plane)."""
    (tx, ty, _tz), q = rigid
    return Transform2D(parent, child, tx, ty, quat_yaw(q), flipped=up_axis_z(q) < 0.0)


def tilt_deg(rigid: Rigid) -> float:
    """How far (deg) the child's xy plane is from the parent's, level or upside down alike."""
    return math.degrees(math.acos(min(1.0, abs(up_axis_z(rigid[1])))))


def stamp_s(header: Any) -> float:
    return float(header.stamp.sec) + float(header.stamp.nanosec) * 1e-9


class Rows:
    """A growable 2-D array: append rows, read the filled part; doubles its capacity when full."""

    def __init__(self, width: int, dtype: type | np.dtype[Any]) -> None:
        self.data = np.empty((64, width), dtype=dtype)
        self.n = 0

    def append(self, row: Any) -> None:
        if self.n == self.data.shape[0]:
            grown = np.empty((self.data.shape[0] * 2, self.data.shape[1]), dtype=self.data.dtype)
            grown[: self.n] = self.data[: self.n]
            self.data = grown
        self.data[self.n] = row
        self.n += 1

    def array(self) -> np.ndarray:
        return self.data[: self.n]

    def trimmed(self) -> np.ndarray:
        """The filled rows, releasing the spare capacity (in place when nothing else views the buffer)."""
        try:
            self.data.resize((self.n, self.data.shape[1]), refcheck=True)
        except ValueError:
            self.data = self.data[: self.n].copy()
        return self.data


def _take(a: np.ndarray, keep: np.ndarray | None) -> np.ndarray:
    """``a[keep]`` without a copy when ``keep`` selects every row in order."""
    if keep is None:
        return a
    return a[keep]


def far_from_others(t: np.ndarray) -> np.ndarray:
    """Mask of times (s) far from the others: farther from their median than ``FAR_STAMP_S`` and than four
    times the 10-90 % spread (a clock jump, a corrupt stamp of 2090 in a bag of 2023)."""
    if t.size < 5:
        return np.zeros(t.size, dtype=bool)
    lo, med, hi = np.percentile(t, [10.0, 50.0, 90.0])
    return np.asarray(np.abs(t - med) > max(FAR_STAMP_S, 4.0 * (hi - lo)))


def order_stamps(stamps: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Indices that put rows in stamp order without repeated stamps; (index, n backwards, n repeated)."""
    backwards = int(np.count_nonzero(np.diff(stamps) < 0)) if stamps.size > 1 else 0
    idx = np.argsort(stamps, kind="stable") if backwards else np.arange(stamps.size)
    sorted_stamps = stamps[idx]
    keep = np.ones(idx.size, dtype=bool)
    if idx.size > 1:
        keep[1:] = np.diff(sorted_stamps) > 0
    return idx[keep], backwards, int(idx.size - np.count_nonzero(keep))


class Accumulator:
    """Base: counts messages and log-time span of one topic."""

    def __init__(self, topic: str) -> None:
        self.topic = topic
        self.count = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.warnings: Counter[str] = Counter()

    def _seen(self, log_ns: int) -> None:
        self.count += 1
        if self.first_ns is None or log_ns < self.first_ns:
            self.first_ns = log_ns
        if self.last_ns is None or log_ns > self.last_ns:
            self.last_ns = log_ns

    def _stamp(self, msg: Any, log_ns: int) -> float:
        return self._checked_stamp(stamp_s(msg.header), log_ns)

    def _checked_stamp(self, stamp: float, log_ns: int) -> float:
        if stamp <= 0.0:  # unset header stamp: the log time is the best we know
            self.warnings["stamp_zero_used_log_time"] += 1
            return log_ns * 1e-9
        if not stamp < MAX_TIME_S:
            self.warnings["stamp_absurd_used_log_time"] += 1
            return log_ns * 1e-9
        return stamp

    def add(self, log_ns: int, msg: Any) -> None:
        raise NotImplementedError

    def _near_the_others(self, stamps: np.ndarray, log_ns: np.ndarray) -> np.ndarray:
        """Mask of messages whose stamp and log time are near the topic's others; the rest counted."""
        far_stamp = far_from_others(stamps)
        far_log = far_from_others(log_ns * 1e-9)
        if far_stamp.any():
            self.warnings["stamp_far_dropped"] += int(np.count_nonzero(far_stamp))
        if (far_log & ~far_stamp).any():
            self.warnings["log_time_far_dropped"] += int(np.count_nonzero(far_log & ~far_stamp))
        return ~(far_stamp | far_log)


def _sane_geometry(msg: Any, beams: int) -> bool:
    """A scan whose angles and range limits can be used: finite, a non-zero step, a positive range_max."""
    amin, amax, inc = float(msg.angle_min), float(msg.angle_max), float(msg.angle_increment)
    rmin, rmax = float(msg.range_min), float(msg.range_max)
    if not all(math.isfinite(v) for v in (amin, amax, inc, rmin, rmax)):
        return False
    return beams <= MAX_BEAMS and 0.0 < abs(inc) <= 2 * math.pi and 0.0 <= rmin < rmax and abs(amin) < 100.0


def _alike(geo: tuple[float, float, float, float], ref: tuple[float, float, float, float]) -> bool:
    """Whether a scan's angular step is near enough the reference's to resample it (within a third)."""
    return geo[1] * ref[1] > 0 and abs(geo[1] / ref[1] - 1.0) <= 1.0 / 3.0


def resampled(
    ranges: np.ndarray, angle_min: np.ndarray, increment: np.ndarray, ref: tuple[float, ...], beams: int
) -> np.ndarray:
    """Scans [M, n] with their own angles, onto the reference's ``beams`` angles (nearest beam). Where several
    beams fall on one, the nearest return wins, then a no-return (+inf) over no reading (NaN)."""
    n = ranges.shape[1]
    angles = angle_min[:, None] + increment[:, None] * np.arange(n)[None, :]
    j = np.rint((angles - ref[0]) / ref[1]).astype(np.int64)
    rows = np.broadcast_to(np.arange(len(ranges))[:, None], j.shape)
    inside = (j >= 0) & (j < beams)
    out = np.full((len(ranges), beams), np.nan, dtype=np.float32)
    np.fmin.at(out, (rows[inside], j[inside]), ranges[inside])  # fmin: a number over NaN, the least
    return out


@dataclass
class _Width:
    """The scans of one beam count."""

    stamps: list[float] = field(default_factory=list)
    log_ns: list[int] = field(default_factory=list)
    geom: list[tuple[float, float, float, float]] = field(default_factory=list)
    consistent: list[bool] = field(default_factory=list)
    arrival: list[int] = field(default_factory=list)  # the scans' places in the topic's stream
    ranges: Rows | None = None
    frame_id: str = ""
    time_increments: list[float] = field(default_factory=list)  # as recorded (order does not matter)

    def in_arrival_order(self) -> None:
        """Put the scans back in the order they came (after scans of other beam counts joined)."""
        order = np.argsort(np.asarray(self.arrival), kind="stable")
        if np.all(order == np.arange(len(order))) or self.ranges is None:
            return
        for name in ("stamps", "log_ns", "geom", "consistent", "arrival"):
            items = getattr(self, name)
            setattr(self, name, [items[i] for i in order])
        self.ranges.data[: self.ranges.n] = self.ranges.array()[order]


class ScanAcc(Accumulator):
    """sensor_msgs/LaserScan → stamps, log_ns, float32 ranges [N, beams] and the scan geometry.

    Scans are kept per beam count; the recording's majority count wins (one bogus first scan of another
    width must not drop the real ones), the others are dropped and counted.
    """

    def __init__(self, topic: str) -> None:
        super().__init__(topic)
        self.widths: dict[int, _Width] = {}
        self._arrived = 0

    def add(self, log_ns: int, msg: Any) -> None:
        ranges = self._usable(log_ns, msg)
        if ranges is None:
            return
        n = len(ranges)
        group = self.widths.get(n)
        if group is None:
            group = self.widths[n] = _Width(ranges=Rows(n, np.float32))
            group.frame_id = str(msg.header.frame_id).lstrip("/")
        amin, amax, inc = float(msg.angle_min), float(msg.angle_max), float(msg.angle_increment)
        span = (amax - amin) / inc if inc != 0.0 and math.isfinite(inc) else math.nan
        expected = round(span) + 1 if math.isfinite(span) else -1
        group.consistent.append(abs(n - expected) <= 1)
        group.stamps.append(self._stamp(msg, log_ns))
        group.arrival.append(self._arrived)
        self._arrived += 1
        group.log_ns.append(int(log_ns))
        group.geom.append((amin, inc, float(msg.range_min), float(msg.range_max)))
        group.time_increments.append(float(msg.time_increment))
        assert group.ranges is not None
        group.ranges.append(ranges)

    def _usable(self, log_ns: int, msg: Any) -> Any:
        """The scan's ranges if it is kept for its beam count (the others counted), else None."""
        self._seen(log_ns)
        ranges = msg.ranges
        n = len(ranges)
        if n == 0:
            self.warnings["empty_dropped"] += 1
            return None
        if not _sane_geometry(msg, n):
            self.warnings["bad_geometry_dropped"] += 1
            return None
        return ranges

    def _majority(self) -> _Width | None:
        """The beam count most scans have (the first seen on a tie). Scans of nearly its resolution (drivers
        whose beam count varies by a few beams from scan to scan) are resampled onto its angles; the
        others are counted as dropped."""
        if not self.widths:
            return None
        best = max(self.widths.values(), key=lambda g: len(g.stamps))  # max keeps the first of equals
        for g in self.widths.values():
            if g is not best:
                self._join(best, g)
        best.in_arrival_order()
        self.widths = {}
        return best

    def _join(self, best: _Width, g: _Width) -> None:
        ref = next((geo for ok, geo in zip(best.consistent, best.geom, strict=True) if ok), best.geom[0])
        rows = [
            i for i, (ok, geo) in enumerate(zip(g.consistent, g.geom, strict=True)) if ok and _alike(geo, ref)
        ]
        self.warnings["beams_changed_dropped"] += len(g.stamps) - len(rows)
        if not rows or g.ranges is None or best.ranges is None:
            return
        self.warnings["beams_changed_resampled"] += len(rows)
        geo = np.asarray(g.geom, dtype=np.float64)[rows]
        onto = resampled(g.ranges.array()[rows], geo[:, 0], geo[:, 1], ref, best.ranges.data.shape[1])
        for i, r in zip(rows, onto, strict=True):
            best.stamps.append(g.stamps[i])
            best.log_ns.append(g.log_ns[i])
            best.geom.append(ref)
            best.consistent.append(True)
            best.arrival.append(g.arrival[i])
            best.ranges.append(r)

    def result(self) -> Scans | None:
        group = self._majority()
        if group is None or group.ranges is None or not group.stamps:
            return None
        ok = np.asarray(group.consistent, dtype=bool)
        ranges = group.ranges.trimmed()
        group.ranges = None  # the arrays below are the only copy from here on
        geom = np.asarray(group.geom, dtype=np.float64)
        if ok.any():
            if not ok.all():
                self.warnings["beams_mismatch_dropped"] += int(np.count_nonzero(~ok))
            first = int(np.argmax(ok))
            angle_min, inc, rmin, rmax = geom[first]
        else:
            # every scan disagrees the same way: trust the beam count, spread it over the declared span
            self.warnings["angles_inconsistent"] += int(ok.size)
            ok[:] = True
            angle_min, inc, rmin, rmax = geom[0]
        stamps = np.asarray(group.stamps, dtype=np.float64)
        log_ns = np.asarray(group.log_ns, dtype=np.int64)
        arrival = np.asarray(group.arrival, dtype=np.int64)
        ok &= self._near_the_others(stamps, log_ns)
        keep = None if ok.all() else ok
        stamps, log_ns, ranges = _take(stamps, keep), _take(log_ns, keep), _take(ranges, keep)
        arrival = _take(arrival, keep)
        idx, back, rep = order_stamps(stamps)
        if back:
            self.warnings["stamps_reordered"] += back
        if rep:
            self.warnings["stamps_repeated_dropped"] += rep
        order = None if (back == 0 and rep == 0) else idx
        return Scans(
            stamps=_take(stamps, order),
            log_ns=_take(log_ns, order),
            ranges=_take(ranges, order),
            arrival=_take(arrival, order),
            angle_min=float(angle_min),
            angle_increment=float(inc),
            range_min=float(rmin),
            range_max=float(rmax),
            frame_id=group.frame_id,
            time_increment_s=sweep_time_increment(group.time_increments, ranges.shape[1]),
        )


MAX_SWEEP_S = 1.0  # a rotating lidar's sweep: longer than this is not a sweep but a bad field


def sweep_time_increment(recorded: list[float], beams: int) -> float:
    """The topic's time between beams (s; negative: the beams were taken last to first): the median of the
    scans' ``time_increment``, 0.0 where it is unknown or not believable (a sweep over a second)."""
    values = np.asarray(recorded, dtype=np.float64)
    values = values[np.isfinite(values)]
    if not values.size:
        return 0.0
    dt = float(np.median(values))
    return dt if abs(dt) * beams <= MAX_SWEEP_S else 0.0


class ScanReplay(ScanAcc):
    """A scan topic read again, message by message as the first time: the ranges of the scans kept then.

    ``arrival``: the kept scans' places among the topic's usable scans (``Scans.arrival``), ascending. A
    scan is usable, and counted, exactly as :meth:`ScanAcc.add` counts it.
    """

    def __init__(self, topic: str, arrival: np.ndarray, beams: int) -> None:
        super().__init__(topic)
        self.arrival = arrival
        self.beams = beams
        self.taken = 0  # how many of ``arrival`` were found so far

    def take(self, log_ns: int, msg: Any) -> np.ndarray | None:
        """The scan's ranges (float32) if it is the next one kept, else None."""
        ranges = self._usable(log_ns, msg)
        if ranges is None:
            return None
        self._stamp(msg, log_ns)  # raises where add() would, before counting the scan
        place = self._arrived
        self._arrived += 1
        if self.taken >= len(self.arrival) or int(self.arrival[self.taken]) != place:
            return None
        self.taken += 1
        row = np.empty(self.beams, dtype=np.float32)
        row[:] = ranges  # the cast Rows.append makes
        return row


class OdomAcc(Accumulator):
    """nav_msgs/Odometry → planar pose, body velocities and their covariances."""

    def __init__(self, topic: str) -> None:
        super().__init__(topic)
        self.log_ns: list[int] = []
        self.rows = Rows(_ODOM_COLS, np.float64)
        self.frame_id = ""
        self.child_frame_id = ""

    def add(self, log_ns: int, msg: Any) -> None:
        if isinstance(msg, OdometryCdr):
            self._add_numbers(log_ns, msg)
            return
        self._seen(log_ns)
        if not self.log_ns:
            self.frame_id = str(msg.header.frame_id).lstrip("/")
            self.child_frame_id = str(msg.child_frame_id).lstrip("/")
        pose, twist = msg.pose.pose, msg.twist.twist
        row = np.empty(_ODOM_COLS, dtype=np.float64)
        row[:6] = (
            self._stamp(msg, log_ns),
            pose.position.x,
            pose.position.y,
            yaw_of(pose.orientation),
            twist.linear.x,
            twist.angular.z,
        )
        row[6:15] = np.asarray(msg.pose.covariance, dtype=np.float64)[_POSE_IDX]
        row[15:] = np.asarray(msg.twist.covariance, dtype=np.float64)[_TWIST_IDX]
        self.rows.append(row)
        self.log_ns.append(int(log_ns))

    def _add_numbers(self, log_ns: int, m: OdometryCdr) -> None:
        """The fast decoder's Odometry: the row :meth:`add` makes of the message, from its numbers."""
        self._seen(log_ns)
        if not self.log_ns:
            self.frame_id, self.child_frame_id = m.frame_id.lstrip("/"), m.child_frame_id.lstrip("/")
        d = m.numbers
        p, t = d[:7].tolist(), d[43:49].tolist()
        stamp = self._checked_stamp(float(m.sec) + float(m.nanosec) * 1e-9, log_ns)
        row = np.empty(_ODOM_COLS, dtype=np.float64)
        row[:6] = (stamp, p[0], p[1], quat_yaw((p[3], p[4], p[5], p[6])), t[0], t[5])
        row[6:15] = d[7:43][_POSE_IDX]
        row[15:] = d[49:85][_TWIST_IDX]
        self.rows.append(row)
        self.log_ns.append(int(log_ns))

    def add_pose(self, log_ns: int, stamp: float, x: float, y: float, yaw: float) -> None:
        """A pose without twist or covariances (a transform's): zero velocities and (unknown) covariances."""
        self._seen(log_ns)
        row = np.zeros(_ODOM_COLS, dtype=np.float64)
        row[:4] = stamp, x, y, yaw
        self.rows.append(row)
        self.log_ns.append(int(log_ns))

    def result(self) -> Odometry | None:
        rows = self.rows.array()
        log_ns = np.asarray(self.log_ns, dtype=np.int64)
        finite = np.isfinite(rows[:, :6]).all(axis=1)
        if not finite.all():
            self.warnings["nonfinite_dropped"] += int(np.count_nonzero(~finite))
            rows, log_ns = rows[finite], log_ns[finite]
        sane = (np.abs(rows[:, 1:3]) <= MAX_POSE_M).all(axis=1) & (np.abs(rows[:, 4:6]) <= MAX_SPEED).all(
            axis=1
        )
        if not sane.all():
            self.warnings["absurd_pose_dropped"] += int(np.count_nonzero(~sane))
            rows, log_ns = rows[sane], log_ns[sane]
        near = self._near_the_others(rows[:, 0], log_ns)
        if not near.all():
            rows, log_ns = rows[near], log_ns[near]
        if rows.shape[0] == 0:
            return None
        idx, back, rep = order_stamps(rows[:, 0])
        if back:
            self.warnings["stamps_reordered"] += back
        if rep:
            self.warnings["stamps_repeated_dropped"] += rep
        rows, log_ns = rows[idx], log_ns[idx]
        return Odometry(
            stamps=rows[:, 0].copy(),
            log_ns=log_ns,
            x=rows[:, 1].copy(),
            y=rows[:, 2].copy(),
            yaw=rows[:, 3].copy(),
            vx=rows[:, 4].copy(),
            wz=rows[:, 5].copy(),
            pose_cov=rows[:, 6:15].reshape(-1, 3, 3).copy(),
            twist_cov=rows[:, 15:].reshape(-1, 2, 2).copy(),
            frame_id=self.frame_id,
            child_frame_id=self.child_frame_id,
        )


class MapAcc(Accumulator):
    """nav_msgs/OccupancyGrid → RecordedMap per message, its cells packed (see PackedGrid)."""

    def __init__(self, topic: str, max_cells: int = MAX_CELLS) -> None:
        super().__init__(topic)
        self.maps: list[RecordedMap] = []
        self.max_cells = max_cells
        self.kept_cells = 0  # cells held by distinct packed cells of self.maps
        self._last: np.ndarray | None = None  # the newest map's cells, to spot a republished one unpacked

    def add(self, log_ns: int, msg: Any) -> None:
        self._seen(log_ns)
        info = msg.info
        w, h, res = int(info.width), int(info.height), float(info.resolution)
        data = np.asarray(msg.data)
        if w * h != data.size or w * h == 0 or not (math.isfinite(res) and res > 0):
            self.warnings["invalid_dropped"] += 1
            return
        if w * h > self.max_cells:  # limits.max_cells: one message this large would cost its size again
            self.warnings["too_many_cells_dropped"] += 1
            return
        o = info.origin
        origin = (float(o.position.x), float(o.position.y), yaw_of(o.orientation))
        cells = data.astype(np.int8, copy=False).reshape(h, w)
        self.maps.append(RecordedMap(self._stamp(msg, log_ns), int(log_ns), self._packed(cells, res, origin)))
        self._thin()

    def _packed(self, cells: np.ndarray, res: float, origin: tuple[float, float, float]) -> PackedGrid:
        """The cells packed; a republished unchanged map (SLAM nodes do) shares the newest map's bytes."""
        prev = self.maps[-1].map if self.maps else None
        if isinstance(prev, PackedGrid) and self._last is not None and np.array_equal(self._last, cells):
            if prev.resolution == res and prev.origin == origin:
                return prev
            return PackedGrid(prev.data, prev.shape, res, origin)
        self._last = cells.copy()  # msg.data may be a view of the message buffer
        self.kept_cells += cells.size
        return PackedGrid(PackedGrid.pack(cells), (int(cells.shape[0]), int(cells.shape[1])), res, origin)

    def _thin(self) -> None:
        """Over MAPS_KEPT_CELLS maps' worth of ``max_cells`` kept: drop every second map but the newest."""
        while self.kept_cells > MAPS_KEPT_CELLS * self.max_cells and len(self.maps) > 1:
            keep = self.maps[-1::-2][::-1]
            self.warnings["thinned_dropped"] += len(self.maps) - len(keep)
            self.maps = keep
            packed = [m.map for m in keep if isinstance(m.map, PackedGrid)]
            self.kept_cells = sum({id(p.data): p.size for p in packed}.values())

    def result(self) -> tuple[RecordedMap, ...]:
        stamps = np.array([m.stamp for m in self.maps], dtype=np.float64)
        near = self._near_the_others(stamps, np.array([m.log_ns for m in self.maps], dtype=np.int64))
        self.maps = [m for m, ok in zip(self.maps, near, strict=True) if ok]
        stamps = stamps[near]
        idx, back, rep = order_stamps(stamps)
        if back:
            self.warnings["stamps_reordered"] += back
        if rep:
            self.warnings["stamps_repeated_dropped"] += rep
        return tuple(self.maps[i] for i in idx)


def _frames(tr: Any) -> tuple[str, str]:
    """A geometry_msgs/TransformStamped's (parent, child) frames, without a leading slash."""
    return str(tr.header.frame_id).lstrip("/"), str(tr.child_frame_id).lstrip("/")


class TfStaticAcc(Accumulator):
    """tf2_msgs/TFMessage on /tf_static → the last transform per (parent, child): in 3-D (``rigid``, to
    compose a mount's chain) and projected to the plane (``transforms``)."""

    def __init__(self, topic: str) -> None:
        super().__init__(topic)
        self.transforms: dict[tuple[str, str], Transform2D] = {}
        self.rigid: dict[tuple[str, str], Rigid] = {}

    def add(self, log_ns: int, msg: Any) -> None:
        self._seen(log_ns)
        for tr in msg.transforms:
            parent, child = _frames(tr)
            t = tr.transform.translation
            rigid = ((float(t.x), float(t.y), float(t.z)), quat_of(tr.transform.rotation))
            if not all(math.isfinite(v) for v in rigid[0] + rigid[1]):
                self.warnings["nonfinite_dropped"] += 1
                continue
            self.rigid[(parent, child)] = rigid
            self.transforms[(parent, child)] = planar(parent, child, rigid)


ODOM_CHILD_FRAMES = ("base_footprint", "base_link")  # a wheel odometry's child frame, the planar one first
MAX_TF_PAIRS = 16  # odom → base pairs kept per /tf topic (a robot each); more are a strange tree, ignored


def odom_like(parent: str, child: str) -> bool:
    """Whether a transform is a wheel odometry's: a base frame's parent named like ``odom`` (not like a
    ground truth's or a laser odometry's), with or without a robot prefix."""
    if child.rsplit("/", 1)[-1] not in ODOM_CHILD_FRAMES:
        return False
    leaf = parent.rsplit("/", 1)[-1].lower()
    return "odom" in leaf and not any(n in leaf for n in GROUND_TRUTH_NAMES + LASER_ODOM_NAMES)


def frame_prefix(frame: str) -> str | None:
    """``tb3_0/base_link`` → ``tb3_0``; ``base_link`` → None."""
    return frame.split("/", 1)[0] if "/" in frame else None


class TfAcc(Accumulator):
    """tf2_msgs/TFMessage on /tf → the wheel odometry of each odom → base pair it holds (an
    :class:`OdomAcc` each, fed the transforms' planar poses); every other transform is skipped unread."""

    def __init__(self, topic: str) -> None:
        super().__init__(topic)
        self.pairs: dict[tuple[str, str], OdomAcc] = {}

    def add(self, log_ns: int, msg: Any) -> None:
        self._seen(log_ns)
        for tr in msg.transforms:
            parent, child = _frames(tr)
            acc = self.pairs.get((parent, child))
            if acc is None:
                if not odom_like(parent, child):
                    continue
                if len(self.pairs) >= MAX_TF_PAIRS:
                    self.warnings["odom_pairs_ignored"] += 1
                    continue
                acc = self.pairs[(parent, child)] = OdomAcc(self.topic)
                acc.frame_id, acc.child_frame_id = parent, child
            t = tr.transform
            acc.add_pose(log_ns, acc._stamp(tr, log_ns), t.translation.x, t.translation.y, yaw_of(t.rotation))

    def pair_for(self, ns: str | None, own: bool) -> OdomAcc | None:
        """The odom → base pair of a robot of namespace ``ns``: one prefixed with ``ns``, else an unprefixed
        one if the topic is the robot's own (``own``), else the only pair of a topic of no robot's (``ns``
        None). Of several, the one with the most transforms (base_footprint before base_link)."""
        by_prefix = [
            a for a in self.pairs.values() if ns is not None and frame_prefix(a.child_frame_id) == ns
        ]
        bare = [a for a in self.pairs.values() if frame_prefix(a.child_frame_id) is None]
        pool = by_prefix or (bare if own or ns is None else [])
        if not pool and ns is None and len(self.pairs) == 1:
            pool = list(self.pairs.values())
        if not pool:
            return None
        rank = {leaf: i for i, leaf in enumerate(ODOM_CHILD_FRAMES)}
        return min(pool, key=lambda a: (-a.count, rank[a.child_frame_id.rsplit("/", 1)[-1]], a.frame_id))


def make_accumulator(topic: str, kind: str, max_cells: int = MAX_CELLS) -> Accumulator:
    if kind == TF and not is_static_tf(topic):
        return TfAcc(topic)
    if kind == SCAN:
        return ScanAcc(topic)
    if kind == ODOM:
        return OdomAcc(topic)
    if kind == GRID:
        return MapAcc(topic, max_cells)
    return TfStaticAcc(topic)


@dataclass(frozen=True)
class Mount:
    """A sensor's place on the base: its planar transform, and how far its plane is tilted from level."""

    transform: Transform2D
    tilt_deg: float


def _is_base(frame: str, base_frames: tuple[str, ...]) -> bool:
    return frame in base_frames or frame.split("/")[-1] in base_frames


def sensor_mount(
    rigid: Mapping[tuple[str, str], Rigid], sensor_frame: str, base_frames: tuple[str, ...]
) -> Mount | None:
    """The transform base → sensor, composed in 3-D along the static tf chain and then projected to the
    plane (a plate turned over and a lidar under it: flipped); None if the chain reaches no base frame."""
    parent_of = {child: (parent, r) for (parent, child), r in rigid.items()}
    chain: Rigid | None = None
    frame = sensor_frame
    seen: set[str] = set()
    while frame in parent_of and frame not in seen and not _is_base(frame, base_frames):
        seen.add(frame)
        parent, r = parent_of[frame]
        chain = r if chain is None else compose_rigid(r, chain)
        frame = parent
    if chain is None or not _is_base(frame, base_frames):
        return None
    return Mount(planar(frame, sensor_frame, chain), tilt_deg(chain))
