"""Merging stage: geometry, evidence, the four MLIF layers, KIPM/UIPM and frame estimation."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from merging_helpers import identical_rooms, office_plan, robot_map

from msotool.config import LayerSettings, MergingSettings
from msotool.merging import (
    EvidenceMap,
    apply_mlif,
    frame_errors,
    kipm,
    place_grid,
    resolve_frames,
    uipm,
)
from msotool.merging import frames as frames_module
from msotool.merging.evidence import plain_cells
from msotool.merging.frames import occupied_points, rotation_candidates, verify
from msotool.merging.geometry import apart, box_of
from msotool.merging.tolerant import coarse_fits
from msotool.model import FREE, OCCUPIED, UNKNOWN, Frame, Grid, Window
from msotool.se2 import between, compose, invert

RES = 0.05
ALL_OFF = LayerSettings(connectivity=False, path_clearing=False, voting=False, smoothing=False)


def grid_from(
    rows: list[str], res: float = RES, origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> Grid:
    """A grid from text drawn as a picture (first line = top row): '#' occupied, '.' free, ' ' unknown."""
    table = {"#": OCCUPIED, ".": FREE, " ": UNKNOWN, "?": 50}
    cells = np.array([[table[ch] for ch in line] for line in reversed(rows)], dtype=np.int8)
    return Grid(cells, res, origin)


def window(robot: str, grid: Grid, t_s: float = 0.0) -> Window:
    return Window(robot, t_s, grid, (0.0, 0.0, 0.0), grid.cells.size, grid.cells.size)


def cell_value(g: Grid, x: float, y: float) -> int:
    r, c = g.world_to_cell(np.array(x), np.array(y))
    return int(g.cells[int(r), int(c)])


# --- geometry -------------------------------------------------------------------------------------------
def test_place_grid_rotates_about_the_frame_and_lands_in_metres() -> None:
    cells = np.full((10, 20), FREE, np.int8)
    cells[2, 15] = OCCUPIED  # robot-frame centre: x = 15.5·0.05 = 0.775, y = 2.5·0.05 = 0.125
    g = Grid(cells, RES, (0.0, 0.0, 0.0))
    placed = place_grid(g, (1.0, 2.0, math.pi / 2))
    # R(90°)·(0.775, 0.125) + (1, 2) = (0.875, 2.775)
    assert cell_value(placed, 0.875, 2.775) == OCCUPIED
    assert int(np.count_nonzero(placed.cells == OCCUPIED)) == 1
    assert placed.cells.shape == (20, 10)  # width and height swap
    assert placed.origin[0] == pytest.approx(0.5) and placed.origin[1] == pytest.approx(2.0)


def test_place_grid_whole_cell_shift_is_exact_and_origin_is_on_the_lattice() -> None:
    rng = np.random.default_rng(0)
    cells = rng.choice(np.array([UNKNOWN, FREE, OCCUPIED], np.int8), size=(7, 9))
    g = Grid(cells, RES, (0.10, -0.20, 0.0))
    placed = place_grid(g, (0.35, 0.05, 0.0))
    assert np.array_equal(placed.cells, cells)
    assert placed.origin[0] == pytest.approx(0.45) and placed.origin[1] == pytest.approx(-0.15)
    off = place_grid(g, (0.012, 0.0, 0.0))  # off-lattice: one extra column, same cells resampled
    assert off.origin[0] / RES == pytest.approx(round(off.origin[0] / RES))


def test_compose_and_invert_round_trip() -> None:
    a, b = (1.0, -2.0, 0.7), (0.3, 0.4, -2.0)
    c = compose(invert(a), compose(a, b))
    assert c == pytest.approx(b)


# --- evidence -------------------------------------------------------------------------------------------
def test_evidence_counts_judgments_and_copy_is_independent() -> None:
    g = grid_from(["#..", "?. "])
    ev = EvidenceMap(RES, {"a": (0.0, 0.0, 0.0), "b": (0.0, 0.0, 0.0)})
    ev.merge(window("a", g))
    ev.merge(window("a", g))
    ev.merge(window("b", grid_from(["...", ".. "])))
    assert ev.known_cells() == 5  # '?' (50 %) and ' ' are no judgment
    _, counts = ev.counts()
    assert counts.shape == (2, 2, 2, 3)
    assert counts[0, 1, 1, 0] == 2 and counts[0, 0, 1, 0] == 0  # a: top-left occupied twice
    assert counts[1, 0, 1, 0] == 1  # b: top-left free once
    snap = ev.copy()
    ev.merge(window("b", grid_from(["###", "###"])))
    assert snap.counts()[1][1, 1].sum() == 0 and ev.counts()[1][1, 1].sum() == 6
    assert snap.known_cells() == 5 and ev.known_cells() == 6
    plain = ev.to_grid()
    assert plain.cells[1, 0] == OCCUPIED and plain.cells[1, 1] == OCCUPIED  # occupied wins


def test_the_plain_merge_is_occupied_wins_over_every_robots_counts() -> None:
    """to_grid reads what merging kept of the counts; it must be plain_cells of the counts themselves,
    on a copy and after the map grew, with robots turned and off the lattice."""
    rng = np.random.default_rng(3)
    frames = {"a": (0.0, 0.0, 0.0), "b": (0.31, -0.2, 0.4), "c": (-1.0, 2.0, -2.0)}
    ev = EvidenceMap(RES, frames)
    for k in range(12):
        cells = rng.choice(np.array([UNKNOWN, FREE, OCCUPIED, 50], np.int8), size=(9, 7))
        origin = (float(rng.uniform(-4, 4)), float(rng.uniform(-4, 4)), 0.0)
        ev.merge(window("abc"[k % 3], Grid(cells, RES, origin)))
        box, counts = ev.counts()
        plain = ev.to_grid()
        assert plain.origin == box.origin and np.array_equal(plain.cells, plain_cells(counts))
        if k == 6:
            snap, at_snap = ev.copy(), plain.cells
    assert np.array_equal(snap.to_grid().cells, at_snap)  # the later windows left the copy alone
    assert (plain.cells == OCCUPIED).any() and (plain.cells == FREE).any() and (plain.cells == UNKNOWN).any()


def test_evidence_grows_by_padding_and_keeps_world_cells() -> None:
    ev = EvidenceMap(RES, {"a": (0.0, 0.0, 0.0)})
    g = grid_from(["#."])
    ev.merge(window("a", g))
    far = Grid(g.cells.copy(), RES, (-20.0, 15.0, 0.0))  # 25 m away: beyond any margin
    ev.merge(window("a", far))
    plain = ev.to_grid()
    assert cell_value(plain, 0.025, 0.025) == OCCUPIED and cell_value(plain, 0.075, 0.025) == FREE
    assert cell_value(plain, -19.975, 15.025) == OCCUPIED
    assert ev.known_cells() == 4
    assert plain.origin[0] == pytest.approx(-20.0) and plain.origin[1] == pytest.approx(0.0)


def test_evidence_places_windows_by_the_robot_frame_and_skips_unplaced_robots() -> None:
    ev = EvidenceMap(RES, {"a": (1.0, 1.0, math.pi / 2)})
    ev.merge(window("a", grid_from(["#."])))  # cells at robot x = 0.025 (#), 0.075 (.)
    ev.merge(window("ghost", grid_from(["##"])))
    plain = ev.to_grid()
    assert cell_value(plain, 0.975, 1.025) == OCCUPIED  # R(90°)(0.025, 0.025) + (1, 1)
    assert cell_value(plain, 0.975, 1.075) == FREE
    assert ev.skipped["ghost"] == 1 and ev.known_cells() == 2


# --- MLIF -----------------------------------------------------------------------------------------------
ROOM = [
    "############",
    "#....#.....#",
    "#....#.....#",
    "#....#.....#",
    "############",
]


def evidence_of(*maps: tuple[str, Grid]) -> EvidenceMap:
    ev = EvidenceMap(RES, {name: (0.0, 0.0, 0.0) for name, _ in maps})
    for name, g in maps:
        ev.merge(window(name, g))
    return ev


def xy_of(col: int, row: int) -> tuple[float, float]:
    return ((col + 0.5) * RES, (row + 0.5) * RES)


def test_connectivity_turns_free_cells_behind_a_wall_unknown() -> None:
    ev = evidence_of(("a", grid_from(ROOM)))
    path = {"a": np.array([xy_of(2, 2), xy_of(3, 2)])}
    grid, changes = apply_mlif(ev, path, LayerSettings(path_clearing=False, voting=False, smoothing=False))
    assert [c.name for c in changes] == ["connectivity"]
    assert changes[0].cells_changed == 15  # the 5x3 free room on the right, behind the wall
    assert (grid.cells[1:4, 6:11] == UNKNOWN).all() and (grid.cells[1:4, 1:5] == FREE).all()
    assert changes[0].changed[1:4, 6:11].all() and not changes[0].changed[:, :6].any()


def test_connectivity_does_not_bridge_a_gap_in_a_wall() -> None:
    """An unknown cell in a wall's line, free on both sides (a window the beams went through), is no
    pinhole of free space: the room behind the wall stays cut off."""
    rows = [*ROOM[:2], "#.... .....#", *ROOM[3:]]
    ev = evidence_of(("a", grid_from(rows)))
    path = {"a": np.array([xy_of(2, 2), xy_of(3, 2)])}
    grid, changes = apply_mlif(ev, path, LayerSettings(path_clearing=False, voting=False, smoothing=False))
    assert changes[0].cells_changed == 15
    assert (grid.cells[1:4, 6:11] == UNKNOWN).all() and (grid.cells[1:4, 1:5] == FREE).all()


def test_connectivity_is_4_connected_so_a_diagonal_wall_seals() -> None:
    rows = [
        "      ",
        "..#...",
        ".#....",
        "#.....",
    ]
    # left-bottom pocket (0,2),(0,1),(1,2)... and the rest are 8-connected through the diagonal wall
    ev = evidence_of(("a", grid_from(rows)))
    grid, ch = apply_mlif(
        ev, {"a": np.array([xy_of(5, 0)])}, LayerSettings(path_clearing=False, voting=False, smoothing=False)
    )
    assert ch[0].cells_changed == 3  # (row2,col0), (row2,col1), (row1,col0) behind the diagonal
    assert grid.cells[2, 0] == UNKNOWN and grid.cells[1, 0] == UNKNOWN and grid.cells[2, 1] == UNKNOWN
    assert grid.cells[0, 5] == FREE


def test_path_clearing_removes_a_persons_trace_on_the_path() -> None:
    rows = [
        "##########",
        "#........#",
        "#...##...#",
        "#........#",
        "##########",
    ]
    ev = evidence_of(("a", grid_from(rows)))
    path = {"a": np.array([xy_of(2, 2), xy_of(7, 2)])}  # drove straight through where the 'person' was
    only = LayerSettings(connectivity=False, voting=False, smoothing=False, path_clearing_radius_m=0.05)
    grid, ch = apply_mlif(ev, path, only)
    assert ch[0].name == "path_clearing" and ch[0].cells_changed == 2
    assert grid.cells[2, 4] == FREE and grid.cells[2, 5] == FREE
    assert (grid.cells[0] == OCCUPIED).all() and (grid.cells[4] == OCCUPIED).all()  # walls 2 cells away stay


def test_voting_two_against_one() -> None:
    free = grid_from(["....", "...."])
    trace = grid_from(["....", ".#.."])
    ev = evidence_of(("a", free), ("b", free), ("c", trace))
    plain, _ = apply_mlif(ev, {}, ALL_OFF)
    assert plain.cells[0, 1] == OCCUPIED  # without voting: occupied wins
    grid, ch = apply_mlif(ev, {}, LayerSettings(connectivity=False, path_clearing=False, smoothing=False))
    assert grid.cells[0, 1] == FREE and ch[0].cells_changed == 1
    ev2 = evidence_of(("a", trace), ("b", trace), ("c", free))
    grid2, ch2 = apply_mlif(ev2, {}, LayerSettings(connectivity=False, path_clearing=False, smoothing=False))
    assert grid2.cells[0, 1] == OCCUPIED and ch2[0].cells_changed == 0


def test_voting_robot_majority_over_its_own_updates_and_pooled_tie_break() -> None:
    free, occ = grid_from(["."]), grid_from(["#"])
    ev = EvidenceMap(RES, {"a": (0.0, 0.0, 0.0), "b": (0.0, 0.0, 0.0)})
    for g in (occ, free, free):  # a: free 2 of 3 updates
        ev.merge(window("a", g))
    ev.merge(window("b", occ))  # b: occupied once → 1 vs 1 robots; pooled 2 free vs 2 occupied → occupied
    voting = LayerSettings(connectivity=False, path_clearing=False, smoothing=False)
    assert apply_mlif(ev, {}, voting)[0].cells[0, 0] == OCCUPIED
    ev.merge(window("a", free))  # pooled 3 free vs 2 occupied → free
    assert apply_mlif(ev, {}, voting)[0].cells[0, 0] == FREE


def test_smoothing_keeps_thin_walls_removes_specks_and_fills_gaps() -> None:
    rows = [
        "..............",
        "..............",
        "######.#######",  # a 1-cell wall with a 1-cell gap
        "..............",
        "..............",
        "..............",
        "..........#...",  # a speck (far enough from the wall that closing does not join them)
        "..............",
    ]
    ev = evidence_of(("a", grid_from(rows)))
    grid, ch = apply_mlif(ev, {}, LayerSettings(connectivity=False, path_clearing=False, voting=False))
    wall_row = 5
    assert (grid.cells[wall_row] == OCCUPIED).all()  # wall kept and its gap closed
    assert grid.cells[1, 10] == FREE  # the speck is gone (it was seen free around it)
    assert ch[0].cells_changed == 2
    assert int(np.count_nonzero(grid.cells == OCCUPIED)) == 14


def test_smoothing_fills_the_unseen_inside_of_an_obstacle_but_not_an_unexplored_room() -> None:
    table = [
        "...........",
        "..#######..",
        "..#     #..",
        "..#     #..",
        "..#     #..",
        "..#######..",
        "...........",
    ]
    ev = evidence_of(("a", grid_from(table)))
    grid, ch = apply_mlif(ev, {}, LayerSettings(connectivity=False, path_clearing=False, voting=False))
    assert (grid.cells[2:5, 3:8] == OCCUPIED).all() and ch[0].cells_changed == 15
    small = LayerSettings(
        connectivity=False, path_clearing=False, voting=False, smoothing_max_hole_m2=14 * RES * RES
    )
    grid2, ch2 = apply_mlif(ev, {}, small)  # the hole (15 cells) is larger than allowed: a room, kept unknown
    assert (grid2.cells[2:5, 3:8] == UNKNOWN).all() and ch2[0].cells_changed == 0
    # the same outline open towards free space: the unknown inside is a frontier, not a hole
    frontier = [*table[:2], "..#     ...", "..#     ...", "..#     ...", *table[5:]]
    grid3, _ = apply_mlif(
        evidence_of(("a", grid_from(frontier))), {}, replace(small, smoothing_max_hole_m2=1.0)
    )
    assert (grid3.cells[2:5, 3:8] == UNKNOWN).all()


def test_smoothing_does_not_close_a_gap_a_robot_drove_through() -> None:
    rows = ["............", "#####.######", "............"]
    ev = evidence_of(("a", grid_from(rows)))
    path = {"a": np.array([xy_of(5, 0), xy_of(5, 2)])}
    grid, _ = apply_mlif(ev, path, LayerSettings(connectivity=False, path_clearing=False, voting=False))
    assert grid.cells[1, 5] == FREE and grid.cells[1, 4] == OCCUPIED


# --- baselines ------------------------------------------------------------------------------------------
def test_kipm_is_cellwise_max_placed_in_metres_with_rotation() -> None:
    a = grid_from(["...", "..#"])
    b = grid_from(["  .", "#.."])
    frames = {
        "a": Frame((0.0, 0.0, 0.0), "known", 1.0),
        "b": Frame((0.0, 0.0, 0.0), "known", 1.0),
        "c": Frame((0.0, 0.0, 0.0), "unplaced", 0.0),
    }
    m = kipm({"a": a, "b": b, "c": grid_from(["###"])}, frames)
    assert np.array_equal(m.cells, np.maximum(a.cells, b.cells))
    # b turned by 90° about (1 m, 0): its cell at robot (0.025, 0.025) lands at world (0.975, 0.025)
    rot = {"a": Frame((0.0, 0.0, 0.0), "known", 1.0), "b": Frame((1.0, 0.0, math.pi / 2), "known", 1.0)}
    m2 = kipm({"a": a, "b": b}, rot)
    assert cell_value(m2, 0.975, 0.025) == OCCUPIED
    assert cell_value(m2, 0.125, 0.025) == OCCUPIED  # a's own occupied cell
    assert m2.resolution == RES and m2.origin[0] == pytest.approx(0.0)


def test_uipm_falls_back_to_the_first_map_and_reports_the_others_unplaced() -> None:
    plan = office_plan()
    a = robot_map(plan, (0.0, 0.0, 0.0), 0.4, 0.4, 6.0, 6.0)
    rng = np.random.default_rng(3)
    noise = Grid(rng.choice(np.array([FREE, OCCUPIED], np.int8), size=(40, 40), p=[0.9, 0.1]), RES)
    merged, frames = uipm({"a": a, "b": noise}, MergingSettings())
    assert frames["a"].source == "estimated" and frames["a"].pose == (0.0, 0.0, 0.0)
    assert frames["b"].source == "unplaced"
    assert np.array_equal(merged.cells, place_grid(a, (0.0, 0.0, 0.0)).cells)


# --- frames ---------------------------------------------------------------------------------------------
def test_known_frames_are_known_with_confidence_one() -> None:
    g = grid_from(["#."])
    fr = resolve_frames({"a": g, "b": g}, {"a": (1.0, 2.0, 0.5)}, MergingSettings(frames="known"))
    assert fr["a"] == Frame((1.0, 2.0, 0.5), "known", 1.0)
    assert fr["b"].source == "unplaced"


@pytest.mark.parametrize("yaw_deg", [90.0, 37.0])
def test_frame_estimation_recovers_rotation_and_translation(yaw_deg: float) -> None:
    plan = office_plan()
    truth = {"a": (1.0, 1.0, 0.0), "b": (8.5, 6.3, math.radians(yaw_deg))}
    grids = {
        "a": robot_map(plan, truth["a"], 0.4, 0.4, 9.5, 11.6),
        "b": robot_map(plan, truth["b"], 5.0, 4.0, 15.6, 11.6),
    }
    # anchor a's known pose ties the estimate to the world; b is estimated
    fr = resolve_frames(grids, {"a": truth["a"]}, MergingSettings(frames="auto"))
    assert fr["a"].source == "known" and fr["b"].source == "estimated"
    err_m, err_deg = frame_errors(fr, truth, "a")["b"]
    assert err_m < 0.1 and err_deg < 2.0
    assert fr["b"].confidence > 0.5  # the calibrated probability of lying within 0.1 m / 2°
    assert fr["b"].pose[:2] == pytest.approx(truth["b"][:2], abs=0.1)


def test_maps_beyond_the_correlation_budget_are_searched_on_coarser_cells_and_placed_as_finely(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # a real building's maps are thousands of cells across; here the budget shrinks to the office's size
    plan = office_plan()
    truth = {"a": (1.0, 1.0, 0.0), "b": (8.5, 6.3, math.radians(37.0))}
    grids = {
        "a": robot_map(plan, truth["a"], 0.4, 0.4, 9.5, 11.6),
        "b": robot_map(plan, truth["b"], 5.0, 4.0, 15.6, 11.6),
    }
    fine = resolve_frames(grids, {"a": truth["a"]}, MergingSettings(frames="auto"))
    yaw = truth["b"][2]
    spectra = frames_module.TargetSpectra(grids["a"], grids["b"])
    assert spectra.factor == 1
    on_cells = frames_module.Correlation(grids["b"], spectra, yaw).peaks(1)[0]
    monkeypatch.setattr(frames_module, "CORRELATION_CELLS", 150 * 150)
    spectra = frames_module.TargetSpectra(grids["a"], grids["b"])
    assert spectra.factor >= 3 and spectra.resolution == pytest.approx(spectra.factor * RES)
    # the coarse peak, moved within its coarse cell, is the peak of the correlation on the maps' cells
    peak = frames_module.Correlation(grids["b"], spectra, yaw).peaks(1)[0]
    assert peak[1] == pytest.approx(on_cells[1], abs=1e-9)
    assert peak[0] == pytest.approx(on_cells[0], rel=1e-4)
    coarse = resolve_frames(grids, {"a": truth["a"]}, MergingSettings(frames="auto"))
    assert coarse["b"].source == "estimated"
    err_m, err_deg = frame_errors(coarse, truth, "a")["b"]
    assert err_m < 0.05 and err_deg < 0.5  # refined on the maps' own cells, not the correlation's
    d = between(fine["b"].pose, coarse["b"].pose)
    assert math.hypot(d[0], d[1]) < 0.03, (fine["b"], coarse["b"])


def test_sift_looks_at_maps_beyond_the_budget_smaller_and_maps_its_guess_back_onto_their_cells(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rng = np.random.default_rng(3)
    cells = np.zeros((400, 400), np.int8)  # rubble: SIFT needs texture the hand-built offices lack
    for _ in range(60):
        i, j = rng.integers(10, 380, 2)
        h, w = rng.integers(3, 25, 2)
        cells[i : i + h, j : j + w] = OCCUPIED
    world = Grid(cells, RES, (0.0, 0.0, 0.0))
    truth = (3.1, -2.4, math.radians(23.0))
    source = place_grid(world, invert(truth), RES)
    monkeypatch.setattr(frames_module, "CORRELATION_CELLS", 150 * 150)  # 4 × smaller
    (guess,) = frames_module.feature_candidates(source, world)
    d = between(truth, guess)
    assert math.hypot(d[0], d[1]) < 0.1 and abs(math.degrees(d[2])) < 0.5, d


def test_the_hill_climbs_shared_resampling_verifies_as_resampling_each_pose_does() -> None:
    plan = office_plan()
    a = robot_map(plan, (1.0, 1.0, 0.0), 0.4, 0.4, 9.5, 11.6)
    b = robot_map(plan, (8.5, 6.3, math.radians(37.0)), 5.0, 4.0, 15.6, 11.6)
    rng = np.random.default_rng(0)
    for k in range(12):
        x, y = (round(v / RES) * RES for v in rng.uniform(-3.0, 9.0, 2))  # on the lattice, and off it
        centre = (x, y, 0.0) if k < 3 else (x + 0.013 * k, y - 0.007 * k, float(rng.uniform(-3.1, 3.1)))
        shared = frames_module._ShiftedSource(b, centre, RES)
        for dx in (-RES, 0.0, RES):
            for dy in (-RES, 0.0, RES):
                pose = (centre[0] + dx, centre[1] + dy, centre[2])
                assert verify(b, a, pose, shared) == verify(b, a, pose), (k, pose)
                assert shared.cells_at(pose, box_of(b, pose, RES)) is not None  # sliced, not resampled


def walls_one_cell_off(g: Grid, seed: int) -> Grid:
    """``g`` with every wall cell moved one cell in a random direction (a map drawn with 0.05 m noise)."""
    rng = np.random.default_rng(seed)
    cells = g.cells.copy()
    ii, jj = np.nonzero(cells == OCCUPIED)
    cells[ii, jj] = FREE
    ii = np.clip(ii + rng.integers(-1, 2, len(ii)), 0, cells.shape[0] - 1)
    jj = np.clip(jj + rng.integers(-1, 2, len(jj)), 0, cells.shape[1] - 1)
    cells[ii, jj] = OCCUPIED
    return Grid(cells, g.resolution, g.origin)


def test_frame_estimation_prefers_a_passing_overlap_to_a_sliver_that_scores_higher() -> None:
    # walls one cell beside the other map's cost the true overlap (13 680 cells) about what they earn,
    # and a sliver at the maps' edges (635 cells, ω 0.61) outscored it: ranked by score alone, only the
    # sliver was refined and the robot was refused, 13 m off
    plan = office_plan()
    truth = {"a": (0.0, 0.0, 0.0), "b": (8.5, 6.3, math.radians(90.0))}
    a = robot_map(plan, truth["a"], 0.4, 0.4, 9.5, 11.6)
    b = walls_one_cell_off(robot_map(plan, truth["b"], 5.0, 4.0, 15.6, 11.6), seed=0)
    fr = resolve_frames({"a": a, "b": b}, {}, MergingSettings())
    assert fr["b"].source == "estimated", fr["b"].reason
    err_m, err_deg = frame_errors(fr, truth, "a")["b"]
    assert err_m < 0.1 and err_deg < 2.0


def test_estimated_frames_anchor_the_largest_map_among_the_known_poses() -> None:
    # which robot fixes the world must not depend on its name: the largest map, as without known poses
    plan = office_plan()
    truth = {"a": (8.5, 6.3, math.radians(90.0)), "b": (1.0, 1.0, 0.0)}
    grids = {
        "a": robot_map(plan, truth["a"], 5.0, 4.0, 15.6, 11.6),
        "b": robot_map(plan, truth["b"], 0.4, 0.4, 12.0, 11.6),
    }
    assert grids["b"].known_cells > grids["a"].known_cells
    fr = resolve_frames(grids, truth, MergingSettings(frames="estimated"))
    assert fr["b"] == Frame(truth["b"], "known", 1.0)
    assert fr["a"].source == "estimated"
    err_m, err_deg = frame_errors(fr, truth, "b")["a"]
    assert err_m < 0.1 and err_deg < 2.0


def test_estimated_frames_do_not_depend_on_where_the_known_anchor_puts_the_world() -> None:
    # placed against the anchor's map at the identity, then moved onto its known pose: the same
    # placement as with no pose known (msotool run on a session with initial_poses.yaml and the bench)
    plan = office_plan()
    truth = {"a": (8.5, 6.3, math.radians(90.0)), "b": (1.0, 1.0, 0.0)}
    grids = {
        "a": robot_map(plan, truth["a"], 5.0, 4.0, 15.6, 11.6),
        "b": robot_map(plan, truth["b"], 0.4, 0.4, 12.0, 11.6),
    }
    world = (3.0, -2.0, 2.9)
    est = MergingSettings(frames="estimated")
    unknown = resolve_frames(grids, {}, est)
    known = resolve_frames(grids, {"b": world}, est)
    assert unknown["b"].pose == (0.0, 0.0, 0.0) and known["b"] == Frame(world, "known", 1.0)
    assert known["a"].pose == pytest.approx(compose(world, unknown["a"].pose), abs=1e-9)
    assert known["a"].confidence == unknown["a"].confidence


def test_frame_estimation_reports_a_robot_it_cannot_place() -> None:
    plan = office_plan()
    a = robot_map(plan, (0.0, 0.0, 0.0), 0.4, 0.4, 7.0, 11.6)
    rng = np.random.default_rng(1)
    cells = np.full((120, 120), FREE, np.int8)
    cells[rng.random((120, 120)) < 0.05] = OCCUPIED  # no structure: nothing to align
    fr = resolve_frames({"a": a, "z": Grid(cells, RES)}, {}, MergingSettings())
    assert fr["z"].source == "unplaced" and fr["z"].confidence < 1.0
    assert fr["a"].source == "estimated" and fr["a"].pose == (0.0, 0.0, 0.0)


def test_frame_estimation_refuses_an_ambiguous_placement_among_identical_rooms() -> None:
    plan = identical_rooms(4)
    a = robot_map(plan, (0.0, 0.0, 0.0), 0.3, 0.3, 12.8, 6.2)  # the whole row
    b = robot_map(plan, (4.5, 1.5, 0.4), 3.4, 2.6, 6.6, 6.2)  # one room, identical to the others
    fr = resolve_frames({"a": a, "b": b}, {}, MergingSettings())
    assert fr["b"].source == "unplaced"
    assert "ambiguous" in fr["b"].reason
    loose = resolve_frames({"a": a, "b": b}, {}, MergingSettings(max_ambiguity=1.0))
    assert loose["b"].source == "estimated"  # without the check it would have placed it somewhere


def _layout_fit(source: Grid, target: Grid, pose: tuple[float, float, float]):
    yaws = rotation_candidates(occupied_points(source), occupied_points(target), RES)
    return coarse_fits(source, target, yaws, [pose])[0]


def test_the_layout_fit_forgives_a_maps_drift_but_finds_a_look_alike_room_as_good() -> None:
    """At 0.2 m cells a map bent by 0.2 m (half of it shifted by its drift) still fits where it belongs
    nearly as well as unbent, where the 0.05 m score loses two thirds; and one of a row of identical
    rooms fits the room next door as well as its own, at that scale too."""
    plan = office_plan()
    world = robot_map(plan, (0.0, 0.0, 0.0), 0.4, 0.4, 15.6, 11.6)
    truth = (8.5, 6.3, math.radians(90))
    straight = robot_map(plan, truth, 5.0, 4.0, 15.6, 11.6)
    cells = straight.cells.copy()
    half = cells.shape[1] // 2
    cells[:, half:] = np.roll(cells[:, half:], 4, axis=0)  # 4 cells, 0.2 m
    bent = Grid(cells, straight.resolution, straight.origin)
    fit, bent_fit = _layout_fit(straight, world, truth), _layout_fit(bent, world, truth)
    assert bent_fit.at >= 0.9 * fit.at, (bent_fit.at, fit.at)
    assert verify(bent, world, truth).score <= 0.5 * verify(straight, world, truth).score
    assert not apart(bent_fit.best, truth, 0.3, 3.0), bent_fit.best  # a step or two of the coarse search
    rooms = identical_rooms(4)
    pose = (4.5, 1.5, 0.4)
    one_room = robot_map(rooms, pose, 3.4, 2.6, 6.6, 6.2)
    look_alike = _layout_fit(one_room, robot_map(rooms, (0.0, 0.0, 0.0), 0.3, 0.3, 12.8, 6.2), pose)
    assert not look_alike.unique and look_alike.ambiguity >= 0.9, look_alike


def test_box_of_covers_the_rotated_grid() -> None:
    g = Grid(np.zeros((10, 20), np.int8), RES)
    b = box_of(g, (0.0, 0.0, math.radians(30)), RES)
    diag = math.hypot(1.0, 0.5)
    assert b.width * RES <= diag + 2 * RES and b.height * RES <= diag + 2 * RES
    assert b.width * RES >= math.cos(math.radians(30)) * 1.0


def test_refine_known_nudges_an_offset_known_frame_back_onto_the_maps() -> None:
    plan = office_plan()
    truth = {"a": (1.0, 1.0, 0.0), "b": (8.5, 6.3, math.radians(30))}
    grids = {
        "a": robot_map(plan, truth["a"], 0.4, 0.4, 9.5, 11.6),
        "b": robot_map(plan, truth["b"], 5.0, 4.0, 15.6, 11.6),
    }
    off = {"a": truth["a"], "b": (8.62, 6.22, math.radians(31.0))}  # a mis-measured start: 0.14 m, 1°
    plain = resolve_frames(grids, off, MergingSettings())
    assert plain["b"] == Frame(off["b"], "known", 1.0)  # off by default: known poses are taken as given
    fr = resolve_frames(grids, off, MergingSettings(refine_known=True))
    assert fr["a"].source == "known" and fr["b"].source == "refined"
    err_m, err_deg = frame_errors(fr, truth, "a")["b"]
    assert err_m < 0.05 and err_deg < 0.5


def test_uipm_can_be_tied_to_the_world_by_the_reference_robots_known_pose() -> None:
    plan = office_plan()
    a = robot_map(plan, (2.0, 3.0, 0.5), 0.4, 0.4, 9.5, 11.6)
    merged, frames = uipm({"a": a}, MergingSettings(), known={"a": (2.0, 3.0, 0.5)})
    assert frames["a"].pose == pytest.approx((2.0, 3.0, 0.5))
    placed = place_grid(a, (2.0, 3.0, 0.5))
    assert merged.origin == pytest.approx(placed.origin) and np.array_equal(merged.cells, placed.cells)


def test_frames_of_the_office3_sample_from_its_recorded_maps() -> None:
    from pathlib import Path

    from msotool.io.recordings import open_session

    session_dir = Path(__file__).resolve().parents[1] / "sample_logs" / "office3"
    if not (session_dir / "initial_poses.yaml").exists():
        pytest.skip(f"{session_dir} is absent (made by `msotool simulate office3`)")
    s = open_session([str(session_dir)])
    assert s.initial_poses is not None
    grids = {r: log.maps[-1].grid for r, log in s.robots.items() if log.maps}
    assert len(grids) == 3
    fr = resolve_frames(grids, {}, MergingSettings(frames="estimated"))
    anchor = max(grids, key=lambda r: grids[r].known_cells)
    assert fr[anchor].pose == (0.0, 0.0, 0.0)
    errors = frame_errors(fr, s.initial_poses, anchor)
    assert set(errors) == set(grids)  # every robot placed
    for err_m, err_deg in errors.values():
        assert err_m < 0.1 and err_deg < 2.0


def _bent_and_noisy(g: Grid, bend_cells: float, seed: int) -> Grid:
    """A robot map as odometry drift and a noisy lidar leave it: bent (up to ``bend_cells`` at the far
    corner, growing quadratically), 10% of its wall cells missed, 0.5% of its free cells speckled."""
    import cv2

    h, w = g.cells.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    mx = xx + bend_cells * (yy / (h - 1)) ** 2
    my = yy + bend_cells * (xx / (w - 1)) ** 2
    src = (g.cells.astype(np.int16) + 1).astype(np.uint8)
    out = cv2.remap(src, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    cells = (out.astype(np.int16) - 1).astype(np.int8)
    rng = np.random.default_rng(seed)
    occ, free = cells == OCCUPIED, cells == FREE
    cells[occ & (rng.random(cells.shape) < 0.1)] = UNKNOWN
    cells[free & (rng.random(cells.shape) < 0.005)] = OCCUPIED
    return Grid(cells, g.resolution, g.origin)


@pytest.mark.parametrize(("yaw_deg", "bend_cells", "seed"), [(37.3, 1.0, 0), (-121.0, 1.5, 1)])
def test_frame_estimation_is_sub_cell_accurate_on_bent_noisy_overlapping_maps(
    yaw_deg: float, bend_cells: float, seed: int
) -> None:
    plan = office_plan()
    # b's frame off the cell lattice and at an odd heading: the hypotheses' whole cells are not enough
    truth = {"a": (1.0, 1.0, 0.0), "b": (8.53, 6.27, math.radians(yaw_deg))}
    a = robot_map(plan, truth["a"], 0.4, 0.4, 9.5, 11.6)
    b = _bent_and_noisy(robot_map(plan, truth["b"], 5.0, 4.0, 15.6, 11.6), bend_cells, seed)
    fr = resolve_frames({"a": a, "b": b}, {"a": truth["a"]}, MergingSettings(frames="auto"))
    assert fr["b"].source == "estimated"
    err_m, err_deg = frame_errors(fr, truth, "a")["b"]
    assert err_m <= 0.05 and err_deg <= 1.0


def test_frame_estimation_leaves_unplaced_a_map_whose_true_place_is_unmapped_in_a_repetitive_building() -> (
    None
):
    # a maps rooms 0-2 of six identical ones, b only rooms 4-5: b fits over a's rooms perfectly, but its
    # true place is nowhere in a's map, so any placement would be wrong (building7's failure)
    plan = identical_rooms(6)
    a = robot_map(plan, (0.0, 0.0, 0.0), 0.3, 0.3, 9.6, 6.2)
    b = robot_map(plan, (15.0, 4.0, 2.0), 12.4, 0.3, 18.7, 6.2)
    fr = resolve_frames({"a": a, "b": b}, {}, MergingSettings())
    assert fr["a"].pose == (0.0, 0.0, 0.0)
    assert fr["b"].source == "unplaced"
    assert "ambiguous" in fr["b"].reason
