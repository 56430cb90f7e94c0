"""report stage: report.json, report.html, figures/*.png and session.mcap of a run."""

from __future__ import annotations

from pathlib import Path

from ..io.atomic import write_bytes, write_text
from ..model import RunResult
from .jsonreport import dumps, report_dict


def write_outputs(result: RunResult, out_dir: Path, figures: bool = True) -> None:
    """Write report.json, report.html, figures/*.png and session.mcap into ``out_dir`` (each atomically).

    ``figures=False`` writes only report.json and session.mcap: the numbers, without the slow drawing.
    """
    from ..io.export import write_session_mcap
    from .figures import all_figures
    from .html import render

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = report_dict(result)
    write_text(out_dir / "report.json", dumps(report))
    if figures:
        fraction = float(report["settings"].get("metrics", {}).get("tegm_fraction", 0.99))
        pngs = all_figures(result, fraction)
        for name, png in pngs.items():
            write_bytes(out_dir / "figures" / f"{name}.png", png)
        write_text(out_dir / "report.html", render(report, pngs))
    write_session_mcap(result, out_dir / "session.mcap")


__all__ = ["report_dict", "write_outputs"]
