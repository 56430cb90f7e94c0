"""sensor_msgs/msg/LaserScan straight from, and to, its little-endian CDR bytes.

A scan is a header (stamp, frame id), seven float32s and two float32 arrays (ranges, intensities); the
arrays are copied out with numpy in one call each, where rosbags' generic deserializer walks the nesting
first. Anything else (big-endian CDR, a cut-off or padded message, a string without its NUL) is left to
the generic deserializer, so every message decodes to the same values and every bad one fails the same way.
:func:`encode` writes the bytes rosbags' ``serialize_cdr`` writes, without a message object.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

TYPE = "sensor_msgs/msg/LaserScan"
_HEAD = struct.Struct("<iII")  # stamp.sec, stamp.nanosec, frame_id's length (with its NUL)
_FLOATS = struct.Struct("<7fI")  # angle_min ... range_max, then the ranges' length
_LEN = struct.Struct("<I")
_CDR_LE = b"\x00\x01\x00\x00"  # CDR, little-endian, no options


class LaserScanDecoder:
    """Decodes LaserScan CDR bytes into ``store``'s own message classes, or None where it cannot."""

    def __init__(self, store: Any) -> None:
        t = store.types
        self.scan, self.header, self.time = (
            t[TYPE],
            t["std_msgs/msg/Header"],
            t["builtin_interfaces/msg/Time"],
        )

    def decode(self, raw: bytes | memoryview) -> Any | None:
        """The message, or None if ``raw`` is not a plain little-endian LaserScan."""
        if len(raw) < 4 + 12 or raw[0] != 0 or raw[1] != 1:
            return None
        sec, nanosec, n = _HEAD.unpack_from(raw, 4)
        end = 16 + n  # CDR aligns to the start of the data, 4 bytes in
        if n == 0 or end > len(raw) or raw[end - 1] != 0:
            return None
        at = 4 + ((end - 4 + 3) & ~3)
        try:  # not UTF-8: the generic deserializer says so
            frame_id = bytes(raw[16 : end - 1]).decode()
            *floats, beams = _FLOATS.unpack_from(raw, at)
            at += _FLOATS.size
            ranges = np.frombuffer(raw, "<f4", beams, at).copy()
            at += 4 * beams
            (m,) = _LEN.unpack_from(raw, at)
            intensities = np.frombuffer(raw, "<f4", m, at + 4).copy()
        except (UnicodeDecodeError, struct.error, ValueError):
            return None
        if at + 4 + 4 * m != len(raw):
            return None
        header = self.header(stamp=self.time(sec=sec, nanosec=nanosec), frame_id=frame_id)
        return self.scan(header, *floats, ranges, intensities)


def encode(
    sec: int,
    nanosec: int,
    frame_id: str,
    floats: tuple[float, ...],
    ranges: np.ndarray,
    intensities: np.ndarray,
) -> bytes:
    """The little-endian CDR bytes of a LaserScan, as rosbags' ``serialize_cdr`` makes them.

    ``floats``: angle_min, angle_max, angle_increment, time_increment, scan_time, range_min, range_max,
    packed as rosbags packs them (``struct``'s float32: a value beyond float32's range raises, as there).
    """
    fid = frame_id.encode()
    n = len(fid) + 1
    pad = -(12 + n) % 4  # the floats align to 4 from the start of the data, 4 bytes in
    r = np.ascontiguousarray(ranges, dtype="<f4")
    i = np.ascontiguousarray(intensities, dtype="<f4")
    parts = (
        _CDR_LE + _HEAD.pack(sec, nanosec, n),
        fid,
        bytes(1 + pad),
        _FLOATS.pack(*floats, r.shape[0]),
        r.tobytes(),
        _LEN.pack(i.shape[0]),
        i.tobytes(),
    )
    return b"".join(parts)
