"""`msotool run` against the floor of merely reading the same recordings, on this machine.

    python3 bench/bench_run.py [SESSION] [--repeats N] [--robots 3,5,7] [--durations 900,1800,3600]
                               [--sim-cache DIR] [--no-main]

SESSION (default ``sample_logs/office3``): prints, from one run of this command,

- the read floor: rosbags ``AnyReader`` deserializing every message of the session's recordings
  (in this process, best of N, interleaved with the runs);
- ``msotool run SESSION -o OUT --force`` as a user types it (a new process, best of N by wall time):
  its wall time, each ``timings_s`` stage's share of it, wall / floor, the pipeline alone
  (read to metrics) / floor, the real-time factor (robots × session length / wall) and the peak RSS
  of the run's processes together (the main process and its acquisition workers; PSS, so the pages
  they share count once);
- the same with ``--workers 1`` (one core) for the parallel speed-up;
- a scaling table over robot counts (``msotool simulate office5 --robots N``, building7 above 5;
  ``--robots ''`` skips it)
  and, with ``--durations``, over session lengths (``msotool simulate office3 --duration S``: long;
  ``--sim-cache DIR`` keeps the simulated sessions for the next run, ``--no-main`` skips the rest).

The compiled kernels against their numpy references, and MLIF on a large world: bench/bench_kernels.py.

Wall times on a shared machine measure the neighbours too: the load average is printed with them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

ROOT = Path(__file__).resolve().parents[1]
PAGE = os.sysconf("SC_PAGE_SIZE")


def recordings(session: Path) -> list[Path]:
    """The recordings of a session folder (MCAP files, rosbag2 folders, ROS 1 bags), or the path itself."""
    if not session.is_dir() or (session / "metadata.yaml").is_file():
        return [session]
    found = [p for p in sorted(session.iterdir()) if p.suffix in (".mcap", ".bag")]
    return found + [p for p in sorted(session.iterdir()) if (p / "metadata.yaml").is_file()]


def read_floor(paths: list[Path]) -> tuple[float, int]:
    """Wall seconds and messages of AnyReader deserializing every message of ``paths``."""
    ts = get_typestore(Stores.ROS2_HUMBLE)
    t, n = time.perf_counter(), 0
    for path in paths:
        with AnyReader([path], default_typestore=ts) as reader:
            for conn, _t, raw in reader.messages():
                reader.deserialize(raw, conn.msgtype)
                n += 1
    return time.perf_counter() - t, n


def _tree_rss(root: int) -> int:
    """Resident bytes (PSS) of ``root`` and all its descendants now (from /proc)."""
    parent: dict[int, int] = {}
    for entry in os.scandir("/proc"):
        if entry.name.isdigit():
            try:
                stat = Path(entry.path, "stat").read_text()
                parent[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
    tree, grew = {root}, True
    while grew:
        more = {p for p, pp in parent.items() if pp in tree} - tree
        tree |= more
        grew = bool(more)
    return sum(_resident(pid) for pid in tree)


def _resident(pid: int) -> int:
    """Bytes resident in ``pid``, its pages shared with other processes counted by their share (PSS: the
    acquisition workers share the fork server's pages, numba's compiled code among them, and RSS summed
    over the processes would count those once per process); RSS where PSS cannot be read."""
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE
    except (OSError, ValueError, IndexError):
        return 0


def timed_command(args: list[str]) -> tuple[float, int]:
    """Wall seconds and peak RSS (bytes, the process tree's, polled every 50 ms) of a command."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t = time.perf_counter()
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    peak = [0]

    def poll() -> None:
        while proc.poll() is None:
            peak[0] = max(peak[0], _tree_rss(proc.pid))
            time.sleep(0.05)

    poller = threading.Thread(target=poll, daemon=True)
    poller.start()
    _, stderr = proc.communicate()
    wall = time.perf_counter() - t
    poller.join()
    if proc.returncode != 0:
        sys.exit(f"failed ({proc.returncode}): {' '.join(args)}\n{stderr.decode()}")
    return wall, peak[0]


def msotool_run(session: Path, out: Path, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    """One `msotool run`: wall, peak RSS and the report's timings, robots and session length."""
    cmd = [sys.executable, "-m", "msotool", "-q", "run", str(session), "-o", str(out), "--force", *extra]
    wall, rss = timed_command(cmd)
    report = json.loads((out / "report.json").read_text())
    return {
        "wall": wall,
        "rss": rss,
        "timings": report["timings_s"],
        "robots": len(report["robots"]),
        "duration": float(report["session_duration_s"]),
    }


def best_of(session: Path, out: Path, repeats: int, extra: tuple[str, ...] = ()) -> tuple[dict, float]:
    """The fastest of ``repeats`` runs, each after a read floor measurement; and the best floor."""
    runs, floors = [], []
    for _ in range(repeats):
        floors.append(read_floor(recordings(session))[0])
        runs.append(msotool_run(session, out, extra))
    return min(runs, key=lambda r: r["wall"]), min(floors)


def acquisition_cpu(session: Path) -> dict[str, float]:
    """CPU seconds of each robot's acquisition, in this process (wall time measures the neighbours too)."""
    import numpy as np

    from msotool import config
    from msotool.acquisition import acquire
    from msotool.io.recordings import open_session

    settings = config.for_run([str(session)], files=[], overrides=[])
    sess = open_session([str(session)], settings)
    period = settings.transmission.period_s
    ticks = np.arange(0.0, sess.duration_s + 1e-9, period) if period > 0 else np.array([sess.duration_s])
    out = {}
    for name in sorted(sess.robots):
        t = time.process_time()
        acquire(sess.robots[name], settings.acquisition, ticks, sess.start_ns * 1e-9)
        out[name] = time.process_time() - t
    return out


def makespan(costs: list[float], workers: int) -> float:
    """Longest worker's load when jobs go, longest first, to the least loaded worker (as the pool does)."""
    loads = [0.0] * workers
    for c in sorted(costs, reverse=True):
        loads[loads.index(min(loads))] += c
    return max(loads)


def print_acquisition_bound(session: Path) -> None:
    cpu = acquisition_cpu(session)
    total = sum(cpu.values())
    cores = len(os.sched_getaffinity(0))
    bound = makespan(list(cpu.values()), min(cores, len(cpu)))
    shown = ", ".join(f"{n} {s:.2f}" for n, s in cpu.items())
    print(
        f"\nacquisition CPU s per robot: {shown}; serial {total:.2f} s, on {cores} idle cores "
        f"{bound:.2f} s: at most {total / bound:.2f} × faster in parallel"
    )


def _load() -> str:
    return " ".join(f"{v:.1f}" for v in os.getloadavg())


def print_run(label: str, run: dict[str, Any], floor: float) -> None:
    """The stage table of one run and its ratios."""
    wall, t = run["wall"], run["timings"]
    print(f"\n{label}: wall {wall:.2f} s, peak RSS {run['rss'] / 2**20:.0f} MB, load {_load()}")
    for stage, s in t.items():
        if stage != "total":
            print(f"  {stage:14s} {s:7.3f} s  {100 * s / wall:5.1f} %")
    print(
        f"  {'(outside)':14s} {wall - t['total']:7.3f} s  {100 * (wall - t['total']) / wall:5.1f} %"
        "  interpreter start and exit, report.json/html, folder swap"
    )
    stages = ("read", "acquisition", "frames", "drift", "transmission", "merging", "metrics")
    pipe = sum(t.get(k, 0.0) for k in stages)
    rt = run["robots"] * run["duration"] / wall
    print(
        f"  wall / floor {wall / floor:.1f} ×; pipeline (read to metrics) {pipe:.2f} s = {pipe / floor:.1f} ×"
        f" floor; {rt:.0f} × real time ({run['robots']} robots × {run['duration']:.0f} s)"
    )


def scaling(rows: list[tuple[str, list[str]]], repeats: int, tmp: Path, cache: Path | None) -> None:
    """Simulate each session (or take it from ``cache``), then time its run: one table row each."""
    print(f"\n{'session':28s} {'floor s':>8s} {'wall s':>8s} {'× floor':>8s} {'× real':>8s} {'RSS MB':>7s}")
    for i, (label, sim_args) in enumerate(rows):
        sess = (cache / "_".join(sim_args)) if cache is not None else tmp / f"sim{i}"
        if not (sess / "simulation.yaml").is_file():
            timed_command(
                [sys.executable, "-m", "msotool", "-q", "simulate", *sim_args, "-o", str(sess), "--force"]
            )
        run, floor = best_of(sess, tmp / f"out{i}", repeats)
        rt = run["robots"] * run["duration"] / run["wall"]
        print(
            f"{label:28s} {floor:8.2f} {run['wall']:8.2f} {run['wall'] / floor:8.1f} {rt:8.0f} "
            f"{run['rss'] / 2**20:7.0f}",
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("session", nargs="?", default=str(ROOT / "sample_logs" / "office3"))
    ap.add_argument("--repeats", type=int, default=2, help="runs per figure (best is kept)")
    ap.add_argument("--robots", default="3,5,7", help="robot counts of the scaling table ('' skips it)")
    ap.add_argument("--durations", default="", help="session lengths, s, e.g. 900,1800,3600 (long)")
    ap.add_argument("--sim-cache", type=Path, help="keep the simulated sessions here and reuse them")
    ap.add_argument("--no-main", action="store_true", help="only the scaling tables")
    args = ap.parse_args()
    session = Path(args.session)
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}, load {_load()}")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if not args.no_main:
            main_figures(session, tmp, args.repeats)
        robots = [int(r) for r in args.robots.split(",") if r.strip()]
        # the office world holds at most 5 robots; building7's world holds 7
        worlds = {r: "office5" if r <= 5 else "building7" for r in robots}
        rows = [(f"{worlds[r]} --robots {r}", [worlds[r], "--robots", str(r)]) for r in robots]
        rows += [
            (f"office3 --duration {s}", ["office3", "--duration", s]) for s in args.durations.split(",") if s
        ]
        if rows:
            scaling(rows, args.repeats, tmp, args.sim_cache)


def main_figures(session: Path, tmp: Path, repeats: int) -> None:
    """The read floor, the run (default and one worker) and the acquisition's parallel bound."""
    _, n = read_floor(recordings(session))  # warm the page cache and the typestore
    run, floor = best_of(session, tmp / "out", repeats)
    print(f"read floor: {floor:.3f} s ({n} messages of {len(recordings(session))} recordings)")
    print_run(f"msotool run {session.name}", run, floor)
    serial, _ = best_of(session, tmp / "out", repeats, ("--workers", "1"))
    print_run(f"msotool run {session.name} --workers 1", serial, floor)
    print(
        f"  parallel speed-up {serial['wall'] / run['wall']:.2f} × "
        f"(acquisition {serial['timings']['acquisition'] / run['timings']['acquisition']:.2f} ×)"
    )
    print_acquisition_bound(session)


if __name__ == "__main__":
    main()
