"""nav_msgs/msg/Odometry straight from its little-endian CDR bytes.

Odometry (wheel odometry and ground truth, 10-20 Hz per robot) is most of what a session's reader
decodes, and rosbags' generic deserializer spends most of its time on the message's nesting, not on its
85 numbers. Its layout is fixed: the header (stamp, frame id), the child frame id, then 7 + 36 pose and
6 + 36 twist float64s, 8-aligned. Anything else (big-endian CDR, a cut-off or padded message, a string
without its NUL) is left to the generic deserializer, so every message decodes to the same values and
every bad one fails the same way.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

TYPE = "nav_msgs/msg/Odometry"
_HEAD = struct.Struct("<iII")  # stamp.sec, stamp.nanosec, frame_id's length (with its NUL)
_LEN = struct.Struct("<I")
_DOUBLES = 7 + 36 + 6 + 36


class OdometryDecoder:
    """Decodes Odometry CDR bytes into ``store``'s own message classes, or None where it cannot."""

    def __init__(self, store: Any) -> None:
        t = store.types
        self.odom, self.header, self.time = (
            t[TYPE],
            t["std_msgs/msg/Header"],
            t["builtin_interfaces/msg/Time"],
        )
        self.pwc, self.pose = t["geometry_msgs/msg/PoseWithCovariance"], t["geometry_msgs/msg/Pose"]
        self.point, self.quat = t["geometry_msgs/msg/Point"], t["geometry_msgs/msg/Quaternion"]
        self.twc, self.twist = t["geometry_msgs/msg/TwistWithCovariance"], t["geometry_msgs/msg/Twist"]
        self.vec = t["geometry_msgs/msg/Vector3"]

    def decode(self, raw: bytes | memoryview) -> Any | None:
        """The message, or None if ``raw`` is not a plain little-endian Odometry."""
        if len(raw) < 4 + 16 + 8 * _DOUBLES or raw[0] != 0 or raw[1] != 1:
            return None
        sec, nanosec, n = _HEAD.unpack_from(raw, 4)
        end = 16 + n  # CDR aligns to the start of the data, 4 bytes in
        if n == 0 or end + 4 > len(raw) or raw[end - 1] != 0:
            return None
        try:  # not UTF-8: the generic deserializer says so
            frame_id = bytes(raw[16 : end - 1]).decode()
            at = 4 + ((end - 4 + 3) & ~3)
            (m,) = _LEN.unpack_from(raw, at)
            end = at + 4 + m
            if m == 0 or end > len(raw) or raw[end - 1] != 0:
                return None
            child = bytes(raw[at + 4 : end - 1]).decode()
        except (UnicodeDecodeError, struct.error):
            return None
        at = 4 + ((end - 4 + 7) & ~7)
        if at + 8 * _DOUBLES != len(raw):
            return None
        return self._message(sec, nanosec, frame_id, child, np.frombuffer(raw, np.float64, _DOUBLES, at))

    def _message(self, sec: int, nanosec: int, frame_id: str, child: str, d: np.ndarray) -> Any:
        p, t = d[:7].tolist(), d[43:49].tolist()  # scalars as Python floats, covariances as arrays
        header = self.header(stamp=self.time(sec=sec, nanosec=nanosec), frame_id=frame_id)
        position, orientation = self.point(x=p[0], y=p[1], z=p[2]), self.quat(x=p[3], y=p[4], z=p[5], w=p[6])
        pose = self.pwc(pose=self.pose(position=position, orientation=orientation), covariance=d[7:43])
        linear, angular = self.vec(x=t[0], y=t[1], z=t[2]), self.vec(x=t[3], y=t[4], z=t[5])
        twist = self.twc(twist=self.twist(linear=linear, angular=angular), covariance=d[49:85])
        return self.odom(header=header, child_frame_id=child, pose=pose, twist=twist)
