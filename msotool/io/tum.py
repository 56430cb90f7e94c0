"""TUM trajectory files (``t x y z qx qy qz qw`` per line), as evo reads them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..model import Trajectory
from ..se2 import wrap
from .atomic import write_text


def tum_text(traj: Trajectory) -> str:
    """The trajectory as TUM text: planar, z = 0, the yaw as a quaternion about z."""
    half = 0.5 * np.asarray(traj.yaw, dtype=np.float64)
    rows = np.column_stack(
        [
            traj.stamps,
            traj.x,
            traj.y,
            np.zeros(len(traj)),
            np.zeros(len(traj)),
            np.zeros(len(traj)),
            np.sin(half),
            np.cos(half),
        ]
    )
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    lines += [" ".join(f"{v:.9f}" for v in row) for row in rows]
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
