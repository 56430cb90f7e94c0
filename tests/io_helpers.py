"""Write real recordings (rosbag2 sqlite3/mcap, rosbag1, bare MCAP) with rosbags' writers, for io tests."""

from __future__ import annotations

import math
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

HUMBLE = get_typestore(Stores.ROS2_HUMBLE)
NOETIC = get_typestore(Stores.ROS1_NOETIC)
if "tf2_msgs/msg/TFMessage" not in NOETIC.types:  # rosbags' noetic store lacks tf2_msgs
    NOETIC.register(
        get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
    )

SCAN_T = "sensor_msgs/msg/LaserScan"
ODOM_T = "nav_msgs/msg/Odometry"
TF_T = "tf2_msgs/msg/TFMessage"
GRID_T = "nav_msgs/msg/OccupancyGrid"
STRING_T = "std_msgs/msg/String"

T0_NS = 1_700_000_000_000_000_000


@dataclass
class Rec:
    """One message to write: topic, type, log time and the message object."""

    topic: str
    msgtype: str
    log_ns: int
    msg: Any


def _ts(ros1: bool) -> Any:
    return NOETIC if ros1 else HUMBLE


def _header(ts: Any, stamp_ns: int, frame: str, ros1: bool) -> Any:
    t = ts.types
    stamp = t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    if ros1:
        return t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
    return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def _quat(ts: Any, yaw: float) -> Any:
    return ts.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def scan_msg(
    stamp_ns: int,
    ranges: np.ndarray,
    *,
    ros1: bool = False,
    angle_min: float = -math.pi / 2,
    angle_increment: float | None = None,
    beams_declared: int | None = None,
    frame: str = "laser",
    time_increment: float = 0.0,
) -> Any:
    """A LaserScan whose angles describe ``beams_declared`` beams (default: len(ranges))."""
    ts = _ts(ros1)
    n = beams_declared if beams_declared is not None else len(ranges)
    inc = angle_increment if angle_increment is not None else math.pi / max(n - 1, 1)
    return ts.types[SCAN_T](
        header=_header(ts, stamp_ns, frame, ros1),
        angle_min=angle_min,
        angle_max=angle_min + inc * (n - 1),
        angle_increment=inc,
        time_increment=time_increment,
        scan_time=0.1,
        range_min=0.1,
        range_max=10.0,
        ranges=np.asarray(ranges, dtype=np.float32),
        intensities=np.zeros(0, dtype=np.float32),
    )


def odom_msg(
    stamp_ns: int,
    x: float,
    y: float,
    yaw: float,
    vx: float = 0.0,
    wz: float = 0.0,
    *,
    ros1: bool = False,
    cov_diag: float = 0.01,
    frame: str = "odom",
    child: str = "base_link",
) -> Any:
    ts = _ts(ros1)
    t = ts.types
    cov = np.zeros(36, dtype=np.float64)
    cov[[0, 7, 35]] = cov_diag, 2 * cov_diag, 3 * cov_diag
    pose = t["geometry_msgs/msg/PoseWithCovariance"](
        pose=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=_quat(ts, yaw)
        ),
        covariance=cov,
    )
    twist = t["geometry_msgs/msg/TwistWithCovariance"](
        twist=t["geometry_msgs/msg/Twist"](
            linear=t["geometry_msgs/msg/Vector3"](x=vx, y=0.0, z=0.0),
            angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=wz),
        ),
        covariance=cov.copy(),
    )
    return t[ODOM_T](header=_header(ts, stamp_ns, frame, ros1), child_frame_id=child, pose=pose, twist=twist)


def transform_msg(
    stamp_ns: int,
    parent: str,
    child: str,
    xyz: tuple[float, float, float],
    quat: tuple[float, ...],
    ros1: bool,
) -> Any:
    """A geometry_msgs/TransformStamped; ``quat`` is (x, y, z, w)."""
    ts = _ts(ros1)
    t = ts.types
    x, y, z = xyz
    qx, qy, qz, qw = quat
    return t["geometry_msgs/msg/TransformStamped"](
        header=_header(ts, stamp_ns, parent, ros1),
        child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
            rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        ),
    )


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def tf_msg(
    stamp_ns: int,
    transforms: list[tuple[str, str, float, float, float]],
    *,
    ros1: bool = False,
    z: float = 0.0,
) -> Any:
    """A tf2_msgs/TFMessage of planar transforms (parent, child, x, y, yaw) at height ``z``."""
    items = [
        transform_msg(stamp_ns, parent, child, (x, y, z), yaw_quat(yaw), ros1)
        for parent, child, x, y, yaw in transforms
    ]
    return _ts(ros1).types[TF_T](transforms=items)


def tf_static_msg(
    stamp_ns: int, transforms: list[tuple[str, str, float, float, float]], *, ros1: bool = False
) -> Any:
    return tf_msg(stamp_ns, transforms, ros1=ros1, z=0.1)


def grid_msg(
    stamp_ns: int, cells: np.ndarray, resolution: float, origin: tuple[float, float], *, ros1: bool = False
) -> Any:
    ts = _ts(ros1)
    t = ts.types
    h, w = cells.shape
    info = t["nav_msgs/msg/MapMetaData"](
        map_load_time=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
        resolution=resolution,
        width=w,
        height=h,
        origin=t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=origin[0], y=origin[1], z=0.0), orientation=_quat(ts, 0.0)
        ),
    )
    return t[GRID_T](header=_header(ts, stamp_ns, "map", ros1), info=info, data=cells.astype(np.int8).ravel())


def string_msg(text: str, *, ros1: bool = False) -> Any:
    return _ts(ros1).types[STRING_T](data=text)


def ranges_for(i: int, beams: int) -> np.ndarray:
    """Deterministic, distinct ranges for scan i (some +inf and NaN beams, as real lidars give)."""
    r = (1.0 + 0.01 * i + 0.001 * np.arange(beams)).astype(np.float32)
    r[::17] = np.inf
    r[5::23] = np.nan
    return r


def robot_recs(
    ns: str,
    *,
    ros1: bool = False,
    scans: int = 20,
    odoms: int = 50,
    beams: int = 90,
    t0_ns: int = T0_NS,
    scan_period_ns: int = 100_000_000,
    odom_period_ns: int = 40_000_000,
    extra_odom: tuple[str, ...] = (),
) -> list[Rec]:
    """A robot's messages: static tf (base_link → mount → laser), scans and odometry (+ extra odom topics)."""
    p = f"/{ns}" if ns else ""
    frame_prefix = f"{ns}/" if ns else ""
    recs = [
        Rec(
            f"{p}/tf_static",
            TF_T,
            t0_ns,
            tf_static_msg(
                t0_ns,
                [
                    (f"{frame_prefix}base_link", f"{frame_prefix}mount", 0.1, 0.0, 0.0),
                    (f"{frame_prefix}mount", f"{frame_prefix}laser", 0.05, 0.02, math.pi / 2),
                ],
                ros1=ros1,
            ),
        )
    ]
    for i in range(scans):
        t = t0_ns + 1_000_000 + i * scan_period_ns
        recs.append(
            Rec(
                f"{p}/scan",
                SCAN_T,
                t,
                scan_msg(t, ranges_for(i, beams), ros1=ros1, frame=f"{frame_prefix}laser"),
            )
        )
    for topic in ("odom", *extra_odom):
        for i in range(odoms):
            t = t0_ns + 2_000_000 + i * odom_period_ns
            recs.append(
                Rec(
                    f"{p}/{topic}",
                    ODOM_T,
                    t,
                    odom_msg(
                        t, 0.1 * i, -0.05 * i, 0.01 * i, 0.5, 0.1, ros1=ros1, child=f"{frame_prefix}base_link"
                    ),
                )
            )
    return recs


def write(path: Path, fmt: str, recs: list[Rec], compression: str | None = None) -> Path:
    """Write ``recs`` as ``rosbag2`` (sqlite3), ``rosbag2-mcap``, ``rosbag1`` or ``mcap`` (a bare file).

    Returns the recording's path (a directory for rosbag2, a file otherwise). ``compression`` (rosbag1 only):
    ``bz2`` or ``lz4`` chunks.
    """
    recs = sorted(recs, key=lambda r: r.log_ns)
    if fmt == "mcap":
        with tempfile.TemporaryDirectory() as tmp:
            bag = write(Path(tmp) / path.stem, "rosbag2-mcap", recs)
            (src,) = sorted(bag.glob("*.mcap"))
            shutil.move(str(src), path)
        return path
    if fmt == "rosbag1":
        from rosbags.rosbag1 import Writer as Writer1

        writer1 = Writer1(path)
        if compression:
            writer1.set_compression(Writer1.CompressionFormat[compression.upper()])
        with writer1 as w1:
            conns1: dict[str, Any] = {}
            for r in recs:
                if r.topic not in conns1:
                    conns1[r.topic] = w1.add_connection(r.topic, r.msgtype, typestore=NOETIC)
                w1.write(conns1[r.topic], r.log_ns, NOETIC.serialize_ros1(r.msg, r.msgtype))
        return path
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if fmt == "rosbag2-mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9 if fmt == "rosbag2-mcap" else 8, storage_plugin=plugin) as w:
        conns: dict[str, Any] = {}
        for r in recs:
            if r.topic not in conns:
                conns[r.topic] = w.add_connection(r.topic, r.msgtype, typestore=HUMBLE)
            w.write(conns[r.topic], r.log_ns, HUMBLE.serialize_cdr(r.msg, r.msgtype))
    return path


def downgrade_to_v4(bag: Path) -> None:
    """Turn a rosbag2 sqlite3 bag into the version-4 layout (Foxy): no embedded message definitions."""
    import sqlite3

    import yaml

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    for key in ("files", "custom_data", "ros_distro"):
        info.pop(key, None)
    for topic in info["topics_with_message_count"]:
        topic["topic_metadata"].pop("type_description_hash", None)
    info["version"] = 4
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    for db in bag.glob("*.db3"):
        con = sqlite3.connect(db)
        for table in ("schema", "metadata", "message_definitions"):
            con.execute(f"DROP TABLE IF EXISTS {table}")
        con.execute("ALTER TABLE topics DROP COLUMN type_description_hash")
        con.commit()
        con.close()
