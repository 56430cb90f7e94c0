"""Occupancy mapping inside the simulator: a log-odds grid on a fixed buffer, ray-marked per scan."""

from __future__ import annotations

import numpy as np

from ..model import FREE, OCCUPIED, UNKNOWN, Grid

L_FREE = -0.4
L_OCC = 0.85
L_MIN, L_MAX = -2.0, 3.5
L_KNOWN = 0.2  # |log-odds| above this counts as known


class LogOddsGrid:
    """A log-odds occupancy grid over a fixed rectangle (the simulator knows how far a robot can go)."""

    def __init__(
        self,
        x0_m: float,
        y0_m: float,
        width_m: float,
        height_m: float,
        resolution_m: float,
        max_range_m: float = 3.5,
    ) -> None:
        self.resolution = resolution_m
        self.x0, self.y0 = x0_m, y0_m
        self.w = int(np.ceil(width_m / resolution_m))
        self.h = int(np.ceil(height_m / resolution_m))
        self.lo = np.zeros((self.h, self.w), dtype=np.float32)
        self.touched = np.zeros((self.h, self.w), dtype=bool)
        step = resolution_m * 0.6
        self._steps = np.arange(0.0, max_range_m + 0.1, step).astype(np.float32)

    def integrate(
        self, x_m: float, y_m: float, yaw: float, angles: np.ndarray, ranges_m: np.ndarray, range_max_m: float
    ) -> None:
        """Mark the cells along each beam free and the end cell occupied (inf: free up to range_max; like
        gmapping's maxUrange, a return beyond range_max only clears up to it)."""
        r = np.asarray(ranges_m, dtype=np.float64)
        finite = np.isfinite(r)
        use = finite | (r == np.inf)
        if not np.any(use):
            return
        r_free = np.where(finite, r - self.resolution * 0.5, range_max_m)[use]
        a = yaw + angles[use]
        c, s = np.cos(a), np.sin(a)
        steps = self._steps[self._steps < range_max_m]
        mask = steps[None, :] < r_free[:, None]
        # float32 grid coordinates straight away: half the memory traffic of float64 points
        inv = 1.0 / self.resolution
        gx = ((x_m - self.x0) * inv + (c * inv).astype(np.float32)[:, None] * steps[None, :])[mask]
        gy = ((y_m - self.y0) * inv + (s * inv).astype(np.float32)[:, None] * steps[None, :])[mask]
        fr = np.clip(gy.astype(np.int64), 0, self.h - 1)
        fc = np.clip(gx.astype(np.int64), 0, self.w - 1)
        hit = finite[use] & (r[use] <= range_max_m)
        rh = r[use][hit] + self.resolution * 0.25  # nudge the end point into the obstacle
        hr, hc = self._cells(x_m + c[hit] * rh, y_m + s[hit] * rh)
        # fancy assignment with repeated indices writes the same value: no np.unique needed (it was the cost)
        free_flat = fr * self.w + fc
        hit_flat = hr * self.w + hc
        lo = self.lo.reshape(-1)
        lo[free_flat] = np.maximum(lo[free_flat] + L_FREE, L_MIN)
        lo[hit_flat] = np.minimum(lo[hit_flat] + L_OCC, L_MAX)
        t = self.touched.reshape(-1)
        t[free_flat] = True
        t[hit_flat] = True

    def _cells(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = ((y - self.y0) * (1.0 / self.resolution)).astype(np.int64)  # buffers are large: no negatives
        c = ((x - self.x0) * (1.0 / self.resolution)).astype(np.int64)
        np.clip(r, 0, self.h - 1, out=r)
        np.clip(c, 0, self.w - 1, out=c)
        return r, c

    def states(self) -> tuple[np.ndarray, np.ndarray]:
        """(free, occupied) boolean images."""
        return self.lo < -L_KNOWN, self.lo > L_KNOWN

    def to_grid(self, block_cells: int = 20, margin_cells: int = 10) -> Grid:
        """The known part as a trinary nav_msgs/OccupancyGrid-style Grid, cropped to whole blocks (maps grow
        in steps and their origin moves, as a SLAM node's do)."""
        rows = np.flatnonzero(self.touched.any(axis=1))
        cols = np.flatnonzero(self.touched.any(axis=0))
        if rows.size == 0:
            return Grid(np.full((1, 1), UNKNOWN, dtype=np.int8), self.resolution, (self.x0, self.y0, 0.0))
        r0 = max(0, (rows[0] - margin_cells) // block_cells * block_cells)
        c0 = max(0, (cols[0] - margin_cells) // block_cells * block_cells)
        r1 = min(self.h, -(-(rows[-1] + 1 + margin_cells) // block_cells) * block_cells)
        c1 = min(self.w, -(-(cols[-1] + 1 + margin_cells) // block_cells) * block_cells)
        lo = self.lo[r0:r1, c0:c1]
        cells = np.full(lo.shape, UNKNOWN, dtype=np.int8)
        cells[lo < -L_KNOWN] = FREE
        cells[lo > L_KNOWN] = OCCUPIED
        origin = (self.x0 + c0 * self.resolution, self.y0 + r0 * self.resolution, 0.0)
        return Grid(cells, self.resolution, origin)
