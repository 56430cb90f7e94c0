"""tf2_msgs/msg/TFMessage and nav_msgs/msg/Path of planar poses, straight to their little-endian CDR bytes.

session.mcap holds a /tf message per fused pose and path messages that hold every pose so far: made as
rosbags message objects (six of them per pose) and serialized by its generic serializer they were most
of writing it. Here the bytes rosbags' ``serialize_cdr`` writes for :meth:`Messages.tf` and
:func:`export.path_message` are packed with ``struct``, the parts that only depend on the frame ids
made once, and a robot's poses once for all its paths (each path is a prefix of them). A pose's values
are those :class:`Messages` gives it: ``float`` of each coordinate, no z, the rotation about z by
``math.cos``/``math.sin`` of half the yaw.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

import numpy as np

_CDR_LE = b"\x00\x01\x00\x00"  # CDR, little-endian, no options
_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time: sec (int32), nanosec (uint32)
_U32 = struct.Struct("<I")
_POSE = struct.Struct("<7d")  # position or translation (x, y, z), then the quaternion (x, y, z, w)


def _string(s: bytes, pos: int) -> tuple[bytes, int]:
    """A CDR string at ``pos`` (from the start of the data, aligned to 4 first: its length with the NUL,
    the bytes, the NUL) and the position after it."""
    pad = -pos % 4
    return bytes(pad) + _U32.pack(len(s) + 1) + s + b"\0", pos + pad + 4 + len(s) + 1


def _stamp(ns: int) -> bytes:
    return _STAMP.pack(ns // 10**9, ns % 10**9)


def _pose(x: float, y: float, yaw: float) -> bytes:
    half = float(yaw) / 2.0
    return _POSE.pack(float(x), float(y), 0.0, 0.0, 0.0, math.sin(half), math.cos(half))


class TfEncoder:
    """TFMessage of the one transform ``parent`` → ``child`` at a planar pose (:meth:`Messages.tf`)."""

    def __init__(self, parent: str, child: str) -> None:
        # the count (1), then the TransformStamped: its stamp at 4, its frame id at 12
        p, pos = _string(parent.encode(), 12)
        c, pos = _string(child.encode(), pos)
        self.head = _CDR_LE + _U32.pack(1)
        self.frames = p + c + bytes(-pos % 8)  # the transform's float64s align to 8

    def encode(self, ns: int, x: float, y: float, yaw: float) -> bytes:
        return b"".join((self.head, _stamp(ns), self.frames, _pose(x, y, yaw)))


class PathEncoder:
    """Path messages of the first ``k`` poses of a trajectory, all in one frame (:func:`path_message`).

    The poses' bytes are made once: a PoseStamped's place in a Path depends on the frame id alone, so
    every path's poses are a prefix of the same bytes.
    """

    def __init__(
        self, frame_id: str, stamps_ns: Sequence[int], x: np.ndarray, y: np.ndarray, yaw: np.ndarray
    ) -> None:
        fid = frame_id.encode()
        frame, pos = _string(fid, 8)  # the header: its stamp, then its frame id
        self.frame = frame + bytes(-pos % 4)  # the poses' count aligns to 4
        pos += -pos % 4 + 4
        self.start = pos
        parts: list[bytes] = []
        self.ends = [pos]  # where the first k poses end
        for ns, px, py, pyaw in zip(stamps_ns, x, y, yaw, strict=True):
            lead = bytes(-pos % 4)  # each PoseStamped aligns to 4 (its stamp's int32)
            pos += len(lead) + 8
            name, pos = _string(fid, pos)
            pad = bytes(-pos % 8)  # the pose's float64s align to 8
            parts.append(b"".join((lead, _stamp(ns), name, pad, _pose(px, py, pyaw))))
            pos += len(pad) + _POSE.size
            self.ends.append(pos)
        self.poses = b"".join(parts)

    def __len__(self) -> int:
        return len(self.ends) - 1

    def encode(self, ns: int, k: int) -> bytes:
        """The path at ``ns`` of the first ``k`` poses."""
        body = self.poses[: self.ends[k] - self.start]
        return b"".join((_CDR_LE, _stamp(ns), self.frame, _U32.pack(k), body))
