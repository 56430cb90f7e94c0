"""Write one robot's recording as a bare MCAP file: zstd chunks, ROS 2 CDR messages, ros2msg schemas.

The generic writing path: :func:`write_mcap` takes any (topic, log ns, message) stream built by
:class:`msotool.io.rosmsg.Messages`; :func:`write_robot_mcap` writes a :class:`RobotRecording` of arrays
(``convert carmen``, ``split``). The simulator's recorder (:mod:`msotool.sim.recorder`) writes through
:func:`write_mcap` too. Message ``header.stamp`` equals the log time. Frames: ``<robot>/odom`` ->
``<robot>/base_link`` -> ``<robot>/laser[suffix]``; ``world`` for ground truth.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..model import Pose2D, Scans, Trajectory
from ..se2 import wrap
from .atomic import atomic_open
from .rosmsg import ODOM, SCAN, TF, Messages, ScanGeometry

_ROS2: Messages | None = None


def ros2_messages() -> Messages:
    """The one ROS 2 message builder (its typestore also serialises what it built)."""
    global _ROS2
    if _ROS2 is None:
        _ROS2 = Messages(ros1=False)
    return _ROS2


def write_mcap(path: str | Path, topics: dict[str, str], messages: Iterable[tuple[str, int, Any]]) -> None:
    """Write ROS 2 CDR ``messages`` ((topic, log ns, message) in log-time order) as a bare MCAP file
    with zstd chunks and ros2msg schemas, atomically. ``topics`` maps each topic to its message type;
    every message's log and publish time is the given log ns."""
    from mcap.writer import CompressionType, Writer

    m = ros2_messages()
    with atomic_open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD, chunk_size=4 * 1024 * 1024)
        w.start(profile="ros2", library="msotool")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for topic, typ in topics.items():
            if typ not in schemas:
                schemas[typ] = w.register_schema(typ, "ros2msg", m.msgdef(typ))
            channels[topic] = w.register_channel(topic, "cdr", schemas[typ])
        seqs = dict.fromkeys(topics, 0)
        for topic, k, msg in messages:
            w.add_message(channels[topic], k, m.serialize(msg, topics[topic]), k, seqs[topic])
            seqs[topic] += 1
        w.finish()


@dataclass(frozen=True)
class Laser:
    """One laser of a robot: its scans and where it sits on the robot (base -> laser)."""

    suffix: str  # topic and frame name: "scan" -> /<robot>/scan, frame <robot>/laser
    scans: Scans
    mount: Pose2D = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class RobotRecording:
    """What a robot would have recorded: lasers, wheel odometry, ground truth (in ``world``)."""

    name: str
    lasers: tuple[Laser, ...]
    odom: Trajectory | None = None
    ground_truth: Trajectory | None = None


def recording_topics(rec: RobotRecording) -> dict[str, str]:
    """Topic -> message type of a :class:`RobotRecording`'s MCAP file."""
    topics = {"/tf_static": TF}
    topics.update({f"/{rec.name}/{laser.suffix}": SCAN for laser in rec.lasers})
    if rec.odom is not None:
        topics[f"/{rec.name}/odom"] = ODOM
    if rec.ground_truth is not None:
        topics[f"/{rec.name}/ground_truth"] = ODOM
    return topics


def _laser_frame(robot: str, suffix: str) -> str:
    return f"{robot}/laser" + suffix.removeprefix("scan")


def _rows(traj: Trajectory) -> np.ndarray:
    """[N, 5] rows (x, y, yaw, vx, wz) with body velocities from the pose differences."""
    rows = np.zeros((len(traj), 5), dtype=np.float64)
    rows[:, 0], rows[:, 1], rows[:, 2] = traj.x, traj.y, traj.yaw
    if len(traj) > 1:
        dt = np.diff(traj.stamps)
        dt = np.where(dt > 0, dt, np.inf)  # a repeated stamp has no velocity to tell
        dx, dy = np.diff(traj.x), np.diff(traj.y)
        forward = np.cos(traj.yaw[:-1]) * dx + np.sin(traj.yaw[:-1]) * dy
        dyaw = wrap(np.diff(traj.yaw))
        rows[1:, 3] = forward / dt
        rows[1:, 4] = dyaw / dt
    return rows


def _ns(stamps: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(stamps, dtype=np.float64) * 1e9).astype(np.int64)


def _geometry(s: Scans) -> ScanGeometry:
    period = float(np.median(np.diff(s.stamps))) if len(s) > 1 else 0.0  # scan_time: the usual period
    return (s.angle_min, s.angle_increment, s.range_min, s.range_max, period, s.time_increment_s)


def recording_messages(rec: RobotRecording) -> Iterator[tuple[str, int, Any]]:
    """(topic, log ns, message) of a :class:`RobotRecording` in log-time order; log time = header stamp.
    Ties keep the order tf_static, odom, ground truth, scans."""
    m = ros2_messages()
    n = rec.name
    base = f"{n}/base_link"
    keys: list[tuple[int, int, int]] = []
    if rec.odom is not None:
        keys += [(int(k), 1, i) for i, k in enumerate(_ns(rec.odom.stamps))]
    if rec.ground_truth is not None:
        keys += [(int(k), 2, i) for i, k in enumerate(_ns(rec.ground_truth.stamps))]
    for j, laser in enumerate(rec.lasers):
        keys += [(int(k), 3 + j, i) for i, k in enumerate(_ns(laser.scans.stamps))]
    keys.sort()
    t0 = keys[0][0] if keys else 0
    tf = m.types[TF](
        transforms=[
            m.transform(t0, base, _laser_frame(n, laser.suffix), *laser.mount) for laser in rec.lasers
        ]
    )
    yield "/tf_static", t0, tf
    geometries = [_geometry(laser.scans) for laser in rec.lasers]
    odom_rows = _rows(rec.odom) if rec.odom is not None else None
    gt_rows = _rows(rec.ground_truth) if rec.ground_truth is not None else None
    for k, rank, i in keys:
        if rank == 1 and odom_rows is not None:
            yield f"/{n}/odom", k, m.odometry(k, f"{n}/odom", base, odom_rows[i], True)
        elif rank == 2 and gt_rows is not None:
            yield f"/{n}/ground_truth", k, m.odometry(k, "world", base, gt_rows[i], False)
        elif rank >= 3:
            laser = rec.lasers[rank - 3]
            frame = _laser_frame(n, laser.suffix)
            yield f"/{n}/{laser.suffix}", k, m.scan(k, frame, laser.scans.ranges[i], geometries[rank - 3])


def write_robot_mcap(path: str | Path, rec: RobotRecording) -> None:
    """Write one robot's recording as an MCAP file (ROS 2 CDR), atomically."""
    write_mcap(path, recording_topics(rec), recording_messages(rec))
