"""Merging stage on a session's recorded maps: frames, evidence speed, MLIF vs KIPM/UIPM (StS, FPR, traces).

Windows are the robots' own recorded /map messages cropped to 6 m around the robot (pose from ground
truth, moved into the robot's map frame), i.e. what the acquisition stage would send with
``map_source: recorded``, merged with every window delivered (no DSCT losses).

    python3 bench/merging_office3.py [SESSION_DIR]     (default sample_logs/office3)
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from msotool.acquisition.mapping import crop_grid
from msotool.config import LayerSettings, MergingSettings
from msotool.io.recordings import open_session
from msotool.merging import EvidenceMap, apply_mlif, frame_errors, kipm, resolve_frames, uipm
from msotool.metrics.maps import fpr, occupied_off_reference, sts
from msotool.model import Frame, Grid, Window
from msotool.se2 import compose, invert


def main(session_dir: str) -> None:
    s = open_session([session_dir])
    assert s.initial_poses is not None and s.reference is not None
    truth = s.initial_poses
    grids = {r: log.maps[-1].grid for r, log in s.robots.items() if log.maps}
    windows: list[Window] = []
    paths: dict[str, np.ndarray] = {}
    for r, log in s.robots.items():
        gt = log.ground_truth
        assert gt is not None
        paths[r] = np.column_stack([gt.x, gt.y])
        to_map = invert(truth[r])
        for m in log.maps:
            i = int(np.clip(np.searchsorted(gt.stamps, m.stamp), 0, len(gt) - 1))
            x, y, _ = compose(to_map, (float(gt.x[i]), float(gt.y[i]), float(gt.yaw[i])))
            g = crop_grid(m.grid, x, y, 6.0)
            t_s = m.stamp - s.start_ns * 1e-9
            windows.append(Window(r, t_s, g, (x, y, 0.0), g.cells.size, m.grid.cells.size))
    windows.sort(key=lambda w: w.t_s)
    seeds = np.concatenate(list(paths.values()))

    t = time.perf_counter()
    est = resolve_frames(grids, {}, MergingSettings(frames="estimated"))
    t_frames = time.perf_counter() - t
    anchor = next(r for r, f in est.items() if f.placed and f.confidence == 1.0)
    print(f"frames (estimated, {t_frames:.1f} s, anchor {anchor}):")
    for r, (dm, ddeg) in frame_errors(est, truth, anchor).items():
        print(f"  {r}: {est[r].source} ω={est[r].confidence:.3f}  error {dm:.3f} m {ddeg:.2f}°")
    for r, f in est.items():
        if not f.placed:
            print(f"  {r}: unplaced (best ω {f.confidence:.3f})")

    known = {r: Frame(p, "known", 1.0) for r, p in truth.items()}
    ev = EvidenceMap(0.05, truth)
    t = time.perf_counter()
    for w in windows:
        ev.merge(w)
    t_merge = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(20):
        ev.copy()
    t_copy = (time.perf_counter() - t) / 20
    each_ms = t_merge / len(windows) * 1e3
    print(
        f"evidence: {len(windows)} windows in {t_merge * 1e3:.0f} ms ({each_ms:.2f} ms each), "
        f"copy {t_copy * 1e3:.2f} ms, known {ev.known_cells()} cells"
    )

    rows: list[tuple[str, Grid]] = [("kipm", kipm(grids, known)), ("plain", ev.to_grid())]
    t = time.perf_counter()
    mso, changes = apply_mlif(ev, paths, LayerSettings())
    t_mlif = time.perf_counter() - t
    rows.append(("mso", mso))
    for name in ("connectivity", "path_clearing", "voting", "smoothing"):
        rows.append((f"mso -{name}", apply_mlif(ev, paths, replace(LayerSettings(), **{name: False}))[0]))
    merged_u, fu = uipm(grids, MergingSettings(), known=truth)
    rows.append(("uipm", merged_u))
    print(f"mlif {t_mlif * 1e3:.0f} ms; layers: " + ", ".join(f"{c.name} {c.cells_changed}" for c in changes))
    print("uipm frames: " + ", ".join(f"{r} {f.source}" for r, f in fu.items()))
    print(f"{'method':22s} {'StS':>7s} {'FPR':>7s} {'traces':>7s}")
    for name, g in rows:
        sv, fv = sts(g, s.reference), fpr(g, seeds)
        sts_s = "   None" if sv is None else f"{sv:7.4f}"
        fpr_s = "   None" if fv is None else f"{fv:7.4f}"
        print(f"{name:22s} {sts_s} {fpr_s} {occupied_off_reference(g, s.reference):7d}")


if __name__ == "__main__":
    default = Path(__file__).resolve().parents[1] / "sample_logs" / "office3"
    main(sys.argv[1] if len(sys.argv) > 1 else str(default))
