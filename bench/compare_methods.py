"""Session × method table of StS, FPR, SSIM and people's traces, with issue 6's targets checked.

    python3 bench/compare_methods.py                      # the sample sessions
    python3 bench/compare_methods.py --seeds 11 12        # plus fresh simulated office3 sessions
    python3 bench/compare_methods.py sample_logs/office3 --frames   # estimated frames against the truth

People's traces: occupied cells of the built map farther than 2 cells from any occupied cell of the reference
(the walls); the reference never holds people, so what remains there is dynamic clutter or noise.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from msotool import config, pipeline
from msotool.io.recordings import open_session
from msotool.merging import frame_errors
from msotool.metrics.maps import occupied_off_reference

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sessions", nargs="*", type=Path)
    ap.add_argument("--methods", nargs="+", default=["mso", "kipm", "uipm"])
    ap.add_argument("--frames", action="store_true", help="also check estimated frames against the truth")
    ap.add_argument("--seeds", nargs="*", type=int, default=[], help="also simulate office3 with these seeds")
    args = ap.parse_args()
    sessions = list(args.sessions) or sorted(p for p in (ROOT / "sample_logs").iterdir() if p.is_dir())
    tmp = Path(tempfile.mkdtemp(prefix="msotool-compare-"))
    for seed in args.seeds:
        d = tmp / f"office3-seed{seed}"
        cmd = [sys.executable, "-m", "msotool", "simulate", "office", "-o", str(d), "--robots", "3"]
        subprocess.run([*cmd, "--seed", str(seed)], check=True)
        sessions.append(d)

    print("| session | method | StS | FPR | SSIM | traces off walls | TEGM s | run s |")
    print("|---|---|---|---|---|---|---|---|")
    failures = []
    for s in sessions:
        row: dict[str, dict[str, float]] = {}
        for method in args.methods:
            settings = config.load(overrides=[f"method={method}"])
            session = open_session([str(s)], settings)
            t = time.perf_counter()
            result = pipeline.run(session, settings)
            dt = time.perf_counter() - t
            m = result.metrics
            ref = session.reference
            traces = occupied_off_reference(result.global_grid, ref) if ref is not None else -1
            row[method] = {"sts": m.get("sts") or 0.0, "fpr": m.get("fpr") or 0.0, "traces": traces}

            def f(v: object) -> str:
                return f"{v:.4f}" if isinstance(v, float) else str(v)

            print(
                f"| {s.name} | {method} | {f(m.get('sts'))} | {f(m.get('fpr'))} | {f(m.get('ssim'))} | "
                f"{traces} | {f(m.get('tegm_s'))} | {dt:.1f} |",
                flush=True,
            )
        if {"mso", "kipm", "uipm"} <= set(row):
            mso, kipm, uipm = row["mso"], row["kipm"], row["uipm"]
            checks = {
                "StS(MSO) >= StS(KIPM) + 0.05": mso["sts"] >= kipm["sts"] + 0.05,
                "StS(MSO) >= StS(UIPM)": mso["sts"] >= uipm["sts"],
                "FPR(MSO) <= FPR(KIPM) / 2": mso["fpr"] <= kipm["fpr"] / 2,
                "traces(MSO) < traces(KIPM)": mso["traces"] < kipm["traces"],
            }
            failures += [f"{s.name}: {k}" for k, ok in checks.items() if not ok]
    if args.frames:
        failures += frames_table(sessions)
    print()
    print("targets: all hold" if not failures else "targets missed:\n  " + "\n  ".join(failures))


def frames_table(sessions: list[Path]) -> list[str]:
    """Estimated frames (MSO with merging.frames=estimated, and UIPM) against the true initial poses."""
    print()
    print("| session | method | robot | source | confidence | error m | error deg |")
    print("|---|---|---|---|---|---|---|")
    failures = []
    for s in sessions:
        for method, extra in (("mso", ["merging.frames=estimated"]), ("uipm", [])):
            settings = config.load(overrides=[f"method={method}", *extra])
            session = open_session([str(s)], settings)
            if not session.initial_poses:
                continue
            frames = {n: r.frame for n, r in pipeline.run(session, settings).robots.items()}
            placed = sorted(n for n, f in frames.items() if f.placed)
            errors = frame_errors(frames, session.initial_poses, placed[0]) if placed else {}
            for n in sorted(frames):
                f = frames[n]
                e_m, e_deg = errors.get(n, (float("nan"), float("nan")))
                cells = [s.name, method, n, f.source, f"{f.confidence:.3f}", f"{e_m:.3f}", f"{e_deg:.2f}"]
                print("| " + " | ".join(cells) + " |")
                if f.placed and (e_m > 0.1 or e_deg > 2.0):
                    failures.append(f"{s.name} {method} {n}: placed {e_m:.3f} m / {e_deg:.2f} deg off")
    return failures


if __name__ == "__main__":
    main()
