"""Map metrics against hand-computed grids and independent formulas (numpy.corrcoef, skimage)."""

from __future__ import annotations

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from msotool.config import MetricsSettings
from msotool.metrics import compute_map_metrics
from msotool.metrics.maps import (
    cell_counts,
    coverage,
    encode,
    fpr,
    observable_walls,
    occupied_precision_recall,
    resample,
    ssim,
    sts,
)
from msotool.model import Grid


def g(rows: list[str], res: float = 1.0, origin: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Grid:
    """A grid from text, first line = TOP row: '#' occupied, '.' free, '?' unknown, 'm' 50 %."""
    lut = {"#": 100, ".": 0, "?": -1, "m": 50}
    cells = np.array([[lut[c] for c in r] for r in reversed(rows)], dtype=np.int8)
    return Grid(cells, res, origin)


def random_grid(rng: np.random.Generator, shape: tuple[int, int]) -> Grid:
    return Grid(rng.choice(np.array([-1, 0, 10, 40, 70, 100], np.int8), size=shape), 0.05, (1.0, -2.0, 0.0))


def test_encode_classes() -> None:
    cells = np.array([-1, 0, 25, 26, 64, 65, 100], np.int8)
    assert encode(cells).tolist() == [0.5, 0.0, 0.0, 0.5, 0.5, 1.0, 1.0]


def test_sts_equals_numpy_corrcoef_on_same_grid() -> None:
    rng = np.random.default_rng(1)
    a, b = random_grid(rng, (30, 40)), random_grid(rng, (30, 40))
    b = Grid(b.cells, a.resolution, a.origin)
    expected = np.corrcoef(encode(a.cells).ravel(), encode(b.cells).ravel())[0, 1]
    assert sts(b, a) == pytest.approx(expected, abs=1e-12)
    assert sts(a, a) == pytest.approx(1.0)


def test_sts_undefined_for_constant_maps() -> None:
    ref = g(["#.", ".#"])
    assert sts(g(["??", "??"]), ref) is None  # constant built map
    assert sts(ref, g(["..", ".."])) is None  # constant reference


def test_resample_by_origins_and_resolutions() -> None:
    # built: 2×2 cells of 1 m at origin (1, 0); reference: 4×4 cells of 0.5 m at origin (1, 0)
    built = g(["#.", ".?"], 1.0, (1.0, 0.0, 0.0))
    ref = Grid(np.zeros((4, 4), np.int8), 0.5, (1.0, 0.0, 0.0))
    out = resample(built, ref)
    expected = np.kron(built.cells, np.ones((2, 2), np.int8))
    assert np.array_equal(out, expected)
    # shifted reference: its left column lies left of the built map (unknown there)
    ref2 = Grid(np.zeros((2, 3), np.int8), 1.0, (0.0, 0.0, 0.0))
    assert resample(built, ref2).tolist() == [[-1, 0, -1], [-1, 100, 0]]


def test_sts_is_one_for_the_same_map_at_another_resolution_and_origin() -> None:
    rng = np.random.default_rng(2)
    ref = random_grid(rng, (20, 24))
    fine = Grid(np.kron(ref.cells, np.ones((2, 2), np.int8)), ref.resolution / 2, ref.origin)
    # pad the fine map by 3 cells on the left/bottom and move its origin so the world stays the same
    padded = np.pad(fine.cells, ((3, 0), (3, 0)), constant_values=-1)
    ox, oy, _ = ref.origin
    moved = Grid(padded, fine.resolution, (ox - 3 * fine.resolution, oy - 3 * fine.resolution, 0.0))
    assert sts(moved, ref) == pytest.approx(1.0)
    assert ssim(moved, ref) == pytest.approx(1.0)


def test_resample_honours_origin_yaw() -> None:
    rng = np.random.default_rng(3)
    ref = Grid(rng.choice(np.array([-1, 0, 100], np.int8), size=(10, 14)), 0.1, (0.0, 0.0, 0.0))
    # the same world stored in a frame turned by +90° at (1.4, 0): built local x = world +y, local y =
    # world -x, so built cell (r, c) covers world column 13 - r, row c: built[r, c] = ref[c, 13 - r]
    rot = ref.cells[:, ::-1].T
    built = Grid(np.ascontiguousarray(rot), 0.1, (1.4, 0.0, np.pi / 2))
    assert np.array_equal(resample(built, ref), ref.cells)


def test_fpr_hand_computed() -> None:
    grid = g(
        [
            "#######",
            "#..#..#",
            "#..#..#",
            "#######",
            "?..????",
        ]
    )
    # left room 4 free cells, right room 4, the strip below 2: seed in the left room
    seeds = np.array([[1.5, 2.5]])  # x 1.5 m, y 2.5 m → row 2, col 1
    assert fpr(grid, seeds) == pytest.approx(6 / 10)
    # seeds in both rooms: only the strip is stray
    assert fpr(grid, np.array([[1.5, 2.5], [5.5, 3.5]])) == pytest.approx(2 / 10)
    # a seed on a wall reaches nothing; a seed outside the map too
    assert fpr(grid, np.array([[0.5, 2.5], [-3.0, 9.0]])) == pytest.approx(1.0)


def test_fpr_uses_4_connectivity_and_returns_none_when_undefined() -> None:
    diag = g([".#", "#."])
    assert fpr(diag, np.array([[1.5, 0.5]])) == pytest.approx(0.5)  # diagonal neighbours are not joined
    assert fpr(g(["##", "??"]), np.array([[0.5, 0.5]])) is None  # no free cell
    assert fpr(diag, np.zeros((0, 2))) is None  # no trajectory


def test_ssim_matches_skimage_and_needs_7_cells() -> None:
    rng = np.random.default_rng(4)
    a, b = random_grid(rng, (25, 31)), random_grid(rng, (25, 31))
    b = Grid(b.cells, a.resolution, a.origin)
    expected = structural_similarity(encode(a.cells), encode(b.cells), data_range=1.0)
    assert ssim(b, a) == pytest.approx(expected)
    assert ssim(g(["#."] * 3), g(["#."] * 3)) is None


def test_coverage_hand_computed() -> None:
    ref = g(["####", "#..#", "#..#", "####"])
    built = g(["????", "?#.?", "??.?", "????"])  # knows 3 of the 4 free cells (one wrongly)
    assert coverage(built, ref) == pytest.approx(3 / 4)
    assert coverage(built, g(["##", "??"])) is None


def test_occupied_precision_recall_tolerance() -> None:
    ref = g(["....", "####", "....", "....", "...."])
    one_off = g(["....", "....", "####", "....", "...."])
    two_off = g(["....", "....", "....", "####", "...."])
    assert occupied_precision_recall(one_off, ref, 1) == (1.0, 1.0)
    assert occupied_precision_recall(one_off, ref, 0) == (0.0, 0.0)
    assert occupied_precision_recall(two_off, ref, 1) == (0.0, 0.0)
    half = g(["....", "##..", "....", "....", "...."])
    assert occupied_precision_recall(half, ref, 1) == (1.0, pytest.approx(3 / 4))  # col 2 is within 1
    assert occupied_precision_recall(g(["...."] * 5), ref, 1) == (None, 0.0)


def test_cell_counts() -> None:
    assert cell_counts(g(["#.m?", "..#?"])) == {"free_cells": 3, "occupied_cells": 2, "unknown_cells": 3}


def test_compute_map_metrics_keys() -> None:
    ref = g(["#######", "#.....#", "#.....#", "#.....#", "#.....#", "#.....#", "#######"])
    t = np.array([0.0, 1.0, 2.0])
    k = np.array([0, 10, 20])
    with_ref = compute_map_metrics(ref, ref, np.array([[3.5, 3.5]]), t, k, MetricsSettings())
    assert with_ref["sts"] == pytest.approx(1.0)
    assert with_ref["fpr"] == 0.0
    assert with_ref["coverage"] == 1.0
    assert with_ref["aer_cells_per_s"] == pytest.approx(10.0)
    without = compute_map_metrics(ref, None, np.zeros((0, 2)), t, k)
    assert set(without) == {"fpr", "tegm_s", "aer_cells_per_s"}
    assert without["fpr"] is None


def test_recall_counts_only_observable_walls() -> None:
    # a solid 3×3 obstacle: its centre cell touches no free cell and cannot be seen by a lidar
    ref = g([".....", ".###.", ".###.", ".###.", "....."])
    outline = g([".....", ".###.", ".#.#.", ".###.", "....."])
    assert observable_walls(ref).sum() == 8
    assert occupied_precision_recall(outline, ref, 0) == (1.0, 1.0)
    # half the outline: recall 5/8 (the left column and the middle of top and bottom rows) with tolerance 0
    part = g([".....", ".##..", ".#...", ".##..", "....."])
    assert occupied_precision_recall(part, ref, 0) == (1.0, pytest.approx(5 / 8))
