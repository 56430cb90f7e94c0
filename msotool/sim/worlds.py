"""Simulated worlds as data: axis-aligned boxes (walls 0.1 m thick, furniture), glass panes, small discs
(chair and table legs) and people's walking routes.

Coordinates are in the world frame, metres, with the building inside ``[0, width] x [0, height]``. Every box
edge lies on a multiple of 0.05 m so that the reference map (0.05 m cells) rasterises the boxes exactly; a
leg marks the cell that holds its centre.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model import FREE, OCCUPIED, UNKNOWN, Grid, Pose2D

WALL_M = 0.1  # wall thickness
Box = tuple[float, float, float, float]  # x0, y0, x1, y1


@dataclass(frozen=True)
class World:
    """A floor plan: obstacle boxes, the robots' start poses and the people's routes."""

    name: str
    width_m: float
    height_m: float
    boxes: np.ndarray  # float64 [K, 4] x0, y0, x1, y1
    starts: tuple[Pose2D, ...]  # candidate start poses, robot i takes starts[i]
    routes: tuple[np.ndarray, ...]  # people: closed polylines [M, 2] (a 2-point route walks back and forth)
    glass: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # panes [G, 4], like boxes
    legs: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # discs [L, 3] x, y, radius

    @property
    def solid(self) -> np.ndarray:
        """Everything a robot bumps into that is a box: walls, furniture and glass."""
        return np.vstack([self.boxes, self.glass]) if self.glass.shape[0] else self.boxes

    def occupied(self, resolution_m: float, margin_m: float = 0.25) -> tuple[np.ndarray, tuple[float, float]]:
        """Boolean obstacle image (row 0 at the bottom) and its origin (x, y); cell centres are tested."""
        w = round((self.width_m + 2 * margin_m) / resolution_m)
        h = round((self.height_m + 2 * margin_m) / resolution_m)
        ox = oy = -margin_m
        xs = ox + (np.arange(w) + 0.5) * resolution_m
        ys = oy + (np.arange(h) + 0.5) * resolution_m
        occ = np.zeros((h, w), dtype=bool)
        for x0, y0, x1, y1 in self.solid:
            cols = (xs > x0) & (xs < x1)
            rows = (ys > y0) & (ys < y1)
            occ[np.ix_(rows, cols)] = True
        if self.legs.shape[0]:
            c = np.floor((self.legs[:, 0] - ox) / resolution_m).astype(int)
            r = np.floor((self.legs[:, 1] - oy) / resolution_m).astype(int)
            occ[r, c] = True
        return occ, (ox, oy)

    def reference(self, resolution_m: float = 0.05, margin_m: float = 0.25) -> Grid:
        """The true floor plan: boxes occupied, the inside of the outer walls free, outside unknown."""
        occ, (ox, oy) = self.occupied(resolution_m, margin_m)
        h, w = occ.shape
        xs = ox + (np.arange(w) + 0.5) * resolution_m
        ys = oy + (np.arange(h) + 0.5) * resolution_m
        inside = ((ys > 0) & (ys < self.height_m))[:, None] & ((xs > 0) & (xs < self.width_m))[None, :]
        cells = np.full((h, w), UNKNOWN, dtype=np.int8)
        cells[inside] = FREE
        cells[occ] = OCCUPIED
        return Grid(cells, resolution_m, (ox, oy, 0.0))

    def clearance_m(self, xy: np.ndarray) -> np.ndarray:
        """Distance (m) from points [N, 2] to the nearest box, pane or leg (0 inside one)."""
        b = self.solid
        px, py = xy[:, 0:1], xy[:, 1:2]
        dx = np.maximum(np.maximum(b[None, :, 0] - px, px - b[None, :, 2]), 0.0)
        dy = np.maximum(np.maximum(b[None, :, 1] - py, py - b[None, :, 3]), 0.0)
        d = np.min(np.hypot(dx, dy), axis=1)
        if self.legs.shape[0]:
            lg = self.legs
            dl = np.hypot(lg[None, :, 0] - px, lg[None, :, 1] - py) - lg[None, :, 2]
            d = np.minimum(d, np.maximum(np.min(dl, axis=1), 0.0))
        return d


def _wall_h(y0: float, x0: float, x1: float, doors: list[tuple[float, float]] = ()) -> list[Box]:  # type: ignore[assignment]
    """A horizontal wall from x0 to x1 with its bottom at y0, with door gaps (a, b)."""
    return _split((x0, x1), doors, lambda a, b: (a, y0, b, y0 + WALL_M))


def _wall_v(x0: float, y0: float, y1: float, doors: list[tuple[float, float]] = ()) -> list[Box]:  # type: ignore[assignment]
    """A vertical wall from y0 to y1 with its left side at x0, with door gaps (a, b)."""
    return _split((y0, y1), doors, lambda a, b: (x0, a, x0 + WALL_M, b))


def _split(span: tuple[float, float], doors: list[tuple[float, float]], make) -> list[Box]:  # type: ignore[no-untyped-def]
    out: list[Box] = []
    a = span[0]
    for d0, d1 in sorted(doors):
        if d0 > a:
            out.append(make(a, d0))
        a = d1
    if span[1] > a:
        out.append(make(a, span[1]))
    return out


def _outer(width_m: float, height_m: float) -> list[Box]:
    return [
        (0.0, 0.0, width_m, WALL_M),
        (0.0, height_m - WALL_M, width_m, height_m),
        (0.0, 0.0, WALL_M, height_m),
        (width_m - WALL_M, 0.0, width_m, height_m),
    ]


def office() -> World:
    """About 12 x 8 m: five rooms off an east-west corridor, doors, desks, tables and cabinets."""
    w, h = 12.0, 8.0
    boxes = _outer(w, h)
    # corridor 3.4..4.6 m; rooms below and above
    boxes += _wall_h(3.3, 0.1, 11.9, [(1.55, 2.45), (5.55, 6.45), (9.55, 10.45)])
    boxes += _wall_h(4.6, 0.1, 11.9, [(2.55, 3.45), (8.05, 8.95)])
    boxes += _wall_v(3.95, 0.1, 3.3)
    boxes += _wall_v(7.95, 0.1, 3.3, [(1.2, 2.1)])  # door between the two east rooms
    boxes += _wall_v(4.95, 4.7, 7.9)
    boxes += [
        (0.1, 0.1, 1.5, 0.7),  # desk
        (3.35, 2.0, 3.95, 3.3),  # cabinet
        (2.4, 1.0, 2.8, 1.4),  # printer stand
        (5.0, 1.0, 7.0, 2.0),  # meeting table
        (8.05, 0.1, 8.45, 1.0),  # shelf
        (10.6, 0.1, 11.9, 0.8),  # desk
        (10.8, 2.0, 11.6, 2.6),  # printer
        (0.1, 7.2, 2.0, 7.9),  # desk row
        (3.2, 5.8, 4.2, 6.6),  # desk island
        (0.1, 5.2, 0.5, 6.8),  # bookshelf
        (6.0, 5.7, 7.4, 6.5),  # desk island
        (9.0, 5.7, 10.4, 6.5),  # desk island
        (11.3, 7.0, 11.9, 7.9),  # cabinet
    ]
    starts: tuple[Pose2D, ...] = (
        (1.0, 4.0, 0.0),
        (11.0, 4.0, 2.9),
        (6.0, 2.6, 1.5708),
        (2.0, 6.2, -1.5708),
        (8.2, 6.1, 0.8),
    )
    routes = (
        np.array([[0.6, 4.0], [11.4, 4.0]]),
        np.array([[6.0, 4.0], [6.0, 2.5], [7.5, 2.5], [7.5, 0.55], [4.5, 0.55], [4.5, 2.5], [6.0, 2.5]]),
        np.array([[8.5, 4.0], [8.5, 5.2], [10.8, 5.2], [10.8, 6.9], [8.2, 7.2], [8.5, 5.2]]),
    )
    return World("office", w, h, np.array(boxes, dtype=np.float64), starts, routes)


def _furnish(x0: float, y0: float, x1: float, y1: float, far_top: bool) -> list[Box]:
    """Desks against the far wall, a table in the middle, a cabinet on the left wall near the door."""
    cx, cy = round((x0 + x1) / 2 * 20) / 20, round((y0 + y1) / 2 * 20) / 20
    if far_top:
        desks = [(x0, y1 - 0.7, x0 + 1.6, y1), (x1 - 1.6, y1 - 0.7, x1, y1)]
        cab = (x0, y0 + 1.2, x0 + 0.5, y0 + 2.4)
    else:
        desks = [(x0, y0, x0 + 1.6, y0 + 0.7), (x1 - 1.6, y0, x1, y0 + 0.7)]
        cab = (x0, y1 - 2.4, x0 + 0.5, y1 - 1.2)
    table = (cx - 0.8, cy - 0.5, cx + 0.8, cy + 0.5)
    return [*desks, table, cab]


def building() -> World:
    """About 30 x 20 m: an east-west and a north-south corridor crossing, twelve rooms, long corridors."""
    w, h = 30.0, 20.0
    boxes = _outer(w, h)
    # main corridor y 9.0..11.0, cross corridor x 14.0..16.0
    boxes += _wall_h(8.9, 0.1, 13.9, [(1.85, 2.85), (6.5, 7.5), (11.1, 12.1)])
    boxes += _wall_h(8.9, 16.1, 29.9, [(17.9, 18.9), (22.5, 23.5), (27.1, 28.1)])
    boxes += _wall_h(11.0, 0.1, 13.9, [(1.85, 2.85), (6.5, 7.5), (11.1, 12.1)])
    boxes += _wall_h(11.0, 16.1, 29.9, [(17.9, 18.9), (22.5, 23.5), (27.1, 28.1)])
    boxes += _wall_v(13.9, 0.1, 9.0, [(3.0, 4.0)])
    boxes += _wall_v(13.9, 11.0, 19.9, [(15.5, 16.5)])
    boxes += _wall_v(16.0, 0.1, 9.0, [(5.0, 6.0)])
    boxes += _wall_v(16.0, 11.0, 19.9, [(13.5, 14.5)])
    # room partitions
    boxes += _wall_v(4.6, 0.1, 8.9, [(1.0, 2.0)])
    boxes += _wall_v(9.25, 0.1, 8.9)
    boxes += _wall_v(4.6, 11.1, 19.9)
    boxes += _wall_v(9.25, 11.1, 19.9)
    boxes += _wall_v(20.65, 0.1, 8.9)
    boxes += _wall_v(25.25, 0.1, 8.9)
    boxes += _wall_v(20.65, 11.1, 19.9)
    boxes += _wall_v(25.25, 11.1, 19.9, [(17.5, 18.5)])
    for xa, xb in ((0.1, 4.6), (4.7, 9.25), (9.35, 13.9), (16.1, 20.65), (20.75, 25.25), (25.35, 29.9)):
        boxes += _furnish(xa, 0.1, xb, 8.9, far_top=False)
        boxes += _furnish(xa, 11.1, xb, 19.9, far_top=True)
    starts: tuple[Pose2D, ...] = (
        (2.0, 10.0, 0.0),
        (28.0, 10.0, 3.0),
        (15.0, 2.0, 1.5708),
        (15.0, 18.0, -1.5708),
        (7.0, 13.5, -0.8),
        (23.0, 6.0, 2.4),
        (15.0, 10.0, 0.8),
    )
    routes = (
        np.array([[0.6, 10.0], [29.4, 10.0]]),
        np.array([[15.0, 0.6], [15.0, 19.4]]),
        np.array([[7.0, 10.4], [7.0, 6.5]]),
        np.array([[23.0, 9.6], [23.0, 14.0]]),
    )
    return World("building", w, h, np.array(boxes, dtype=np.float64), starts, routes)


def rooms() -> World:
    """About 12 x 8 m: three identical rooms on each side of an east-west corridor, repeating every 4 m.

    Only the outer walls tell one room from the next: the hard case for placing robots without start poses.
    """
    w, h = 12.0, 8.0
    boxes = _outer(w, h)
    # corridor 3.4..4.6 m; every room has its door 1.5..2.4 m from its west wall
    boxes += _wall_h(3.3, 0.1, 11.9, [(x + 1.5, x + 2.4) for x in (0.0, 4.0, 8.0)])
    boxes += _wall_h(4.6, 0.1, 11.9, [(x + 1.5, x + 2.4) for x in (0.0, 4.0, 8.0)])
    for x in (3.95, 7.95):
        boxes += _wall_v(x, 0.1, 3.3)
        boxes += _wall_v(x, 4.7, 7.9)
    for x0 in (0.0, 4.0, 8.0):
        boxes += [
            (x0 + 0.1, 0.1, x0 + 1.3, 0.7),  # desk against the south wall
            (x0 + 2.4, 1.4, x0 + 3.2, 2.0),  # table
            (x0 + 0.1, 7.3, x0 + 1.3, 7.9),  # desk against the north wall
            (x0 + 2.4, 5.9, x0 + 3.2, 6.5),  # table
        ]
    starts: tuple[Pose2D, ...] = ((2.0, 4.0, 0.0), (6.0, 4.0, 0.0), (10.0, 4.0, 0.0))
    routes = (np.array([[0.6, 4.0], [11.4, 4.0]]),)
    return World("rooms", w, h, np.array(boxes, dtype=np.float64), starts, routes)


CAMPUS_GLASS_ROOMS = {(0, 2), (0, 5), (2, 1), (3, 6)}  # (band, room): rooms with a glass corridor wall
_CAMPUS_SPANS = ((0.1, 7.3), (7.3, 14.5), (14.5, 21.7), (21.7, 28.9))
CAMPUS_SPANS = _CAMPUS_SPANS + tuple((x0 + 31.0, x1 + 31.0) for x0, x1 in _CAMPUS_SPANS)
# bands of rooms: (y0, y1 inside the room, y of the corridor wall's bottom, corridor above the room)
CAMPUS_BANDS = (
    (0.1, 8.9, 8.9, True),
    (11.1, 19.95, 11.0, False),
    (20.05, 28.9, 28.9, True),
    (31.1, 39.9, 31.0, False),
)


def _chairs(cx: float, cy: float) -> list[tuple[float, float, float]]:
    """Four chairs round a table centred at (cx, cy): four legs each, 2.5 cm thick, 0.4 m apart."""
    legs = []
    for sx, sy in ((-0.35, -0.85), (0.35, -0.85), (-0.35, 0.85), (0.35, 0.85)):
        for lx, ly in ((-0.2, -0.2), (0.2, -0.2), (-0.2, 0.2), (0.2, 0.2)):
            legs.append((cx + sx + lx, cy + sy + ly, 0.025))
    return legs


def _campus_rooms() -> tuple[list[Box], list[Box], list[tuple[float, float, float]]]:
    """The 32 rooms' corridor walls (some glass), partitions, furniture and chairs."""
    boxes: list[Box] = []
    glass: list[Box] = []
    legs: list[tuple[float, float, float]] = []
    for band, (ya, yb, wall_y, corridor_above) in enumerate(CAMPUS_BANDS):
        for room, (xa, xb) in enumerate(CAMPUS_SPANS):
            door = (xa + 2.0, xa + 3.0)
            wall = _wall_h(wall_y, xa, xb, [door])
            (glass if (band, room) in CAMPUS_GLASS_ROOMS else boxes).extend(wall)
            if room not in (3, 7):  # a partition on the room's east side (the last ones meet corridors)
                boxes += _wall_v(xb - 0.05, ya, yb)
            x0 = xa if room in (0, 4) else xa + 0.05  # inside the outer wall or the partitions
            x1 = xb if room in (3, 7) else xb - 0.05
            boxes += _furnish(x0, ya, x1, yb, far_top=not corridor_above)
            cx, cy = round((x0 + x1) / 2 * 20) / 20, round((ya + yb) / 2 * 20) / 20
            legs += _chairs(cx, cy)
    return boxes, glass, legs


def campus() -> World:
    """About 60 x 40 m: two 60 m east-west corridors (longer than a SICK's reliable 30 m), a north-south one
    crossing both, 32 rooms with furniture and chairs, four of them behind glass, benches in the corridors."""
    w, h = 60.0, 40.0
    boxes = _outer(w, h)
    boxes += _wall_v(28.9, 0.1, 8.9) + _wall_v(31.0, 0.1, 8.9)
    boxes += _wall_v(28.9, 11.1, 28.9) + _wall_v(31.0, 11.1, 28.9)
    boxes += _wall_v(28.9, 31.1, 39.9) + _wall_v(31.0, 31.1, 39.9)
    boxes += _wall_h(19.95, 0.1, 28.9) + _wall_h(19.95, 31.1, 59.9)
    boxes += [(29.0, 30.0 - 9.0, 29.4, 30.0 - 7.8)]  # a bench in the north-south corridor
    boxes += [(43.0, 9.0, 44.2, 9.35), (12.0, 30.65, 13.2, 31.0)]  # benches in the long corridors
    rooms, glass, legs = _campus_rooms()
    boxes += rooms
    starts: tuple[Pose2D, ...] = (
        (4.0, 10.0, 0.0),
        (30.0, 14.0, -1.5708),
        (56.0, 30.0, 3.0),
        (30.0, 36.0, -1.5708),
        (15.0, 30.0, 0.0),
        (45.0, 10.0, 3.0),
        (30.0, 25.0, 0.8),
    )
    routes = (
        np.array([[0.6, 10.0], [59.4, 10.0]]),
        np.array([[0.6, 30.0], [59.4, 30.0]]),
        np.array([[30.4, 0.6], [30.4, 39.4]]),
        np.array([[17.0, 10.0], [17.0, 6.0], [19.5, 6.0], [17.0, 6.0]]),
    )
    return World(
        "campus",
        w,
        h,
        np.array(boxes, dtype=np.float64),
        starts,
        routes,
        np.array(glass, dtype=np.float64).reshape(-1, 4),
        np.array(legs, dtype=np.float64).reshape(-1, 3),
    )


WORLDS = {"office": office, "building": building, "rooms": rooms, "campus": campus}
