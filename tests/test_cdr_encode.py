"""msotool's own CDR encoders, byte for byte against rosbags' ``serialize_cdr`` (ROS 2 Humble)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from msotool.io import cdr_laserscan

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types


def _rosbags_scan(
    sec: int, nanosec: int, frame: str, floats: tuple[float, ...], r: np.ndarray, i: np.ndarray
) -> bytes:
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame
    )
    msg = T[cdr_laserscan.TYPE](header, *floats, r, i)
    return bytes(TS.serialize_cdr(msg, cdr_laserscan.TYPE))


ODD_RANGES = np.array([1.0, np.nan, np.inf, -np.inf, 0.0, -0.0, 3.4e38, 1e-45, 2.0], dtype=np.float32)


@pytest.mark.parametrize("frame_len", range(9))  # every length mod 4 (and mod 8): the floats' padding
@pytest.mark.parametrize("beams", [0, 1, 2, 3, 9])
@pytest.mark.parametrize("intensities", [0, 1, 3])
def test_laserscan_encoder_is_rosbags_serializer(frame_len: int, beams: int, intensities: int) -> None:
    """Frame ids of every length mod 4, no ranges or no intensities, odd counts, NaN, ±inf, ±0,
    subnormal and float32's largest: the same bytes as rosbags makes."""
    frame = "tb3_0/base_scan"[:frame_len]
    floats = (-math_pi(), math_pi(), 0.0174533, float("nan"), 0.2, 0.12, float("inf"))
    r = ODD_RANGES[:beams].copy()
    i = np.linspace(0.0, 1e3, intensities, dtype=np.float32)
    for sec, nanosec in [(0, 0), (1_700_000_000, 999_999_999), (-5, 1), (2**31 - 1, 2**32 - 1)]:
        want = _rosbags_scan(sec, nanosec, frame, floats, r, i)
        assert cdr_laserscan.encode(sec, nanosec, frame, floats, r, i) == want


def math_pi() -> float:
    return 3.141592653589793


def test_laserscan_encoder_odd_inputs_as_rosbags() -> None:
    """A long and a non-ASCII frame id, a NaN with a payload, float32s rounded from float64 and a
    non-contiguous ranges view: rosbags' bytes; values rosbags cannot pack fail here too."""
    payload_nan = np.array([0x7FC00001, 0xFFFFFFFF], dtype=np.uint32).view(np.float32)
    ranges = np.arange(40, dtype=np.float32)[::3]  # a strided view: copied, same values
    for frame, r in [("x" * 257, payload_nan), ("ροβότ/λέιζερ", ranges), ("", np.zeros(1, np.float32))]:
        floats = (0.1, 0.30000000000000004, 1.0 / 3.0, 1e-50, 1e30, 0.0, -0.0)
        want = _rosbags_scan(12, 34, frame, floats, np.ascontiguousarray(r), np.zeros(0, np.float32))
        assert cdr_laserscan.encode(12, 34, frame, floats, r, np.zeros(0, np.float32)) == want
    empty = np.zeros(0, np.float32)
    with pytest.raises((struct.error, OverflowError)):
        _rosbags_scan(0, 0, "", (1e40, 0, 0, 0, 0, 0, 0), empty, empty)
    with pytest.raises((struct.error, OverflowError)):
        cdr_laserscan.encode(0, 0, "", (1e40, 0, 0, 0, 0, 0, 0), empty, empty)
    with pytest.raises(struct.error):
        cdr_laserscan.encode(2**31, 0, "", (0.0,) * 7, empty, empty)  # sec is an int32, as there


def test_laserscan_encoder_decodes_back() -> None:
    """What the encoder writes, the fast decoder reads back to the same fields."""
    r = ODD_RANGES.copy()
    raw = cdr_laserscan.encode(7, 8, "laser", (-1.0, 1.0, 0.25, 0.0, 0.1, 0.1, 8.0), r, r[:2])
    msg = cdr_laserscan.LaserScanDecoder(TS).decode(raw)
    assert msg is not None and msg.header.frame_id == "laser" and msg.header.stamp.nanosec == 8
    assert msg.ranges.tobytes() == r.tobytes() and msg.intensities.tobytes() == r[:2].tobytes()


@pytest.mark.parametrize("parent_len", range(8))
@pytest.mark.parametrize("child_len", [0, 1, 3, 6, 13])
def test_tf_encoder_is_rosbags_serializer(parent_len: int, child_len: int) -> None:
    """Frame ids of every length mod 8 (the float64s' padding), odd poses (NaN, ±inf, -0, large yaws):
    the bytes of Messages.tf serialized by rosbags."""
    from msotool.io.cdr_poses import TfEncoder
    from msotool.io.rosmsg import TF, Messages

    m = Messages()
    parent, child = "tb3_0/map"[:parent_len], "tb3_0/base_footprint"[:child_len]
    enc = TfEncoder(parent, child)
    poses = [(0.0, 0.0, 0.0), (1.5, -2.25, 3.0), (-0.0, 1e300, -7.5), (float("nan"), float("inf"), 1e9)]
    poses += [(np.float64(0.1), np.float64(-0.2), np.float64(np.pi))]
    for ns in [0, 1, 1_700_000_000_123_456_789]:
        for x, y, yaw in poses:
            assert enc.encode(ns, x, y, yaw) == bytes(m.serialize(m.tf(ns, parent, child, x, y, yaw), TF))


@pytest.mark.parametrize("frame_len", range(9))
def test_path_encoder_is_rosbags_serializer(frame_len: int) -> None:
    """Every prefix of a trajectory (no pose, one, all), frame ids of every length mod 8: the bytes of
    export.path_message serialized by rosbags."""
    from msotool.io.cdr_poses import PathEncoder
    from msotool.io.export import path_message
    from msotool.io.rosmsg import PATH, Messages, ns_of_s
    from msotool.model import Trajectory

    m = Messages()
    frame = "tb3_12/map"[:frame_len]
    rng = np.random.default_rng(frame_len)
    n = 23
    traj = Trajectory(
        np.cumsum(rng.uniform(0.0, 0.5, n)) + 1.7e9,
        rng.normal(size=n),
        rng.normal(size=n),
        rng.uniform(-9, 9, n),
    )
    traj.yaw[3] = np.nan
    enc = PathEncoder(frame, [ns_of_s(float(t)) for t in traj.stamps], traj.x, traj.y, traj.yaw)
    assert len(enc) == n
    for k in [0, 1, 2, 7, n]:
        part = Trajectory(traj.stamps[:k], traj.x[:k], traj.y[:k], traj.yaw[:k])
        ns = ns_of_s(1.7e9 + k)
        want = m.serialize(path_message(m, part, (0.0, 0.0, 0.0), 1.7e9 + k, frame), PATH)
        assert enc.encode(ns, k) == want
