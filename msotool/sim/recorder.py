"""Write a simulated session as recordings (one per robot) plus its sidecars.

Formats: bare MCAP with zstd chunks and ROS 2 schemas (``mcap``), rosbag2 with sqlite3 storage
(``rosbag2``) and ROS 1 bags (``rosbag1``), all serialised by rosbags' typestores so that any ROS tool reads
them. Message ``header.stamp`` equals the log time. Frames: ``<ns>/odom`` -> ``<ns>/base_footprint`` ->
``<ns>/base_scan``; ``<ns>/map`` for the robot's SLAM map; ``world`` for ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

from ..errors import UsageError
from ..io import outdir
from ..io.atomic import write_text
from ..io.mapfile import save_map
from ..io.rosmsg import GRID, ODOM, SCAN, TF, Messages
from ..io.sidecars import save_dropouts, save_initial_poses
from ..io.writer import ros2_messages, write_mcap
from .lidar import LDS01
from .robot import NO_DRIFT
from .scenario import SimRobot, SimSession

FORMATS = ("mcap", "rosbag2", "rosbag1")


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


def _messages(sess: SimSession, r: SimRobot, m: Messages) -> Iterator[tuple[str, int, Any]]:
    """(topic, log_ns, message) in log-time order; ties keep the order of robot_topics."""
    n = r.name
    lid = sess.lidar
    geometry = (
        lid.angle_min,
        lid.angle_increment,
        lid.range_min_m,
        lid.range_max_m,
        1.0 / lid.rate_hz,
        lid.time_increment_s,
    )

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
            yield f"/{n}/scan", k, m.scan(k, scan_f, r.scans[i], geometry)
        else:
            yield f"/{n}/map", k, m.grid(r.maps[i][1], k, f"{n}/map")


def _write_mcap(path: Path, sess: SimSession, r: SimRobot) -> None:
    write_mcap(path, robot_topics(r.name), _messages(sess, r, ros2_messages()))


def _write_rosbag2(path: Path, sess: SimSession, r: SimRobot) -> None:
    from rosbags.rosbag2 import Writer

    m = Messages(ros1=False)
    topics = robot_topics(r.name)
    with Writer(path, version=9) as w:
        conns = {t: w.add_connection(t, typ, typestore=m.ts) for t, typ in topics.items()}
        for topic, k, msg in _messages(sess, r, m):
            w.write(conns[topic], k, m.serialize(msg, topics[topic]))


def _write_rosbag1(path: Path, sess: SimSession, r: SimRobot) -> None:
    from rosbags.rosbag1 import Writer

    m = Messages(ros1=True)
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


def check_out_dir(out: Path, force: bool) -> None:
    """A non-empty OUT without ``force`` is refused (UsageError), before a simulation is spent on it."""
    if out.exists() and any(out.iterdir()) and not force:
        raise UsageError("output directory exists and is not empty (use --force to overwrite)", str(out))


def write_session(
    sess: SimSession, out_dir: str | Path, fmt: str = "mcap", force: bool = False
) -> list[Path]:
    """Write every robot's recording and the sidecars into ``out_dir``; returns the recording paths."""
    if fmt not in FORMATS:
        raise UsageError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    out = Path(out_dir)
    check_out_dir(out, force)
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
    }
    if sess.lidar != LDS01 or sess.log_every_m is not None:  # (older sessions' files stay byte-identical)
        doc["lidar"] = lidar_doc(sess)
    doc["robots"] = {}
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
        if p.stall_rate_per_min or p.glitch_rate_per_min:
            doc["robots"][r.name].update(faults_doc(r))
    return "# written by msotool simulate: the truth behind the recordings\n" + yaml.safe_dump(
        doc, sort_keys=False
    )


def lidar_doc(sess: SimSession) -> dict[str, Any]:
    """The lidar model and logging of a session, for simulation.yaml."""
    lid = sess.lidar
    return {
        "model": lid.name,
        "beams": lid.beams,
        "fov_deg": round(math.degrees(lid.fov_rad), 3),
        "range_max_m": lid.range_max_m,
        "reliable_range_m": lid.reliable_m if math.isfinite(lid.reliable_m) else lid.range_max_m,
        "rate_hz": lid.rate_hz,
        "sweep_s": round(lid.sweep_s, 6),  # 0: the beams taken at once
        "log_every_m": sess.log_every_m,
    }


def faults_doc(r: SimRobot) -> dict[str, Any]:
    """A robot's wheel stalls (start, end s) and yaw glitches (time s, step deg)."""
    p = r.profile
    return {
        "odometry_faults": {
            "stall_rate_per_min": p.stall_rate_per_min,
            "glitch_rate_per_min": p.glitch_rate_per_min,
        },
        "stalls_s": [[round(float(a), 3), round(float(b), 3)] for a, b in r.stalls],
        "yaw_glitches": [[round(float(t), 3), round(math.degrees(float(d)), 1)] for t, d in r.glitches],
    }


def _remove(p: Path) -> None:
    import shutil

    if p.is_dir():
        shutil.rmtree(p)
    elif p.exists():
        p.unlink()
