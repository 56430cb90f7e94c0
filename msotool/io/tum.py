"""TUM trajectory files (``t x y z qx qy qz qw`` per line), as evo reads them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import se2
from ..errors import InputError
from ..model import RobotResult, Trajectory
from ..se2 import wrap
from .atomic import write_text


def tum_text(traj: Trajectory) -> str:
    """The trajectory as TUM text: planar, z = 0, the yaw as a quaternion about z."""
    half = 0.5 * np.asarray(traj.yaw, dtype=np.float64)
    rows = np.column_stack([traj.stamps, traj.x, traj.y, np.sin(half), np.cos(half)])
    # one %-format per row of Python floats: the text of f"{v:.9f}" per value, in half the time; z, qx
    # and qy are always +0.0, whose text is written as it is
    fmt = " ".join(["%.9f"] * 3 + [f"{0.0:.9f}"] * 3 + ["%.9f"] * 2)
    lines = ["# timestamp tx ty tz qx qy qz qw", *(fmt % tuple(row) for row in rows.tolist())]
    return "\n".join(lines) + "\n"


def save_tum(path: str | Path, traj: Trajectory) -> None:
    """Write ``traj`` as a TUM file (atomically)."""
    write_text(path, tum_text(traj))


def load_tum(path: str | Path) -> Trajectory:
    """Read a TUM file; the yaw is the heading of the orientation (its rotation about z)."""
    rows: list[list[float]] = []
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read trajectory: {exc.strerror}", str(path)) from None
    for n, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) != 8:
            raise InputError(
                f"line {n}: expected 8 numbers (t x y z qx qy qz qw), got {len(parts)}", str(path)
            )
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise InputError(f"line {n}: not a number in {s!r}", str(path)) from None
    a = np.array(rows, dtype=np.float64).reshape(-1, 8)
    qx, qy, qz, qw = a[:, 4], a[:, 5], a[:, 6], a[:, 7]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return Trajectory(a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy(), wrap(yaw))


def start_frame(truth: Trajectory, at_s: float) -> Trajectory:
    """The ground truth relative to its pose at ``at_s`` (interpolated): in the frame of a robot's map,
    whose origin is where the robot was when its fused trajectory starts."""
    start = se2.interpolate(np.array([at_s]), truth.stamps, truth.poses)[0]
    p = se2.compose(se2.invert(start), truth.poses)
    return Trajectory(truth.stamps, p[:, 0], p[:, 1], p[:, 2])


def robot_trajectories(robot: RobotResult) -> dict[str, Trajectory]:
    """A robot's TUM files by name: ``odom``, ``laser``, ``ekf`` and ``gt`` in the robot's map frame, and,
    when it was placed, ``world_<each>`` in the world frame (``world_gt``: the ground truth as recorded)
    and ``world_corrected``, the fused path after the drift correction across robots, where it ran."""
    own = {"odom": robot.odom, "laser": robot.laser, "ekf": robot.ekf}
    trajs = {k: t for k, t in own.items() if t is not None and len(t)}
    gt = robot.ground_truth
    if gt is not None and len(gt) >= 2 and len(robot.ekf):
        trajs["gt"] = start_frame(gt, float(robot.ekf.stamps[0]))
    if robot.frame.placed:
        trajs.update(
            {f"world_{k}": t.in_frame(robot.frame.pose) for k, t in list(trajs.items()) if k != "gt"}
        )
        if "gt" in trajs and gt is not None:
            trajs["world_gt"] = gt
        if robot.corrected is not None:
            trajs["world_corrected"] = robot.corrected
    return trajs
