"""Log-odds occupancy mapping from laser scans at fused poses (REP 117 beams), on a grid that grows.

The free space a scan observes is its visibility polygon (sensor position, then every beam's end point,
pulled back 1.5 cells, in angle order), filled in one call with ``cv2.fillPoly`` in 1/16-cell fixed
point: all beams' cells at once, each cell updated at most once per scan, with hits taking precedence
over misses, and the log-odds added in place by ``cv2.add`` under that mask. Beams without
information (NaN, -inf, outside [range_min, range_max]) put their vertex at the sensor, so the polygon
leaves their wedge untouched; +inf beams (no return) are free up to ``no_return_clear_m`` and hit
nothing: a real lidar also returns nothing from glass, black or far surfaces, so a no-return is evidence
of free space only near the sensor (nav2's obstacle layer ignores them by default). No vertex lies
farther than its neighbours' returns, so the polygon's edges never run along a wall seen at a grazing angle.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..config import MappingSettings
from ..model import Grid, Pose2D

GROW_MARGIN_M = 4.0  # the grid grows by at least this much on a side, so it is reallocated rarely
_SHIFT = 4  # cv2.fillPoly fractional bits: vertices in 1/16 cell
# A return marks the cell half a cell beyond it: the cell mostly inside the obstacle. The cell the surface
# merely touches is mostly free, and where a wall's surface lies on a cell boundary, range noise would put
# half the returns on its free side, enough (hits outweigh misses 2:1) to thicken every such wall by a
# cell into free space: a third of office3's wall cells were such cells.
HIT_DEPTH_CELLS = 0.5
FREE_SHORTFALL_CELLS = 1.0  # free space ends this far before a return (noise clears no wall)


def neighbours_reach(length_cells: np.ndarray, hit: np.ndarray) -> np.ndarray:
    """Per beam [N, beams], the least of its own free length and its two neighbours' returns (``hit``;
    a no-return or an invalid beam ends on no surface). A scan's polygon joins neighbouring end points:
    along a wall seen at a grazing angle those lie on the wall, sparse at range, and the edge between them
    cleared the wall's cells (nearly every scan, while only one in several hits each cell); no farther
    than its neighbours' returns, a vertex stays off the wall by the distance between them."""
    ret = np.where(hit, length_cells, np.inf)
    near = length_cells.copy()
    near[:, 1:] = np.minimum(near[:, 1:], ret[:, :-1])
    near[:, :-1] = np.minimum(near[:, :-1], ret[:, 1:])
    return near


def beam_endpoints(
    ranges_m: np.ndarray, range_min_m: float, range_max_m: float, no_return_m: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """REP 117 per beam: (free length m, hit mask). Invalid beams get length 0 and no hit; a no-return
    (+inf) is free up to ``no_return_m`` (at most range_max; None: range_max)."""
    r = np.asarray(ranges_m, dtype=np.float64)
    valid = (r >= range_min_m) & (r <= range_max_m)  # False for NaN and ±inf
    length = np.where(valid, r, 0.0)
    clear = range_max_m if no_return_m is None else min(range_max_m, no_return_m)
    length[r == np.inf] = clear
    return length, valid


class LogOddsMap:
    """A growing log-odds grid (float32, row 0 at the origin's y) in one robot's map frame."""

    def __init__(
        self,
        resolution_m: float,
        settings: MappingSettings,
        hit_depth_cells: float = HIT_DEPTH_CELLS,
        free_shortfall_cells: float = FREE_SHORTFALL_CELLS,
    ) -> None:
        self.resolution_m = float(resolution_m)
        self.settings = settings
        self.hit_depth_cells = hit_depth_cells
        self.free_shortfall_cells = free_shortfall_cells
        self.logodds = np.zeros((0, 0), dtype=np.float32)
        self.origin_xy = (0.0, 0.0)
        self.scans = 0

    # -- geometry -------------------------------------------------------------------------------------
    def _ensure(self, xmin: float, ymin: float, xmax: float, ymax: float) -> None:
        """Grow the array (with a margin) so the world box [xmin, xmax] x [ymin, ymax] is inside."""
        res = self.resolution_m
        h, w = self.logodds.shape
        ox, oy = self.origin_xy
        if h and w and xmin >= ox and ymin >= oy and xmax < ox + w * res and ymax < oy + h * res:
            return
        if not (h and w):
            nox = math.floor((xmin - GROW_MARGIN_M) / res) * res
            noy = math.floor((ymin - GROW_MARGIN_M) / res) * res
            nw = math.ceil((xmax + GROW_MARGIN_M - nox) / res)
            nh = math.ceil((ymax + GROW_MARGIN_M - noy) / res)
            self.logodds = np.zeros((nh, nw), dtype=np.float32)
            self.origin_xy = (nox, noy)
            return
        left = max(0, math.ceil((ox - xmin) / res))
        bottom = max(0, math.ceil((oy - ymin) / res))
        right = max(0, math.ceil((xmax - (ox + w * res)) / res) + 1)
        top = max(0, math.ceil((ymax - (oy + h * res)) / res) + 1)
        margin = math.ceil(GROW_MARGIN_M / res)
        left, bottom, right, top = (m + margin if m else 0 for m in (left, bottom, right, top))
        self.logodds = np.pad(self.logodds, ((bottom, top), (left, right)))
        self.origin_xy = (ox - left * res, oy - bottom * res)

    # -- update ---------------------------------------------------------------------------------------
    def integrate(
        self,
        sensor_pose: Pose2D,
        ranges_m: np.ndarray,
        angles_rad: np.ndarray,
        range_min_m: float,
        range_max_m: float,
    ) -> None:
        """Fold one scan taken at ``sensor_pose`` (the sensor's pose in the map frame) into the grid."""
        self.integrate_batch(
            np.asarray([sensor_pose], dtype=np.float64),
            np.asarray(ranges_m)[None, :],
            angles_rad,
            range_min_m,
            range_max_m,
        )

    def integrate_batch(
        self,
        sensor_poses: np.ndarray,
        ranges_m: np.ndarray,
        angles_rad: np.ndarray,
        range_min_m: float,
        range_max_m: float,
    ) -> None:
        """Fold scans [N, beams] taken at ``sensor_poses`` [N, 3] into the grid, in order; ``angles_rad``
        [beams], or each scan's own [N, beams] (deskewed). The geometry of all of them is computed at
        once; each scan then costs one polygon fill and two in-place adds."""
        if len(sensor_poses) == 0:
            return
        length, hit = beam_endpoints(ranges_m, range_min_m, range_max_m, self.settings.no_return_clear_m)
        boxes, polygons, hu, hv = self._footprints(sensor_poses, angles_rad, length, hit)
        for j in range(len(sensor_poses)):
            self._update(boxes[j], polygons[j], hv[j][hit[j]], hu[j][hit[j]])
        self.scans += len(sensor_poses)

    def _footprints(
        self, sensor_poses: np.ndarray, angles_rad: np.ndarray, length: np.ndarray, hit: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per scan, after growing the grid to hold them all: its box (v0, v1, u0, u1) int64 [N, 4], its
        visibility polygon in 1/16 cells of the box int32 [N, beams + 1, 2] and its beams' hit cells in
        the box (hu, hv) [N, beams]."""
        res = self.resolution_m
        a = (angles_rad if angles_rad.ndim == 2 else angles_rad[None, :]) + sensor_poses[:, 2:3]
        ca, sa = np.cos(a), np.sin(a)
        lc = length / res  # end points in cells from the sensor
        cu = ca * lc
        cv = sa * lc
        deep = self.hit_depth_cells * hit  # the hit cells lie this far beyond the returns (in the box)
        du, dv = ca * deep, sa * deep
        lo_u = np.minimum((cu + np.minimum(du, 0.0)).min(axis=1), 0.0)
        hi_u = np.maximum((cu + np.maximum(du, 0.0)).max(axis=1), 0.0)
        lo_v = np.minimum((cv + np.minimum(dv, 0.0)).min(axis=1), 0.0)
        hi_v = np.maximum((cv + np.maximum(dv, 0.0)).max(axis=1), 0.0)
        px, py = sensor_poses[:, 0], sensor_poses[:, 1]
        self._ensure(
            float((px + lo_u * res).min()),
            float((py + lo_v * res).min()),
            float((px + hi_u * res).max()),
            float((py + hi_v * res).max()),
        )
        ox, oy = self.origin_xy
        su = (px - ox) / res
        sv = (py - oy) / res
        u0 = (su + lo_u).astype(np.int64)  # positive: the grid holds the box with a margin
        v0 = (sv + lo_v).astype(np.int64)
        boxes = np.column_stack([v0, (sv + hi_v).astype(np.int64) + 1, u0, (su + hi_u).astype(np.int64) + 1])
        cu += (su - u0)[:, None]  # relative to each scan's box corner
        cv += (sv - v0)[:, None]
        # the polygon's edges join neighbouring end points, i.e. they run along the walls: pulled back
        # short of each return and no farther than the neighbours' returns, they do not clear the wall
        # cells between sparse far returns.
        # fillPoly samples pixel centres at integer coordinates: shift by half a cell.
        back = np.minimum(self.free_shortfall_cells, lc) * hit
        back = np.maximum(back, lc - neighbours_reach(lc, hit))
        n, beams = lc.shape
        pts = np.empty((n, beams + 1, 2), dtype=np.int32)
        pts[:, 0, 0] = (su - u0 - 0.5) * 16.0
        pts[:, 0, 1] = (sv - v0 - 0.5) * 16.0
        pts[:, 1:, 0] = (cu - back * ca - 0.5) * 16.0
        pts[:, 1:, 1] = (cv - back * sa - 0.5) * 16.0
        return boxes, pts, (cu + du).astype(np.intp), (cv + dv).astype(np.intp)

    def _update(self, box: np.ndarray, polygon: np.ndarray, hv: np.ndarray, hu: np.ndarray) -> None:
        """One scan: a miss in every cell of its polygon that no beam hit, then a hit in the hit cells."""
        st = self.settings
        v0, v1, u0, u1 = (int(b) for b in box)
        mask = np.zeros((v1 - v0, u1 - u0), dtype=np.uint8)
        cv2.fillPoly(mask, [polygon], 1, cv2.LINE_8, _SHIFT)
        mask[hv, hu] = 0  # a hit wins over a miss in the same cell
        cells = self.logodds[v0:v1, u0:u1]  # a view: cv2 updates it in place
        cv2.add(cells, (float(st.logodds_miss), 0.0, 0.0, 0.0), dst=cells, mask=mask)
        cv2.max(cells, float(st.logodds_min), dst=cells)
        # fancy assignment: a cell hit by several beams is updated once
        cells[hv, hu] = np.minimum(cells[hv, hu] + np.float32(st.logodds_hit), np.float32(st.logodds_max))

    # -- output ---------------------------------------------------------------------------------------
    def cells(self, logodds: np.ndarray | None = None) -> np.ndarray:
        """int8 occupancy (-1 unknown, 0 free, 100 occupied, percent in between) of log-odds values."""
        lo = self.logodds if logodds is None else logodds
        st = self.settings
        p = 1.0 - 1.0 / (1.0 + np.exp(lo.astype(np.float64)))
        out = np.rint(p * 100.0).astype(np.int8)
        out[p > st.occupied_above] = 100
        out[p < st.free_below] = 0
        out[lo == 0.0] = -1
        return out

    def grid(self) -> Grid:
        """The whole map as a Grid."""
        ox, oy = self.origin_xy
        return Grid(self.cells(), self.resolution_m, (float(ox), float(oy), 0.0))

    def crop(self, x_m: float, y_m: float, side_m: float) -> Grid:
        """The square of side ``side_m`` centred at (x_m, y_m), clipped to the grid (at least 1 cell)."""
        res = self.resolution_m
        ox, oy = self.origin_xy
        h, w = self.logodds.shape
        half = 0.5 * side_m
        c0 = int(np.clip(math.floor((x_m - half - ox) / res), 0, max(w - 1, 0)))
        r0 = int(np.clip(math.floor((y_m - half - oy) / res), 0, max(h - 1, 0)))
        c1 = int(np.clip(math.ceil((x_m + half - ox) / res), c0 + 1, max(w, c0 + 1)))
        r1 = int(np.clip(math.ceil((y_m + half - oy) / res), r0 + 1, max(h, r0 + 1)))
        if h == 0 or w == 0:
            return Grid(np.full((1, 1), -1, dtype=np.int8), res, (float(x_m), float(y_m), 0.0))
        return Grid(self.cells(self.logodds[r0:r1, c0:c1]), res, (ox + c0 * res, oy + r0 * res, 0.0))


def crop_grid(grid: Grid, x_m: float, y_m: float, side_m: float) -> Grid:
    """A recorded Grid cropped to the square of side ``side_m`` around (x_m, y_m) (origin yaw honoured)."""
    res = grid.resolution
    half = 0.5 * side_m
    corners_x = np.array([x_m - half, x_m + half, x_m - half, x_m + half])
    corners_y = np.array([y_m - half, y_m - half, y_m + half, y_m + half])
    rows, cols = grid.world_to_cell(corners_x, corners_y)
    h, w = grid.height, grid.width
    r0 = int(np.clip(rows.min(), 0, max(h - 1, 0)))
    c0 = int(np.clip(cols.min(), 0, max(w - 1, 0)))
    r1 = int(np.clip(rows.max() + 1, r0 + 1, max(h, r0 + 1)))
    c1 = int(np.clip(cols.max() + 1, c0 + 1, max(w, c0 + 1)))
    ox, oy, oyaw = grid.origin
    c, s = math.cos(oyaw), math.sin(oyaw)
    dx, dy = c0 * res, r0 * res
    origin = (ox + c * dx - s * dy, oy + s * dx + c * dy, oyaw)
    cells = grid.cells[r0:r1, c0:c1]
    if cells.size == 0:
        cells = np.full((1, 1), -1, dtype=np.int8)
    return Grid(np.ascontiguousarray(cells), res, origin)
