"""ROS messages msotool writes: typestore message objects, their serialisation and their definitions.

One place for what ``session.mcap`` (:mod:`msotool.io.export`) and the simulator's recordings
(:mod:`msotool.sim.recorder`) build. Message definitions come from rosbags' typestore
(``generate_msgdef``: the concatenated form ``ros2 bag record`` stores in MCAP schemas), never by hand.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ..model import Grid, Pose2D

SCAN = "sensor_msgs/msg/LaserScan"
ODOM = "nav_msgs/msg/Odometry"
GRID = "nav_msgs/msg/OccupancyGrid"
TF = "tf2_msgs/msg/TFMessage"
PATH = "nav_msgs/msg/Path"


class Messages:
    """Builds and serialises messages of one ROS flavour (ROS 2 Humble's CDR, or ROS 1 Noetic's)."""

    def __init__(self, ros1: bool = False) -> None:
        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if TF not in self.ts.types:  # the ROS 1 store lacks tf2_msgs
            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
        self.types = self.ts.types
        self.seq = 0  # ROS 1 headers count up

    def serialize(self, msg: object, typename: str) -> bytes:
        if self.ros1:
            return bytes(self.ts.serialize_ros1(msg, typename))
        return bytes(self.ts.serialize_cdr(msg, typename))

    def msgdef(self, typename: str) -> bytes:
        """The ``ros2msg`` schema text of a type, with every nested definition (MCAP schema data)."""
        return self.ts.generate_msgdef(typename, ros_version=2)[0].encode()

    def stamp(self, ns: int) -> Any:
        return self.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)

    def header(self, ns: int, frame: str) -> Any:
        if self.ros1:
            self.seq += 1
            return self.types["std_msgs/msg/Header"](seq=self.seq, stamp=self.stamp(ns), frame_id=frame)
        return self.types["std_msgs/msg/Header"](stamp=self.stamp(ns), frame_id=frame)

    def quaternion(self, yaw: float) -> Any:
        """The rotation by ``yaw`` about z."""
        half = float(yaw) / 2.0
        return self.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))

    def pose(self, x: float, y: float, yaw: float, z: float = 0.0) -> Any:
        return self.types["geometry_msgs/msg/Pose"](
            position=self.types["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z)),
            orientation=self.quaternion(yaw),
        )

    def grid(self, grid: Grid, ns: int, frame: str, origin: Pose2D | None = None) -> Any:
        """nav_msgs/OccupancyGrid of a grid (``origin``, if given, replaces the grid's own)."""
        info = self.types["nav_msgs/msg/MapMetaData"](
            map_load_time=self.stamp(ns),
            resolution=float(grid.resolution),
            width=grid.width,
            height=grid.height,
            origin=self.pose(*(origin if origin is not None else grid.origin)),
        )
        data = np.ascontiguousarray(grid.cells, dtype=np.int8).ravel()
        return self.types[GRID](header=self.header(ns, frame), info=info, data=data)


def ns_of_s(t_s: float) -> int:
    """Seconds as whole nanoseconds (never negative: a ROS time has no sign)."""
    return max(0, round(t_s * 1e9))
