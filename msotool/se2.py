"""Planar rigid motions (x m, y m, yaw rad), vectorised over [..., 3] arrays."""

from __future__ import annotations

import math

import numpy as np


def wrap(a: np.ndarray | float) -> np.ndarray:
    """Angles (rad) wrapped to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊕ b: the pose b, given in the frame at a, in a's parent frame."""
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


def invert(a: np.ndarray) -> np.ndarray:
    """a⁻¹."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1], wrap(-a[..., 2])], axis=-1
    )


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a⁻¹ ⊕ b: the pose b in the frame at a."""
    return compose(invert(a), b)


def transform_points(pose: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Points [N, 2] given in the frame at ``pose``, in its parent frame."""
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    out = np.empty_like(xy, dtype=np.float64)
    out[:, 0] = c * xy[:, 0] - s * xy[:, 1] + pose[0]
    out[:, 1] = s * xy[:, 0] + c * xy[:, 1] + pose[1]
    return out


def interpolate(t: np.ndarray, stamps: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Poses [N, 3] at times ``t``, linear in x, y and the unwrapped yaw between ``stamps``."""
    yaw = np.unwrap(poses[:, 2])
    return np.column_stack(
        [
            np.interp(t, stamps, poses[:, 0]),
            np.interp(t, stamps, poses[:, 1]),
            wrap(np.interp(t, stamps, yaw)),
        ]
    )
