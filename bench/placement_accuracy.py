"""Placement of robots without start poses (``merging.frames: estimated``) against the true start poses.

Each session is acquired once (the robots' maps as the pipeline builds them, cached as ``.npz`` under
``--cache``, keyed by the session folder's name), then placed by the sequential search, the joint one
and UIPM (m-explore's feature matching). Per robot: its placement error relative to the anchor's (the
world both are in) or "unplaced"; per session and method: placed within 0.1 m / 2°, placed wrongly
(> 0.2 m or > 2°), and not placed. The anchor (whose frame fixes the world) is not counted.

    python3 bench/placement_accuracy.py                             # the sample sessions
    python3 bench/placement_accuracy.py --office3 11 12 13 --office5 21 22 23 --rooms 1
    python3 bench/placement_accuracy.py --methods joint --robots    # per-robot rows too
    python3 bench/placement_accuracy.py --plan                      # and where each map fits the plan
    python3 bench/placement_accuracy.py --fit-confidence            # refit merging/confidence.py's model
    python3 bench/placement_accuracy.py --office3 14 15 --reliability   # check it on other sessions
    python3 bench/placement_accuracy.py --office3 14 15 --compare-confidence FIT/confidence-samples.json

``--fit-confidence`` fits the placement confidence's logistic model (:mod:`msotool.merging.confidence`)
on every placed robot of the sessions and methods given (label: within 0.1 m / 2°) and prints the
coefficients to paste; ``--reliability`` prints, per bin of the confidence the placement reported, how
many robots, their mean confidence and the share actually within 0.1 m / 2° (run it on seeds not used
for the fit).

``--plan`` also fits each robot's map onto the session's true floor plan (``reference.yaml``) from its
true start pose and prints how far that fit lies from the start (its *map-frame offset*): a map built
turned or shifted from its start cannot be placed within that of its start by any map matching, and an
anchor's offset shows up in every robot's error.
"""

from __future__ import annotations

import argparse
import itertools
import json
import subprocess
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from msotool import config, pipeline
from msotool.io.mapfile import load_map
from msotool.io.recordings import open_session
from msotool.merging import frame_errors, place_grid, resolve_frames, uipm
from msotool.merging.confidence import FEATURES, calibrated, fit
from msotool.merging.frames import local_search, occupied_points, polish, verify
from msotool.model import Frame, Grid, Pose2D
from msotool.se2 import between

ROOT = Path(__file__).resolve().parents[1]
GOOD_M, GOOD_DEG = 0.1, 2.0
WRONG_M, WRONG_DEG = 0.2, 2.0


def session_grids(folder: Path, cache: Path) -> tuple[dict[str, Grid], dict[str, Pose2D]]:
    """The robots' acquired maps (cached) and the true start poses."""
    settings = config.for_run([str(folder)])  # as `msotool run` would: the folder's msotool.yaml too
    session = open_session([str(folder)], settings)
    assert session.initial_poses, f"{folder}: no initial_poses.yaml"
    f = cache / f"{folder.name}.npz"
    if not f.exists():
        acquired = pipeline.acquire_all(session, settings, Counter())
        arrays: dict[str, np.ndarray] = {}
        for n, a in acquired.items():
            arrays[f"{n}/cells"] = a.grid.cells
            arrays[f"{n}/meta"] = np.array([a.grid.resolution, *a.grid.origin])
        cache.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(f, **arrays)  # type: ignore[arg-type]
    data = np.load(f)
    grids = {}
    for key in data.files:
        n, kind = key.split("/")
        if kind == "cells":
            meta = data[f"{n}/meta"]
            grids[n] = Grid(data[key], float(meta[0]), (float(meta[1]), float(meta[2]), float(meta[3])))
    return grids, dict(session.initial_poses)


def place(
    method: str,
    grids: dict[str, Grid],
    folder: Path,
    found: dict[str, tuple[float, ...]] | None = None,
    min_confidence: float | None = None,
) -> tuple[dict[str, Frame], float]:
    """Frames by one method (no pose known), and the seconds it took; ``found``: placement features.

    No pose known: ``msotool run FOLDER --set merging.frames=estimated`` on a folder without
    ``initial_poses.yaml`` places the same way (with it, the anchor is the largest map too, and only the
    world moves: onto the anchor's known start)."""
    m = config.for_run([str(folder)]).merging
    if min_confidence is not None:
        m = replace(m, min_confidence=min_confidence)
    t = time.perf_counter()
    if method == "uipm":
        _, frames = uipm(grids, m)
    else:
        frames = resolve_frames(grids, {}, replace(m, frames="estimated", placement=method), found)
    return frames, time.perf_counter() - t


def anchor_of(frames: dict[str, Frame]) -> str | None:
    """The robot whose frame is the world (identity); else the first placed one."""
    placed = sorted(n for n, f in frames.items() if f.placed)
    ident = [n for n in placed if np.allclose(frames[n].pose, 0.0)]
    return (ident or placed or [None])[0]


def map_offsets(
    folder: Path, grids: dict[str, Grid], truth: dict[str, Pose2D]
) -> dict[str, tuple[float, float]]:
    """Per robot: (m, deg) from its true start pose to where its map best fits the true floor plan."""
    from scipy.spatial import cKDTree

    plan = place_grid(load_map(folder / "reference.yaml"), (0.0, 0.0, 0.0))
    pts = occupied_points(plan)
    tree = cKDTree(pts)
    out = {}
    for r, g in sorted(grids.items()):
        v = polish(g, plan, local_search(g, plan, verify(g, plan, truth[r])), occupied_points(g), tree, pts)
        d = between(truth[r], v.pose)
        out[r] = (float(np.hypot(d[0], d[1])), abs(float(np.degrees(d[2]))))
    return out


def print_fit(samples: list[tuple[tuple[float, ...], bool, float]]) -> None:
    """The confidence model's coefficients fitted on ``samples``, as the constant to paste."""
    x = np.array([f for f, _, _ in samples], dtype=np.float64)
    y = np.array([g for _, g, _ in samples], dtype=np.float64)
    coef = fit(x, y)
    print()
    print(f"fitted on {len(y)} placed robots, {int(y.sum())} within 0.1 m / 2°; features {FEATURES}")
    print("COEFFICIENTS = (" + ", ".join(f"{c:.4g}" for c in coef) + ")")


def print_reliability(samples: list[tuple[tuple[float, ...], bool, float]]) -> None:
    """Reported confidence against the outcome, in bins of confidence, and the Brier score."""
    print()
    print("| confidence | robots | mean confidence | within 0.1 m / 2° |")
    print("|---|---|---|---|")
    edges = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0001]
    for lo, hi in itertools.pairwise(edges):
        sel = [(g, c) for _, g, c in samples if lo <= c < hi]
        if sel:
            mean_c = sum(c for _, c in sel) / len(sel)
            share = sum(g for g, _ in sel) / len(sel)
            print(f"| {lo:.1f}-{min(hi, 1.0):.1f} | {len(sel)} | {mean_c:.2f} | {share:.2f} |")
    if samples:
        brier = sum((c - g) ** 2 for _, g, c in samples) / len(samples)
        print(f"Brier score {brier:.3f} over {len(samples)} placed robots")


def print_comparison(samples: list[tuple[tuple[float, ...], bool, float]], fit_file: Path) -> None:
    """Brier scores on ``samples`` (sessions left out of a fit) of: the confidence the placement reported
    (:data:`~msotool.merging.confidence.COEFFICIENTS`), the model refitted on ``fit_file``'s samples (the
    ``confidence-samples.json`` of a run on the fit sessions), and that file's base rate as a constant."""
    dump = json.loads(fit_file.read_text())
    x = np.array([d["features"] for d in dump], dtype=np.float64)
    y = np.array([d["good"] for d in dump], dtype=np.float64)
    coef, base = fit(x, y), float(y.mean())
    rows = {
        "reported (COEFFICIENTS)": [c for _, _, c in samples],
        f"refitted on {fit_file.name} ({len(y)} robots)": [calibrated(f, coef) for f, _, _ in samples],
        f"base rate {base:.2f}": [base] * len(samples),
    }
    print()
    print(f"Brier score over {len(samples)} placed robots (lower is better)")
    print("| confidence | Brier |")
    print("|---|---|")
    for name, p in rows.items():
        brier = sum((c - g) ** 2 for c, (_, g, _) in zip(p, samples, strict=True)) / max(len(samples), 1)
        print(f"| {name} | {brier:.3f} |")
    print("refitted: COEFFICIENTS = (" + ", ".join(f"{c:.4g}" for c in coef) + ")")


def print_thresholds(outcomes: list[tuple[float, bool, bool]]) -> None:
    """Per threshold on the reported confidence: the placed robots it would keep and drop, by outcome.

    One pass over the confidences of a run with ``--min-confidence 0``: the rule itself drops one robot at
    a time and checks the rest again, so its counts can differ a little (run with the threshold to see).
    """
    print()
    print("| min confidence | kept within | kept wrong | kept between | dropped within | dropped wrong |")
    print("|---|---|---|---|---|---|")
    for t in (0.0, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9):
        keep = [(g, w) for c, g, w in outcomes if c >= t]
        drop = [(g, w) for c, g, w in outcomes if c < t]
        between = sum(not g and not w for g, w in keep)
        print(
            f"| {t:.1f} | {sum(g for g, _ in keep)} | {sum(w for _, w in keep)} | {between} "
            f"| {sum(g for g, _ in drop)} | {sum(w for _, w in drop)} |"
        )


def simulate(world: str, seed: int, tmp: Path) -> Path:
    d = tmp / f"{world}-seed{seed}"
    if not (d / "simulation.yaml").exists():  # written last: a folder without it was cut short
        cmd = [sys.executable, "-m", "msotool", "simulate", world, "--seed", str(seed), "-o", str(d)]
        cmd.append("--force")
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sessions", nargs="*", type=Path)
    ap.add_argument("--methods", nargs="+", default=["sequential", "joint", "uipm"])
    for world in ("office3", "office5", "building7", "rooms"):
        ap.add_argument(f"--{world}", nargs="*", type=int, default=[], help=f"fresh {world} seeds")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/msotool-placement"))
    ap.add_argument("--robots", action="store_true", help="a row per robot, not only per session")
    ap.add_argument("--plan", action="store_true", help="each map's offset from its start on the true plan")
    ap.add_argument("--fit-confidence", action="store_true", help="fit and print the confidence model")
    ap.add_argument("--reliability", action="store_true", help="reported confidence against outcome")
    ap.add_argument("--min-confidence", type=float, help="merging.min_confidence (default: the setting's)")
    ap.add_argument(
        "--compare-confidence",
        type=Path,
        metavar="FIT_SAMPLES",
        help="Brier scores here of "
        "the reported confidence, a refit on FIT_SAMPLES (a fit run's confidence-samples.json) "
        "and its base rate",
    )
    ap.add_argument("--thresholds", action="store_true", help="what each min confidence would keep")
    args = ap.parse_args()
    sessions = list(args.sessions)
    for world in ("office3", "office5", "building7", "rooms"):
        sessions += [simulate(world, s, args.cache / "sessions") for s in getattr(args, world)]
    if not sessions:
        sessions = sorted(p for p in (ROOT / "sample_logs").iterdir() if p.is_dir())
    totals = {m: Counter[str]() for m in args.methods}
    print(
        "| session | method | robots | within 0.1 m / 2° | wrong (> 0.2 m / 2°) | unplaced "
        "| worst placed | s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    samples: list[tuple[tuple[float, ...], bool, float]] = []  # features, good, reported confidence
    where: list[dict[str, object]] = []  # each sample's session, robot and error, for the dump
    outcomes: list[tuple[float, bool, bool]] = []  # reported confidence, good, wrong
    for s in sessions:
        grids, truth = session_grids(s, args.cache)
        if args.plan and (s / "reference.yaml").exists():
            offs = map_offsets(s, grids, truth)
            rows += [
                f"| {s.name} | map-frame offset | {n} | {m:.3f} m / {d:.2f}° | |"
                for n, (m, d) in offs.items()
            ]
        for method in args.methods:
            found: dict[str, tuple[float, ...]] = {}
            frames, dt = place(method, grids, s, found, args.min_confidence)
            anchor = anchor_of(frames)
            errs = frame_errors(frames, truth, anchor) if anchor else {}
            c: Counter[str] = Counter()
            worst = (0.0, 0.0)
            for n in sorted(frames):
                if n == anchor:
                    continue
                c["robots"] += 1
                f = frames[n]
                if not f.placed:
                    c["unplaced"] += 1
                    rows.append(f"| {s.name} | {method} | {n} | unplaced | {f.reason} |")
                    continue
                e_m, e_deg = errs[n]
                good = e_m <= GOOD_M and e_deg <= GOOD_DEG
                if n in found:
                    samples.append((found[n], good, f.confidence))
                    where.append({"session": s.name, "robot": n, "error": [round(e_m, 4), round(e_deg, 3)]})
                wrong = e_m > WRONG_M or e_deg > WRONG_DEG
                outcomes.append((f.confidence, good, wrong))
                c["good"] += good
                c["wrong"] += wrong
                rows.append(f"| {s.name} | {method} | {n} | {e_m:.3f} m / {e_deg:.2f}° | {f.confidence} |")
                worst = max(worst, (e_m, e_deg))
            totals[method].update(c)
            print(
                f"| {s.name} | {method} | {c['robots']} | {c['good']} | {c['wrong']} | {c['unplaced']} | "
                f"{worst[0]:.2f} m / {worst[1]:.1f}° | {dt:.1f} |",
                flush=True,
            )
    print()
    print("| method | robots | within 0.1 m / 2° | wrong | unplaced |")
    print("|---|---|---|---|---|")
    for m, c in totals.items():
        share = c["good"] / max(c["robots"], 1)
        print(f"| {m} | {c['robots']} | {c['good']} ({share:.0%}) | {c['wrong']} | {c['unplaced']} |")
    # kept to refit or re-bin without placing again: features, good, reported confidence
    dump = [
        {**w, "features": list(f), "good": g, "confidence": c}
        for w, (f, g, c) in zip(where, samples, strict=True)
    ]
    (args.cache / "confidence-samples.json").write_text(json.dumps(dump, indent=0) + "\n")
    if args.fit_confidence:
        print_fit(samples)
    if args.reliability:
        print_reliability(samples)
    if args.compare_confidence:
        print_comparison(samples, args.compare_confidence)
    if args.thresholds:
        print_thresholds(outcomes)
    if args.robots or args.plan:
        print()
        print("| session | method | robot | error | confidence / reason |")
        print("|---|---|---|---|---|")
        print("\n".join(rows))


if __name__ == "__main__":
    main()
