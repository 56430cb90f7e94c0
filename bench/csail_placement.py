"""Why estimated frames on the CSAIL split are not within 0.5 m / 3° (issue 20), measured on a run's maps.

Takes a run's output folder (``msotool run SESSION -o OUT``: ``OUT/robots/<r>/map.yaml``, ``ekf.tum``,
``gt.tum``) and its session (``initial_poses.yaml``, ``reference.yaml``) and prints:

1. each robot's map turned from its start: the rotation of the SE(2) alignment of its EKF trajectory onto
   its ground truth, both starting at the identity (ATE aligns this away, so a map built turned from its
   start can have a small ATE);
2. a tolerant search of each robot's map against the anchor's map placed at its known start (the layout
   fit of ``msotool/merging/tolerant.py``: 0.2 m cells, blurred walls against walls and free cells at
   least 0.4 m from any wall, every 1°) and the layout ratio at its best, its best pose
   refined at 0.05 m as ``frames.py`` refines (hill-climb, sub-cell ICP), its error against
   ``initial_poses.yaml`` and the placement tests' values there, with every robot as the anchor in turn;
3. StS of ``msotool merge`` at the known poses, at the fitted ones for each anchor, and of the anchor
   alone (``msotool evaluate``).

Run: ``python3 bench/csail_placement.py OUT SESSION`` (about a minute per anchor on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial import cKDTree

from msotool.io.mapfile import load_map
from msotool.io.tum import load_tum
from msotool.merging import frames as fr
from msotool.merging.baselines import max_merge
from msotool.merging.tolerant import YAW_SPAN_DEG, coarse_fits
from msotool.model import Grid, Pose2D
from msotool.se2 import between

EVERY_DEGREE = [math.radians(d) for d in range(0, 360, 2 * YAW_SPAN_DEG + 1)]  # spans cover the circle


def map_turn_deg(run: Path, robot: str) -> float:
    """Rotation (deg) of the least-squares SE(2) fit of the robot's EKF positions onto its ground truth."""
    ekf, gt = load_tum(run / "robots" / robot / "ekf.tum"), load_tum(run / "robots" / robot / "gt.tum")
    idx = np.searchsorted(ekf.stamps, gt.stamps).clip(0, len(ekf) - 1)
    ok = np.abs(ekf.stamps[idx] - gt.stamps) < 0.05
    a, b = ekf.xy[idx[ok]], gt.xy[ok]
    h = (a - a.mean(0)).T @ (b - b.mean(0))
    return math.degrees(math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1]))


def tolerant_search(source: Grid, target: Grid) -> tuple[Pose2D, float, float]:
    """Best layout fit of ``source`` over ``target`` (``merging/tolerant.py``, every whole degree), its
    fit and the layout ratio there (the best fit > 1 m / 10° away over it)."""
    first = coarse_fits(source, target, EVERY_DEGREE, [(0.0, 0.0, 0.0)])[0]
    at_best = coarse_fits(source, target, EVERY_DEGREE, [first.best])[0]
    return first.best, first.top, at_best.ambiguity


def refine(source: Grid, target: Grid, pose: Pose2D) -> fr.Placement:
    """``pose`` refined at the maps' resolution as ``frames.estimate_pose`` refines its best hypothesis."""
    src, tgt = fr.occupied_points(source), fr.occupied_points(target)
    best = fr.local_search(source, target, fr.verify(source, target, pose))
    return fr.polish(source, target, best, src, cKDTree(tgt), tgt)


def error(
    truth: dict[str, Pose2D], anchor: str, frames: dict[str, Pose2D], robot: str
) -> tuple[float, float]:
    """(m, deg) of ``robot``'s frame relative to the anchor's, against the truth."""
    d = between(between(truth[anchor], truth[robot]), between(frames[anchor], frames[robot]))
    return math.hypot(d[0], d[1]), abs(math.degrees(d[2]))


def place_all(grids: dict[str, Grid], truth: dict[str, Pose2D], anchor: str) -> dict[str, Pose2D]:
    """Every robot fitted onto the anchor's map at the anchor's known start, printing each fit."""
    target = max_merge([(grids[anchor], truth[anchor])])
    out = {anchor: truth[anchor]}
    for r in sorted(grids):
        if r == anchor:
            continue
        coarse, score, rival = tolerant_search(grids[r], target)
        p = refine(grids[r], target, coarse)
        out[r] = p.pose
        m, deg = error(truth, anchor, out, r)
        print(
            f"  {r} onto {anchor}: {m:.2f} m / {deg:.1f}° off; coarse score {score:.0f}, runner-up > 1 m / "
            f"10° away {rival:.2f} of it; at 0.05 m ω {p.acceptance:.3f}, overlap {p.overlap_cells}, "
            f"wall fit {p.wall_fit:.2f}"
        )
    return out


def merged_sts(run: Path, session: Path, poses: dict[str, Pose2D], work: Path, name: str) -> float:
    """StS of ``msotool merge`` of the robots' maps at ``poses`` against the session's reference."""
    ini = work / f"{name}.yaml"
    ini.write_text(
        yaml.safe_dump({"robots": {r: {"initial_pose": [float(v) for v in p]} for r, p in poses.items()}})
    )
    maps = [f"{r}={run / 'robots' / r / 'map.yaml'}" for r in sorted(poses)]
    out = work / name
    cli = [sys.executable, "-m", "msotool"]
    subprocess.run(
        [*cli, "merge", "-q", "--force", "-o", str(out), "--initial-poses", str(ini), *maps], check=True
    )
    ev = subprocess.run(
        [
            *cli,
            "evaluate",
            "-q",
            "--json",
            str(out / "map.yaml"),
            "--reference",
            str(session / "reference.yaml"),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    return float(json.loads(ev.stdout)["metrics"]["sts"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a run's output folder (robots/<r>/map.yaml, ekf.tum, gt.tum)")
    ap.add_argument("session", type=Path, help="its session (initial_poses.yaml, reference.yaml)")
    args = ap.parse_args()
    doc = yaml.safe_load((args.session / "initial_poses.yaml").read_text())["robots"]
    truth: dict[str, Pose2D] = {}
    for r, d in doc.items():
        x, y, yaw = (float(v) for v in d["initial_pose"])
        truth[r] = (x, y, yaw)
    grids = {r: load_map(args.run / "robots" / r / "map.yaml") for r in sorted(truth)}
    for r in grids:
        print(f"{r}: map turned {map_turn_deg(args.run, r):+.2f}° from its start")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        print(f"StS at the known poses: {merged_sts(args.run, args.session, truth, work, 'known'):.3f}")
        for anchor in grids:
            fitted = place_all(grids, truth, anchor)
            alone = merged_sts(args.run, args.session, {anchor: truth[anchor]}, work, f"alone_{anchor}")
            sts = merged_sts(args.run, args.session, fitted, work, f"fit_{anchor}")
            print(f"  StS fitted onto {anchor}: {sts:.3f} ({anchor} alone: {alone:.3f})")


if __name__ == "__main__":
    main()
