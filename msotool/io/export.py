"""session.mcap: the run as a ROS 2 recording to play back in Foxglove or RViz (``ros2 bag play``).

Topics (all stamped with the recording's own times, so playback runs over the session):

- ``/tf_static``: ``map`` (the world) → ``<name>/map`` for each placed robot, from its frame, and each
  recording's own static transforms (base → laser) under its robot's namespace;
- ``/tf``: ``<name>/map`` → ``<name>/<base>`` at every fused (EKF) pose;
- ``/map``: the merged windows' map each time it grew, then the final global map (nav_msgs/msg/OccupancyGrid);
- ``/<name>/map``: the robot's own map, placed in the world; ``/<name>/path``: its fused path so far, every
  ``PATH_EVERY_S`` (nav_msgs/msg/Path, world frame); ``/<name>/scan``: its scans (sensor_msgs/msg/LaserScan,
  at most ``SCAN_MAX_HZ``);
- ``/rosout``: each DSCT event as an rcl_interfaces/msg/Log line.

Maps and static transforms are offered transient-local (latched), as map_server and
static_transform_publisher do, so a late subscriber still gets them. A robot that could not be placed
keeps its own frame ``<name>/map``, unconnected to ``map``. Deterministic: same result → same bytes.
"""

from __future__ import annotations

import heapq
import io
import json
import math
from collections.abc import Callable, Iterable, Iterator
from functools import partial
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..model import EventKind, Grid, PackedGrid, Pose2D, RobotResult, RunResult, Trajectory
from ..se2 import compose
from .atomic import atomic_open
from .cdr_poses import PathEncoder, TfEncoder
from .rosmsg import GRID, PATH, SCAN, TF, Messages, ScanGeometry, ns_of_s

WORLD_FRAME = "map"
LOG = "rcl_interfaces/msg/Log"
PATH_EVERY_S = 10.0  # a path message holds every pose so far: sent this often, not at every pose
SCAN_MAX_HZ = 10.0
BASE_FRAMES = ("base_footprint", "base_link")  # the frame the fused poses are of, as the robot names it
_INFINITE = "{sec: 2147483647, nsec: 4294967295}"  # rclcpp's "infinite" duration as ros2 bag writes it
LEVELS = {EventKind.DROP: 30, EventKind.LINK_DOWN: 30, EventKind.EXIT: 30, EventKind.SEND: 10}
LEVELS |= {EventKind.DELIVER: 10, EventKind.BROADCAST: 10}  # the rest: INFO (20)


def qos_profiles(latched: bool) -> str:
    """``offered_qos_profiles`` channel metadata as ``ros2 bag record`` writes it (Humble): reliable,
    transient-local (1) for maps and static transforms, volatile (2) for the rest."""
    return (
        f"- history: 3\n  depth: 0\n  reliability: 1\n  durability: {1 if latched else 2}\n"
        f"  deadline: {_INFINITE}\n  lifespan: {_INFINITE}\n  liveliness: 1\n"
        f"  liveliness_lease_duration: {_INFINITE}\n  avoid_ros_namespace_conventions: false\n"
    )


def grid_message(m: Messages, grid: Grid, stamp_s: float, frame_id: str, origin: Pose2D | None = None) -> Any:
    """nav_msgs/msg/OccupancyGrid of a grid (``origin``, if given, replaces the grid's own)."""
    return m.grid(grid, ns_of_s(stamp_s), frame_id, origin)


def path_message(m: Messages, traj: Trajectory, frame_pose: Pose2D, stamp_s: float, frame_id: str) -> Any:
    """nav_msgs/msg/Path of a trajectory given in a frame at ``frame_pose``."""
    pose_stamped = m.types["geometry_msgs/msg/PoseStamped"]
    c, s = math.cos(frame_pose[2]), math.sin(frame_pose[2])
    x = frame_pose[0] + c * traj.x - s * traj.y
    y = frame_pose[1] + s * traj.x + c * traj.y
    yaw = traj.yaw + frame_pose[2]  # not wrapped: each quaternion keeps the sign it has always had
    poses = [
        pose_stamped(header=m.header(ns_of_s(float(t)), frame_id), pose=m.pose(px, py, pyaw))
        for t, px, py, pyaw in zip(traj.stamps, x, y, yaw, strict=True)
    ]
    return m.types[PATH](header=m.header(ns_of_s(stamp_s), frame_id), poses=poses)


def _ns(name: str, frame: str) -> str:
    """A recording's frame id under its robot's namespace (``base_link`` → ``tb3_0/base_link``)."""
    f = frame.strip().lstrip("/")
    return f if f.startswith(f"{name}/") else f"{name}/{f}"


def base_frame(r: RobotResult) -> str:
    """The robot's base frame as its static transforms name it (``<name>/base_footprint`` if none do)."""
    frames = {_ns(r.name, f) for t in r.static_tf for f in (t.parent, t.child)}
    for base in BASE_FRAMES:
        if f"{r.name}/{base}" in frames:
            return f"{r.name}/{base}"
    return f"{r.name}/{BASE_FRAMES[0]}"


# (log time ns, topic, type, the maker of the message's CDR bytes, latched): what session.mcap holds, before
# it is sorted by time. Each message is made only when it is written, then dropped: made all at once they
# were the largest thing a run held (a path message holds every pose so far, so their poses grow with the
# square of the session's length: 2.4 GB for a 30-minute 3-robot session).
Item = tuple[int, str, str, Callable[[], bytes], bool]


def _cdr(m: Messages, msgtype: str, make: Callable[[], Any]) -> bytes:
    """The CDR bytes of a message made by rosbags' message classes."""
    return m.serialize(make(), msgtype)


def _robot_blocks(m: Messages, r: RobotResult, end_s: float) -> list[Iterable[Item]]:
    """A robot's messages in four blocks, each made one message at a time: map, /tf, paths, scans."""
    placed = r.frame.placed
    frame_id = WORLD_FRAME if placed else f"{r.name}/map"
    pose: Pose2D = r.frame.pose if placed else (0.0, 0.0, 0.0)
    grid_pose = compose(pose, r.grid.origin)
    map_item = (
        ns_of_s(end_s),
        f"/{r.name}/map",
        GRID,
        partial(_cdr, m, GRID, partial(m.grid, r.grid, ns_of_s(end_s), frame_id, grid_pose)),
        True,
    )
    blocks: list[Iterable[Item]] = [[map_item], _in_time_order(r.ekf.stamps, _tf_items(m, r))]
    if len(r.ekf):
        cuts = [*np.arange(float(r.ekf.stamps[0]) + PATH_EVERY_S, float(r.ekf.stamps[-1]), PATH_EVERY_S)]
        paths = [*cuts, float(r.ekf.stamps[-1])]
        upto = _PathsUpTo(m, r.ekf, pose, frame_id)
        items = ((ns_of_s(t_s), f"/{r.name}/path", PATH, partial(upto, t_s), False) for t_s in paths)
        blocks.append(_in_time_order(np.asarray(paths), items))
    if r.scan_log is not None:
        blocks.append(_in_time_order(r.scan_log.stamps, _scan_items(m, r)))
    return blocks


def _tf_items(m: Messages, r: RobotResult) -> Iterator[Item]:
    base = base_frame(r)
    if m.ros1:  # ROS 1 headers count up: each message's own
        for t, x, y, yaw in zip(r.ekf.stamps, r.ekf.x, r.ekf.y, r.ekf.yaw, strict=True):
            k = ns_of_s(float(t))
            yield (
                k,
                "/tf",
                TF,
                partial(_cdr, m, TF, partial(m.tf, k, f"{r.name}/map", base, x, y, yaw)),
                False,
            )
        return
    tf = TfEncoder(f"{r.name}/map", base)  # the bytes of m.tf's message, made straight
    for t, x, y, yaw in zip(r.ekf.stamps, r.ekf.x, r.ekf.y, r.ekf.yaw, strict=True):
        k = ns_of_s(float(t))
        yield k, "/tf", TF, partial(tf.encode, k, x, y, yaw), False


def _in_time_order(times_s: np.ndarray, items: Iterator[Item]) -> Iterable[Item]:
    """A block's items in time order: as they come where their times ascend (ns_of_s keeps that order),
    else all made and sorted (stably, as the whole file's order is)."""
    if times_s.size < 2 or bool(np.all(np.diff(times_s) >= 0)):
        return items
    return sorted(items, key=_time)


def _time(item: Item) -> int:
    return item[0]


def _path_upto(m: Messages, ekf: Trajectory, pose: Pose2D, t_s: float, frame_id: str) -> Any:
    """The path message of the fused poses up to ``t_s``."""
    upto = ekf.stamps <= t_s + 1e-9
    part = Trajectory(ekf.stamps[upto], ekf.x[upto], ekf.y[upto], ekf.yaw[upto])
    return path_message(m, part, pose, t_s, frame_id)


class _PathsUpTo:
    """A robot's path messages (:func:`_path_upto`), serialized, asked for in time order: each holds every
    pose so far, so the poses are encoded once and shared by the later paths (made anew for each path,
    they cost the square of the session's length; :class:`cdr_poses.PathEncoder`, the same bytes). Each
    pose's values are computed element by element, over the whole trajectory as over its first part."""

    def __init__(self, m: Messages, ekf: Trajectory, pose: Pose2D, frame_id: str) -> None:
        self.m, self.ekf, self.pose, self.frame_id = m, ekf, pose, frame_id
        # stamps ascending: the poses up to a time are a prefix (anything else: each path made whole)
        self.prefix = ekf.stamps.size < 2 or bool(np.all(np.diff(ekf.stamps) >= 0))
        self.encoder: PathEncoder | None = None

    def __call__(self, t_s: float) -> bytes:
        m, ekf = self.m, self.ekf
        if not self.prefix or m.ros1:  # ROS 1 headers count up: each message's own
            return m.serialize(_path_upto(m, ekf, self.pose, t_s, self.frame_id), PATH)
        if self.encoder is None:
            c, s = math.cos(self.pose[2]), math.sin(self.pose[2])
            x = self.pose[0] + c * ekf.x - s * ekf.y
            y = self.pose[1] + s * ekf.x + c * ekf.y
            yaw = ekf.yaw + self.pose[2]  # not wrapped, as path_message's
            stamps_ns = [ns_of_s(float(t)) for t in ekf.stamps]
            self.encoder = PathEncoder(self.frame_id, stamps_ns, x, y, yaw)
        k = int(np.count_nonzero(ekf.stamps <= t_s + 1e-9))
        return self.encoder.encode(ns_of_s(t_s), k)


class _Forward:
    """A playback's ranges read forward, as session.mcap writes its scans (in time order, each once)."""

    def __init__(self, rows: Callable[[], Iterable[np.ndarray]]) -> None:
        self._rows = rows
        self._it: Iterator[np.ndarray] | None = None
        self._at = -1
        self._row: np.ndarray | None = None

    def row(self, i: int) -> np.ndarray:
        if i < self._at:
            raise ValueError(f"scan {i} asked for after scan {self._at}: the scans are read forward only")
        if self._it is None:
            self._it = iter(self._rows())
        while self._at < i:
            self._row = next(self._it)
            self._at += 1
        assert self._row is not None
        return self._row

    def scan(self, m: Messages, i: int, k: int, frame: str, geometry: ScanGeometry) -> bytes:
        return m.scan_bytes(k, frame, self.row(i), geometry)


def _scan_items(m: Messages, r: RobotResult) -> Iterator[Item]:
    scans = r.scan_log
    if scans is None or not len(scans):
        return
    frames = {_ns(r.name, f) for t in r.static_tf for f in (t.parent, t.child)}
    frame = _ns(r.name, scans.frame_id or "laser")
    frame = frame if frame in frames else base_frame(r)  # no mount transform: the laser is at the base
    scan_time = float(np.median(np.diff(scans.stamps))) if len(scans) > 1 else 0.0
    geometry = (scans.angle_min, scans.angle_increment, scans.range_min, scans.range_max, scan_time, 0.0)
    # read again from the recording, one at a time (stamps ascend, so their messages come in this order)
    forward = _Forward(scans.rows) if scans.ranges is None and scans.rows is not None else None
    last = -math.inf
    for i, t in enumerate(scans.stamps):
        if t - last < 1.0 / SCAN_MAX_HZ - 1e-6:
            continue
        last = float(t)
        k = ns_of_s(float(t))
        if forward is not None:
            make = partial(forward.scan, m, i, k, frame, geometry)
        else:
            assert scans.ranges is not None
            make = partial(m.scan_bytes, k, frame, scans.ranges[i], geometry)
        yield k, f"/{r.name}/scan", SCAN, make, False


def _static_tf(m: Messages, result: RunResult, stamp_s: float) -> Item:
    k = ns_of_s(stamp_s)
    transforms = []
    for name in sorted(result.robots):
        r = result.robots[name]
        if r.frame.placed:
            transforms.append(m.transform(k, WORLD_FRAME, f"{name}/map", *r.frame.pose))
        for t in r.static_tf:
            transforms.append(
                m.transform(k, _ns(name, t.parent), _ns(name, t.child), t.x, t.y, t.yaw, flipped=t.flipped)
            )
    return k, "/tf_static", TF, partial(_cdr, m, TF, partial(m.types[TF], transforms=transforms)), True


def _event_items(m: Messages, result: RunResult) -> Iterator[Item]:
    for e in result.transmission.events:
        k = ns_of_s(result.start_s + e.t_s)
        text = f"{e.kind.value} {e.robot or '-'} " + json.dumps(dict(e.details), sort_keys=True, default=str)
        msg = partial(
            m.types[LOG],
            stamp=m.stamp(k),
            level=LEVELS.get(e.kind, 20),
            name="msotool.dsct",
            msg=text,
            file="",
            function="",
            line=0,
        )
        yield k, "/rosout", LOG, partial(_cdr, m, LOG, msg), False


def _unpacked_grid(m: Messages, packed: PackedGrid, stamp_ns: int) -> Any:
    """The global map's message at one step of its growth (kept packed until written)."""
    return m.grid(packed.unpack(), stamp_ns, WORLD_FRAME)


def session_items(result: RunResult) -> Iterator[Item]:
    """Every message of session.mcap (its maker), in time order (ties in the order the blocks are listed
    here: the global map's, then each robot's, then the events), made as they are taken.

    Each block is in time order of its own, so merging them gives the whole file's order without
    holding an item per message (a /tf item per fused pose, a scan item per scan: hours of them).
    """
    m = Messages()
    ends = [float(r.ekf.stamps[-1]) for r in result.robots.values() if len(r.ekf)]
    end_s = max([result.start_s + result.session_duration_s, *ends])
    starts = [float(r.ekf.stamps[0]) for r in result.robots.values() if len(r.ekf)]
    start_s = result.start_s if result.start_s > 0 else min(starts, default=0.0)
    growth = (
        (
            ns_of_s(result.start_s + t_s),
            "/map",
            GRID,
            partial(_cdr, m, GRID, partial(_unpacked_grid, m, grid, ns_of_s(result.start_s + t_s))),
            True,
        )
        for t_s, grid in result.growth
    )
    growth_s = np.asarray([t_s for t_s, _ in result.growth], dtype=np.float64)
    final = partial(_cdr, m, GRID, partial(m.grid, result.global_grid, ns_of_s(end_s), WORLD_FRAME))
    blocks: list[Iterable[Item]] = [[_static_tf(m, result, start_s)], _in_time_order(growth_s, growth)]
    blocks.append([(ns_of_s(end_s), "/map", GRID, final, True)])
    for name in sorted(result.robots):
        blocks.extend(_robot_blocks(m, result.robots[name], end_s))
    events_s = np.asarray([e.t_s for e in result.transmission.events], dtype=np.float64)
    blocks.append(_in_time_order(events_s, _event_items(m, result)))
    # heapq.merge takes equal times from the earlier block first: a stable sort of the blocks in a row
    return heapq.merge(*blocks, key=_time)


def session_mcap_bytes(result: RunResult) -> bytes:
    """The bytes of session.mcap for a run."""
    buf = io.BytesIO()
    _write_mcap(result, buf)
    return buf.getvalue()


def _write_mcap(result: RunResult, stream: IO[bytes]) -> None:
    """Write session.mcap's bytes to ``stream``, one message made, serialized and written at a time."""
    from mcap.writer import Writer

    from .. import __version__

    writer = Writer(stream)
    writer.start(profile="ros2", library=f"msotool {__version__}")
    m = Messages()
    schemas: dict[str, int] = {}
    channels: dict[str, int] = {}
    for seq, (log_ns, topic, msgtype, make, latched) in enumerate(session_items(result)):
        if msgtype not in schemas:
            schemas[msgtype] = writer.register_schema(msgtype, "ros2msg", m.msgdef(msgtype))
        if topic not in channels:
            meta = {"offered_qos_profiles": qos_profiles(latched)}
            channels[topic] = writer.register_channel(topic, "cdr", schemas[msgtype], metadata=meta)
        writer.add_message(channels[topic], log_time=log_ns, data=make(), publish_time=log_ns, sequence=seq)
    writer.finish()


def write_session_mcap(result: RunResult, path: str | Path) -> None:
    """Write session.mcap atomically (streamed to the file, not assembled in memory first)."""
    with atomic_open(path, "wb") as fh:
        _write_mcap(result, fh)
