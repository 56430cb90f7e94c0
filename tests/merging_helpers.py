"""Hand-built floor plans for the merging tests: real arrays drawn with cv2, cropped into robot maps."""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from msotool.merging.geometry import place_grid
from msotool.model import FREE, OCCUPIED, UNKNOWN, Grid, Pose2D
from msotool.se2 import invert

RES = 0.05


def office_plan(width_m: float = 16.0, height_m: float = 12.0, res: float = RES) -> Grid:
    """A world-frame office: outer walls, rooms off a corridor, doors, furniture (asymmetric on purpose)."""
    h, w = round(height_m / res), round(width_m / res)
    img = np.full((h, w), 205, np.uint8)  # 205 unknown, 254 free, 0 wall (drawn like a picture)
    m = 10
    cv2.rectangle(img, (m, m), (w - m, h - m), 254, -1)
    cv2.rectangle(img, (m, m), (w - m, h - m), 0, 2)
    c = lambda v: round(v / res)  # noqa: E731 - metres to cells
    # corridor along y = 5..7 m; rooms above and below, of different widths
    for x in (4.0, 7.5, 12.0):
        cv2.line(img, (c(x), c(0.5)), (c(x), c(5.0)), 0, 2)
    for x in (3.0, 9.0, 13.5):
        cv2.line(img, (c(x), c(7.0)), (c(x), c(11.5)), 0, 2)
    cv2.line(img, (c(0.5), c(5.0)), (c(15.5), c(5.0)), 0, 2)
    cv2.line(img, (c(0.5), c(7.0)), (c(15.5), c(7.0)), 0, 2)
    # doors into the corridor (one per room)
    for x in (1.5, 5.0, 9.5, 13.0):
        cv2.line(img, (c(x), c(5.0)), (c(x + 0.9), c(5.0)), 254, 4)
    for x in (1.0, 5.5, 10.5, 14.2):
        cv2.line(img, (c(x), c(7.0)), (c(x + 0.9), c(7.0)), 254, 4)
    # furniture: tables and cabinets, different per room
    cv2.rectangle(img, (c(1.0), c(1.0)), (c(2.5), c(2.0)), 0, -1)
    cv2.rectangle(img, (c(8.5), c(2.5)), (c(9.0), c(4.5)), 0, -1)
    cv2.circle(img, (c(10.5), c(9.5)), c(0.4), 0, -1)
    cv2.rectangle(img, (c(4.5), c(9.0)), (c(6.5), c(9.6)), 0, -1)
    cv2.rectangle(img, (c(14.0), c(2.0)), (c(15.0), c(2.4)), 0, -1)
    cv2.line(img, (c(5.0), c(1.0)), (c(6.5), c(3.5)), 0, 2)  # a slanted cabinet
    cells = np.full((h, w), UNKNOWN, np.int8)
    cells[img == 254] = FREE
    cells[img == 0] = OCCUPIED
    return Grid(cells, res, (0.0, 0.0, 0.0))


def crop_world(plan: Grid, x0_m: float, y0_m: float, x1_m: float, y1_m: float) -> Grid:
    """The part of an axis-aligned world grid inside [x0, x1) × [y0, y1) (as a world grid)."""
    r = plan.resolution
    j0, j1 = round((x0_m - plan.origin[0]) / r), round((x1_m - plan.origin[0]) / r)
    i0, i1 = round((y0_m - plan.origin[1]) / r), round((y1_m - plan.origin[1]) / r)
    return Grid(plan.cells[i0:i1, j0:j1].copy(), r, (plan.origin[0] + j0 * r, plan.origin[1] + i0 * r, 0.0))


def robot_map(plan: Grid, frame: Pose2D, x0_m: float, y0_m: float, x1_m: float, y1_m: float) -> Grid:
    """What a robot whose map frame sits at ``frame`` in the world would have mapped of a world region:
    the region resampled into the robot's own (axis-aligned in its frame) grid."""
    return place_grid(crop_world(plan, x0_m, y0_m, x1_m, y1_m), invert(frame), plan.resolution)


def identical_rooms(n: int = 4, room_m: float = 3.0, res: float = RES) -> Grid:
    """A row of ``n`` identical rooms off a corridor: any one room fits over any other."""
    c = lambda v: round(v / res)  # noqa: E731 - metres to cells
    w, h = c(n * room_m + 1.0), c(room_m + 3.0)
    img = np.full((h, w), 205, np.uint8)
    cv2.rectangle(img, (c(0.5), c(0.5)), (w - c(0.5), h - c(0.5)), 254, -1)
    cv2.rectangle(img, (c(0.5), c(0.5)), (w - c(0.5), h - c(0.5)), 0, 2)
    cv2.line(img, (c(0.5), c(2.5)), (w - c(0.5), c(2.5)), 0, 2)
    for i in range(n):
        x0 = 0.5 + i * room_m
        cv2.line(img, (c(x0), c(2.5)), (c(x0), h - c(0.5)), 0, 2)
        cv2.line(img, (c(x0 + 1.0), c(2.5)), (c(x0 + 1.8), c(2.5)), 254, 4)  # door
        cv2.rectangle(img, (c(x0 + 0.6), c(4.0)), (c(x0 + 1.6), c(4.6)), 0, -1)  # a table, same in each
    cells = np.full((h, w), UNKNOWN, np.int8)
    cells[img == 254] = FREE
    cells[img == 0] = OCCUPIED
    return Grid(cells, res, (0.0, 0.0, 0.0))


def twin_rooms(res: float = RES) -> Grid:
    """A 14 × 8 m floor with two identical rooms (door, table) at its bottom corners and a hall above:
    an open hall with a pillar over the left twin, a wall 1 m out over the right one. A map of the left
    twin fits the right one as well; only what lies outside the rooms tells them apart."""
    c = lambda v: round(v / res)  # noqa: E731 - metres to cells
    img = np.full((c(8.0), c(14.0)), 205, np.uint8)
    cv2.rectangle(img, (c(0.5), c(0.5)), (c(13.5), c(7.5)), 254, -1)
    cv2.rectangle(img, (c(0.5), c(0.5)), (c(13.5), c(7.5)), 0, 2)
    for x0 in (0.5, 9.5):  # the twins
        cv2.rectangle(img, (c(x0), c(0.5)), (c(x0 + 3.0), c(3.5)), 0, 2)
        cv2.line(img, (c(x0 + 1.0), c(3.5)), (c(x0 + 1.8), c(3.5)), 254, 4)
        cv2.rectangle(img, (c(x0 + 0.5), c(1.0)), (c(x0 + 1.5), c(1.6)), 0, -1)
    cv2.line(img, (c(6.0), c(0.5)), (c(6.0), c(2.5)), 0, 2)  # the middle, unlike anything else
    cv2.circle(img, (c(5.0), c(2.0)), c(0.3), 0, -1)
    cv2.circle(img, (c(2.0), c(5.2)), c(0.25), 0, -1)  # the hall's pillar over the left twin
    cv2.line(img, (c(9.5), c(4.5)), (c(12.5), c(4.5)), 0, 2)  # the wall over the right twin
    cv2.line(img, (c(9.5), c(3.5)), (c(9.5), c(4.5)), 0, 2)
    cv2.rectangle(img, (c(6.5), c(6.3)), (c(8.0), c(6.8)), 0, -1)
    cv2.rectangle(img, (c(12.9), c(5.5)), (c(13.5), c(6.5)), 0, -1)  # cabinets by the right end
    cv2.rectangle(img, (c(11.2), c(6.6)), (c(12.2), c(7.5)), 0, -1)
    cells = np.full(img.shape, UNKNOWN, np.int8)
    cells[img == 254] = FREE
    cells[img == 0] = OCCUPIED
    return Grid(cells, res, (0.0, 0.0, 0.0))


def masked(world: Grid, keep: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> Grid:
    """``world`` (axis-aligned) with the cells whose centres (x, y) fail ``keep`` made unknown."""
    r = world.resolution
    ys = world.origin[1] + (np.arange(world.height) + 0.5) * r
    xs = world.origin[0] + (np.arange(world.width) + 0.5) * r
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    cells = world.cells.copy()
    cells[~keep(xx, yy)] = UNKNOWN
    return Grid(cells, r, world.origin)
