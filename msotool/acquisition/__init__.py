"""Acquisition stage (paper §3.2): laser odometry + wheel odometry → EKF → occupancy grid → windows.

:func:`acquire` takes one robot's arrays and returns its fused trajectory, its own map (in its map frame:
the first fused pose is (0, 0, 0)) and one window per transmission tick at which it has data. The stage's
phases are in ``stage.py``; the parts they use in their own modules (``wheels``, ``laser_odometry``,
``ekf``, ``mapping``, ``window``).
"""

from __future__ import annotations

from .stage import Acquired, acquire, monotonic_indices, usable_odometry

__all__ = ["Acquired", "acquire", "monotonic_indices", "usable_odometry"]
