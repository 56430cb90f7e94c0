"""Evidence accumulation: per world cell and robot, how often it was judged free and occupied.

Every delivered window (a crop of one robot's map at one tick, in that robot's map frame) is placed into
the world by the robot's frame and counted: a cell with occupancy ≤ 25 is one *free* judgment, ≥ 65 one
*occupied* judgment (the nav2 trinary thresholds), anything between or unknown is no judgment. The
counts are what MLIF's voting layer (paper eq. 10) averages over.

The world lattice is fixed by the resolution (cell (i, j) spans [j·res, (j+1)·res) × [i·res, (i+1)·res)),
so growing the map only pads the arrays; no cell is ever resampled twice.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence

import numpy as np

from ..model import FREE, FREE_MAX_PCT, OCCUPIED, OCCUPIED_MIN_PCT, UNKNOWN, Grid, PackedGrid, Pose2D, Window
from .geometry import WorldBox, box_of, warp_cells

FREE_MAX = FREE_MAX_PCT  # occupancy ≤ this is a free judgment (nav2's free_thresh 0.25 · 100)
OCCUPIED_MIN = (
    OCCUPIED_MIN_PCT  # occupancy ≥ this is an occupied judgment (nav2's occupied_thresh 0.65 · 100)
)
_GROW_MARGIN_CELLS = 64  # pad this much beyond what is needed so growth is rare, not once per window


class EvidenceMap:
    """The master's global map as evidence counts (implements :class:`~msotool.model.MapMerger`)."""

    def __init__(self, resolution_m: float, frames: Mapping[str, Pose2D]) -> None:
        if resolution_m <= 0:
            raise ValueError("resolution_m must be positive")
        self.resolution_m = float(resolution_m)
        self.frames: dict[str, Pose2D] = dict(frames)
        self.robots: tuple[str, ...] = tuple(self.frames)
        self._index = {r: i for i, r in enumerate(self.robots)}
        self._box: WorldBox | None = None  # the allocated block (with margins)
        self._counts = np.zeros((len(self.robots), 2, 0, 0), dtype=np.uint16)  # [robot, free/occ, H, W]
        self._known = np.zeros((0, 0), dtype=bool)
        self._occupied = np.zeros((0, 0), dtype=bool)  # judged occupied by some robot (the plain merge's)
        self._known_count = 0
        self._lo: tuple[int, int] | None = None  # world (i, j) of the lowest known cell corner
        self._hi: tuple[int, int] | None = None  # world (i, j) one past the highest known cell
        self.windows: Counter[str] = Counter()  # windows merged per robot
        self.skipped: Counter[str] = Counter()  # windows of robots without a frame (unplaced), ignored

    # --- MapMerger -----------------------------------------------------------------------------------
    def merge(self, window: Window) -> None:
        """Count one delivered window's judgments (windows of robots without a frame are skipped)."""
        self.merge_grid(window.robot, window.unpacked())

    def copy(self) -> EvidenceMap:
        """An independent snapshot (arrays copied; the frames are immutable tuples and are shared)."""
        out = EvidenceMap.__new__(EvidenceMap)
        out.resolution_m = self.resolution_m
        out.frames = dict(self.frames)
        out.robots = self.robots
        out._index = self._index
        out._box = self._box
        out._counts = self._counts.copy()
        out._known = self._known.copy()
        out._occupied = self._occupied.copy()
        out._known_count = self._known_count
        out._lo, out._hi = self._lo, self._hi
        out.windows = Counter(self.windows)
        out.skipped = Counter(self.skipped)
        return out

    def known_cells(self) -> int:
        """Cells with at least one free or occupied judgment by any robot."""
        return self._known_count

    # --- building ------------------------------------------------------------------------------------
    def merge_grid(self, robot: str, grid: Grid) -> None:
        """Count the judgments of one robot-frame grid (a window, or a whole map)."""
        k = self._index.get(robot)
        if k is None:
            self.skipped[robot] += 1
            return
        pose = self.frames[robot]
        box = box_of(grid, pose, self.resolution_m)
        self._ensure(box)
        assert self._box is not None
        patch = warp_cells(grid, pose, box)
        free = (patch >= 0) & (patch <= FREE_MAX)
        occ = patch >= OCCUPIED_MIN
        known = free | occ
        rows = np.flatnonzero(known.any(axis=1))
        if not len(rows):
            return
        cols = np.flatnonzero(known.any(axis=0))
        self.windows[robot] += 1
        if self._counts.dtype == np.uint16 and self.windows[robot] >= np.iinfo(np.uint16).max:
            self._counts = self._counts.astype(np.uint32)  # a count can grow by at most one per window
        # only the known cells' box is counted: most of a long-range lidar's window is unknown
        lo = (box.i0 + int(rows[0]), box.j0 + int(cols[0]))
        hi = (box.i0 + int(rows[-1]) + 1, box.j0 + int(cols[-1]) + 1)
        inner = WorldBox(lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1], self.resolution_m)
        rs, cs = inner.slices_in(self._box)
        in_patch = inner.slices_in(box)
        free, occ, known = free[in_patch], occ[in_patch], known[in_patch]
        self._counts[k, 0, rs, cs] += free
        self._counts[k, 1, rs, cs] += occ
        region = self._known[rs, cs]
        self._known_count += int(np.count_nonzero(known & ~region))
        region |= known
        self._occupied[rs, cs] |= occ
        if self._lo is None or self._hi is None:
            self._lo, self._hi = lo, hi
        else:
            self._lo = (min(self._lo[0], lo[0]), min(self._lo[1], lo[1]))
            self._hi = (max(self._hi[0], hi[0]), max(self._hi[1], hi[1]))

    def _ensure(self, box: WorldBox) -> None:
        """Grow the allocated block (by padding) so that it contains ``box``."""
        cur = self._box
        if cur is not None and (
            box.i0 >= cur.i0
            and box.j0 >= cur.j0
            and box.i0 + box.height <= cur.i0 + cur.height
            and box.j0 + box.width <= cur.j0 + cur.width
        ):
            return
        m = _GROW_MARGIN_CELLS
        want = WorldBox(box.i0 - m, box.j0 - m, box.height + 2 * m, box.width + 2 * m, self.resolution_m)
        new = want if cur is None else cur.union(want)
        counts = np.zeros((len(self.robots), 2, new.height, new.width), dtype=self._counts.dtype)
        known = np.zeros((new.height, new.width), dtype=bool)
        occupied = np.zeros((new.height, new.width), dtype=bool)
        if cur is not None:
            rs, cs = cur.slices_in(new)
            counts[:, :, rs, cs] = self._counts
            known[rs, cs] = self._known
            occupied[rs, cs] = self._occupied
        self._box, self._counts, self._known, self._occupied = new, counts, known, occupied

    # --- reading -------------------------------------------------------------------------------------
    def box(self) -> WorldBox | None:
        """The world box of the known cells (None while nothing is known)."""
        if self._lo is None or self._hi is None:
            return None
        (i0, j0), (i1, j1) = self._lo, self._hi
        return WorldBox(i0, j0, i1 - i0, j1 - j0, self.resolution_m)

    def counts(self) -> tuple[WorldBox, np.ndarray]:
        """The known box and the counts over it: [robot, 0 free / 1 occupied, H, W] (a copy)."""
        box = self.box()
        if box is None or self._box is None:
            empty = WorldBox(0, 0, 1, 1, self.resolution_m)
            return empty, np.zeros((len(self.robots), 2, 1, 1), dtype=np.uint32)
        rs, cs = box.slices_in(self._box)
        return box, self._counts[:, :, rs, cs].astype(np.uint32)

    def to_grid(self) -> Grid:
        """The plain merged map over the known box: occupied if any robot ever judged the cell occupied,
        else free if any judged it free, else unknown (what a naive merge does: occupied wins)."""
        box = self.box()
        if box is None or self._box is None:
            box, c = self.counts()
            return Grid(plain_cells(c), box.resolution, box.origin)
        # plain_cells of the counts, from what merging kept of them (every robot's counts, copied and
        # reduced per snapshot, were most of map_growth's time)
        rs, cs = box.slices_in(self._box)
        cells = np.where(self._known[rs, cs], np.int8(FREE), np.int8(UNKNOWN))
        cells[self._occupied[rs, cs]] = OCCUPIED
        return Grid(cells, box.resolution, box.origin)

    def judgments(self) -> tuple[WorldBox, np.ndarray]:
        """Each robot's own judgment of each cell, int8 [robot, H, W]: 1 occupied, 0 free, -1 none.

        A robot's judgment is the majority of its own counts (eq. 10 over its updates); a robot whose
        counts tie abstains (-1), leaving the decision to the other robots.
        """
        box, c = self.counts()
        return box, robot_judgments(c)


def plain_cells(counts: np.ndarray) -> np.ndarray:
    """Occupied-wins merge of counts [robot, 2, H, W] → int8 cells."""
    occ = (counts[:, 1] > 0).any(axis=0)
    free = (counts[:, 0] > 0).any(axis=0)
    out = np.full(occ.shape, UNKNOWN, dtype=np.int8)
    out[free] = FREE
    out[occ] = OCCUPIED
    return out


def robot_judgments(counts: np.ndarray) -> np.ndarray:
    """Per-robot majority of its own free/occupied counts: int8 [robot, H, W] (1 occ, 0 free, -1 none)."""
    free, occ = counts[:, 0].astype(np.int64), counts[:, 1].astype(np.int64)
    out = np.full(free.shape, -1, dtype=np.int8)
    out[free > occ] = 0
    out[occ > free] = 1
    return out


def disagreements(judgments: np.ndarray) -> int:
    """Cells one robot judges occupied and another free (each by its own majority), of judgments
    [robot, H, W] as :meth:`EvidenceMap.judgments` gives them."""
    return int(np.count_nonzero((judgments == 1).any(axis=0) & (judgments == 0).any(axis=0)))


def map_growth(
    delivered: Sequence[Window], resolution_m: float, frames: Mapping[str, Pose2D], every_s: float
) -> tuple[tuple[float, PackedGrid], ...]:
    """The map the delivered windows made as they arrived: (t_s, plain merged grid), at most one snapshot
    per ``every_s`` of session time and one after the last window (for playback, not for scoring).

    The snapshots are kept packed: one whole global map every ``every_s`` grew with the session's length
    (about 290 MB for an hour of office3), and only session.mcap's export reads them, one at a time."""
    acc = EvidenceMap(resolution_m, frames)
    out: list[tuple[float, PackedGrid]] = []
    for k, w in enumerate(delivered):
        acc.merge(w)
        last = k == len(delivered) - 1
        if (last or not out or w.t_s - out[-1][0] >= every_s) and acc.known_cells():
            g = acc.to_grid()
            packed = PackedGrid(PackedGrid.pack(g.cells), (g.height, g.width), g.resolution, g.origin)
            out.append((float(w.t_s), packed))
    return tuple(out)
