"""Laser odometry's compiled kernels against the numpy code they replaced, and MLIF on a large world.

    python3 bench/bench_kernels.py [--scans N] [--world CELLS] [--repeats N]

The kernels run on the inputs laser odometry gives them on a real recording (the first ``--scans``
scans of sample_logs/office3's tb3_1): each correlative search, each scan's beam normals, each ICP
association (index built once per local map, queried as ICP's iterations do) and each set of normal
equations, each ICP's whole loop (as the Python loop did it) and the likelihood field's score at a
pose. Per call, the best of ``--repeats`` passes of CPU time (a shared machine's wall time measures
the neighbours). Then the occupancy grid update (scans per second) and one MLIF pass (all layers) over a
``--world`` × ``--world``-cell world merged from three robots.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the numpy references live with the tests that hold them

import naive_kernels as naive  # noqa: E402

from msotool import config, se2  # noqa: E402
from msotool.acquisition import correlative, kernels, laser_odometry  # noqa: E402
from msotool.acquisition.correlative import yaw_step  # noqa: E402
from msotool.acquisition.mapping import LogOddsMap  # noqa: E402
from msotool.acquisition.submap import NORMAL_HALF, PointIndex  # noqa: E402
from msotool.config import LayerSettings  # noqa: E402
from msotool.io.recordings import open_session  # noqa: E402
from msotool.merging import EvidenceMap, apply_mlif  # noqa: E402
from msotool.model import Grid  # noqa: E402

SESSION = ROOT / "sample_logs" / "office3"


def capture(n_scans: int) -> tuple[dict[str, list], object]:
    """The searches' and ICPs' inputs of registering the first scans of tb3_1, and its scans."""
    settings = config.for_run([str(SESSION)], files=[], overrides=[])
    log = open_session([str(SESSION)], settings).robots["tb3_1"]
    out: dict[str, list] = {"search": [], "icp": []}
    search, icp = laser_odometry.search, laser_odometry.icp

    def spy_search(field, points, guess, window):  # type: ignore[no-untyped-def]
        out["search"].append((field, points, guess.copy(), window))
        return search(field, points, guess, window)

    def spy_icp(local_map, scan, init, guess, sm):  # type: ignore[no-untyped-def]
        out["icp"].append((*local_map.tree()[1:], scan.xy, init.copy()))
        return icp(local_map, scan, init, guess, sm)

    laser_odometry.search, laser_odometry.icp = spy_search, spy_icp
    try:
        laser_odometry.laser_odometry(
            log.scans,
            np.arange(n_scans),
            (0.0, 0.0, 0.0),
            settings.acquisition.scanmatch,
            0.05,
            None,
            Counter(),
        )
    finally:
        laser_odometry.search, laser_odometry.icp = search, icp
    return out, log.scans


def per_call(fn: Callable[[], object], calls: int, repeats: int) -> float:
    """Best CPU microseconds per call of ``fn`` (which makes ``calls`` calls) over ``repeats`` passes."""
    best = float("inf")
    for _ in range(repeats):
        t = time.process_time()
        fn()
        best = min(best, time.process_time() - t)
    return best / calls * 1e6


def kernel_rows(cases: dict[str, list], scans: object, repeats: int) -> list[tuple[str, float, float]]:
    search = [
        (f, p, g, w.linear_m, w.angular_rad, yaw_step(p, f.resolution_m)) for f, p, g, w in cases["search"]
    ]
    beams = []
    for i in range(len(cases["icp"])):
        r = np.asarray(scans.ranges[i], np.float64)  # type: ignore[attr-defined]
        ok = np.isfinite(r) & (r >= scans.range_min) & (r <= 3.5)  # type: ignore[attr-defined]
        r = np.where(ok, r, 0.0)
        a = scans.angles  # type: ignore[attr-defined]
        beams.append((np.column_stack([r * np.cos(a), r * np.sin(a)]), ok, r))
    icp = [(mxy, mnor, se2.transform_points(x, xy), x) for mxy, mnor, xy, x in cases["icp"]]
    bounds = (0.3,) * 4 + (0.15,) * 4  # ICP's iterations: the bound halves after the fourth

    def assoc(make: Callable[[np.ndarray], object]) -> Callable[[], None]:
        def run() -> None:
            for mxy, _, p, _ in icp:
                index = make(mxy)
                for b in bounds:
                    index.query(p, distance_upper_bound=b)  # type: ignore[attr-defined]

        return run

    matched = []
    for mxy, mnor, p, x in icp:
        d, j = cKDTree(mxy).query(p, distance_upper_bound=0.3)
        matched.append((p, j, np.isfinite(d), mxy, mnor, x))

    def normal_numpy() -> None:
        for p, j, ok, mxy, mnor, x in matched:
            q, n, pk = mxy[j[ok]], mnor[j[ok]], p[ok]
            r = np.einsum("ij,ij->i", n, pk - q)
            jac = np.column_stack(
                [n[:, 0], n[:, 1], n[:, 1] * (pk[:, 0] - x[0]) - n[:, 0] * (pk[:, 1] - x[1])]
            )
            w = np.minimum(1.0, laser_odometry.HUBER_M / np.maximum(np.abs(r), 1e-12))
            _ = (jac * w[:, None]).T @ jac, (jac * w[:, None]).T @ r

    sm = config.AcquisitionSettings().scanmatch
    loop = (
        (sm.max_correspondence_m, 0.1),
        laser_odometry.ICP_ITERATIONS,
        laser_odometry.CONVERGED,
        laser_odometry.HUBER_M,
        sm.min_inliers,
    )
    loops = [(xy, x, mxy, mnor, PointIndex(mxy, 0.1).index) for mxy, mnor, xy, x in cases["icp"]]
    scored = [(f, p, g) for f, p, g, _ in cases["search"]]
    rows = [
        (
            "correlative search",
            per_call(lambda: [naive.search_window(*a) for a in search], len(search), repeats),
            per_call(lambda: [correlative._search(*a) for a in search], len(search), repeats),
        ),
        (
            "beam normals",
            per_call(lambda: [naive.beam_normals(*b) for b in beams], len(beams), repeats),
            per_call(lambda: [kernels.beam_normals(*b, NORMAL_HALF) for b in beams], len(beams), repeats),
        ),
        (
            "ICP association (index + 8 queries)",
            per_call(assoc(cKDTree), len(icp), repeats),
            per_call(assoc(lambda xy: PointIndex(xy, 0.1)), len(icp), repeats),
        ),
        (
            "ICP normal equations",
            per_call(normal_numpy, len(matched), repeats),
            per_call(
                lambda: [kernels.point_to_line(*m, laser_odometry.HUBER_M) for m in matched],
                len(matched),
                repeats,
            ),
        ),
        (
            "ICP iterations (whole loop; numpy: cKDTree)",
            per_call(
                lambda: [naive.icp_iterations(xy, x, m, n, *loop) for xy, x, m, n, _ in loops],
                len(loops),
                repeats,
            ),
            per_call(
                lambda: [kernels.icp_iterations(xy, x, m, i, n, *loop) for xy, x, m, n, i in loops],
                len(loops),
                repeats,
            ),
        ),
        (
            "field score (bilinear, one pose)",
            per_call(lambda: [naive.field_score(*a) for a in scored], len(scored), repeats),
            per_call(lambda: [laser_odometry.field_score(*a) for a in scored], len(scored), repeats),
        ),
    ]
    return rows


def grid_update(scans: object, repeats: int) -> float:
    """Scans per second folded into a log-odds grid in batches of 64, along a straight drive."""
    settings = config.for_run([str(SESSION)], files=[], overrides=[])
    n = len(scans.stamps)  # type: ignore[attr-defined]
    poses = np.column_stack([np.linspace(0, 10, n), np.linspace(0, 3, n), np.linspace(0, 6, n)])
    ranges = np.asarray(scans.ranges, np.float64)  # type: ignore[attr-defined]

    def run() -> None:
        m = LogOddsMap(0.05, settings.acquisition.mapping)
        for s in range(0, n, 64):
            m.integrate_batch(poses[s : s + 64], ranges[s : s + 64], scans.angles, scans.range_min, 3.5)  # type: ignore[attr-defined]

    return 1e6 / per_call(run, n, repeats)


def world(cells: int, robots: int = 3) -> tuple[EvidenceMap, dict[str, np.ndarray]]:
    """A ``cells`` × ``cells`` world of 4 m rooms (walls with doors), each robot seeing it with its own
    noise, and a path through every room row."""
    rng = np.random.default_rng(0)
    res = 0.05
    room = int(4.0 / res)
    base = np.zeros((cells, cells), np.int8)
    base[::room, :] = 100
    base[:, ::room] = 100
    for k in range(room // 2, cells, room):  # doors
        base[k - 10 : k + 10, ::room] = 0
        base[::room, k - 10 : k + 10] = 0
    ev = EvidenceMap(res, {f"r{i}": (0.0, 0.0, 0.0) for i in range(robots)})
    paths = {}
    for i in range(robots):
        seen = base.copy()
        seen[rng.random(base.shape) < 0.02] = 100  # specks
        seen[rng.random(base.shape) < 0.1] = -1  # unseen
        ev.merge_grid(f"r{i}", Grid(seen, res, (0.0, 0.0, 0.0)))
        y = (np.arange(room // 2, cells, room)[i % max(1, cells // room)] + 0.5) * res
        paths[f"r{i}"] = np.column_stack([np.linspace(0.1, cells * res - 0.1, 400), np.full(400, y)])
    return ev, paths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=int, default=300)
    ap.add_argument("--world", type=int, default=2000, help="MLIF world side, cells")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cases, scans = capture(args.scans)
    print(f"{args.scans} scans of office3's tb3_1: {len(cases['search'])} searches, {len(cases['icp'])} ICPs")
    print(f"\n{'kernel':38s} {'numpy µs':>10s} {'compiled µs':>12s} {'speed-up':>9s}")
    for name, slow, fast in kernel_rows(cases, scans, args.repeats):
        print(f"{name:38s} {slow:10.1f} {fast:12.1f} {slow / fast:8.1f} ×")
    print(
        f"\ngrid update (integrate_batch, 64 scans a batch): {grid_update(scans, args.repeats):.0f} scans/s"
    )
    ev, paths = world(args.world)
    s = per_call(lambda: apply_mlif(ev, paths, LayerSettings()), 1, args.repeats) * 1e-6
    print(f"MLIF, all layers, {args.world} × {args.world} cells, 3 robots: {s:.3f} s CPU")


if __name__ == "__main__":
    main()
