"""Planar geometry for merging: poses as 3x3 matrices, and placing robot-frame grids into the world.

A robot's :class:`~msotool.model.Grid` lives in the robot's map frame; ``Frame.pose`` says where that map
frame's (0, 0, 0) lies in the world. World grids built here are axis-aligned (origin yaw 0) and their
origin is a whole multiple of the resolution, so two world grids at one resolution always share cell
boundaries: combining them is slicing, never resampling.

Pixel convention (as OpenCV's): cell (row r, col c) has its centre at pixel coordinates (x=c, y=r). Rows
grow with y in both the robot's and the world's grids (row 0 is the bottom), so a transform in (col, row)
space is a proper rigid motion of the plane, never a reflection.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from ..model import OCCUPIED_MIN_PCT, UNKNOWN, Grid, Pose2D
from ..se2 import wrap1

_EPS = 1e-6  # cells: tolerance when snapping bounds to the grid (float noise must not add a column)


def pose_matrix(pose: Pose2D) -> np.ndarray:
    """The homogeneous 3x3 matrix of a planar pose (maps child-frame points to the parent frame)."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


RIVAL_M = 1.0  # placements this far apart ...
RIVAL_DEG = 10.0  # ... or turned this much from each other are different ones (rivals), not one


def apart(a: Pose2D, b: Pose2D, m: float = RIVAL_M, deg: float = RIVAL_DEG) -> bool:
    """Whether two poses lie more than ``m`` metres or ``deg`` degrees apart."""
    return math.hypot(a[0] - b[0], a[1] - b[1]) > m or abs(math.degrees(wrap1(a[2] - b[2]))) > deg


def matrix_pose(m: np.ndarray) -> Pose2D:
    """The pose of a 3x3 rigid (or similarity: the scale is dropped) matrix."""
    yaw = wrap1(math.atan2(float(m[1, 0]), float(m[0, 0])))
    return (float(m[0, 2]), float(m[1, 2]), yaw)


def grid_pixel_matrix(grid: Grid) -> np.ndarray:
    """3x3 matrix from a grid's pixel coordinates (x=col, y=row, centres at integers) to its frame (m)."""
    r = grid.resolution
    scale = np.array([[r, 0.0, 0.5 * r], [0.0, r, 0.5 * r], [0.0, 0.0, 1.0]])
    return pose_matrix(grid.origin) @ scale


@dataclass(frozen=True)
class WorldBox:
    """An axis-aligned block of world cells: cell (row i, col j) spans x in [(j0+j)·res, (j0+j+1)·res)."""

    i0: int  # row index of the box's row 0 in the world lattice (y = i0 · res)
    j0: int  # col index of the box's col 0 (x = j0 · res)
    height: int
    width: int
    resolution: float

    @property
    def origin(self) -> Pose2D:
        return (self.j0 * self.resolution, self.i0 * self.resolution, 0.0)

    def pixel_matrix(self) -> np.ndarray:
        """3x3 matrix from the box's pixel coordinates to world metres."""
        r = self.resolution
        return np.array(
            [[r, 0.0, (self.j0 + 0.5) * r], [0.0, r, (self.i0 + 0.5) * r], [0.0, 0.0, 1.0]],
        )

    def union(self, other: WorldBox) -> WorldBox:
        if not math.isclose(self.resolution, other.resolution):
            raise ValueError("world boxes of different resolutions")
        i0, j0 = min(self.i0, other.i0), min(self.j0, other.j0)
        i1 = max(self.i0 + self.height, other.i0 + other.height)
        j1 = max(self.j0 + self.width, other.j0 + other.width)
        return WorldBox(i0, j0, i1 - i0, j1 - j0, self.resolution)

    def slices_in(self, outer: WorldBox) -> tuple[slice, slice]:
        """Where this box lies inside ``outer`` (which must contain it)."""
        di, dj = self.i0 - outer.i0, self.j0 - outer.j0
        return slice(di, di + self.height), slice(dj, dj + self.width)


def box_of(grid: Grid, pose: Pose2D, resolution_m: float) -> WorldBox:
    """The smallest lattice-aligned world box that holds ``grid`` placed at ``pose``."""
    h, w = grid.cells.shape
    m = pose_matrix(pose) @ grid_pixel_matrix(grid)
    corners = np.array(
        [[-0.5, -0.5, 1.0], [w - 0.5, -0.5, 1.0], [-0.5, h - 0.5, 1.0], [w - 0.5, h - 0.5, 1.0]]
    )
    xy = (m @ corners.T)[:2] / resolution_m
    j0, i0 = (math.floor(v + _EPS) for v in xy.min(axis=1))
    j1, i1 = (math.ceil(v - _EPS) for v in xy.max(axis=1))
    return WorldBox(int(i0), int(j0), max(int(i1 - i0), 1), max(int(j1 - j0), 1), resolution_m)


def union_box(boxes: Iterable[WorldBox]) -> WorldBox | None:
    """The bounding box of several world boxes (None if there are none)."""
    out: WorldBox | None = None
    for b in boxes:
        out = b if out is None else out.union(b)
    return out


def warp_cells(grid: Grid, pose: Pose2D, box: WorldBox) -> np.ndarray:
    """``grid``'s int8 cells resampled (nearest) onto ``box`` after placing the grid at ``pose``.

    Cells outside the source grid are unknown (-1).
    """
    m = pose_matrix(pose) @ grid_pixel_matrix(grid)
    # dst pixel -> world -> src pixel: the inverse map cv2 wants with WARP_INVERSE_MAP
    inv = np.linalg.inv(m) @ box.pixel_matrix()
    if _is_integer_shift(inv):
        return _shift_cells(grid.cells, inv, box)
    # cv2 has no int8 warp: shift -1..100 to 0..101 in uint8 so the border value 0 means unknown (the
    # bytes viewed as uint8, -1 is 255 and wraps to 0: one pass, not a round trip through int16)
    src = np.ascontiguousarray(grid.cells, dtype=np.int8).view(np.uint8) + np.uint8(1)
    out = cv2.warpAffine(
        src,
        inv[:2],
        (box.width, box.height),
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return (out - np.uint8(1)).view(np.int8)


def _is_integer_shift(inv: np.ndarray) -> bool:
    """True if the inverse map is a whole-cell translation (the common case: yaw 0, aligned origins)."""
    if abs(inv[0, 0] - 1.0) > 1e-9 or abs(inv[1, 1] - 1.0) > 1e-9:
        return False
    if abs(inv[0, 1]) > 1e-9 or abs(inv[1, 0]) > 1e-9:
        return False
    return abs(inv[0, 2] - round(inv[0, 2])) < 1e-6 and abs(inv[1, 2] - round(inv[1, 2])) < 1e-6


def _shift_cells(cells: np.ndarray, inv: np.ndarray, box: WorldBox) -> np.ndarray:
    """Exact copy by slicing when the placement is a whole-cell shift (dst (i, j) <- src (i+di, j+dj))."""
    dj, di = round(inv[0, 2]), round(inv[1, 2])
    out = np.full((box.height, box.width), UNKNOWN, dtype=np.int8)
    h, w = cells.shape
    r0, r1 = max(0, -di), min(box.height, h - di)
    c0, c1 = max(0, -dj), min(box.width, w - dj)
    if r1 > r0 and c1 > c0:
        out[r0:r1, c0:c1] = cells[r0 + di : r1 + di, c0 + dj : c1 + dj]
    return out


def place_grid(
    grid: Grid, pose: Pose2D, resolution_m: float | None = None, box: WorldBox | None = None
) -> Grid:
    """``grid`` (robot map frame) placed into the world at ``pose``, on an axis-aligned lattice grid.

    ``resolution_m`` defaults to the grid's own; ``box`` defaults to the smallest box holding the grid.
    """
    res = resolution_m if resolution_m is not None else grid.resolution
    if box is None:
        box = box_of(grid, pose, res)
    return Grid(warp_cells(grid, pose, box), box.resolution, box.origin)


def thick_walls(grid: Grid, cell_m: float) -> Grid:
    """``grid`` with its walls thickened to ``cell_m``, so that resampling it to cells that large (nearest)
    keeps every wall: a one-cell wall would fall between the coarse cells' centres."""
    k = max(1, round(cell_m / grid.resolution))
    walls = cv2.dilate((grid.cells >= OCCUPIED_MIN_PCT).astype(np.uint8), np.ones((k, k), np.uint8))
    return Grid(np.where(walls > 0, np.int8(100), grid.cells), grid.resolution, grid.origin)


def grid_box(grid: Grid) -> WorldBox:
    """The world box of an axis-aligned, lattice-aligned world grid (as made by :func:`place_grid`)."""
    ox, oy, oyaw = grid.origin
    r = grid.resolution
    if abs(oyaw) > 1e-9:
        raise ValueError("grid_box needs an axis-aligned grid")
    return WorldBox(round(oy / r), round(ox / r), grid.height, grid.width, r)


def world_points_to_cells(xy: np.ndarray, box: WorldBox) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) indices in ``box`` of world points [N, 2] (may be out of bounds)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    cols = np.floor(xy[:, 0] / box.resolution).astype(np.int64) - box.j0
    rows = np.floor(xy[:, 1] / box.resolution).astype(np.int64) - box.i0
    return rows, cols
