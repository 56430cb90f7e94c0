"""The lidar's mounting offset on the robot's base, from the recording's static transforms.

A lidar mounted upside down (its z axis pointing down: ``Transform2D.flipped``) sees the world mirrored:
its beam at angle ``a`` lies at ``yaw - a`` on the base. :func:`upright` turns its scans into those of an
upright lidar at the same pose, so that every later step takes the mount as a plain planar offset; and
:func:`ascending` puts a driver's beams recorded clockwise (a negative ``angle_increment``) in the
counter-clockwise order every later step assumes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from ..model import Pose2D, Scans, Transform2D
from ..se2 import compose, invert, mirror

BASE_FRAMES = ("base_link", "base_footprint")

Placed = tuple[Pose2D, bool]  # a pose, and whether its frame is upside down relative to the reference


def _norm_frame(name: str) -> str:
    return name.strip().lstrip("/")


def _then(a: Placed, b: Placed) -> Placed:
    """``b`` given in ``a``'s frame, in ``a``'s reference frame (an upside-down ``a`` mirrors ``b``)."""
    (pa, fa), (pb, fb) = a, b
    return compose(pa, mirror(pb) if fa else pb), fa != fb


def _inverse(a: Placed) -> Placed:
    pose, flipped = a
    return invert(mirror(pose) if flipped else pose), flipped


def _edges(static_tf: Sequence[Transform2D]) -> dict[str, list[tuple[str, Placed]]]:
    edges: dict[str, list[tuple[str, Placed]]] = {}
    for t in static_tf:
        p, c = _norm_frame(t.parent), _norm_frame(t.child)
        placed: Placed = ((float(t.x), float(t.y), float(t.yaw)), bool(t.flipped))
        edges.setdefault(p, []).append((c, placed))
        edges.setdefault(c, []).append((p, _inverse(placed)))
    return edges


def sensor_placement(
    static_tf: Sequence[Transform2D], sensor_frame: str, base_frame: str | None = None
) -> Placed | None:
    """The sensor's pose in the base frame from static transforms (planar) and whether it is upside down,
    or None if not connected.

    The base frame is ``base_frame`` if given and present, else base_link or base_footprint, matched also
    with a robot namespace prefix (``tb3_0/base_link``).
    """
    sensor = _norm_frame(sensor_frame)
    edges = _edges(static_tf)
    if sensor not in edges:
        return None
    # search outward from the sensor: the first base frame reached gives sensor-in-base by inversion
    wanted = [_norm_frame(base_frame)] if base_frame else []
    wanted += [f for f in edges if f.split("/")[-1] in BASE_FRAMES]
    seen: dict[str, Placed] = {sensor: ((0.0, 0.0, 0.0), False)}
    queue = [sensor]
    while queue:
        f = queue.pop(0)
        for g, placed in edges.get(f, []):
            if g not in seen:
                seen[g] = _then(seen[f], placed)  # pose of g in the sensor frame
                queue.append(g)
    for f in wanted:
        if f in seen:
            return _inverse(seen[f])
    return None


def sensor_offset(
    static_tf: Sequence[Transform2D], sensor_frame: str, base_frame: str | None = None
) -> Pose2D | None:
    """The sensor's planar pose in the base frame (:func:`sensor_placement` without the flip)."""
    placed = sensor_placement(static_tf, sensor_frame, base_frame)
    return placed[0] if placed is not None else None


def upright(scans: Scans) -> Scans:
    """An upside-down lidar's scans as an upright one at the same pose sees them: the beams in reverse
    order at mirrored angles (still ascending), taken in the reverse order of time."""
    last = scans.angle_min + scans.angle_increment * (scans.ranges.shape[1] - 1)
    return _reversed(scans, -last, scans.angle_increment)


def ascending(scans: Scans) -> Scans:
    """Scans recorded with a negative ``angle_increment`` as the same beams counter-clockwise: reversed,
    from the last beam's angle up, taken in the reverse order of time."""
    if scans.angle_increment >= 0:
        return scans
    last = scans.angle_min + scans.angle_increment * (scans.ranges.shape[1] - 1)
    return _reversed(scans, last, -scans.angle_increment)


def _reversed(scans: Scans, angle_min: float, angle_increment: float) -> Scans:
    """The beams in reverse order, first at ``angle_min``, each ``angle_increment`` on, taken in the
    reverse order of time."""
    return replace(
        scans,
        ranges=np.ascontiguousarray(scans.ranges[:, ::-1]),
        angle_min=angle_min,
        angle_increment=angle_increment,
        time_increment_s=-scans.time_increment_s,
    )
