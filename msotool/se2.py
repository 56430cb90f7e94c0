"""Planar rigid motions, SE(2): poses ``(x m, y m, yaw rad)`` composed, inverted, compared, interpolated.

The one implementation every stage uses. Each function takes either one pose (a ``(x, y, yaw)`` tuple or a
shape-(3,) array) or many (arrays of shape (..., 3), broadcast against each other); a tuple in gives a tuple
out, an array in gives an array out. Yaw is always returned wrapped to [-pi, pi).

One pose is computed with :mod:`math` on plain floats (the per-scan case, where numpy's per-call overhead
dominates), many with numpy; each path gives the same results to the bit as the copies it replaced.
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np
from numpy.typing import ArrayLike

Pose2D = tuple[float, float, float]
IDENTITY: Pose2D = (0.0, 0.0, 0.0)
_TWO_PI = 2.0 * math.pi


def wrap(a: ArrayLike) -> np.ndarray:
    """Angles (rad) wrapped to [-pi, pi), as a float64 array (0-d for a scalar)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % _TWO_PI - np.pi


def wrap1(a: float) -> float:
    """One angle (rad) wrapped to [-pi, pi), as a float (same result as :func:`wrap`)."""
    return (float(a) + math.pi) % _TWO_PI - math.pi


def _one(p: Pose2D | np.ndarray) -> bool:
    return isinstance(p, tuple) or np.ndim(p) == 1


def _compose1(a: Pose2D | np.ndarray, b: Pose2D | np.ndarray) -> Pose2D:
    ax, ay, at = float(a[0]), float(a[1]), float(a[2])
    bx, by = float(b[0]), float(b[1])
    co, si = math.cos(at), math.sin(at)
    return (ax + co * bx - si * by, ay + si * bx + co * by, wrap1(at + float(b[2])))


def _invert1(a: Pose2D | np.ndarray) -> Pose2D:
    ax, ay, at = float(a[0]), float(a[1]), float(a[2])
    co, si = math.cos(at), math.sin(at)
    return (-co * ax - si * ay, si * ax - co * ay, wrap1(-at))


@overload
def compose(a: Pose2D, b: Pose2D) -> Pose2D: ...
@overload
def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray: ...
def compose(a: Pose2D | np.ndarray, b: Pose2D | np.ndarray) -> Pose2D | np.ndarray:
    """a ⊕ b: the pose ``b``, given in frame ``a``, expressed in ``a``'s parent frame."""
    if _one(a) and _one(b):
        out = _compose1(a, b)
        return out if isinstance(a, tuple) and isinstance(b, tuple) else np.array(out)
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [
            a[..., 0] + c * b[..., 0] - s * b[..., 1],
            a[..., 1] + s * b[..., 0] + c * b[..., 1],
            wrap(a[..., 2] + b[..., 2]),
        ],
        axis=-1,
    )


@overload
def invert(a: Pose2D) -> Pose2D: ...
@overload
def invert(a: np.ndarray) -> np.ndarray: ...
def invert(a: Pose2D | np.ndarray) -> Pose2D | np.ndarray:
    """⊖a: the pose with ``compose(a, invert(a)) == IDENTITY``."""
    if _one(a):
        out = _invert1(a)
        return out if isinstance(a, tuple) else np.array(out)
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1], wrap(-a[..., 2])], axis=-1
    )


@overload
def between(a: Pose2D, b: Pose2D) -> Pose2D: ...
@overload
def between(a: np.ndarray, b: np.ndarray) -> np.ndarray: ...
def between(a: Pose2D | np.ndarray, b: Pose2D | np.ndarray) -> Pose2D | np.ndarray:
    """⊖a ⊕ b: the pose ``b`` expressed in the frame of ``a`` (the motion from ``a`` to ``b``)."""
    if isinstance(a, tuple) and isinstance(b, tuple):
        return compose(invert(a), b)
    return compose(invert(np.asarray(a, dtype=np.float64)), np.asarray(b, dtype=np.float64))


def transform_points(pose: Pose2D | np.ndarray, xy: ArrayLike) -> np.ndarray:
    """Points [N, 2] given in the frame at ``pose``, expressed in its parent frame."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    out = np.empty_like(pts)
    out[:, 0] = c * pts[:, 0] - s * pts[:, 1] + float(pose[0])
    out[:, 1] = s * pts[:, 0] + c * pts[:, 1] + float(pose[1])
    return out


def interpolate(t: ArrayLike, stamps: ArrayLike, poses: ArrayLike) -> np.ndarray:
    """Poses [len(t), 3] at times ``t``, linear between the stamped ``poses`` [N, 3] (stamps ascending).

    Yaw is unwrapped first, so a turn through ±pi interpolates along the short way rather than back
    across the whole circle; outside the stamps the first or last pose is held (as ``np.interp``).
    """
    ts = np.asarray(stamps, dtype=np.float64)
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    tq = np.asarray(t, dtype=np.float64)
    return np.column_stack(
        [
            np.interp(tq, ts, p[:, 0]),
            np.interp(tq, ts, p[:, 1]),
            wrap(np.interp(tq, ts, np.unwrap(p[:, 2]))),
        ]
    )


def mirror(a: Pose2D) -> Pose2D:
    """The pose seen in a frame turned upside down (its y axis and its turns reversed): (x, -y, -yaw)."""
    return (float(a[0]), -float(a[1]), wrap1(-float(a[2])))


__all__ = [
    "IDENTITY",
    "Pose2D",
    "between",
    "compose",
    "interpolate",
    "invert",
    "mirror",
    "transform_points",
    "wrap",
    "wrap1",
]
