"""`msotool run` of two source trees, interleaved: wall time, the CPU of every process, `timings_s`.

    python3 bench/bench_ab.py BEFORE_TREE AFTER_TREE [--session S] [--rounds 2] [-- RUN_ARGS...]

Each round runs ``msotool run SESSION -o OUT --force RUN_ARGS`` once from each tree (``PYTHONPATH`` set to
it, a new process, as a user types it) under ``perf stat -e task-clock``, which counts the CPU of the
command and every process under it (acquisition workers, fork server, drawing processes). Prints a JSON
line per run (wall, CPU, load average at the start, the ``timings_s`` laps) and the best of each tree.
Interleaving the two trees is what makes them comparable on a machine shared with other work; the CPU
figures are steadier than the wall times there. A tree is any checkout, e.g. ``git archive REV | tar -x``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any


def one_run(tree: Path, session: str, extra: list[str], out: Path) -> dict[str, Any]:
    """One ``msotool run`` from ``tree``: wall s, CPU s of all its processes, load, timings_s."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    stat = out.with_suffix(".perf")
    cmd = ["perf", "stat", "-e", "task-clock", "-x", ",", "-o", str(stat)]
    cmd += ["python3", "-m", "msotool", "run", session, "-o", str(out), "--force", *extra]
    load = os.getloadavg()[0]
    t = time.perf_counter()
    subprocess.run(cmd, cwd=tree, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    cpu_ms = next(float(line.split(",")[0]) for line in stat.read_text().splitlines() if "task-clock" in line)
    laps = json.loads((out / "report.json").read_text())["timings_s"]
    return {"wall": round(wall, 2), "cpu": round(cpu_ms / 1000, 2), "load": round(load, 1)} | {
        k: round(v, 2) for k, v in laps.items()
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--session", default="sample_logs/office3", help="relative to each tree, or absolute")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("run_args", nargs="*", help="after --: passed to msotool run")
    args = ap.parse_args()
    trees = {"before": args.before.resolve(), "after": args.after.resolve()}
    best: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.rounds):
            for name, tree in trees.items():
                row = one_run(tree, args.session, args.run_args, Path(tmp) / name)
                print(json.dumps({"tree": name, **row}), flush=True)
                b = best.setdefault(name, {"wall": row["wall"], "cpu": row["cpu"]})
                b["wall"], b["cpu"] = min(b["wall"], row["wall"]), min(b["cpu"], row["cpu"])
    for name, b in best.items():
        print(f"{name}: best wall {b['wall']:.2f} s, best CPU {b['cpu']:.2f} s")


if __name__ == "__main__":
    main()
