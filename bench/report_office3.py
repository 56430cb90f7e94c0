"""Report stage on a real run: metrics, how long the outputs take to write, and how big they are.

Also scores each robot's own map against the reference with ``evaluate --align`` (the frame it finds
should be the robot's initial pose).

    python3 bench/report_office3.py [SESSION_DIR]     (default sample_logs/office3)
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

from msotool import config, pipeline
from msotool.io.recordings import open_session
from msotool.metrics import evaluate_maps
from msotool.report import report_dict, write_outputs


def main(session_dir: str) -> None:
    settings = config.load()
    session = open_session([session_dir], settings)
    t = time.perf_counter()
    result = pipeline.run(session, settings)
    print(f"pipeline.run: {time.perf_counter() - t:.1f} s")
    rep = report_dict(result)
    for k, v in rep["metrics"].items():
        print(f"  {k:20s} {'null' if v is None else f'{v:.4f}'}")
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        write_outputs(result, Path(d))
        print(f"write_outputs: {time.perf_counter() - t:.1f} s")
        for p in sorted(Path(d).rglob("*")):
            if p.is_file():
                print(f"  {p.relative_to(d)!s:28s} {p.stat().st_size / 1024:8.1f} KiB")
    if session.reference is None:
        return
    known = session.initial_poses or {}
    for name, r in sorted(result.robots.items()):
        t = time.perf_counter()
        out = evaluate_maps(r.grid, session.reference, align=True)
        al = out["alignment"]
        found = al.get("correction") if isinstance(al, dict) else None
        print(
            f"evaluate --align {name}: frame found {found and [round(v, 3) for v in found]}, "
            f"initial pose {known.get(name)}, StS {out['metrics']['sts']:.3f} "  # type: ignore[index]
            f"({time.perf_counter() - t:.1f} s)"
        )


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "sample_logs/office3")
