"""`msotool batch` throughput with 1 and with 2 workers, on this machine.

    python3 bench/bench_batch.py [SESSION] [--runs 9] [--workers 1,2] [--report]

Writes a sweep of SESSION (default ``sample_logs/office3``) over ``--runs`` settings points (the
transmission period and topology, so each run does the whole pipeline, acquisition included), then runs
``msotool batch SWEEP -o OUT --no-resume`` as a user types it (a new process) once per worker count and
prints its wall time, runs per minute, the CPU seconds of the command and all its processes (Dask's
workers included), the throughput ratio to the first worker count, and the load average (on a shared
machine the neighbours take cores too). ``--report`` keeps each run's figures (default ``--no-report``,
a sweep's usual way).
"""

from __future__ import annotations

import argparse
import itertools
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PERIODS = [0.5, 1.0, 1.5, 2.0, 2.5]
TOPOLOGIES = ["dsct", "static", "ideal"]


def sweep_yaml(session: Path, runs: int) -> str:
    """A sweep of ``runs`` distinct points of one session, as one grid of (period, topology) pairs."""
    points = list(itertools.product(PERIODS, TOPOLOGIES))[:runs]
    if len(points) < runs:
        sys.exit(f"at most {len(PERIODS) * len(TOPOLOGIES)} runs")
    grids = "\n".join(
        f"  - {{transmission.period_s: [{p}], transmission.topology: [{t}]}}" for p, t in points
    )
    return f"recordings: [{session.resolve()}]\nsettings: {{}}\ngrid:\n{grids}\n"


def children_cpu() -> float:
    """CPU seconds (user + system) of every descendant this process has waited for."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed_batch(sweep: Path, out: Path, workers: int, report: bool) -> tuple[float, float]:
    """Wall and CPU seconds of one `msotool batch` with ``workers`` workers."""
    cmd = [sys.executable, "-m", "msotool", "-q", "batch", str(sweep), "-o", str(out), "--no-resume"]
    cmd += ["--workers", str(workers)] + ([] if report else ["--no-report"])
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cpu, t = children_cpu(), time.perf_counter()
    proc = subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, check=False)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        sys.exit(f"failed ({proc.returncode}): {' '.join(cmd)}\n{proc.stderr.decode()}")
    return wall, children_cpu() - cpu


def _load() -> str:
    return " ".join(f"{v:.1f}" for v in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("session", nargs="?", default=str(ROOT / "sample_logs" / "office3"))
    ap.add_argument("--runs", type=int, default=9, help="settings points in the sweep (≥ 8 for the target)")
    ap.add_argument("--workers", default="1,2", help="worker counts to compare, the first is the reference")
    ap.add_argument("--report", action="store_true", help="keep each run's figures and report.html")
    args = ap.parse_args()
    counts = [int(w) for w in args.workers.split(",") if w.strip()]
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}, load {_load()}")
    print(f"{args.runs} runs of {Path(args.session).name}, {'with' if args.report else 'no'} report")
    print(f"\n{'workers':>7s} {'wall s':>8s} {'runs/min':>9s} {'CPU s':>8s} {'× 1st':>6s}  load")
    with tempfile.TemporaryDirectory() as d:
        sweep = Path(d) / "sweep.yaml"
        sweep.write_text(sweep_yaml(Path(args.session), args.runs))
        first = None
        for w in counts:
            wall, cpu = timed_batch(sweep, Path(d) / f"out{w}", w, args.report)
            rate = args.runs / wall * 60
            first = first or rate
            print(f"{w:7d} {wall:8.1f} {rate:9.2f} {cpu:8.1f} {rate / first:6.2f}  {_load()}", flush=True)


if __name__ == "__main__":
    main()
