"""Write a simulated session as recordings (one per robot) plus its sidecars.

Formats: bare MCAP with zstd chunks and ROS 2 schemas (``mcap``), rosbag2 with sqlite3 storage
(``rosbag2``) and ROS 1 bags (``rosbag1``), all serialised by rosbags' typestores so that any ROS tool reads
them. Message ``header.stamp`` equals the log time. Frames: ``<ns>/odom`` -> ``<ns>/base_footprint`` ->
``<ns>/base_scan``; ``<ns>/map`` for the robot's SLAM map; ``world`` for ground truth.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ..errors import UsageError
from ..model import Grid
from ..sim.robot import NO_DRIFT
from ..sim.scenario import SimRobot, SimSession
from . import outdir
from .atomic import write_text
from .mapfile import save_map
from .sidecars import save_dropouts, save_initial_poses

FORMATS = ("mcap", "rosbag2", "rosbag1")
SCAN = "sensor_msgs/msg/LaserScan"
ODOM = "nav_msgs/msg/Odometry"
GRID = "nav_msgs/msg/OccupancyGrid"
TF = "tf2_msgs/msg/TFMessage"
BIG = 1e6  # covariance of the dimensions a planar robot does not estimate

_POSE_COV = np.diag([1e-3, 1e-3, BIG, BIG, BIG, 1e-3]).ravel()
_TWIST_COV = np.diag([1e-4, BIG, BIG, BIG, BIG, 1e-3]).ravel()
_ZERO_COV = np.zeros(36)


class _Msgs:
    """Builds typestore message objects (ROS 1 or ROS 2 flavour)."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if TF not in self.ts.types:  # the ROS 1 store lacks tf2_msgs
            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF))
        self.T = self.ts.types
        self.seq = 0

    def serialize(self, msg: object, typename: str) -> bytes:
        if self.ros1:
            return bytes(self.ts.serialize_ros1(msg, typename))
        return bytes(self.ts.serialize_cdr(msg, typename))

    def header(self, ns: int, frame: str) -> Any:
        stamp = self.T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        if self.ros1:
            self.seq += 1
            return self.T["std_msgs/msg/Header"](seq=self.seq, stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def pose(self, x: float, y: float, yaw: float, z: float = 0.0) -> Any:
        return self.T["geometry_msgs/msg/Pose"](
            position=self.T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            orientation=self._quat(yaw),
        )

    def _quat(self, yaw: float) -> Any:
        return self.T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))
        )

    def odometry(self, ns: int, frame: str, child: str, row: np.ndarray, cov: bool) -> Any:
        T = self.T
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

    def tf(self, ns: int, parent: str, child: str, x: float, y: float, yaw: float, z: float = 0.0) -> Any:
        T = self.T
        tr = T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z), rotation=self._quat(yaw)
        )
        ts = T["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, parent), child_frame_id=child, transform=tr
        )
        return T[TF](transforms=[ts])

    def scan(self, ns: int, frame: str, ranges: np.ndarray, sess: SimSession) -> Any:
        spec = sess.lidar
        return self.T[SCAN](
            header=self.header(ns, frame),
            angle_min=0.0,
            angle_max=float(spec.angle_increment * (spec.beams - 1)),
            angle_increment=float(spec.angle_increment),
            time_increment=0.0,
            scan_time=float(1.0 / spec.rate_hz),
            range_min=spec.range_min_m,
            range_max=spec.range_max_m,
            ranges=np.ascontiguousarray(ranges, dtype=np.float32),
            intensities=np.zeros(0, dtype=np.float32),
        )

    def grid(self, ns: int, frame: str, grid: Grid) -> Any:
        T = self.T
        stamp = self.T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        info = T["nav_msgs/msg/MapMetaData"](
            map_load_time=stamp,
            resolution=float(grid.resolution),
            width=grid.width,
            height=grid.height,
            origin=self.pose(float(grid.origin[0]), float(grid.origin[1]), float(grid.origin[2])),
        )
        return T[GRID](
            header=self.header(ns, frame),
            info=info,
            data=np.ascontiguousarray(grid.cells.ravel(), dtype=np.int8),
        )


def robot_topics(name: str) -> dict[str, str]:
    """Topic -> message type of one simulated robot's recording."""
    return {
        f"/{name}/tf_static": TF,
        f"/{name}/odom": ODOM,
        f"/{name}/ground_truth": ODOM,
        f"/{name}/tf": TF,
        f"/{name}/scan": SCAN,
        f"/{name}/map": GRID,
    }


def _messages(sess: SimSession, r: SimRobot, m: _Msgs) -> Iterator[tuple[str, int, Any]]:
    """(topic, log_ns, message) in log-time order; ties keep the order of robot_topics."""
    n = r.name
    lid = sess.lidar

    def ns_of(t_s: float) -> int:
        return sess.t0_ns + round(t_s * 1e9)

    # (log_ns, topic rank, index): sorting these gives a deterministic interleaving
    keys = [(ns_of(r.start_s), 0, 0)]
    keys += [(ns_of(float(t)), rank, i) for i, t in enumerate(r.odom_t) for rank in (1, 3)]
    keys += [(ns_of(float(t)), 2, i) for i, t in enumerate(r.gt_t)]
    keys += [(ns_of(float(t)), 4, i) for i, t in enumerate(r.scan_t)]
    keys += [(ns_of(float(t)), 5, i) for i, (t, _) in enumerate(r.maps)]
    keys.sort()
    base, odom_f, scan_f = f"{n}/base_footprint", f"{n}/odom", f"{n}/base_scan"
    for k, rank, i in keys:
        if rank == 0:
            yield f"/{n}/tf_static", k, m.tf(k, base, scan_f, lid.offset_x_m, 0.0, 0.0, lid.offset_z_m)
        elif rank == 1:
            yield f"/{n}/odom", k, m.odometry(k, odom_f, base, r.odom[i], True)
        elif rank == 2:
            yield f"/{n}/ground_truth", k, m.odometry(k, "world", base, r.gt[i], False)
        elif rank == 3:
            o = r.odom[i]
            yield f"/{n}/tf", k, m.tf(k, odom_f, base, float(o[0]), float(o[1]), float(o[2]))
        elif rank == 4:
            yield f"/{n}/scan", k, m.scan(k, scan_f, r.scans[i], sess)
        else:
            yield f"/{n}/map", k, m.grid(k, f"{n}/map", r.maps[i][1])


def _write_mcap(path: Path, sess: SimSession, r: SimRobot) -> None:
    from mcap.writer import CompressionType, Writer

    m = _Msgs(ros1=False)
    topics = robot_topics(r.name)
    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD, chunk_size=4 * 1024 * 1024)
        w.start(profile="ros2", library="msotool")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for topic, typ in topics.items():
            if typ not in schemas:
                schemas[typ] = w.register_schema(
                    typ, "ros2msg", m.ts.generate_msgdef(typ, ros_version=2)[0].encode()
                )
            channels[topic] = w.register_channel(topic, "cdr", schemas[typ])
        seqs = dict.fromkeys(topics, 0)
        for topic, k, msg in _messages(sess, r, m):
            w.add_message(channels[topic], k, m.serialize(msg, topics[topic]), k, seqs[topic])
            seqs[topic] += 1
        w.finish()


def _write_rosbag2(path: Path, sess: SimSession, r: SimRobot) -> None:
    from rosbags.rosbag2 import Writer

    m = _Msgs(ros1=False)
    topics = robot_topics(r.name)
    with Writer(path, version=9) as w:
        conns = {t: w.add_connection(t, typ, typestore=m.ts) for t, typ in topics.items()}
        for topic, k, msg in _messages(sess, r, m):
            w.write(conns[topic], k, m.serialize(msg, topics[topic]))


def _write_rosbag1(path: Path, sess: SimSession, r: SimRobot) -> None:
    from rosbags.rosbag1 import Writer

    m = _Msgs(ros1=True)
    topics = robot_topics(r.name)
    with Writer(path) as w:
        conns = {
            t: w.add_connection(t, typ, typestore=m.ts, latching=1 if t.endswith("tf_static") else None)
            for t, typ in topics.items()
        }
        for topic, k, msg in _messages(sess, r, m):
            w.write(conns[topic], k, m.serialize(msg, topics[topic]))


def recording_name(robot: str, fmt: str) -> str:
    return {"mcap": f"{robot}.mcap", "rosbag2": robot, "rosbag1": f"{robot}.bag"}[fmt]


def write_session(
    sess: SimSession, out_dir: str | Path, fmt: str = "mcap", force: bool = False
) -> list[Path]:
    """Write every robot's recording and the sidecars into ``out_dir``; returns the recording paths."""
    if fmt not in FORMATS:
        raise UsageError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not force:
        raise UsageError("output directory exists and is not empty (use --force to overwrite)", str(out))
    targets = [out / recording_name(r.name, fmt) for r in sess.robots.values()]
    sidecars = [
        out / n
        for n in ("initial_poses.yaml", "dropouts.yaml", "reference.yaml", "reference.pgm", "simulation.yaml")
    ]
    if any(p.exists() or p.is_symlink() for p in targets + sidecars) and not outdir.is_ours(out):
        # --force overwrites recordings only in a folder msotool simulate wrote (they may be real ones)
        raise UsageError(
            f"--force overwrites only a folder msotool wrote (no {outdir.MARKER} in it)", str(out)
        )
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / outdir.MARKER, "written by msotool simulate; --force may overwrite its recordings\n")
    writer = {"mcap": _write_mcap, "rosbag2": _write_rosbag2, "rosbag1": _write_rosbag1}[fmt]
    paths = []
    for r, p in zip(sess.robots.values(), targets, strict=True):
        _remove(p)
        writer(p, sess, r)
        paths.append(p)
    save_initial_poses(out / "initial_poses.yaml", sess.initial_poses)
    save_dropouts(out / "dropouts.yaml", sess.network)
    save_map(sess.reference, out / "reference.yaml")
    write_text(out / "simulation.yaml", simulation_yaml(sess, fmt))
    return paths


def simulation_yaml(sess: SimSession, fmt: str) -> str:
    """What the simulator did (the truth behind the recordings): scenario, seed, odometry errors, slips."""
    doc: dict[str, Any] = {
        "scenario": sess.scenario,
        "world": sess.world.name,
        "seed": sess.seed,
        "duration_s": sess.duration_s,
        "format": fmt,
        "start_ns": sess.t0_ns,
        "robots": {},
    }
    for r in sess.robots.values():
        p = r.profile
        doc["robots"][r.name] = {
            "recording": {"start_s": round(r.start_s, 6), "end_s": round(r.end_s, 6)},
            "odometry_error": {
                "scale": p.scale,
                "yaw_bias_deg_per_s": p.yaw_bias_dps,
                "slip_rate_per_min": p.slip_rate_per_min,
                "drift_free": p == NO_DRIFT,
            },
            "slips_s": [[round(float(a), 3), round(float(b), 3)] for a, b in r.slips],
        }
    return "# written by msotool simulate: the truth behind the recordings\n" + yaml.safe_dump(
        doc, sort_keys=False
    )


def _remove(p: Path) -> None:
    import shutil

    if p.is_dir():
        shutil.rmtree(p)
    elif p.exists():
        p.unlink()
