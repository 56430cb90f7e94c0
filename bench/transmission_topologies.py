"""DSCT vs static star vs ideal network on one session: final known cells, TEGM, AER, traffic.

    python3 bench/transmission_topologies.py                       # sample_logs/office3
    python3 bench/transmission_topologies.py SESSION --set transmission.latency_s=0.2

Acquisition runs once; the transmission stage is replayed under each topology with the merging stage's
EvidenceMap, as the pipeline wires it (frames from the session's known initial poses, else estimated).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from msotool import config, pipeline
from msotool.acquisition import acquire
from msotool.io.recordings import open_session
from msotool.merging import EvidenceMap, resolve_frames
from msotool.metrics.exploration import aer_cells_per_s, tegm_s
from msotool.transmission import replay

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("session", nargs="?", type=Path, default=ROOT / "sample_logs" / "office3")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    settings = config.load(overrides=args.overrides)
    session = open_session([str(args.session)], settings)
    t0_s = session.start_ns * 1e-9
    period = settings.transmission.period_s
    ticks = np.arange(0.0, session.duration_s + 1e-9, period)
    t = time.perf_counter()
    acquired = {
        n: acquire(log, settings.acquisition, ticks, t0_s) for n, log in sorted(session.robots.items())
    }
    took = time.perf_counter() - t
    print(
        f"session {args.session.name}: {len(acquired)} robots, {session.duration_s:.1f} s; acq. {took:.1f} s"
    )
    grids = {n: a.grid for n, a in acquired.items()}
    frames = resolve_frames(grids, pipeline.known_poses(session, settings, None), settings.merging)
    placed = {n: f.pose for n, f in frames.items() if f.placed}
    spans = {
        n: ((log.start_ns - session.start_ns) * 1e-9, (log.end_ns - session.start_ns) * 1e-9)
        for n, log in session.robots.items()
        if n in placed
    }
    order = [n for n in pipeline.robot_order(sorted(session.robots), settings) if n in placed]
    windows = {n: a.windows for n, a in acquired.items() if n in placed}
    res = settings.acquisition.resolution_m
    fraction = settings.metrics.tegm_fraction
    header = f"{'topology':8} {'final':>8} {'TEGM s':>7} {'AER c/s':>8} {'sent':>5} {'deliv':>5} {'drop':>5}"
    print(header + f" {'kB sent':>8} {'kB full':>9}  replay s  master changes")
    for topo in ("dsct", "static", "ideal"):
        tx = replace(settings.transmission, topology=topo)
        t = time.perf_counter()
        rep = replay(windows, session.network, spans, order, tx, lambda: EvidenceMap(res, placed))
        dt = time.perf_counter() - t
        s = rep.summary
        tg = tegm_s(s.coverage_t_s, s.coverage_cells, fraction)
        aer = aer_cells_per_s(s.coverage_t_s, s.coverage_cells, session.duration_s)
        changes = ", ".join(f"{m['from']}→{m['to']} at {m['t_s']:.2f} s" for m in s.master_changes) or "-"
        print(
            f"{topo:8} {int(s.coverage_cells[-1]):8d} {tg if tg is not None else float('nan'):7.1f} "
            f"{aer if aer is not None else float('nan'):8.1f} {s.sent:5d} {s.delivered:5d} {s.dropped:5d} "
            f"{s.bytes_sent / 1e3:8.1f} {s.bytes_full_maps / 1e3:9.1f}  {dt:8.2f}  {changes}"
        )


if __name__ == "__main__":
    main()
