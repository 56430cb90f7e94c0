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

from ..model import Grid, Pose2D, RunResult, Trajectory
from ..se2 import compose
from .atomic import write_bytes
from .rosmsg import GRID, PATH, Messages, ns_of_s

WORLD_FRAME = "map"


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
    m = Messages()
    schemas = {typ: writer.register_schema(typ, "ros2msg", m.msgdef(typ)) for typ in (GRID, PATH)}
    seq = 0

    def put(topic: str, msgtype: str, msg: Any) -> None:
        nonlocal seq
        channel = writer.register_channel(topic, "cdr", schemas[msgtype])
        data = m.serialize(msg, msgtype)
        writer.add_message(channel, log_time=log_ns, data=data, publish_time=log_ns, sequence=seq)
        seq += 1

    put("/map", GRID, grid_message(m, result.global_grid, stamp_s, WORLD_FRAME))
    for name in sorted(result.robots):
        r = result.robots[name]
        placed = r.frame.placed
        frame_id = WORLD_FRAME if placed else f"{name}/map"
        pose: Pose2D = r.frame.pose if placed else (0.0, 0.0, 0.0)
        grid_msg = grid_message(m, r.grid, stamp_s, frame_id, compose(pose, r.grid.origin))
        put(f"/{name}/map", GRID, grid_msg)
        if len(r.ekf):
            put(f"/{name}/path", PATH, path_message(m, r.ekf, pose, stamp_s, frame_id))
    writer.finish()
    return buf.getvalue()


def write_session_mcap(result: RunResult, path: str | Path) -> None:
    """Write session.mcap atomically."""
    write_bytes(path, session_mcap_bytes(result))
