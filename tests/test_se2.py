"""SE(2): the group laws hold for one pose and for many, and both paths agree to the bit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from msotool import se2

coord = st.floats(-50.0, 50.0, allow_nan=False)
angle = st.floats(-3 * math.pi, 3 * math.pi, allow_nan=False)
poses = st.tuples(coord, coord, angle)
pose_arrays = st.integers(1, 8).flatmap(
    lambda n: st.tuples(
        arrays(np.float64, (n, 2), elements=coord), arrays(np.float64, (n,), elements=angle)
    ).map(lambda xy_yaw: np.column_stack([xy_yaw[0], xy_yaw[1]]))
)


def _close(a: se2.Pose2D | np.ndarray, b: se2.Pose2D | np.ndarray) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a[..., :2] == pytest.approx(b[..., :2], abs=1e-9)
    assert np.abs(se2.wrap(a[..., 2] - b[..., 2])) == pytest.approx(0.0, abs=1e-9)


@given(poses)
def test_a_pose_composed_with_its_inverse_is_the_identity(a: se2.Pose2D) -> None:
    _close(se2.compose(a, se2.invert(a)), se2.IDENTITY)
    _close(se2.compose(se2.invert(a), a), se2.IDENTITY)


@given(poses, poses, poses)
def test_composition_is_associative(a: se2.Pose2D, b: se2.Pose2D, c: se2.Pose2D) -> None:
    _close(se2.compose(se2.compose(a, b), c), se2.compose(a, se2.compose(b, c)))


@given(poses, poses)
def test_between_undoes_compose(a: se2.Pose2D, b: se2.Pose2D) -> None:
    _close(se2.between(a, se2.compose(a, b)), b)
    _close(se2.compose(a, se2.between(a, b)), b)


@given(poses, poses)
def test_the_inverse_of_a_composition_reverses_the_order(a: se2.Pose2D, b: se2.Pose2D) -> None:
    _close(se2.invert(se2.compose(a, b)), se2.compose(se2.invert(b), se2.invert(a)))


@given(angle)
def test_wrap_lands_in_half_open_range_and_keeps_the_direction(a: float) -> None:
    w = float(se2.wrap(a))
    assert -math.pi <= w < math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)
    assert se2.wrap1(a) == w  # the float and the array path agree to the bit


@settings(max_examples=50)
@given(pose_arrays)
def test_many_poses_give_what_each_one_gives(p: np.ndarray) -> None:
    q = p[::-1].copy()
    many = se2.compose(p, q)
    inv = se2.invert(p)
    rel = se2.between(p, q)
    assert many.shape == p.shape
    for i in range(len(p)):
        a, b = tuple(float(v) for v in p[i]), tuple(float(v) for v in q[i])
        # the vectorised (numpy) and the one-pose (math) paths agree (to the bit where numpy's cos is libm's)
        assert many[i] == pytest.approx(np.array(se2.compose(a, b)), abs=1e-12)
        assert inv[i] == pytest.approx(np.array(se2.invert(a)), abs=1e-12)
        assert rel[i] == pytest.approx(np.array(se2.between(a, b)), abs=1e-12)


def test_tuples_in_give_tuples_out_and_arrays_give_arrays() -> None:
    a, b = (1.0, 2.0, 0.5), (0.5, -1.0, 3.0)
    assert isinstance(se2.compose(a, b), tuple) and isinstance(se2.invert(a), tuple)
    out = se2.compose(np.array(a), np.array(b))
    assert isinstance(out, np.ndarray) and out.shape == (3,)
    assert tuple(out) == se2.compose(a, b)


def test_compose_moves_a_point_as_the_frame_says() -> None:
    # (1, 0) in a frame at (2, -1) turned 90° lies at (2, 0); headings add and wrap
    x, y, yaw = se2.compose((2.0, -1.0, math.pi / 2), (1.0, 0.0, math.pi))
    assert (x, y) == pytest.approx((2.0, 0.0))
    assert yaw == pytest.approx(-math.pi / 2)
    pts = se2.transform_points((2.0, -1.0, math.pi / 2), np.array([[1.0, 0.0], [0.0, 1.0]]))
    assert pts == pytest.approx(np.array([[2.0, 0.0], [1.0, -1.0]]))


def test_interpolation_turns_the_short_way_through_pi() -> None:
    stamps = np.array([0.0, 1.0])
    poses = np.array([[0.0, 0.0, math.pi - 0.1], [2.0, 4.0, -math.pi + 0.1]])
    mid = se2.interpolate(np.array([0.5, -1.0, 2.0]), stamps, poses)
    assert mid[0, :2] == pytest.approx([1.0, 2.0])
    # half way along the 0.2 rad turn through ±pi, not back across the circle through 0
    assert abs(se2.wrap(mid[0, 2] - math.pi)) == pytest.approx(0.0, abs=1e-12)
    assert mid[1] == pytest.approx(poses[0]) and mid[2] == pytest.approx(poses[1])
    assert np.all((mid[:, 2] >= -math.pi) & (mid[:, 2] < math.pi))
