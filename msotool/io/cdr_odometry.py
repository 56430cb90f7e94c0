"""nav_msgs/msg/Odometry straight from its little-endian CDR bytes.

Odometry (wheel odometry and ground truth, 10-20 Hz per robot) is most of what a session's reader
decodes, and rosbags' generic deserializer spends most of its time on the message's nesting, not on its
85 numbers. Its layout is fixed: the header (stamp, frame id), the child frame id, then 7 + 36 pose and
6 + 36 twist float64s, 8-aligned. Anything else (big-endian CDR, a cut-off or padded message, a string
without its NUL) is left to the generic deserializer, so every message decodes to the same values and
every bad one fails the same way. The numbers go to the odometry accumulator as they are
(:class:`OdometryCdr`), not through rosbags' message classes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

TYPE = "nav_msgs/msg/Odometry"
_HEAD = struct.Struct("<iII")  # stamp.sec, stamp.nanosec, frame_id's length (with its NUL)
_LEN = struct.Struct("<I")
_DOUBLES = 7 + 36 + 6 + 36


@dataclass(frozen=True, slots=True)
class OdometryCdr:
    """An Odometry as its numbers, what the odometry accumulator takes (building rosbags' ten nested
    message objects per message cost more than decoding it)."""

    sec: int
    nanosec: int
    frame_id: str
    child_frame_id: str
    numbers: np.ndarray  # the 85 float64s: pose (7), its covariance (36), twist (6), its covariance (36)


class OdometryDecoder:
    """Decodes Odometry CDR bytes into an :class:`OdometryCdr`, or None where it cannot."""

    def __init__(self, store: Any) -> None:
        del store  # the fast decoders' common constructor; the numbers need none of its message classes

    def decode(self, raw: bytes | memoryview) -> OdometryCdr | None:
        """The message's numbers, or None if ``raw`` is not a plain little-endian Odometry."""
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
        return OdometryCdr(sec, nanosec, frame_id, child, np.frombuffer(raw, np.float64, _DOUBLES, at).copy())
