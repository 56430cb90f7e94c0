"""The drift correction across robots (``merging.correct_drift``): what it does to the merged map and paths.

Per session (a folder ``msotool run`` takes; for the real CSAIL splits, ``msotool convert carmen`` then
``msotool split`` as docs/datasets.md shows), prints:

- MSO's merged map without and with the correction: StS, FPR, occupied precision and recall against the
  session's reference map, and the links the graph kept;
- each robot's fused path in the world against its ground truth (RMS, m, at the ground truth's stamps),
  as placed by its frame and after the correction; the correction's largest shift.

Run: ``python3 bench/drift_across_robots.py SESSION [SESSION ...] [--set key=value ...]`` (about a
minute per real session on 2 cores).
"""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import replace

import numpy as np

from msotool import config, pipeline
from msotool.io.recordings import open_session
from msotool.model import Trajectory


def _rms(stamps: np.ndarray, xy: np.ndarray, truth: Trajectory) -> float:
    """RMS distance (m) of the path from the ground truth at the truth's stamps (nearest pose, 50 ms)."""
    i = np.searchsorted(stamps, truth.stamps).clip(0, len(stamps) - 1)
    ok = np.abs(stamps[i] - truth.stamps) < 0.05
    d = np.hypot(xy[i][ok, 0] - truth.x[ok], xy[i][ok, 1] - truth.y[ok])
    return float(np.sqrt(np.mean(d**2))) if ok.any() else float("nan")


def _paths(path: str, settings: config.Settings) -> list[str]:
    """Per robot: its path's error before → after the correction, and the correction's largest shift."""
    session = open_session([path], settings)
    warnings: Counter[str] = Counter()
    kept = {n: pipeline.keep(log, session.start_ns) for n, log in session.robots.items()}
    acquired = pipeline.acquire_all(session, settings, warnings)
    placed = pipeline.estimate_frames(session, settings, acquired, None, warnings).placed
    _, corrected = pipeline.drift_corrected(session, settings, acquired, placed, warnings)
    rows = []
    for n in sorted(placed):
        truth = kept[n].ground_truth
        if truth is None:
            continue
        before = acquired[n].ekf.in_frame(placed[n])
        a = _rms(before.stamps, np.column_stack([before.x, before.y]), truth)
        b = _rms(before.stamps, corrected[n].xy, truth)
        shift = float(np.hypot(*(corrected[n].xy - before.xy).T).max(initial=0.0))
        rows.append(f"{n} {a:.3f} -> {b:.3f} m (largest shift {shift:.3f} m)")
    return rows


def _maps(path: str, settings: config.Settings) -> list[str]:
    rows = []
    for on in (False, True):
        s = replace(settings, merging=replace(settings.merging, correct_drift=on))
        result = pipeline.run(open_session([path], s), s)
        m = result.metrics
        links = sum(v for k, v in result.warnings.items() if k.startswith("merging: drift corrected"))
        rows.append(
            f"{'with' if on else 'without':7s}: StS {m['sts']:.4f}  FPR {m['fpr']:.4f}  "
            f"precision {m['occupied_precision']:.3f}  recall {m['occupied_recall']:.3f}  links {links}"
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sessions", nargs="+")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    settings = config.load([], args.set)
    for path in args.sessions:
        print(f"== {path}")
        for row in [*_maps(path, settings), "paths in the world against the ground truth:"]:
            print("  " + row)
        for row in _paths(path, settings):
            print("    " + row)


if __name__ == "__main__":
    main()
