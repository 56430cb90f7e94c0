"""session.mcap read back with rosbags (AnyReader) and with mcap + mcap_ros2's decoder."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from report_helpers import make_run_result
from rosbags.highlevel import AnyReader

from msotool.io.export import compose, session_mcap_bytes, write_session_mcap


@pytest.fixture(scope="module")
def result():  # type: ignore[no-untyped-def]
    return make_run_result()


@pytest.fixture(scope="module")
def mcap_path(result, tmp_path_factory) -> Path:  # type: ignore[no-untyped-def]
    p = tmp_path_factory.mktemp("export") / "session.mcap"
    write_session_mcap(result, p)
    return p


def _yaw(q) -> float:  # type: ignore[no-untyped-def]
    return 2.0 * math.atan2(q.z, q.w)


def test_topics_and_types_with_mcap(mcap_path: Path, result) -> None:  # type: ignore[no-untyped-def]
    with mcap_path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2"
        msgs = {ch.topic: (schema, msg) for schema, ch, _m, msg in reader.iter_decoded_messages()}
    expected = {"/map", "/tf", "/tf_static", "/rosout"}
    expected |= {f"/{n}/map" for n in result.robots} | {f"/{n}/path" for n in result.robots}
    assert set(msgs) == expected  # the helper's result holds no scans: no /<name>/scan
    types = {"/tf": "tf2_msgs/msg/TFMessage", "/tf_static": "tf2_msgs/msg/TFMessage"}
    types["/rosout"] = "rcl_interfaces/msg/Log"
    for topic, (schema, _msg) in msgs.items():
        assert schema.encoding == "ros2msg"
        default = "nav_msgs/msg/Path" if topic.endswith("/path") else "nav_msgs/msg/OccupancyGrid"
        assert schema.name == types.get(topic, default)
    _, gmsg = msgs["/map"]
    g = result.global_grid
    assert (gmsg.info.width, gmsg.info.height) == (g.width, g.height)
    assert gmsg.info.resolution == pytest.approx(g.resolution)
    assert np.array_equal(np.asarray(gmsg.data, dtype=np.int8).reshape(g.height, g.width), g.cells)
    assert gmsg.header.frame_id == "map"


def test_robot_maps_and_paths_are_in_the_world_with_rosbags(mcap_path: Path, result) -> None:  # type: ignore[no-untyped-def]
    got = {}
    with AnyReader([mcap_path]) as reader:
        for conn, _t, raw in reader.messages():
            got[conn.topic] = (conn.msgtype, reader.deserialize(raw, conn.msgtype))
    for name, r in result.robots.items():
        mtype, m = got[f"/{name}/map"]
        assert mtype == "nav_msgs/msg/OccupancyGrid"
        ox, oy, oyaw = compose(r.frame.pose, r.grid.origin)
        assert m.info.origin.position.x == pytest.approx(ox)
        assert m.info.origin.position.y == pytest.approx(oy)
        assert _yaw(m.info.origin.orientation) == pytest.approx(oyaw)
        assert np.array_equal(np.asarray(m.data).reshape(r.grid.height, r.grid.width), r.grid.cells)
        ptype, p = got[f"/{name}/path"]
        assert ptype == "nav_msgs/msg/Path"
        assert len(p.poses) == len(r.ekf)
        fx, fy, fth = r.frame.pose
        k = len(r.ekf) // 2
        wx = fx + math.cos(fth) * r.ekf.x[k] - math.sin(fth) * r.ekf.y[k]
        wy = fy + math.sin(fth) * r.ekf.x[k] + math.cos(fth) * r.ekf.y[k]
        pose = p.poses[k]
        assert pose.pose.position.x == pytest.approx(wx)
        assert pose.pose.position.y == pytest.approx(wy)
        assert pose.header.stamp.sec + pose.header.stamp.nanosec * 1e-9 == pytest.approx(
            r.ekf.stamps[k], abs=1e-6
        )
        assert p.header.frame_id == "map"
        # the world path lies near the robot's recorded ground truth (the helper's truth is in the world)
        xy = np.array([[q.pose.position.x, q.pose.position.y] for q in p.poses])
        assert np.max(np.hypot(*(xy - r.ground_truth.xy).T)) < 0.2


def test_export_is_deterministic(result) -> None:  # type: ignore[no-untyped-def]
    assert session_mcap_bytes(result) == session_mcap_bytes(result)


@pytest.mark.parametrize("ros1", [False, True])
@pytest.mark.parametrize("shuffled", [False, True])
def test_paths_sharing_their_poses_serialize_as_each_made_whole(ros1: bool, shuffled: bool) -> None:
    """The path messages made from shared pose messages are, byte for byte, the ones made whole each time
    (ROS 1's counting headers and unsorted stamps take the whole path each time)."""
    from msotool.io.export import PATH, _path_upto, _PathsUpTo
    from msotool.io.rosmsg import Messages
    from msotool.model import Trajectory

    rng = np.random.default_rng(3)
    stamps = np.cumsum(rng.uniform(0.01, 0.3, 400))
    if shuffled:
        stamps[[10, 11]] = stamps[[11, 10]]
    traj = Trajectory(stamps, rng.normal(size=400), rng.normal(size=400), rng.uniform(-4, 4, 400))
    pose = (1.5, -2.0, 2.8)
    cuts = [float(stamps[0]) - 1.0, *np.arange(5.0, float(stamps[-1]), 7.3), float(stamps[-1])]
    whole, shared = Messages(ros1), Messages(ros1)
    upto = _PathsUpTo(shared, traj, pose, "world")
    for t in cuts:
        a = whole.serialize(_path_upto(whole, traj, pose, t, "world"), PATH)
        assert upto(t) == a
    assert (upto.encoder is not None) == (not ros1 and not shuffled)  # the shared poses where they can be
