"""report stage: report.json, report.html, figures/*.png and session.mcap of a run."""

from __future__ import annotations

import multiprocessing
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace
from pathlib import Path
from typing import Any, ClassVar

from ..io.atomic import write_bytes, write_text
from ..model import RunResult
from ..timing import Stopwatch


def report_dict(result: RunResult) -> dict[str, Any]:
    """The report of a run as JSON data (:func:`jsonreport.report_dict`; imported on first use: it
    needs the metrics, and so scipy's image modules, which a run needs only after acquisition)."""
    from .jsonreport import report_dict as made

    return made(result)


# the figures in two groups of about the same drawing time, one per drawing process (CPU s, office3 /
# building7 / the CSAIL split: maps 0.45 / 0.49 / 0.98, robots 0.30 / 1.05 / 0.65, timeline 0.14 / 0.18 /
# 0.13; layers 0.60 / 0.51 / 0.86, trajectories 0.19 / 0.28 / 0.41, coverage 0.14 / 0.13 / 0.13)
GROUPS = (("maps", "robots", "timeline"), ("layers", "trajectories", "coverage"))
PAGE_ORDER = ("global", "reference", "compare", "trajectories", "robots", "coverage", "timeline", "layers")


def draw_figures(result: RunResult, out_dir: Path, only: Sequence[str] | None = None) -> dict[str, bytes]:
    """Draw every figure of a run (``only``: those of these groups, see ``figures.FIGURES``) and write
    it to ``out_dir/figures/<name>.png``; returns them by name."""
    from .figures import all_figures  # matplotlib: imported only when figures are drawn

    pngs = all_figures(result, float(result.settings.metrics.tegm_fraction), only=only)
    for name, png in pngs.items():
        write_bytes(Path(out_dir) / "figures" / f"{name}.png", png)
    return pngs


def _load_figures() -> None:
    """Import what drawing needs (matplotlib and the figures' code: about a second of CPU)."""
    from . import figures  # noqa: F401


class FiguresApart:
    """The figures drawn in processes of their own while this one writes the rest (two cores, one run):
    two, each drawing one of the GROUPS, so that the three processes share both cores once
    acquisition is over.

    The processes come from the fork server (the acquisition workers' when they ran: no fork of this
    process's threads); each gets the result pickled (about a megabyte). Drawing is deterministic, so
    their PNGs are the ones :func:`draw_figures` would make here, byte for byte. If a process dies, its
    figures are drawn here instead; an error while drawing is raised here as it would be.
    """

    _ready: ClassVar[list[ProcessPoolExecutor]] = []  # drawing processes started ahead (:meth:`start`)

    def __init__(self, result: RunResult, out_dir: Path) -> None:
        self._result, self._out_dir = result, Path(out_dir)
        self._pools = FiguresApart._ready or [_drawing_pool() for _ in GROUPS]
        FiguresApart._ready = []
        self._futures: list[Future[dict[str, bytes]]] = []
        for i, group in enumerate(GROUPS):
            try:
                future = self._pools[i].submit(draw_figures, result, self._out_dir, group)
            except BrokenProcessPool:  # the process started ahead died: a new one
                self._pools[i] = _drawing_pool()
                future = self._pools[i].submit(draw_figures, result, self._out_dir, group)
            self._futures.append(future)

    @classmethod
    def start(cls) -> None:
        """Start the drawing processes now, importing matplotlib, for the next run's figures: called
        where a core is idle (an acquisition worker with no robot left), it takes that import off the
        run's critical path. Nothing where :meth:`available` says no, or if they are started already."""
        if not cls._ready and cls.available():
            cls._ready = [_drawing_pool() for _ in GROUPS]
            for pool in cls._ready:
                pool.submit(_load_figures)

    def wait(self) -> dict[str, bytes]:
        """The figures by name (in the page's order), once written."""
        pngs: dict[str, bytes] = {}
        try:
            for future, group in zip(self._futures, GROUPS, strict=True):
                try:
                    pngs |= future.result()
                except BrokenProcessPool:
                    pngs |= draw_figures(self._result, self._out_dir, group)
        finally:
            self.close()
        return {n: pngs[n] for n in PAGE_ORDER if n in pngs}

    def close(self) -> None:
        """Wait for the processes to end, whatever they did (the folder they write into is about to go)."""
        for pool in self._pools:
            pool.shutdown(wait=True, cancel_futures=True)

    @staticmethod
    def available() -> bool:
        """Whether a fork server can be had here (POSIX) and a second core to draw on."""
        from ..workers import usable_cores

        return usable_cores() > 1 and "forkserver" in multiprocessing.get_all_start_methods()


def _drawing_pool() -> ProcessPoolExecutor:
    return ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("forkserver"))


def write_outputs(
    result: RunResult,
    out_dir: Path,
    figures: bool = True,
    clock: Stopwatch | None = None,
    apart: FiguresApart | None = None,
) -> RunResult:
    """Write figures/*.png, session.mcap, report.json and report.html into ``out_dir`` (each atomically).

    ``figures=False`` writes only report.json and session.mcap: the numbers, without the slow drawing.
    ``apart``: the figures already being drawn in another process (:class:`FiguresApart`), waited for
    after session.mcap; the ``figures`` lap is then the wait. The report comes last so that, given the
    command's ``clock``, its ``timings_s`` hold the ``figures`` and ``writing`` laps too; returns the
    result with them. Without a clock the timings are the result's (same result, same bytes).
    """
    from ..io.export import write_session_mcap

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pngs: dict[str, bytes] = {}
    if figures and apart is None:
        pngs = draw_figures(result, out_dir)
        if clock is not None:
            clock.lap("figures")
    write_session_mcap(result, out_dir / "session.mcap")
    if clock is not None:
        clock.lap("writing")
    if figures and apart is not None:
        from .html import prepare

        prepare()  # while the figures are drawn: this process has nothing else to do
        pngs = apart.wait()
        if clock is not None:
            clock.lap("figures")
    if clock is not None:
        result = replace(result, timings_s=clock.timings())
    from .jsonreport import dumps

    report = report_dict(result)
    write_text(out_dir / "report.json", dumps(report))
    if figures:
        from .html import render

        write_text(out_dir / "report.html", render(report, pngs))
    return result


__all__ = ["FiguresApart", "draw_figures", "report_dict", "write_outputs"]
