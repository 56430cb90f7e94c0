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
from mcap_ros2.writer import Writer

from ..model import Grid, Pose2D, RunResult, Trajectory
from .atomic import write_bytes

WORLD_FRAME = "map"
_SEP = "=" * 80 + "\n"

# ROS 2 message definitions in the concatenated form rosbag2 and ros2 bag record store in MCAP schemas.
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_POSE = "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
_POINT = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
_QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
OCCUPANCY_GRID_MSGDEF = (
    "std_msgs/Header header\nMapMetaData info\nint8[] data\n"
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
    + "MSG: geometry_msgs/PoseStamped\nstd_msgs/Header header\nPose pose\n"
    + _SEP
    + _POSE
    + _SEP
    + _POINT
    + _SEP
    + _QUAT
)


def _stamp(t_s: float) -> dict[str, int]:
    ns = round(t_s * 1e9)
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _pose(x: float, y: float, yaw: float) -> dict[str, Any]:
    return {
        "position": {"x": float(x), "y": float(y), "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)},
    }


def compose(a: Pose2D, b: Pose2D) -> Pose2D:
    """Pose ``b`` given in frame ``a``, expressed in ``a``'s parent."""
    c, s = math.cos(a[2]), math.sin(a[2])
    yaw = (a[2] + b[2] + math.pi) % (2 * math.pi) - math.pi
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], yaw)


def grid_message(grid: Grid, stamp_s: float, frame_id: str, origin: Pose2D | None = None) -> dict[str, Any]:
    """nav_msgs/msg/OccupancyGrid of a grid (``origin``, if given, replaces the grid's own)."""
    st = _stamp(stamp_s)
    return {
        "header": {"stamp": st, "frame_id": frame_id},
        "info": {
            "map_load_time": st,
            "resolution": float(grid.resolution),
            "width": grid.width,
            "height": grid.height,
            "origin": _pose(*(origin if origin is not None else grid.origin)),
        },
        "data": np.ascontiguousarray(grid.cells, dtype=np.int8).ravel().tolist(),
    }


def path_message(traj: Trajectory, frame_pose: Pose2D, stamp_s: float, frame_id: str) -> dict[str, Any]:
    """nav_msgs/msg/Path of a trajectory given in a frame at ``frame_pose``."""
    c, s = math.cos(frame_pose[2]), math.sin(frame_pose[2])
    x = frame_pose[0] + c * traj.x - s * traj.y
    y = frame_pose[1] + s * traj.x + c * traj.y
    yaw = traj.yaw + frame_pose[2]
    poses = [
        {"header": {"stamp": _stamp(float(t)), "frame_id": frame_id}, "pose": _pose(px, py, pyaw)}
        for t, px, py, pyaw in zip(traj.stamps, x, y, yaw, strict=True)
    ]
    return {"header": {"stamp": _stamp(stamp_s), "frame_id": frame_id}, "poses": poses}


def session_mcap_bytes(result: RunResult) -> bytes:
    """The bytes of session.mcap for a run."""
    ends = [float(r.ekf.stamps[-1]) for r in result.robots.values() if len(r.ekf)]
    stamp_s = max(ends) if ends else 0.0
    log_ns = max(0, round(stamp_s * 1e9))
    buf = io.BytesIO()
    writer = Writer(buf)
    grid_schema = writer.register_msgdef("nav_msgs/msg/OccupancyGrid", OCCUPANCY_GRID_MSGDEF)
    path_schema = writer.register_msgdef("nav_msgs/msg/Path", PATH_MSGDEF)
    seq = 0

    def put(topic: str, schema: Any, msg: dict[str, Any]) -> None:
        nonlocal seq
        writer.write_message(topic, schema, msg, log_time=log_ns, publish_time=log_ns, sequence=seq)
        seq += 1

    put("/map", grid_schema, grid_message(result.global_grid, stamp_s, WORLD_FRAME))
    for name in sorted(result.robots):
        r = result.robots[name]
        placed = r.frame.source != "unplaced"
        frame_id = WORLD_FRAME if placed else f"{name}/map"
        pose: Pose2D = r.frame.pose if placed else (0.0, 0.0, 0.0)
        put(
            f"/{name}/map", grid_schema, grid_message(r.grid, stamp_s, frame_id, compose(pose, r.grid.origin))
        )
        if len(r.ekf):
            put(f"/{name}/path", path_schema, path_message(r.ekf, pose, stamp_s, frame_id))
    writer.finish()
    return buf.getvalue()


def write_session_mcap(result: RunResult, path: str | Path) -> None:
    """Write session.mcap atomically."""
    write_bytes(path, session_mcap_bytes(result))
