"""What a run holds in memory, stage by stage: tracemalloc in one process (one acquisition worker).

Prints the traced memory after reading, after the run and after writing, with the bytes of the arrays each
part holds: every robot's recording as read (scans, odometry, ground truth, recorded maps packed) and what
the run made of it. Run it on sessions of two lengths to see what grows per minute, e.g. on
``/tmp/sim900`` and ``/tmp/sim1800`` made by ``msotool simulate office3 --duration S -o DIR``.
"""

from __future__ import annotations

import argparse
import gc
import tempfile
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

from msotool import config, pipeline
from msotool.io.recordings import open_session
from msotool.model import PackedGrid

MB = 1e6


def held(obj: Any, seen: set[int] | None = None) -> int:
    """Bytes of the arrays, packed grids and bytes reachable from ``obj`` (each buffer counted once)."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        base = obj
        while isinstance(base.base, np.ndarray):
            base = base.base
        if base is not obj and id(base) in seen:
            return 0
        seen.add(id(base))
        return int(base.nbytes)
    if isinstance(obj, PackedGrid):
        return len(obj.__getstate__()[0])
    if isinstance(obj, (bytes, bytearray)):
        return len(obj)
    if isinstance(obj, dict):
        return sum(held(v, seen) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(held(v, seen) for v in obj)
    fields = getattr(obj, "__dataclass_fields__", None)
    return sum(held(getattr(obj, f), seen) for f in fields) if fields else 0


def traced(label: str) -> None:
    gc.collect()
    now, peak = tracemalloc.get_traced_memory()
    print(f"{label:12s} traced {now / MB:7.1f} MB   peak during it {peak / MB:7.1f} MB", flush=True)
    tracemalloc.reset_peak()


def parts(label: str, obj: Any, names: tuple[str, ...]) -> None:
    print(f"  {label}: " + ", ".join(f"{n} {held(getattr(obj, n)) / MB:.2f}" for n in names) + " MB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("session")
    args = ap.parse_args()
    tracemalloc.start()
    settings = config.for_run([args.session], files=[], overrides=[])
    session = open_session([args.session], settings)
    traced("read")
    for n, log in sorted(session.robots.items()):
        parts(f"recording {n}", log, ("scans", "odom", "ground_truth", "laser_odom", "maps"))
    result = pipeline.run(session, settings, workers=1, release_recordings=True)
    traced("run")
    print(f"  session after the run: {held(session) / MB:.2f} MB")
    for n, r in sorted(result.robots.items()):
        parts(f"robot {n}", r, ("ekf", "odom", "laser", "ground_truth", "grid", "scan_log"))
    parts("global", result, ("global_grid", "growth", "layers", "transmission"))
    print(f"  transmission events: {len(result.transmission.events)}")
    with tempfile.TemporaryDirectory() as d:
        pipeline.write_run(result, Path(d) / "out", force=True)
        traced("write")


if __name__ == "__main__":
    main()
