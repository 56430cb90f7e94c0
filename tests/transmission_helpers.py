"""Helpers for the transmission tests: a small real MapMerger and window factories."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from msotool.model import Grid, Window


class SetMap:
    """A real (if tiny) MapMerger: the set of (robot, t_s) windows merged; known cells = its size."""

    def __init__(self, items: Iterable[tuple[str, float]] = ()) -> None:
        self.items: set[tuple[str, float]] = set(items)
        self.copies = 0  # how many snapshots were taken of this map

    def merge(self, window: Window) -> None:
        self.items.add((window.robot, round(window.t_s, 9)))

    def copy(self) -> SetMap:
        self.copies += 1
        return SetMap(self.items)

    def known_cells(self) -> int:
        return len(self.items)


_GRID = Grid(np.zeros((2, 2), dtype=np.int8), 0.05)


def windows_for(
    robots: Sequence[str], end_s: float, period_s: float = 1.0, nbytes: int = 100, full_nbytes: int = 1000
) -> dict[str, tuple[Window, ...]]:
    """One window per tick in [0, end_s] for each robot (the full map grows by ``full_nbytes`` a tick)."""
    ticks = np.arange(0.0, end_s + 1e-9, period_s)
    return {
        r: tuple(
            Window(r, float(t), _GRID, (0.0, 0.0, 0.0), nbytes, full_nbytes * (k + 1))
            for k, t in enumerate(ticks)
        )
        for r in robots
    }
