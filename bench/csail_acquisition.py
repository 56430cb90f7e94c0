"""Acquisition on the MIT CSAIL log (real SICK scans, raw wheel odometry, gmapping-corrected ground truth).

Converts ``../shared/data/real/mit_csail/`` with ``msotool convert carmen --truth``, splits it into three
robots (0–42 %, 30–72 %, 60–100 % of the run) with ``msotool split``, and prints ATE (m) of the wheels, laser
odometry and the EKF per robot for: the split, the whole run as one robot, and the split decimated to every
5th scan (about 1 Hz, up to 1 m and 30° between scans). Checks the real-recordings targets:

- split: EKF <= 0.2 x wheels and EKF <= laser + 5 cm for every robot, every ATE computed;
- whole run: EKF <= 0.2 x wheels;
- decimated: EKF <= wheels for every robot.

Run: ``python3 bench/csail_acquisition.py [--set key=value ...]`` (a few minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from msotool import config
from msotool.acquisition import acquire
from msotool.io.recordings import open_session
from msotool.metrics.trajectory import ate_m
from msotool.model import Odometry, RobotLog, Scans

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "mit_csail"
SEGMENTS = "0:0.42,0.30:0.72,0.60:1.0"


def _cli(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "msotool", *args], check=True, capture_output=True)


def _every(log: RobotLog, k: int) -> RobotLog:
    """The robot as a logger keeping every k-th scan (and the odometry at those scans) would record it."""
    assert log.scans is not None and log.odom is not None
    keep = np.arange(0, len(log.scans), k)
    stamps = log.scans.stamps[keep]
    odo = np.searchsorted(log.odom.stamps, stamps).clip(0, len(log.odom) - 1)

    def pick(a: object, idx: np.ndarray) -> object:
        return a[idx] if isinstance(a, np.ndarray) and a.ndim and len(a) == len(log.odom) else a

    scans = Scans(
        **{
            f.name: (
                getattr(log.scans, f.name)[keep]
                if f.name in ("stamps", "log_ns", "ranges")
                else getattr(log.scans, f.name)
            )
            for f in dataclasses.fields(Scans)
        }
    )
    odom = Odometry(**{f.name: pick(getattr(log.odom, f.name), odo) for f in dataclasses.fields(Odometry)})
    return dataclasses.replace(log, scans=scans, odom=odom)


def _ate(log: RobotLog, settings: config.Settings, t0_s: float) -> tuple[float, float, float]:
    a = acquire(log, settings.acquisition, np.array([0.0]), t0_s)
    assert log.ground_truth is not None
    gt = log.ground_truth.trajectory()
    out = []
    for traj in (a.odom, a.laser, a.ekf):
        try:
            out.append(ate_m(traj, gt) if traj is not None else float("nan"))
        except ValueError:
            out.append(float("nan"))
    return out[0], out[1], out[2]


def _job(args: tuple[str, str, str, int, list[str]]) -> tuple[str, str, tuple[float, float, float]]:
    case, path, robot, every, overrides = args
    settings = config.load([], overrides)
    sess = open_session([path], settings)
    log = sess.robots[robot]
    if every > 1:
        log = _every(log, every)
    return case, robot, _ate(log, settings, sess.start_ns * 1e-9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    if not DATA.is_dir():
        sys.exit(f"error: {DATA}: the MIT CSAIL data is not there (../shared/data/real/mit_csail)")
    with tempfile.TemporaryDirectory() as tmp:
        whole = f"{tmp}/csail.mcap"
        _cli(
            "convert",
            "carmen",
            str(DATA / "mit-csail.clf"),
            "--truth",
            str(DATA / "csail.corrected.log"),
            "-o",
            whole,
        )
        split = f"{tmp}/split"
        _cli("split", whole, "--segments", SEGMENTS, "-o", split)
        jobs = [("split", split, r, 1, args.set) for r in ("r0", "r1", "r2")]
        jobs += [("decimated x5", split, r, 5, args.set) for r in ("r0", "r1", "r2")]
        jobs += [("whole run", whole, "r0", 1, args.set)]
        with ProcessPoolExecutor(2) as pool:
            rows = list(pool.map(_job, jobs))
    misses = 0
    print(f"{'case':14s} {'robot':6s} {'wheels':>7s} {'laser':>7s} {'ekf':>7s}  targets")
    for case, robot, (w, la, e) in rows:
        why = []
        if not all(np.isfinite([w, la, e])):
            why.append("an ATE not computed")
        elif case == "split" and (e > 0.2 * w or e > la + 0.05):
            why.append(
                "EKF > 0.2 x wheels"
                if e > 0.2 * w
                else f"EKF > laser + 5 cm (by {100 * (e - la - 0.05):.1f} cm)"
            )
        elif case == "whole run" and e > 0.2 * w:
            why.append("EKF > 0.2 x wheels")
        elif case.startswith("decimated") and e > w:
            why.append("EKF > wheels")
        misses += bool(why)
        print(
            f"{case:14s} {robot:6s} {w:7.3f} {la:7.3f} {e:7.3f}  {'MISS: ' + '; '.join(why) if why else 'ok'}"
        )
    print(f"{len(rows)} rows, {misses} missing a target")


if __name__ == "__main__":
    main()
