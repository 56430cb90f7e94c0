"""Map metrics (docs/outputs.md): StS (paper eq. 11), FPR (eq. 12), SSIM, coverage, occupied precision/recall.

Cells are classified once, as nav2's trinary save does (:data:`msotool.model.FREE_MAX_PCT`,
:data:`msotool.model.OCCUPIED_MIN_PCT`): unknown (-1) and the undecided band 26..64 % count as unknown.
For StS and SSIM the classes are encoded as numbers: **free 0, unknown 0.5, occupied 1**, so that an
unknown cell sits half way between the two decided states.

Comparisons with a reference happen on the reference's grid: the built map is resampled onto it (nearest
cell centre, by both grids' origins and resolutions; the built map may have another resolution, origin or
origin yaw), and cells the built map does not cover are unknown. Every function returns ``None`` where the
metric cannot be computed (e.g. a constant map has no correlation), never a made-up 0.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from ..model import FREE_MAX_PCT, OCCUPIED_MIN_PCT, UNKNOWN, Grid

ENCODE_FREE = 0.0
ENCODE_UNKNOWN = 0.5
ENCODE_OCCUPIED = 1.0

# 4-connected free space: a diagonal line of occupied cells (8-connected wall) separates two regions.
_FREE_CONNECTIVITY = ndimage.generate_binary_structure(2, 1)


def free_mask(cells: np.ndarray) -> np.ndarray:
    """Cells that are free (0 ≤ occupancy ≤ 25 %)."""
    return (cells >= 0) & (cells <= FREE_MAX_PCT)


def occupied_mask(cells: np.ndarray) -> np.ndarray:
    """Cells that are occupied (occupancy ≥ 65 %)."""
    return cells >= OCCUPIED_MIN_PCT


def known_mask(cells: np.ndarray) -> np.ndarray:
    """Cells that are known (not -1)."""
    return cells >= 0


def encode(cells: np.ndarray) -> np.ndarray:
    """float64 encoding used by StS and SSIM: free 0, unknown (and undecided 26..64 %) 0.5, occupied 1."""
    out = np.full(cells.shape, ENCODE_UNKNOWN, dtype=np.float64)
    out[free_mask(cells)] = ENCODE_FREE
    out[occupied_mask(cells)] = ENCODE_OCCUPIED
    return out


def cell_centres(grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """World (x, y) of every cell centre of ``grid``, each [height, width]."""
    ox, oy, oyaw = grid.origin
    cols = (np.arange(grid.width) + 0.5) * grid.resolution
    rows = (np.arange(grid.height) + 0.5) * grid.resolution
    lx, ly = np.meshgrid(cols, rows)
    c, s = np.cos(oyaw), np.sin(oyaw)
    return ox + c * lx - s * ly, oy + s * lx + c * ly


def resample(built: Grid, reference: Grid) -> np.ndarray:
    """``built``'s cells on ``reference``'s grid (nearest: the built cell holding each reference centre).

    Reference cells outside the built map are unknown (-1). Returns int8 [ref.height, ref.width].
    """
    x, y = cell_centres(reference)
    r, c = built.world_to_cell(x, y)
    inside = (r >= 0) & (r < built.height) & (c >= 0) & (c < built.width)
    out = np.full(reference.cells.shape, UNKNOWN, dtype=np.int8)
    out[inside] = built.cells[r[inside], c[inside]]
    return out


def sts(built: Grid, reference: Grid) -> float | None:
    """Structural similarity StS (paper eq. 11): Pearson correlation of the two encoded maps.

    StS = Σ(A-Ā)(B-B̄) / sqrt(Σ(A-Ā)² Σ(B-B̄)²) over the reference's bounding box, A the reference and B the
    built map resampled onto the reference's grid, both encoded free 0, unknown 0.5, occupied 1.
    ``None`` if either map is constant there (the correlation is undefined). Range [-1, 1]; 1 is best.
    """
    a = encode(reference.cells).ravel()
    b = encode(resample(built, reference)).ravel()
    da, db = a - a.mean(), b - b.mean()
    den = float(np.sqrt(np.dot(da, da) * np.dot(db, db)))
    if a.size == 0 or den <= 0.0:
        return None
    return float(np.clip(np.dot(da, db) / den, -1.0, 1.0))


def fpr_regions(grid: Grid, seeds_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F_S, F_N) masks of eq. 12: free cells 4-connected to a seed's free cell, and the other free cells."""
    free = free_mask(grid.cells)
    labels, _ = ndimage.label(free, structure=_FREE_CONNECTIVITY)
    seeds = np.asarray(seeds_xy, dtype=np.float64).reshape(-1, 2)
    r, c = grid.world_to_cell(seeds[:, 0], seeds[:, 1])
    inside = (r >= 0) & (r < grid.height) & (c >= 0) & (c < grid.width)
    seed_labels = np.unique(labels[r[inside], c[inside]])
    seed_labels = seed_labels[seed_labels > 0]
    reached = np.isin(labels, seed_labels) & free
    return reached, free & ~reached


def fpr(grid: Grid, seeds_xy: np.ndarray) -> float | None:
    """False positive rate of the free area FPR (paper eq. 12): num_FN / (num_FS + num_FN).

    F_S: free cells in the connected free region (4-connectivity) reached from the robots' trajectories
    (``seeds_xy`` [N, 2], world x y in m; a seed on a non-free cell reaches nothing); F_N: all other free
    cells. ``None`` if the map has no free cell or no seed is given. Range [0, 1]; 0 is best.
    """
    seeds = np.asarray(seeds_xy, dtype=np.float64).reshape(-1, 2)
    if seeds.shape[0] == 0:
        return None
    reached, stray = fpr_regions(grid, seeds)
    total = int(reached.sum() + stray.sum())
    if total == 0:
        return None
    return float(stray.sum()) / total


def ssim(built: Grid, reference: Grid) -> float | None:
    """Structural similarity index (Wang et al. 2004; skimage, 7×7 window, data_range 1) of the encoded maps.

    Same grid and encoding as :func:`sts`. ``None`` if the reference is smaller than the 7×7 window.
    """
    from skimage.metrics import structural_similarity

    if min(reference.cells.shape) < 7:
        return None
    a = encode(reference.cells)
    b = encode(resample(built, reference))
    return float(structural_similarity(a, b, data_range=1.0))


def coverage(built: Grid, reference: Grid) -> float | None:
    """Fraction of the reference's free cells that the built map knows (free or occupied), in [0, 1].

    ``None`` if the reference has no free cell.
    """
    ref_free = free_mask(reference.cells)
    n = int(ref_free.sum())
    if n == 0:
        return None
    known = known_mask(resample(built, reference))
    return float(np.count_nonzero(known & ref_free)) / n


def observable_walls(reference: Grid) -> np.ndarray:
    """Occupied cells of ``reference`` that touch a free cell (8-neighbourhood): what a lidar can see.

    The inside of a solid obstacle in a floor plan is occupied but never observable; recall counts only
    the walls' surfaces.
    """
    occ = occupied_mask(reference.cells)
    free = free_mask(reference.cells)
    if not free.any():
        return occ
    return occ & ndimage.binary_dilation(free, structure=np.ones((3, 3), bool))


def occupied_precision_recall(
    built: Grid, reference: Grid, tolerance_cells: int = 1
) -> tuple[float | None, float | None]:
    """Occupied cells of the built map against the reference's, within ``tolerance_cells`` (Chebyshev).

    precision: built occupied cells within the tolerance of a reference occupied cell, over built occupied
    cells; recall: the reference's observable walls (:func:`observable_walls`) within the tolerance of a
    built occupied cell, over the reference's observable walls. Both on the reference's grid (built cells
    outside it are not counted). ``None`` where the denominator is 0.
    """
    b = occupied_mask(resample(built, reference))
    a = occupied_mask(reference.cells)
    seen = observable_walls(reference)
    nb, na = int(b.sum()), int(seen.sum())
    precision = float(np.count_nonzero(b & grow_cells(a, tolerance_cells))) / nb if nb else None
    recall = float(np.count_nonzero(seen & grow_cells(b, tolerance_cells))) / na if na else None
    return precision, recall


def occupied_off_reference(built: Grid, reference: Grid, tolerance_cells: int = 2) -> int:
    """Occupied cells of the built map farther than ``tolerance_cells`` (Chebyshev) from any reference wall.

    A floor plan holds no people, so what is counted here is the traces of dynamic obstacles (and noise)
    that a merge let through: the quantity MLIF's path-clearing and voting layers exist to remove.
    Counted on the reference's grid.
    """
    b = occupied_mask(resample(built, reference))
    return int(np.count_nonzero(b & ~grow_cells(occupied_mask(reference.cells), tolerance_cells)))


def grow_cells(mask: np.ndarray, cells: int) -> np.ndarray:
    """``mask`` dilated by ``cells`` in the Chebyshev metric (a (2 cells + 1)² square)."""
    if cells <= 0 or not mask.any():
        return mask
    return ndimage.binary_dilation(mask, structure=np.ones((3, 3), bool), iterations=cells)


def cell_counts(grid: Grid) -> dict[str, int]:
    """free / occupied / unknown cell counts (unknown includes the undecided 26..64 % band)."""
    free = int(free_mask(grid.cells).sum())
    occ = int(occupied_mask(grid.cells).sum())
    return {"free_cells": free, "occupied_cells": occ, "unknown_cells": int(grid.cells.size) - free - occ}


def _rotated(img: np.ndarray, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``img`` turned by ``yaw`` about its centre onto a larger canvas: (canvas, centre_src, centre_dst).

    Coordinates are (x = column, y = row); rows grow with world y, so ``yaw`` is the world rotation.
    """
    h, w = img.shape
    # the same margin on every side keeps the centres an integer apart: at yaw 0 the copy is exact
    m = int(np.ceil((np.hypot(h, w) - min(h, w)) / 2.0)) + 1
    c_src = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    c_dst = c_src + m
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    mat = np.hstack([rot, (c_dst - rot @ c_src)[:, None]])
    out = cv2.warpAffine(img.astype(np.float32), mat, (w + 2 * m, h + 2 * m), flags=cv2.INTER_LINEAR)
    return out, c_src, c_dst


def _best_shift(target: np.ndarray, template: np.ndarray) -> tuple[float, tuple[int, int]]:
    """Max of the cross-correlation of ``template`` over ``target`` (zero-padded): (score, (x, y) offset)."""
    pad = max(template.shape)
    canvas = cv2.copyMakeBorder(target.astype(np.float32), pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0.0)
    res = cv2.matchTemplate(canvas, template, cv2.TM_CCORR)
    _, score, _, loc = cv2.minMaxLoc(res)
    return float(score), (int(loc[0]) - pad, int(loc[1]) - pad)


def _scaled(built: Grid, resolution_m: float) -> np.ndarray:
    """``built``'s cells resampled (nearest) to ``resolution_m``."""
    if abs(built.resolution - resolution_m) < 1e-12:
        return built.cells
    f = built.resolution / resolution_m
    size = (max(1, round(built.width * f)), max(1, round(built.height * f)))
    return cv2.resize(built.cells, size, interpolation=cv2.INTER_NEAREST)


def align_to_reference(built: Grid, reference: Grid, step_deg: float = 2.0) -> tuple[Grid, float | None]:
    """The built map moved (rotation + translation) to where it best fits the reference, and its StS.

    Walls-on-walls search: for headings every ``step_deg`` (on maps shrunk to ≤ 160 cells), the translation
    maximising the correlation of the built map's walls with the reference's observable walls minus its
    free cells; the best headings are refined at full resolution (±step in quarter steps) and the
    candidate (including the map as placed by its origin) with the highest StS wins. Deterministic.
    """
    res = reference.resolution
    cells = _scaled(built, res)
    b_occ = occupied_mask(cells).astype(np.float32)
    walls = cv2.GaussianBlur(observable_walls(reference).astype(np.float32), (0, 0), 1.0)
    target = (walls - 0.3 * free_mask(reference.cells)).astype(np.float32)
    b_img = cv2.GaussianBlur(b_occ, (0, 0), 1.0)

    def place(yaw: float, shift: tuple[int, int], k: float, c_src: np.ndarray, c_dst: np.ndarray) -> Grid:
        # template pixel q = R (p - c_src) + c_dst; reference pixel = q + shift (both at scale k)
        rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        t_px = rot @ (np.array([-0.5, -0.5]) / k - c_src) + c_dst + np.array(shift, float) + 0.5
        t = t_px * res * k
        ox, oy, oyaw = reference.origin
        co, so = np.cos(oyaw), np.sin(oyaw)
        origin = (ox + co * t[0] - so * t[1], oy + so * t[0] + co * t[1], float(yaw + oyaw))
        return Grid(cells, res, origin)

    # coarse: both maps shrunk by the same factor
    k = min(1.0, 160.0 / max(*cells.shape, *reference.cells.shape))
    small_t = cv2.resize(target, None, fx=k, fy=k, interpolation=cv2.INTER_AREA) if k < 1 else target
    small_b = cv2.resize(b_img, None, fx=k, fy=k, interpolation=cv2.INTER_AREA) if k < 1 else b_img
    coarse = []
    for yaw in np.deg2rad(np.arange(0.0, 360.0, step_deg)):
        tmpl, _, _ = _rotated(small_b, float(yaw))
        coarse.append((_best_shift(small_t, tmpl)[0], float(yaw)))
    coarse.sort(key=lambda v: -v[0])
    candidates: list[Grid] = [Grid(cells, res, built.origin)] if cells is built.cells else []
    for _, yaw0 in coarse[:3]:
        best: tuple[float, Grid] | None = None
        for dyaw in np.deg2rad(np.arange(-step_deg, step_deg + 1e-9, step_deg / 4)):
            tmpl, c_src, c_dst = _rotated(b_img, yaw0 + float(dyaw))
            score, shift = _best_shift(target, tmpl)
            if best is None or score > best[0]:
                best = (score, place(yaw0 + float(dyaw), shift, 1.0, c_src, c_dst))
        if best is not None:
            candidates.append(best[1])
    scored = [(v, g) for g in candidates if (v := sts(g, reference)) is not None]
    if not scored:
        return built, None
    s_best, g_best = max(scored, key=lambda v: v[0])
    return g_best, s_best


# a placement verifies when most of the placed map lies on what the reference knows and its walls meet the
# reference's: StS alone cannot tell, being near 0 for a small map in a large reference however it is placed
MIN_FOOTPRINT = 0.5
MIN_WALL_FIT = 0.5


def placement_fit(placed: Grid, reference: Grid, tolerance_cells: int = 1) -> tuple[float, float]:
    """(footprint, wall fit) of a placed map, on its own cells (not the reference's box, unlike StS).

    footprint: the share of its known cells whose centres fall on a known reference cell; wall fit: the share
    of its occupied cells within ``tolerance_cells`` of a reference wall, those off the reference counting
    as misses. Both 0 for a map without known (or occupied) cells.
    """
    known = known_mask(placed.cells)
    x, y = cell_centres(placed)
    r, c = reference.world_to_cell(x[known], y[known])
    inside = (r >= 0) & (r < reference.height) & (c >= 0) & (c < reference.width)
    on_known = np.zeros(inside.shape, bool)
    on_known[inside] = known_mask(reference.cells)[r[inside], c[inside]]
    on_wall = np.zeros(inside.shape, bool)
    on_wall[inside] = grow_cells(occupied_mask(reference.cells), tolerance_cells)[r[inside], c[inside]]
    walls = occupied_mask(placed.cells)[known]
    footprint = float(on_known.mean()) if on_known.size else 0.0
    wall_fit = float(np.count_nonzero(on_wall & walls)) / int(walls.sum()) if walls.any() else 0.0
    return footprint, wall_fit


def placement_shortfall(footprint: float, wall_fit: float) -> str | None:
    """Why a placement does not verify (:data:`MIN_FOOTPRINT`, :data:`MIN_WALL_FIT`), or None if it does."""
    why = []
    if footprint < MIN_FOOTPRINT:
        why.append(
            f"{footprint:.0%} of the placed map's known cells fall on the reference's known cells "
            f"(at least {MIN_FOOTPRINT:.0%} needed)"
        )
    if wall_fit < MIN_WALL_FIT:
        why.append(
            f"{wall_fit:.0%} of its walls lie within a cell of a reference wall "
            f"(at least {MIN_WALL_FIT:.0%} needed)"
        )
    return "; ".join(why) or None
