"""Wall-clock stage laps that add up to the wall time of the whole command.

Each lap runs from the end of the previous one, so nothing between two stages goes uncounted.
"""

from __future__ import annotations

import time

STARTED = time.perf_counter()  # when msotool was first imported: the start of a command's "import" lap


class Stopwatch:
    """Contiguous laps by stage name (a repeated name adds up)."""

    def __init__(self, start: float | None = None) -> None:
        self.start = time.perf_counter() if start is None else start
        self._last = self.start
        self.laps: dict[str, float] = {}

    @classmethod
    def carry_on(cls, timings: dict[str, float]) -> Stopwatch:
        """A stopwatch going on from finished ``timings`` (their laps kept, ``total`` ending now)."""
        laps = {k: v for k, v in timings.items() if k != "total"}
        clock = cls(time.perf_counter() - timings.get("total", sum(laps.values())))
        clock.laps = laps
        return clock

    def lap(self, name: str) -> float:
        """Close the lap ``name`` now; returns its length (s)."""
        now = time.perf_counter()
        dt = now - self._last
        self.laps[name] = self.laps.get(name, 0.0) + dt
        self._last = now
        return dt

    def timings(self) -> dict[str, float]:
        """The laps so far and their ``total`` (the wall time since ``start`` up to the last lap)."""
        return {**self.laps, "total": self._last - self.start}
