"""report stage: report.json, report.html, figures/*.png and session.mcap of a run."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ..io.atomic import write_bytes, write_text
from ..model import RunResult
from ..timing import Stopwatch
from .jsonreport import dumps, report_dict


def write_outputs(
    result: RunResult, out_dir: Path, figures: bool = True, clock: Stopwatch | None = None
) -> RunResult:
    """Write figures/*.png, session.mcap, report.json and report.html into ``out_dir`` (each atomically).

    ``figures=False`` writes only report.json and session.mcap: the numbers, without the slow drawing.
    The report comes last so that, given the command's ``clock``, its ``timings_s`` hold the ``figures``
    and ``writing`` laps too; returns the result with them. Without a clock the timings are the result's
    (same result, same bytes).
    """
    from ..io.export import write_session_mcap

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pngs: dict[str, bytes] = {}
    if figures:
        from .figures import all_figures  # matplotlib: imported only when figures are drawn

        pngs = all_figures(result, float(result.settings.metrics.tegm_fraction))
        for name, png in pngs.items():
            write_bytes(out_dir / "figures" / f"{name}.png", png)
        if clock is not None:
            clock.lap("figures")
    write_session_mcap(result, out_dir / "session.mcap")
    if clock is not None:
        clock.lap("writing")
        result = replace(result, timings_s=clock.timings())
    report = report_dict(result)
    write_text(out_dir / "report.json", dumps(report))
    if figures:
        from .html import render

        write_text(out_dir / "report.html", render(report, pngs))
    return result


__all__ = ["report_dict", "write_outputs"]
