"""Recordings whose wheels are only in /tf, and lidars mounted upside down or tilted (README.md, Inputs)."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from io_helpers import (
    T0_NS,
    TF_T,
    Rec,
    odom_msg,
    robot_recs,
    scan_msg,
    tf_msg,
    transform_msg,
    write,
    yaw_quat,
)

from msotool.acquisition.stage import kept_scans, laser_track
from msotool.config import AcquisitionSettings, RobotSettings, Settings, TopicOverrides
from msotool.io import inspect_paths, open_session
from msotool.io.convert import quat_mul
from msotool.io.recordings import read_recording, resolve_paths
from msotool.se2 import compose
from msotool.tools.split import SplitOptions, split_recording

TF_PERIOD_NS = 30_000_000
REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real"


def _wheel_poses(i: int) -> tuple[float, float, float]:
    return 0.05 * i, 0.01 * i * i * 0.01, 0.02 * i


def _tf_recs(
    n: int, topic: str = "/tf", prefix: str = "", child: str = "base_footprint", late_ns: int = 7_000_000
) -> list[Rec]:
    """/tf messages: the wheels' odom → base pair among a wheel joint's transforms; each transform stamped
    ``late_ns`` before its log time (the header's stamp must be the one read)."""
    recs = []
    for i in range(n):
        log = T0_NS + 3_000_000 + i * TF_PERIOD_NS
        x, y, yaw = _wheel_poses(i)
        items = [
            (f"{prefix}odom", f"{prefix}{child}", x, y, yaw),
            (f"{prefix}{child}", f"{prefix}wheel_left_link", 0.0, 0.1, 0.3 * i),
        ]
        recs.append(Rec(topic, TF_T, log, tf_msg(log - late_ns, items)))
    return recs


def _no_odom(recs: list[Rec]) -> list[Rec]:
    return [r for r in recs if not r.topic.endswith("/odom")]


def test_wheels_read_off_tf_where_there_is_no_odometry_topic(tmp_path: Path) -> None:
    path = write(tmp_path / "bag", "rosbag2-mcap", _no_odom(robot_recs("")) + _tf_recs(40))
    (log,) = open_session([str(path)]).robots.values()
    assert log.topics.odom == "/tf" and log.odom is not None
    i = np.arange(40)
    want = np.array([_wheel_poses(k) for k in i])
    assert np.allclose(log.odom.stamps, (T0_NS + 3_000_000 + i * TF_PERIOD_NS - 7_000_000) * 1e-9)
    assert np.allclose(np.c_[log.odom.x, log.odom.y, log.odom.yaw], want)
    assert (log.odom.frame_id, log.odom.child_frame_id) == ("odom", "base_footprint")
    (robot,) = inspect_paths([str(path)])["robots"].values()
    assert robot["sources"] == {"odom": "/tf: odom -> base_footprint"} and robot["counts"]["odom"] == 40


def test_tf_wheels_problems_are_counted_as_odometry_ones(tmp_path: Path) -> None:
    recs = _tf_recs(20)
    bad = recs[5].msg.transforms[0].transform.translation
    bad.x = math.nan
    recs[9].msg.transforms[0].header.stamp.sec -= 1  # a stamp going back
    path = write(tmp_path / "r.mcap", "mcap", _no_odom(robot_recs("")) + recs)
    (log,) = open_session([str(path)]).robots.values()
    assert log.odom is not None and len(log.odom) == 19 and bool(np.all(np.diff(log.odom.stamps) > 0))
    assert log.warnings["odom_nonfinite_dropped"] == 1 and log.warnings["odom_stamps_reordered"] == 1


def test_an_odometry_topic_wins_over_tf_and_the_settings_may_choose_tf(tmp_path: Path) -> None:
    path = write(tmp_path / "r.mcap", "mcap", robot_recs("") + _tf_recs(40))
    (log,) = open_session([str(path)]).robots.values()
    assert log.topics.odom == "/odom" and log.odom is not None and len(log.odom) == 50
    assert log.odom.x[1] == pytest.approx(0.1)  # /odom's poses, not the transforms'
    assert inspect_paths([str(path)])["robots"]["r"]["sources"] == {}
    # with wheels on /odom, /tf is not even decoded (a 20 Hz /tf costs as much to read as the odometry)
    (target,) = resolve_paths([str(path)])
    assert (
        "/tf" not in read_recording(target).accs
        and "/tf" in read_recording(target, also=frozenset({"/tf"})).accs
    )
    chosen = Settings(robots={"r": RobotSettings(topics=TopicOverrides(odom="/tf"))})
    log = open_session([str(path)], chosen).robots["r"]
    assert log.topics.odom == "/tf" and log.odom is not None and len(log.odom) == 40


def test_namespaced_robots_take_their_own_pair(tmp_path: Path) -> None:
    # tb3_0 and tb3_1 share /tf with prefixed frames; tb3_2 has its own /tb3_2/tf with bare frames
    recs = _no_odom(robot_recs("tb3_0") + robot_recs("tb3_1") + robot_recs("tb3_2"))
    shared = _tf_recs(30, prefix="tb3_0/")
    for r, other in zip(shared, _tf_recs(30, prefix="tb3_1/", child="base_link"), strict=True):
        r.msg.transforms.extend(other.msg.transforms)
        r.msg.transforms[2].transform.translation.x *= -1.0  # tb3_1 drives the other way
    recs += shared + _tf_recs(25, topic="/tb3_2/tf")
    path = write(tmp_path / "three.mcap", "mcap", recs)
    robots = open_session([str(path)]).robots
    odoms = {name: log.odom for name, log in robots.items()}
    assert all(o is not None for o in odoms.values())
    assert [len(o) for o in odoms.values() if o is not None] == [30, 30, 25]
    assert robots["tb3_0"].topics.odom == robots["tb3_1"].topics.odom == "/tf"
    assert robots["tb3_2"].topics.odom == "/tb3_2/tf"
    assert odoms["tb3_0"].child_frame_id == "tb3_0/base_footprint"  # type: ignore[union-attr]
    assert odoms["tb3_1"].child_frame_id == "tb3_1/base_link"  # type: ignore[union-attr]
    assert odoms["tb3_1"].x[3] == pytest.approx(-0.15) and odoms["tb3_0"].x[3] == pytest.approx(0.15)  # type: ignore[union-attr]


# ---------------------------------------------------------------------------------------------- mounts

BEAMS = 181
ANGLE_MIN = -math.pi / 2
INC = math.pi / (BEAMS - 1)
ROLL_PI = (1.0, 0.0, 0.0, 0.0)  # a half turn about x


def _room_range(base_angle: np.ndarray, mount_xy: tuple[float, float]) -> np.ndarray:
    """Ranges from the lidar at ``mount_xy`` on a base at the origin to the walls of a 6 × 4 m room."""
    c, s = np.cos(base_angle), np.sin(base_angle)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (3.0 - mount_xy[0]) / c, (-3.0 - mount_xy[0]) / c)
        ty = np.where(s > 0, (2.0 - mount_xy[1]) / s, (-2.0 - mount_xy[1]) / s)
    return np.minimum(np.abs(tx), np.abs(ty)).astype(np.float32)


def _mounted(
    tmp_path: Path, name: str, chain: list[tuple[str, str, tuple, tuple]], flip: bool, truth: bool = False
) -> Path:
    """A recording of a robot standing still whose lidar sits at (0.2, -0.05, yaw 0.4) on its base,
    upright or upside down (``flip``: its beam at angle a then looks along yaw - a); ``truth``: with
    odometry and ground truth (standing at the origin), as ``split`` needs."""
    tf = _ts_msg(chain)
    a = ANGLE_MIN + INC * np.arange(BEAMS)
    ranges = _room_range(0.4 + (-a if flip else a), (0.2, -0.05))
    recs = [Rec("/tf_static", TF_T, T0_NS, tf)]
    for i in range(6 if truth else 0):
        t = T0_NS + i * 100_000_000
        for topic in ("/odom", "/ground_truth"):
            recs.append(Rec(topic, "nav_msgs/msg/Odometry", t, odom_msg(t, 0.0, 0.0, 0.0, 0.0, 0.0)))
    for i in range(5):
        t = T0_NS + 1_000_000 + i * 100_000_000
        recs.append(
            Rec(
                "/scan",
                "sensor_msgs/msg/LaserScan",
                t,
                scan_msg(t, ranges, angle_min=ANGLE_MIN, frame="laser"),
            )
        )
    return write(tmp_path / f"{name}.mcap", "mcap", recs)


def _ts_msg(chain: list[tuple[str, str, tuple, tuple]]) -> object:
    from io_helpers import HUMBLE

    items = [transform_msg(T0_NS, p, c, xyz, q, False) for p, c, xyz, q in chain]
    return HUMBLE.types[TF_T](transforms=items)


def _base_points(path: Path) -> tuple[np.ndarray, Counter[str]]:
    """The scans' points in the base frame, as acquisition places them (the mount applied)."""
    (log,) = open_session([str(path)]).robots.values()
    warnings: Counter[str] = Counter()
    settings = AcquisitionSettings()
    kept = kept_scans(log, settings, warnings)
    track = laser_track(log, kept, None, settings, warnings)
    assert kept.scans is not None and track is not None
    r, a = kept.scans.ranges[kept.order[0]].astype(np.float64), kept.scans.angles
    local = np.c_[r * np.cos(a), r * np.sin(a), np.zeros_like(a)]
    pts = np.array([compose(np.asarray(track.mount), p)[:2] for p in local])
    return pts, warnings


def test_an_upside_down_lidar_gives_the_upright_ones_points(tmp_path: Path) -> None:
    upright = [("base_link", "laser", (0.2, -0.05, 0.3), yaw_quat(0.4))]
    # a plate turned over 0.3 m up, the lidar under it: its pose in the plate is mirrored back to the base's
    turned = [
        ("base_link", "plate", (0.0, 0.0, 0.3), ROLL_PI),
        ("plate", "laser", (0.2, 0.05, 0.05), yaw_quat(-0.4)),
    ]
    want, said = _base_points(_mounted(tmp_path, "upright", upright, flip=False))
    got, warned = _base_points(_mounted(tmp_path, "flipped", turned, flip=True))
    nearest = np.min(np.linalg.norm(got[:, None, :] - want[None, :, :], axis=2), axis=1)
    assert len(got) == len(want) and float(nearest.max()) < 1e-4  # the same points, beam order aside
    assert not said and warned["the lidar is mounted upside down: its scans mirrored"] == 1
    # the points are the room's walls, so a mirrored scan would not fit them
    assert np.allclose(np.maximum(np.abs(got[:, 0]) / 3.0, np.abs(got[:, 1]) / 2.0), 1.0, atol=1e-4)
    (robot,) = inspect_paths([str(tmp_path / "flipped.mcap")])["robots"].values()
    assert "base_link -> laser (upside down)" in robot["tf_static"]


def test_split_writes_an_upside_down_lidar_upright(tmp_path: Path) -> None:
    """``split`` writes its stretches with a planar mount: a flipped lidar's scans must be turned upright
    there, or every stretch (and the reference map) would be the room mirrored."""
    turned = [("base_link", "laser", (0.2, -0.05, 0.3), quat_mul(ROLL_PI, yaw_quat(-0.4)))]
    src = _mounted(tmp_path, "flipped", turned, flip=True, truth=True)
    split_recording(str(src), tmp_path / "split", SplitOptions(segments=((0.0, 1.0),)))
    got, warned = _base_points(tmp_path / "split" / "r0.mcap")
    assert not warned  # written upright
    assert np.allclose(np.maximum(np.abs(got[:, 0]) / 3.0, np.abs(got[:, 1]) / 2.0), 1.0, atol=1e-4)


def test_a_tilted_lidar_is_warned_about(tmp_path: Path) -> None:
    pitch = math.radians(20.0)
    tilted = [("base_link", "laser", (0.2, -0.05, 0.3), (0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2)))]
    (log,) = open_session([str(_mounted(tmp_path, "tilted", tilted, flip=False))]).robots.values()
    assert log.warnings["scan_mount_laser_tilted_20°_from_level:_scans_not_planar"] == 1
    slight = [("base_link", "laser", (0.2, -0.05, 0.3), (0.0, math.sin(0.01), 0.0, math.cos(0.01)))]
    (log,) = open_session([str(_mounted(tmp_path, "slight", slight, flip=False))]).robots.values()
    assert not log.warnings  # 1.1° off level is a lidar's usual mounting error


def test_real_turtlebot4_wheels_from_tf_match_its_odometry() -> None:
    path = REAL / "olin_mac_turtlebot4" / "macfirst_floor_take_2"
    if not path.is_dir():
        pytest.skip(f"real recordings absent ({path} not found; they live in ../shared in CI)")
    (name,) = open_session([str(path)]).robots
    settings = Settings(robots={name: RobotSettings(topics=TopicOverrides(odom="/tf"))})
    log = open_session([str(path)], settings).robots[name]
    odom = open_session([str(path)]).robots[name].odom
    assert log.odom is not None and odom is not None and len(log.odom) == 953
    # the create3 publishes odom -> base_footprint and odom -> base_link alike; both follow /odom
    at = np.interp(log.odom.stamps, odom.stamps, odom.x)
    inside = (log.odom.stamps > odom.stamps[0]) & (log.odom.stamps < odom.stamps[-1])
    assert float(np.max(np.abs(at - log.odom.x)[inside])) < 0.05
