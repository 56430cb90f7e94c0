"""MLIF: the multi-layer integration filter of the paper's §3.4 (rules 1-4, eqs. 8-10).

The layers run in the paper's order on the plain merged map (occupied wins, see
:meth:`EvidenceMap.to_grid`), each switchable by ``merging.layers.<name>`` and each reporting the cells
it changed:

1. ``connectivity`` (rule 1, eq. 8): free cells outside the free region connected to the robots become
   unknown (rays that leaked through walls). The region is 4-connected: an obstacle line drawn as an
   8-connected (Bresenham) wall has diagonal steps, and 8-connected free cells would leak through them;
   4-connected free regions are sealed by any 8-connected wall (digital-topology duality).
2. ``path_clearing`` (rule 2, eq. 9): occupied cells within ``path_clearing_radius_m`` of any robot's
   path become free: a robot drove there, so what was seen there was a person or another robot.
3. ``voting`` (rule 3, eq. 10): among the cells still known and not decided by layers 1-2, each cell
   takes the majority of the robots' judgments (each robot's judgment is the majority of its own counts,
   i.e. eq. 10 over its updates; a robot whose counts tie abstains). A tie between robots falls back to
   eq. 10 over *all* updates pooled; only if that ties too does occupied win, because a navigation map
   that calls an obstacle free is the worse error.
4. ``smoothing`` (rule 4): morphological closing of the obstacles (fills gaps and notches narrower than
   the kernel, but never on a robot's path; and, as the closing's large-kernel limit, unknown holes of at
   most ``smoothing_max_hole_m2`` enclosed by obstacles alone: the unseen inside of a table or pillar),
   then an erosion that only removes specks: obstacle components (8-connected) that fit inside the
   kernel. A plain erosion would thin 1-cell walls away;
   here a wall survives because it is longer than the kernel, while an isolated speck does not.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

from ..config import LayerSettings
from ..model import FREE, OCCUPIED, UNKNOWN, Grid, LayerChange
from .evidence import EvidenceMap, plain_cells
from .geometry import WorldBox, world_points_to_cells

_MAX_STEP_M = 0.5  # path gaps longer than this are not joined (a jump, not a drive: don't draw through walls)


def apply_mlif(
    evidence: EvidenceMap, paths_world: Mapping[str, np.ndarray], settings: LayerSettings
) -> tuple[Grid, tuple[LayerChange, ...]]:
    """The filtered global map and what each enabled layer changed (paths: [N, 2] world xy per robot)."""
    box, counts = evidence.counts()
    cells = plain_cells(counts)
    path = rasterize_paths(paths_world.values(), box)
    decided = np.zeros(cells.shape, dtype=bool)  # cells set by layers 1-2: voting must not undo them
    changes: list[LayerChange] = []

    def record(name: str, new: np.ndarray) -> np.ndarray:
        """Take a layer's cells; what it changed is recorded and returned."""
        nonlocal cells
        changed = new != cells
        changes.append(LayerChange(name, int(np.count_nonzero(changed)), changed))
        cells = new
        return changed

    if settings.connectivity:
        decided |= record("connectivity", connectivity_layer(cells, path))
    if settings.path_clearing:
        radius = settings.path_clearing_radius_m / box.resolution
        decided |= record("path_clearing", path_clearing_layer(cells, path, radius))
    if settings.voting:
        record("voting", voting_layer(cells, counts, decided))
    if settings.smoothing:
        has_free = np.asarray((counts[:, 0] > 0).any(axis=0))
        holes = int(settings.smoothing_max_hole_m2 / box.resolution**2)
        record("smoothing", smoothing_layer(cells, settings.smoothing_kernel_cells, path, has_free, holes))
    return Grid(cells, box.resolution, box.origin), tuple(changes)


def rasterize_paths(paths: object, box: WorldBox) -> np.ndarray:
    """Bool mask over ``box`` of the cells the robots' paths pass through (gaps ≤ 0.5 m joined)."""
    mask = np.zeros((box.height, box.width), dtype=bool)
    step = 0.5 * box.resolution
    for p in paths:  # type: ignore[attr-defined]
        xy = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        xy = xy[np.isfinite(xy).all(axis=1)]
        if len(xy) == 0:
            continue
        pts = [xy]
        if len(xy) > 1:
            d = np.hypot(*np.diff(xy, axis=0).T)
            for i in np.flatnonzero((d > step) & (d <= _MAX_STEP_M)):
                n = int(np.ceil(d[i] / step))
                t = np.linspace(0.0, 1.0, n + 1)[1:-1, None]
                pts.append(xy[i] + t * (xy[i + 1] - xy[i]))
        rows, cols = world_points_to_cells(np.concatenate(pts), box)
        ok = (rows >= 0) & (rows < box.height) & (cols >= 0) & (cols < box.width)
        mask[rows[ok], cols[ok]] = True
    return mask


def connectivity_layer(cells: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Rule 1: free cells not 4-connected to a robot's path become unknown.

    Unknown pinholes among free cells (sparse far rays) are bridged, so that a room seen through a sparse
    fan of rays is not cut into pieces; obstacles, the gaps in their lines (unknown cells beside an
    obstacle) and frontiers (unknown cells mostly next to unknown) are never bridged.
    If no path cell touches the passable region, the layer cannot judge and changes nothing.
    """
    free = cells == FREE
    kernel = np.ones((3, 3), np.uint8)
    # an unknown cell with at least 5 free neighbours (of 8) is a pinhole, not a frontier
    free_nb = cv2.filter2D(free.astype(np.uint8), -1, kernel, borderType=cv2.BORDER_CONSTANT) - free
    # ... and not beside an obstacle: there it is a gap in a wall's line, and bridged, the free space on
    # both sides of the wall would be one region (a room seen through a window, on the MIT CSAIL log)
    occ = (cells == OCCUPIED).astype(np.uint8)
    beside = cv2.filter2D(occ, -1, kernel, borderType=cv2.BORDER_CONSTANT) > 0
    passable = free | ((free_nb >= 5) & (cells == UNKNOWN) & ~beside)
    n, labels = cv2.connectedComponents(passable.astype(np.uint8), connectivity=4)
    # a path point may sit on an obstacle cell (a person, a graze): seed from its 3x3 neighbourhood
    seeds = cv2.dilate(path.astype(np.uint8), kernel).astype(bool) & passable
    keep = np.unique(labels[seeds])
    keep = keep[keep > 0]
    out = cells.copy()
    if keep.size == 0:
        return out
    kept = np.zeros(n, dtype=bool)  # a label lookup table: np.isin sorts the whole label image
    kept[keep] = True
    out[free & ~kept[labels]] = UNKNOWN
    return out


def path_clearing_layer(cells: np.ndarray, path: np.ndarray, radius_cells: float) -> np.ndarray:
    """Rule 2: occupied cells whose centre is within ``radius_cells`` of a path cell's centre become free."""
    out = cells.copy()
    if not path.any() or radius_cells <= 0:
        return out
    # distance (in cells) from every cell to the nearest path cell
    dist = cv2.distanceTransform((~path).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    out[(cells == OCCUPIED) & (dist <= radius_cells)] = FREE
    return out


def voting_layer(cells: np.ndarray, counts: np.ndarray, decided: np.ndarray) -> np.ndarray:
    """Rule 3 (eq. 10): known cells not decided by earlier layers take the robots' majority judgment."""
    # robot_judgments' votes counted robot by robot, without its [robot, H, W] arrays (2000² cells: 0.3 s)
    n_occ = np.zeros(cells.shape, dtype=np.int32)
    n_free = np.zeros(cells.shape, dtype=np.int32)
    pooled_occ = np.zeros(cells.shape, dtype=np.int64)
    pooled_free = np.zeros(cells.shape, dtype=np.int64)
    for free, occ in zip(counts[:, 0], counts[:, 1], strict=True):
        n_occ += occ > free
        n_free += free > occ
        pooled_occ += occ
        pooled_free += free
    occupied = (n_occ > n_free) | ((n_occ == n_free) & (pooled_occ >= pooled_free))
    state = np.where(occupied, np.int8(OCCUPIED), np.int8(FREE))
    sel = (cells != UNKNOWN) & ~decided
    return np.where(sel, state, cells)


def smoothing_layer(
    cells: np.ndarray,
    kernel_cells: int,
    path: np.ndarray,
    has_free: np.ndarray,
    max_hole_cells: int = 0,
) -> np.ndarray:
    """Rule 4: closing of obstacles (not on robot paths), then removal of specks that fit in the kernel.

    Closing fills gaps and notches narrower than the kernel: onto unknown cells, and onto cells robots saw
    free only where they are a one-cell gap in a wall or seal the outline of a hole (closing free cells
    everywhere thickens walls into free space: ~0.01 StS on the sample sessions).
    Holes: unknown regions of at most ``max_hole_cells`` enclosed by obstacles alone (no free cell next
    to them, not at the map's edge) are the never-seen insides of solid obstacles (a table, a pillar) and
    become occupied; this is the closing's limit for a large kernel, bounded in size so an unexplored
    closed room is never filled. A removed speck cell becomes free if some robot judged it free or most
    of its neighbours are free, else unknown.
    """
    out = cells.copy()
    k = int(kernel_cells)
    if k < 2:
        return out
    occ = (cells == OCCUPIED).astype(np.uint8)
    kernel = np.ones((k, k), np.uint8)
    # pad with free space: OpenCV's default border would let the closing fill between obstacles and the edge
    padded = cv2.copyMakeBorder(occ, k, k, k, k, cv2.BORDER_CONSTANT, value=0)
    closed = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, kernel)[k:-k, k:-k].astype(bool)
    closed &= occ.astype(bool) | ~path
    holes = (
        enclosed_holes(np.where(closed, OCCUPIED, cells).astype(np.int8), max_hole_cells)
        if max_hole_cells > 0
        else np.zeros(cells.shape, dtype=bool)
    )
    # free cells the closing covered stay free unless they are a gap in a wall (obstacles on opposite
    # sides) or seal a hole's outline: filling notches and corners would thicken walls into free space
    sealing = cv2.dilate(holes.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    closed &= (cells != FREE) | sealing | wall_gaps(occ.astype(bool), 1)
    closed |= holes
    _, labels, stats, _ = cv2.connectedComponentsWithStats(closed.astype(np.uint8), connectivity=8)
    small = (stats[:, cv2.CC_STAT_WIDTH] <= k) & (stats[:, cv2.CC_STAT_HEIGHT] <= k)
    small[0] = False  # label 0 is the background
    speck = small[labels]
    out[closed] = OCCUPIED
    # a removed speck inside free space is free space; elsewhere (a frontier) nobody knows
    free_nb = cv2.filter2D((cells == FREE).astype(np.uint8), -1, np.ones((3, 3), np.uint8))
    to_free = has_free | (free_nb >= 5)
    out[speck] = np.where(to_free[speck], FREE, UNKNOWN).astype(np.int8)
    return out


def wall_gaps(occ: np.ndarray, reach_cells: int) -> np.ndarray:
    """Cells with obstacles on opposite sides (within ``reach_cells``) along a row, column or diagonal."""
    h, w = occ.shape
    r = max(int(reach_cells), 1)
    pad = np.pad(occ, r)
    out = np.zeros((h, w), dtype=bool)
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        before = np.zeros((h, w), dtype=bool)
        after = np.zeros((h, w), dtype=bool)
        for d in range(1, r + 1):
            before |= pad[r - d * di : r - d * di + h, r - d * dj : r - d * dj + w]
            after |= pad[r + d * di : r + d * di + h, r + d * dj : r + d * dj + w]
        out |= before & after
    return out & ~occ


def enclosed_holes(cells: np.ndarray, max_cells: int) -> np.ndarray:
    """Unknown 4-connected regions of ≤ ``max_cells`` touching neither a free cell nor the map's edge."""
    unknown = (cells == UNKNOWN).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(unknown, connectivity=4)
    if n <= 1:
        return np.zeros(cells.shape, dtype=bool)
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    near_free = cv2.dilate((cells == FREE).astype(np.uint8), cross).astype(bool)
    open_ = np.zeros(n, dtype=bool)
    open_[np.unique(labels[near_free & (unknown > 0)])] = True
    for edge in (labels[0], labels[-1], labels[:, 0], labels[:, -1]):
        open_[np.unique(edge)] = True
    open_ |= stats[:, cv2.CC_STAT_AREA] > max_cells
    open_[0] = True  # label 0: not unknown
    return ~open_[labels]
