"""Acquisition on the Radish classic datasets: held-out logs the acquisition was not tuned on.

Each gzipped CARMEN log in ``../shared/data/real/radish_corrected_logs/`` holds gmapping-corrected poses
(one per scan, gmapping's keyed scans: about 1 m or 10-20° apart, 0.2-5 s). The bench converts it with
msotool's own CLI, ``msotool convert carmen LOG --poses-as ground_truth --odom-noise SCALE,YAW --seed S``:
the poses become the ground truth and the wheels are made from them with ``drifting_odometry``:

- ``SCALE`` (default 0.03): the wheels report 3 % more distance than driven (a worn or under-inflated
  wheel, or a wheel diameter off by 1.5 mm on a 50 mm radius);
- ``YAW`` (default 0.5 deg/s): added to the yaw rate between any two scans the robot moves between (a
  wheel-base or wheel-diameter mismatch; at these logs' ~0.5 m/s about 1°/m of travel);
- and, always, 1 % of each step's distance and 0.01 rad/s of yaw-rate white noise.

Logs with broken stamps (belgioioso, freiburg-campus, infinite-corridor, orebro) are stamped from line
order at ``--rate`` (default 0.5 Hz: the median scan interval of the stamped logs is 1.5-2.6 s).

Prints per log: scans, path length, ATE (m) of wheels / laser odometry / EKF against the ground truth
(rigid alignment), the warnings that matter, the time taken; then how many logs meet EKF <= 0.2 x wheels,
EKF <= wheels and EKF <= laser + 5 cm.

Run: ``python3 bench/radish_acquisition.py [--logs aces fhw ...] [--every 5] [--set key=value ...]``
(about 10 minutes on 2 cores at the defaults).
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np
from csail_acquisition import _every  # the same decimation as the CSAIL bench

from msotool import config
from msotool.acquisition import acquire
from msotool.io.recordings import open_session
from msotool.metrics.trajectory import ate_m
from msotool.model import Odometry, RobotLog, Scans

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "radish_corrected_logs"
BROKEN_STAMPS = ("belgioioso", "freiburg-campus", "infinite-corridor", "orebro")
WARN = {  # warning text -> short column name
    "laser odometry: match failed": "failed",
    "laser odometry: degenerate geometry": "degenerate",
    "laser odometry: no match around the prediction": "allyaw",
    "laser odometry: implausible wheel motion": "implaus",
    "ekf: laser match inconsistent with the wheels": "gated",
    "ekf: laser kept disagreeing with the wheels": "slipped",
    "ekf: laser step jumped": "jumped",
    "scan stamps": "shifted",
}


@dataclasses.dataclass(frozen=True)
class Job:
    name: str
    log: str
    mcap: str
    noise: str
    seed: int
    rate: float
    every: int
    max_scans: int
    overrides: tuple[str, ...]


def _name(path: Path) -> str:
    return path.name.removesuffix(".log.gz").removesuffix("-corrected")


def _convert(job: Job) -> None:
    if Path(job.mcap).exists():
        return
    args = ["convert", "carmen", job.log, "-o", job.mcap, "--poses-as", "ground_truth"]
    args += ["--odom-noise", job.noise, "--seed", str(job.seed), "--rate", str(job.rate), "-q"]
    subprocess.run([sys.executable, "-m", "msotool", *args], check=True, capture_output=True)


def _head(log: RobotLog, n: int) -> RobotLog:
    """The robot's first ``n`` scans, and its odometry and ground truth up to the last of them."""
    assert log.scans is not None
    if len(log.scans) <= n:
        return log
    end = log.scans.stamps[n - 1]

    def cut(o: Odometry | None) -> Odometry | None:
        if o is None:
            return None
        m = int(np.searchsorted(o.stamps, end, side="right"))
        return Odometry(
            **{
                f.name: (v[:m] if isinstance(v := getattr(o, f.name), np.ndarray) else v)
                for f in dataclasses.fields(Odometry)
            }
        )

    sc = log.scans
    scans = dataclasses.replace(sc, stamps=sc.stamps[:n], log_ns=sc.log_ns[:n], ranges=sc.ranges[:n])
    assert isinstance(scans, Scans)
    return dataclasses.replace(log, scans=scans, odom=cut(log.odom), ground_truth=cut(log.ground_truth))


def _ate(traj: object, gt: object) -> float:
    try:
        return ate_m(traj, gt) if traj is not None else float("nan")  # type: ignore[arg-type]
    except ValueError:
        return float("nan")


def run(job: Job) -> dict[str, object]:
    """Convert (if not cached), acquire and measure one log."""
    t = time.monotonic()
    _convert(job)
    settings = config.load([], list(job.overrides))
    sess = open_session([job.mcap], settings)
    log = sess.robots["r0"]
    if job.max_scans:
        log = _head(log, job.max_scans)
    if job.every > 1:
        log = _every(log, job.every)
    assert log.ground_truth is not None
    gt = log.ground_truth.trajectory()
    a = acquire(log, settings.acquisition, np.array([0.0]), sess.start_ns * 1e-9)
    warn = {short: sum(c for w, c in a.warnings.items() if w.startswith(key)) for key, short in WARN.items()}
    return {
        "name": job.name,
        "scans": a.scans,
        "path": gt.path_length_m(),
        "ate": tuple(_ate(tr, gt) for tr in (a.odom, a.laser, a.ekf)),
        "warn": warn,
        "secs": time.monotonic() - t,
    }


def _header() -> None:
    head = ("log", "scans", "path", "wheels", "laser", "ekf", "e/w")
    widths = (5, 6, 7, 7, 7, 5)
    print(f"{head[0]:18s} " + " ".join(f"{h:>{w}s}" for h, w in zip(head[1:], widths, strict=True)), end="  ")
    print(" ".join(f"{c:>10s}" for c in WARN.values()), f"{'secs':>5s}", flush=True)


def _row(r: dict[str, object]) -> None:
    w, la, e = r["ate"]  # type: ignore[misc]
    warn: dict[str, int] = r["warn"]  # type: ignore[assignment]
    print(
        f"{r['name']:18s} {r['scans']:5d} {r['path']:6.0f} {w:7.3f} {la:7.3f} {e:7.3f} {e / w:5.2f}  "
        + " ".join(f"{warn[c]:10d}" for c in WARN.values())
        + f" {r['secs']:5.0f}",
        flush=True,
    )


def _summary(rows: list[dict[str, object]]) -> None:
    ok = [0, 0, 0]
    for r in rows:
        w, la, e = r["ate"]  # type: ignore[misc]
        ok[0] += bool(e <= 0.2 * w)
        ok[1] += bool(e <= w)
        ok[2] += bool(e <= la + 0.05)
    n = len(rows)
    print(f"{n} logs: EKF <= 0.2 x wheels {ok[0]}/{n}, EKF <= wheels {ok[1]}/{n}, ", end="")
    print(f"EKF <= laser + 5 cm {ok[2]}/{n}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", nargs="*", default=[], metavar="NAME", help="subset (e.g. aces fhw)")
    ap.add_argument("--every", type=int, default=1, metavar="K", help="keep every K-th scan")
    ap.add_argument("--max-scans", type=int, default=0, metavar="N", help="only each log's first N scans")
    ap.add_argument("--noise", default="0.03,0.5", metavar="SCALE,YAW_DEG_PER_S")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=0.5, help="scan rate (Hz) of broken-stamp logs")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--cache", metavar="DIR", help="keep converted MCAPs here (default: a temp dir)")
    args = ap.parse_args()
    if not DATA.is_dir():
        sys.exit(f"error: {DATA}: the Radish logs are not there (../shared/data/real/radish_corrected_logs)")
    logs = sorted(p for p in DATA.glob("*.log.gz") if not args.logs or _name(p) in args.logs)
    if args.logs and len(logs) < len(args.logs):
        sys.exit(f"error: --logs: unknown among {', '.join(_name(p) for p in DATA.glob('*.log.gz'))}")
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(args.cache or tmp)
        cache.mkdir(parents=True, exist_ok=True)
        jobs = [
            Job(
                _name(p),
                str(p),
                str(cache / f"{_name(p)}-{args.noise.replace(',', '_')}-s{args.seed}-r{args.rate:g}.mcap"),
                args.noise,
                args.seed,
                args.rate,
                args.every,
                args.max_scans,
                tuple(args.set),
            )
            for p in logs
        ]
        t = time.monotonic()
        jobs.sort(key=lambda j: -Path(j.log).stat().st_size)  # the longest first: the pool ends sooner
        _header()
        rows = []
        with ProcessPoolExecutor(args.jobs) as pool:
            for fut in as_completed([pool.submit(run, j) for j in jobs]):
                rows.append(fut.result())
                _row(rows[-1])
    _summary(rows)
    print(f"every {args.every}, noise {args.noise}, seed {args.seed}, {time.monotonic() - t:.0f} s wall")


if __name__ == "__main__":
    main()
