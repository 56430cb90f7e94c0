"""The lidar's mounting offset on the robot's base, from the recording's static transforms."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..model import Pose2D, Transform2D
from ..se2 import compose, invert

BASE_FRAMES = ("base_link", "base_footprint")


def _norm_frame(name: str) -> str:
    return name.strip().lstrip("/")


def sensor_offset(
    static_tf: Sequence[Transform2D], sensor_frame: str, base_frame: str | None = None
) -> Pose2D | None:
    """The sensor's pose in the base frame from static transforms (planar), or None if not connected.

    The base frame is ``base_frame`` if given and present, else base_link or base_footprint, matched also
    with a robot namespace prefix (``tb3_0/base_link``).
    """
    sensor = _norm_frame(sensor_frame)
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}
    for t in static_tf:
        p, c = _norm_frame(t.parent), _norm_frame(t.child)
        pose = np.array([t.x, t.y, t.yaw])
        edges.setdefault(p, []).append((c, pose))
        edges.setdefault(c, []).append((p, invert(pose)))
    if sensor not in edges:
        return None
    # search outward from the sensor: the first base frame reached gives sensor-in-base by inversion
    wanted = [_norm_frame(base_frame)] if base_frame else []
    wanted += [f for f in edges if f.split("/")[-1] in BASE_FRAMES]
    seen = {sensor: np.zeros(3)}
    queue = [sensor]
    while queue:
        f = queue.pop(0)
        for g, pose in edges.get(f, []):
            if g not in seen:
                seen[g] = compose(seen[f], pose)  # pose of g in the sensor frame
                queue.append(g)
    for f in wanted:
        if f in seen:
            off = invert(seen[f])
            return (float(off[0]), float(off[1]), float(off[2]))
    return None
