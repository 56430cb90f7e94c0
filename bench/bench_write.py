"""CPU time of writing a run's outputs: ``write_run`` (no figures) and session.mcap alone, best of N.

Runs the pipeline once in this process (one acquisition worker, recordings released as in ``msotool
run``), then writes the outputs ``--repeats`` times, interleaving ``write_run`` and
``write_session_mcap``, and prints the CPU time (``time.process_time``) of each, the best of them,
the sha256 of session.mcap and the load average. ``--profile FILE`` writes a pyinstrument HTML profile
of one more ``write_run``.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

from msotool import config, pipeline
from msotool.io.export import write_session_mcap
from msotool.io.recordings import open_session


def cpu(fn: Callable[[], object]) -> float:
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("session", nargs="?", default="sample_logs/office3")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--profile", type=Path, help="a pyinstrument HTML profile of one write_run")
    args = ap.parse_args()
    settings = config.for_run([args.session], files=[], overrides=[])
    session = open_session([args.session], settings)
    result = pipeline.run(session, settings, workers=1, release_recordings=True)
    runs: dict[str, list[float]] = {"write_run": [], "session.mcap": []}
    with tempfile.TemporaryDirectory() as d:
        mcap = Path(d) / "session.mcap"
        for i in range(args.repeats):
            write = partial(pipeline.write_run, result, Path(d) / f"out{i}", figures=False)
            runs["write_run"].append(cpu(write))
            runs["session.mcap"].append(cpu(partial(write_session_mcap, result, mcap)))
        digest = hashlib.sha256(mcap.read_bytes()).hexdigest()
        if args.profile is not None:
            from pyinstrument import Profiler

            with Profiler() as prof:
                pipeline.write_run(result, Path(d) / "profiled", figures=False)
            args.profile.write_text(prof.output_html())
            print(prof.output_text(show_all=False))
    for name, ts in runs.items():
        print(f"{name:13s} CPU s: {', '.join(f'{t:.3f}' for t in ts)}   best {min(ts):.3f}")
    print(f"session.mcap sha256 {digest}")
    print("load average " + " ".join(f"{v:.2f}" for v in os.getloadavg()))


if __name__ == "__main__":
    main()
