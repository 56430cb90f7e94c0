"""session.mcap: the run's maps and fused paths as ROS 2 messages, for Foxglove or RViz.

Topics: ``/map`` (nav_msgs/msg/OccupancyGrid, the global map), ``/<name>/map`` (each robot's own map placed
in the world by its frame) and ``/<name>/path`` (nav_msgs/msg/Path, its fused trajectory in the world).
Everything is in the world frame ``map``; a robot that could not be placed keeps its own frame
``<name>/map``. Deterministic: same result → same bytes.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..model import Grid, Pose2D, RunResult, Trajectory
from ..se2 import compose
from .atomic import write_bytes

WORLD_FRAME = "map"
_SEP = "=" * 80 + "\n"

# ROS 2 message definitions in the concatenated form rosbag2 and ros2 bag record store in MCAP schemas.
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_POSE = "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"
_POINT = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
_QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
OCCUPANCY_GRID_MSGDEF = (
    "std_msgs/Header header\nnav_msgs/MapMetaData info\nint8[] data\n"
    + _SEP
    + _HEADER
    + _SEP
    + _TIME
    + _SEP
    + "MSG: nav_msgs/MapMetaData\nbuiltin_interfaces/Time map_load_time\nfloat32 resolution\nuint32 width\n"
    "uint32 height\ngeometry_msgs/Pose origin\n" + _SEP + _POSE + _SEP + _POINT + _SEP + _QUAT
)
PATH_MSGDEF = (
    "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses\n"
    + _SEP
    + _HEADER
    + _SEP
    + _TIME
    + _SEP
    + "MSG: geometry_msgs/PoseStamped\nstd_msgs/Header header\ngeometry_msgs/Pose pose\n"
    + _SEP
    + _POSE
    + _SEP
    + _POINT
    + _SEP
    + _QUAT
)


_TYPESTORE: Any = None


def _types() -> Any:
    """rosbags' ROS 2 typestore (its CDR serializer is numpy-fast for the maps' int8 arrays)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore

        _TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
    return _TYPESTORE


def _stamp(t_s: float) -> Any:
    ns = max(0, round(t_s * 1e9))
    return _types().types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(t_s: float, frame_id: str) -> Any:
    return _types().types["std_msgs/msg/Header"](stamp=_stamp(t_s), frame_id=frame_id)


def _pose(x: float, y: float, yaw: float) -> Any:
    t = _types().types
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=t["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0)
        ),
    )


def grid_message(grid: Grid, stamp_s: float, frame_id: str, origin: Pose2D | None = None) -> Any:
    """nav_msgs/msg/OccupancyGrid of a grid (``origin``, if given, replaces the grid's own)."""
    t = _types().types
    info = t["nav_msgs/msg/MapMetaData"](
        map_load_time=_stamp(stamp_s),
        resolution=float(grid.resolution),
        width=grid.width,
        height=grid.height,
        origin=_pose(*(origin if origin is not None else grid.origin)),
    )
    data = np.ascontiguousarray(grid.cells, dtype=np.int8).ravel()
    return t["nav_msgs/msg/OccupancyGrid"](header=_header(stamp_s, frame_id), info=info, data=data)


def path_message(traj: Trajectory, frame_pose: Pose2D, stamp_s: float, frame_id: str) -> Any:
    """nav_msgs/msg/Path of a trajectory given in a frame at ``frame_pose``."""
    pose_stamped = _types().types["geometry_msgs/msg/PoseStamped"]
    c, s = math.cos(frame_pose[2]), math.sin(frame_pose[2])
    x = frame_pose[0] + c * traj.x - s * traj.y
    y = frame_pose[1] + s * traj.x + c * traj.y
    yaw = traj.yaw + frame_pose[2]
    poses = [
        pose_stamped(header=_header(float(t), frame_id), pose=_pose(px, py, pyaw))
        for t, px, py, pyaw in zip(traj.stamps, x, y, yaw, strict=True)
    ]
    return _types().types["nav_msgs/msg/Path"](header=_header(stamp_s, frame_id), poses=poses)


def session_mcap_bytes(result: RunResult) -> bytes:
    """The bytes of session.mcap for a run."""
    from mcap.writer import Writer

    from .. import __version__

    ends = [float(r.ekf.stamps[-1]) for r in result.robots.values() if len(r.ekf)]
    stamp_s = max(ends) if ends else 0.0
    log_ns = max(0, round(stamp_s * 1e9))
    buf = io.BytesIO()
    writer = Writer(buf)
    writer.start(profile="ros2", library=f"msotool {__version__}")
    schemas = {
        "nav_msgs/msg/OccupancyGrid": writer.register_schema(
            "nav_msgs/msg/OccupancyGrid", "ros2msg", OCCUPANCY_GRID_MSGDEF.encode()
        ),
        "nav_msgs/msg/Path": writer.register_schema("nav_msgs/msg/Path", "ros2msg", PATH_MSGDEF.encode()),
    }
    seq = 0

    def put(topic: str, msgtype: str, msg: Any) -> None:
        nonlocal seq
        channel = writer.register_channel(topic, "cdr", schemas[msgtype])
        data = bytes(_types().serialize_cdr(msg, msgtype))
        writer.add_message(channel, log_time=log_ns, data=data, publish_time=log_ns, sequence=seq)
        seq += 1

    put("/map", "nav_msgs/msg/OccupancyGrid", grid_message(result.global_grid, stamp_s, WORLD_FRAME))
    for name in sorted(result.robots):
        r = result.robots[name]
        placed = r.frame.placed
        frame_id = WORLD_FRAME if placed else f"{name}/map"
        pose: Pose2D = r.frame.pose if placed else (0.0, 0.0, 0.0)
        grid_msg = grid_message(r.grid, stamp_s, frame_id, compose(pose, r.grid.origin))
        put(f"/{name}/map", "nav_msgs/msg/OccupancyGrid", grid_msg)
        if len(r.ekf):
            put(f"/{name}/path", "nav_msgs/msg/Path", path_message(r.ekf, pose, stamp_s, frame_id))
    writer.finish()
    return buf.getvalue()


def write_session_mcap(result: RunResult, path: str | Path) -> None:
    """Write session.mcap atomically."""
    write_bytes(path, session_mcap_bytes(result))
