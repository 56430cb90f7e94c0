"""TEGM and AER (paper eq. 13) on hand-made coverage curves."""

from __future__ import annotations

import numpy as np
import pytest

from msotool.metrics.exploration import aer_cells_per_s, tegm_s


def test_tegm_first_time_at_fraction_of_final() -> None:
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    k = np.array([0, 10, 50, 99, 100])
    assert tegm_s(t, k, 0.99) == 3.0
    assert tegm_s(t, k, 0.5) == 2.0
    assert tegm_s(t, k, 1.0) == 4.0
    # unsorted input is ordered by time first
    order = np.array([3, 0, 4, 1, 2])
    assert tegm_s(t[order], k[order], 0.99) == 3.0


def test_tegm_undefined() -> None:
    assert tegm_s(np.array([]), np.array([])) is None
    assert tegm_s(np.array([0.0, 5.0]), np.array([0, 0])) is None


def test_tegm_on_a_smooth_curve_matches_the_closed_form() -> None:
    t = np.linspace(0.0, 100.0, 100_001)
    k = 1e6 * (1.0 - np.exp(-t / 10.0))
    # k(t) >= 0.99 k(100)  <=>  t >= -10 ln(1 - 0.99 (1 - e^-10))
    expected = -10.0 * np.log(1.0 - 0.99 * (1.0 - np.exp(-10.0)))
    assert tegm_s(t, k, 0.99) == pytest.approx(expected, abs=1e-3)


def test_aer_is_gain_over_duration() -> None:
    t = np.array([2.0, 3.0, 6.0])
    k = np.array([40, 70, 120])
    # eq. 13: the sum of the per-step gains (30 + 50) over the span (4 s)
    assert aer_cells_per_s(t, k) == pytest.approx(80 / 4)
    assert aer_cells_per_s(t, k, duration_s=10.0) == pytest.approx(8.0)
    assert aer_cells_per_s(t, k) == pytest.approx(np.sum(np.diff(k)) / (t[-1] - t[0]))


def test_aer_undefined() -> None:
    assert aer_cells_per_s(np.array([]), np.array([])) is None
    assert aer_cells_per_s(np.array([1.0]), np.array([5])) is None
    assert aer_cells_per_s(np.array([1.0, 1.0]), np.array([5, 9])) is None


def test_mismatched_lengths_are_an_error() -> None:
    with pytest.raises(ValueError):
        tegm_s(np.array([0.0, 1.0]), np.array([1]))
