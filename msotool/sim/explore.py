"""Nearest-frontier exploration (paper §4) with collision-free paths on the robot's inflated map."""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from skimage.graph import MCP_Geometric

from .mapping import LogOddsGrid

INFLATION_M = 0.22  # robot radius 0.1 m + margin
COMFORT_M = 0.5  # paths prefer cells at least this far from obstacles
MIN_FRONTIER_CELLS = 4
CLAIM_M = 2.5
CLAIM_PENALTY_M = 6.0


def plan_to_frontier(
    grid: LogOddsGrid,
    x_m: float,
    y_m: float,
    blocked: list[tuple[float, float]] | None = None,
    claimed: list[tuple[float, float]] | None = None,
) -> np.ndarray | None:
    """Path [K, 2] (world xy) from (x, y) to the nearest reachable frontier of ``grid``; None if none is left.

        Frontier cells are traversable known-free cells next to unknown ones, in clusters of at least
    MIN_FRONTIER_CELLS; "nearest" is by path cost, which also keeps paths away from walls. ``blocked`` goals
    (ones the robot failed to reach) are skipped within 0.5 m; frontiers within CLAIM_M of a ``claimed``
    point (the other robots' goals, as a shared map would tell them) cost CLAIM_PENALTY_M more, which
    spreads the team.
    """
    rows = np.flatnonzero(grid.touched.any(axis=1))
    cols = np.flatnonzero(grid.touched.any(axis=0))
    if rows.size == 0:
        return None
    res = grid.resolution
    r0, r1 = max(rows[0] - 3, 0), min(rows[-1] + 4, grid.h)
    c0, c1 = max(cols[0] - 3, 0), min(cols[-1] + 4, grid.w)
    lo = grid.lo[r0:r1, c0:c1]
    free = lo < -0.2
    occ = lo > 0.2
    unknown = ~free & ~occ
    dist_m = ndimage.distance_transform_edt(~occ) * res
    trav = free & (dist_m > INFLATION_M)
    cost = np.where(trav, 1.0 + 4.0 * np.clip((COMFORT_M - dist_m) / COMFORT_M, 0.0, 1.0), np.inf)
    rr = int(np.floor((y_m - grid.y0) / res)) - r0
    rc = int(np.floor((x_m - grid.x0) / res)) - c0
    # the robot may stand inside the inflation zone (or on cells the lidar cannot see): let it leave
    yy, xx = np.ogrid[: lo.shape[0], : lo.shape[1]]
    near = (yy - rr) ** 2 + (xx - rc) ** 2 <= (0.25 / res) ** 2
    cost[near & ~occ & ~np.isfinite(cost)] = 6.0
    if not (0 <= rr < lo.shape[0] and 0 <= rc < lo.shape[1]):
        return None
    nb_unknown = ndimage.binary_dilation(unknown, structure=ndimage.generate_binary_structure(2, 1))
    frontier = trav & nb_unknown
    labels, n = ndimage.label(frontier, structure=np.ones((3, 3)))
    if n == 0:
        return None
    sizes = np.bincount(labels.ravel())
    frontier &= sizes[labels] >= MIN_FRONTIER_CELLS
    frontier &= (yy - rr) ** 2 + (xx - rc) ** 2 > (0.4 / res) ** 2
    for bx, by in blocked or []:
        br, bc = (by - grid.y0) / res - r0, (bx - grid.x0) / res - c0
        frontier &= (yy - br) ** 2 + (xx - bc) ** 2 > (0.5 / res) ** 2
    if not frontier.any():
        return None
    mcp = MCP_Geometric(cost, fully_connected=True)
    cum, _ = mcp.find_costs([(rr, rc)])
    cand = np.where(frontier & np.isfinite(cum), cum, np.inf)
    for gx, gy in claimed or []:
        gr, gc = (gy - grid.y0) / res - r0, (gx - grid.x0) / res - c0
        cand = np.where(
            (yy - gr) ** 2 + (xx - gc) ** 2 <= (CLAIM_M / res) ** 2, cand + CLAIM_PENALTY_M / res, cand
        )
    goal = np.unravel_index(int(np.argmin(cand)), cand.shape)
    if not np.isfinite(cand[goal]):
        return None
    path = np.array(mcp.traceback(goal), dtype=np.float64)
    xs = grid.x0 + (path[:, 1] + c0 + 0.5) * res
    ys = grid.y0 + (path[:, 0] + r0 + 0.5) * res
    return np.column_stack([xs, ys])
