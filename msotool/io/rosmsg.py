"""ROS messages msotool writes: typestore message objects, their serialisation and their definitions.

One place for what ``session.mcap`` (:mod:`msotool.io.export`), one robot's recording
(:mod:`msotool.io.writer`: convert carmen, split) and the simulator's recordings (:mod:`msotool.sim.recorder`)
build. Message definitions come from rosbags' typestore
(``generate_msgdef``: the concatenated form ``ros2 bag record`` stores in MCAP schemas), never by hand.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ..model import Grid, Pose2D
from . import cdr_laserscan

SCAN = "sensor_msgs/msg/LaserScan"
ODOM = "nav_msgs/msg/Odometry"
GRID = "nav_msgs/msg/OccupancyGrid"
TF = "tf2_msgs/msg/TFMessage"
PATH = "nav_msgs/msg/Path"
BIG = 1e6  # covariance of the dimensions a planar robot does not estimate

_POSE_COV = np.diag([1e-3, 1e-3, BIG, BIG, BIG, 1e-3]).ravel()
_TWIST_COV = np.diag([1e-4, BIG, BIG, BIG, BIG, 1e-3]).ravel()
_ZERO_COV = np.zeros(36)
_NO_INTENSITIES = np.zeros(0, dtype=np.float32)

# (angle_min rad, angle_increment rad, range_min m, range_max m, scan_time s, time_increment s) of a LaserScan
ScanGeometry = tuple[float, float, float, float, float, float]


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

    def quaternion(self, yaw: float, flipped: bool = False) -> Any:
        """The rotation by ``yaw`` about z (``flipped``: then a half turn about the new x, upside down)."""
        half = float(yaw) / 2.0
        c, s = math.cos(half), math.sin(half)
        if flipped:
            return self.types["geometry_msgs/msg/Quaternion"](x=c, y=s, z=0.0, w=0.0)
        return self.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=s, w=c)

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

    def odometry(self, ns: int, frame: str, child: str, row: np.ndarray, cov: bool) -> Any:
        """nav_msgs/Odometry of a row (x, y, yaw, vx, wz); ``cov``: planar covariances, else zeros."""
        T = self.types
        v3 = T["geometry_msgs/msg/Vector3"]
        twist = T["geometry_msgs/msg/Twist"](
            linear=v3(x=float(row[3]), y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=float(row[4]))
        )
        return T[ODOM](
            header=self.header(ns, frame),
            child_frame_id=child,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose(float(row[0]), float(row[1]), float(row[2])),
                covariance=_POSE_COV if cov else _ZERO_COV,
            ),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=twist, covariance=_TWIST_COV if cov else _ZERO_COV
            ),
        )

    def transform(
        self,
        ns: int,
        parent: str,
        child: str,
        x: float,
        y: float,
        yaw: float,
        z: float = 0.0,
        flipped: bool = False,
    ) -> Any:
        """geometry_msgs/TransformStamped parent -> child (``flipped``: the child upside down)."""
        T = self.types
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z)),
            rotation=self.quaternion(yaw, flipped),
        )
        return T["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, parent), child_frame_id=child, transform=tr
        )

    def tf(self, ns: int, parent: str, child: str, x: float, y: float, yaw: float, z: float = 0.0) -> Any:
        """tf2_msgs/TFMessage holding the one transform parent -> child."""
        return self.types[TF](transforms=[self.transform(ns, parent, child, x, y, yaw, z)])

    def scan(self, ns: int, frame: str, ranges: np.ndarray, geometry: ScanGeometry) -> Any:
        """sensor_msgs/LaserScan of one scan's ranges (no intensities)."""
        angle_min, increment, range_min, range_max, scan_time, time_increment = geometry
        return self.types[SCAN](
            header=self.header(ns, frame),
            angle_min=float(angle_min),
            angle_max=float(angle_min + increment * (len(ranges) - 1)),
            angle_increment=float(increment),
            time_increment=float(time_increment),
            scan_time=float(scan_time),
            range_min=float(range_min),
            range_max=float(range_max),
            ranges=np.ascontiguousarray(ranges, dtype=np.float32),
            intensities=np.zeros(0, dtype=np.float32),
        )

    def scan_bytes(self, ns: int, frame: str, ranges: np.ndarray, geometry: ScanGeometry) -> bytes:
        """:meth:`scan` serialized (ROS 2: encoded straight from the ranges, the same bytes)."""
        if self.ros1:
            return self.serialize(self.scan(ns, frame, ranges, geometry), SCAN)
        angle_min, increment, range_min, range_max, scan_time, time_increment = geometry
        floats = (
            float(angle_min),
            float(angle_min + increment * (len(ranges) - 1)),
            float(increment),
            float(time_increment),
            float(scan_time),
            float(range_min),
            float(range_max),
        )
        return cdr_laserscan.encode(ns // 10**9, ns % 10**9, frame, floats, ranges, _NO_INTENSITIES)


def ns_of_s(t_s: float) -> int:
    """Seconds as whole nanoseconds (never negative: a ROS time has no sign)."""
    return max(0, round(t_s * 1e9))
