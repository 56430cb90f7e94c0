"""Map metrics (DESIGN.md §5): StS (paper eq. 11), FPR (eq. 12), SSIM, coverage, occupied precision/recall.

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


def occupied_precision_recall(
    built: Grid, reference: Grid, tolerance_cells: int = 1
) -> tuple[float | None, float | None]:
    """Occupied cells of the built map against the reference's, within ``tolerance_cells`` (Chebyshev).

    precision: built occupied cells within the tolerance of a reference occupied cell, over built occupied
    cells; recall: reference occupied cells within the tolerance of a built occupied cell, over reference
    occupied cells. Both on the reference's grid (built cells outside it are not counted). ``None`` where the
    denominator is 0.
    """
    b = occupied_mask(resample(built, reference))
    a = occupied_mask(reference.cells)

    def grow(m: np.ndarray) -> np.ndarray:
        if tolerance_cells <= 0 or not m.any():
            return m
        return ndimage.binary_dilation(m, structure=np.ones((3, 3), bool), iterations=tolerance_cells)

    nb, na = int(b.sum()), int(a.sum())
    precision = float(np.count_nonzero(b & grow(a))) / nb if nb else None
    recall = float(np.count_nonzero(a & grow(b))) / na if na else None
    return precision, recall


def cell_counts(grid: Grid) -> dict[str, int]:
    """free / occupied / unknown cell counts (unknown includes the undecided 26..64 % band)."""
    free = int(free_mask(grid.cells).sum())
    occ = int(occupied_mask(grid.cells).sum())
    return {"free_cells": free, "occupied_cells": occ, "unknown_cells": int(grid.cells.size) - free - occ}
