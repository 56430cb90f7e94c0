"""The data model's own geometry: trajectories moved between frames."""

from __future__ import annotations

import numpy as np
import pytest

from msotool.model import Trajectory


def test_in_frame_moves_points_and_headings() -> None:
    t = Trajectory(np.array([0.0, 1.0]), np.array([0.0, 1.0]), np.array([0.0, 0.0]), np.array([0.0, 3.0]))
    w = t.in_frame((2.0, -1.0, np.pi / 2))
    # (1, 0) in a frame at (2, -1) turned 90° lies at (2, 0) in the parent
    assert w.x == pytest.approx([2.0, 2.0]) and w.y == pytest.approx([-1.0, 0.0])
    assert w.yaw[0] == pytest.approx(np.pi / 2)
    assert -np.pi <= w.yaw[1] < np.pi and np.cos(w.yaw[1]) == pytest.approx(np.cos(3.0 + np.pi / 2))
    assert w.path_length_m() == pytest.approx(t.path_length_m())
