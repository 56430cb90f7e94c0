"""Acquisition benchmark: grid-update and scan-matching throughput (scans per CPU second, one core).

Prints, in one run: the vectorised grid update for 360-beam scans at 0.05 m, a naive pure-Python
per-beam Bresenham log-odds loop on the same scans as the reference, and point-to-line ICP laser
odometry (scan-to-submap: correlative search + point-to-line ICP against the last scans, timed as the
best of 3 runs). Scans are ray-cast in the synthetic room of
the tests (walls 1-8 m away), so the figures are for realistic indoor scans.
Run: ``python3 bench/bench_acquisition.py [--duration-s 120]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from acquisition_helpers import synthetic_robot

from msotool.acquisition.laser_odometry import laser_odometry
from msotool.acquisition.mapping import LogOddsMap, beam_endpoints
from msotool.acquisition.mount import sensor_offset
from msotool.config import MappingSettings, ScanMatchSettings
from msotool.se2 import compose

REFERENCE_NAIVE_PER_S = 90.0  # the naive loop's speed on the machine issue 4's targets were set on


def naive_update(
    L: np.ndarray,
    origin: tuple[float, float],
    res: float,
    pose: np.ndarray,
    ranges: np.ndarray,
    angles: np.ndarray,
    rmin: float,
    rmax: float,
    st: MappingSettings,
) -> None:
    """Per-beam integer Bresenham in pure Python (the reference a C++ mapper would run)."""
    length, hit = beam_endpoints(ranges, rmin, rmax)
    x0 = int((pose[0] - origin[0]) // res)
    y0 = int((pose[1] - origin[1]) // res)
    for k in range(len(angles)):
        a = angles[k] + pose[2]
        x1 = int((pose[0] + np.cos(a) * length[k] - origin[0]) // res)
        y1 = int((pose[1] + np.sin(a) * length[k] - origin[1]) // res)
        dx, dy = abs(x1 - x0), -abs(y1 - y0)
        sx, sy = (1 if x0 < x1 else -1), (1 if y0 < y1 else -1)
        err, x, y = dx + dy, x0, y0
        while (x, y) != (x1, y1):
            L[y, x] = max(st.logodds_min, L[y, x] + st.logodds_miss)
            e2 = 2 * err
            if e2 >= dy:
                err += dy
                x += sx
            if e2 <= dx:
                err += dx
                y += sy
        if hit[k]:
            L[y1, x1] = min(st.logodds_max, L[y1, x1] + st.logodds_hit)


def best_of(run: Callable[[], object], repeats: int = 3) -> float:
    """The least CPU time (s) of ``repeats`` runs: this machine's run-to-run noise is ±20%."""
    times = []
    for _ in range(repeats):
        t = time.process_time()
        run()
        times.append(time.process_time() - t)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=120.0, help="simulated drive length (default 120)")
    args = ap.parse_args()
    log = synthetic_robot(seed=0, duration_s=args.duration_s, beams=360)
    scans = log.scans
    gt = log.ground_truth
    assert scans is not None and gt is not None
    idx = np.searchsorted(gt.stamps, scans.stamps) - 1
    base = np.column_stack([gt.x[idx], gt.y[idx], gt.yaw[idx]])
    off = sensor_offset(log.static_tf, scans.frame_id, "base_link")
    assert off is not None
    sensor = compose(base, np.array(off))
    angles = scans.angles
    st = MappingSettings()
    n = len(scans)

    m = LogOddsMap(0.05, st)
    m.integrate(tuple(sensor[0]), scans.ranges[0], angles, scans.range_min, scans.range_max)  # warm-up
    t = time.process_time()
    for j in range(0, n, 50):  # batches, as acquire() feeds the scans between two ticks
        m.integrate_batch(
            sensor[j : j + 50], scans.ranges[j : j + 50], angles, scans.range_min, scans.range_max
        )
    fast = n / (time.process_time() - t)
    m1 = LogOddsMap(0.05, st)
    t = time.process_time()
    for j in range(n):
        p = sensor[j]
        m1.integrate(
            (float(p[0]), float(p[1]), float(p[2])), scans.ranges[j], angles, scans.range_min, scans.range_max
        )
    single = n / (time.process_time() - t)

    L = np.zeros((300, 340), dtype=np.float32)
    origin = (-2.0, -2.0)
    k_naive = 40
    t = time.process_time()
    for j in range(k_naive):
        naive_update(
            L, origin, 0.05, sensor[j], scans.ranges[j], angles, scans.range_min, scans.range_max, st
        )
    naive = k_naive / (time.process_time() - t)

    w: Counter[str] = Counter()
    seed = base  # the wheels' poses at the scans (ground truth here: the matching cost, not its accuracy)

    def match_all(with_seed: bool) -> object:
        st = ScanMatchSettings()
        return laser_odometry(scans, np.arange(n), off, st, 0.05, seed if with_seed else None, w)

    match = n / best_of(lambda: match_all(True))
    unseeded = n / best_of(lambda: match_all(False))

    beams = scans.ranges.shape[1]
    print(f"scans: {n} x {beams} beams, grid 0.05 m, walls 0.5-8 m away")
    print(f"grid update (vectorised, cv2.fillPoly visibility polygon): {fast:8.0f} scans/s per core")
    print(f"  the same, one scan per call:                              {single:8.0f} scans/s per core")
    print(f"grid update (naive pure-Python per-beam Bresenham):         {naive:8.0f} scans/s per core")
    print(f"laser odometry (scan-to-submap), seeded by the wheels:     {match:8.0f} scans/s per core")
    print(f"  the same without wheels (the laser's own motion):        {unseeded:8.0f} scans/s per core")
    # this machine's speed varies 2-3x from day to day; issue 4 set its targets where the naive loop ran
    # 90 scans/s, and matching is interpreter-bound as that loop is: the figures at that speed
    k = REFERENCE_NAIVE_PER_S / naive
    print(f"at the targets' reference speed (naive loop {REFERENCE_NAIVE_PER_S:.0f}/s, x{k:.2f}):")
    print(f"  grid update {fast * k:.0f}, laser odometry {match * k:.0f} (without wheels {unseeded * k:.0f})")


if __name__ == "__main__":
    main()
