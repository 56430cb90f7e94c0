"""The one place that wires the stages: read → acquisition → transmission → merging → metrics.

``run`` is pure computation over a :class:`Session` and returns a :class:`RunResult`; ``write_run``
writes it into an output folder atomically (a killed run leaves no half-written folder).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import time
from collections import Counter
from collections.abc import Callable, Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from . import config
from .acquisition import Acquired, acquire
from .config import Settings
from .errors import InputError, OutputError, UsageError
from .merging import EvidenceMap, apply_mlif, kipm, resolve_frames, uipm
from .metrics import compute_run_metrics
from .model import Frame, LayerChange, Pose2D, RobotLog, RobotResult, RunResult, Session
from .timing import Stopwatch
from .transmission import replay

Progress = Callable[[str], None]


def robot_order(names: list[str], settings: Settings) -> list[str]:
    """DSCT numbering: the settings' numbers first (ascending), then the remaining names sorted."""
    numbered = sorted(
        (r.number, n) for n, r in settings.robots.items() if n in names and r.number is not None
    )
    rest = sorted(n for n in names if n not in {n for _, n in numbered})
    return [n for _, n in numbered] + rest


def known_poses(
    session: Session, settings: Settings, override: Mapping[str, Pose2D] | None
) -> dict[str, Pose2D]:
    """Initial poses by precedence: settings < session sidecar < --initial-poses."""
    poses: dict[str, Pose2D] = {
        n: r.initial_pose for n, r in settings.robots.items() if r.initial_pose is not None
    }
    poses.update(session.initial_poses or {})
    poses.update(override or {})
    return {n: p for n, p in poses.items() if n in session.robots}


def _message_times_s(log: RobotLog, start_ns: int) -> np.ndarray:
    """When a robot's recording holds a message (scans and odometry), s from the session start."""
    parts = [s.log_ns for s in (log.scans, log.odom) if s is not None and len(s)]
    if not parts:
        return np.zeros(0)
    return (np.sort(np.concatenate(parts)) - start_ns) * 1e-9


def default_workers(robots: int) -> int:
    """Acquisition processes by default: one per robot, at most one per core this process may use."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(robots, cores))


def _one_thread() -> None:
    """Worker start: one OpenCV thread each, so that N workers use N cores, not N × cores."""
    import cv2

    cv2.setNumThreads(1)


def _workers_context() -> multiprocessing.context.BaseContext:
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["msotool.acquisition"])
    return ctx


def start_workers(workers: int | None = None) -> None:
    """Start the acquisition workers' fork server now, so that it imports acquisition (~0.5 s) on
    another core while this process reads the recordings; nothing with one worker or one core."""
    if (workers is None or workers > 1) and default_workers(2) > 1:
        from multiprocessing import forkserver

        _workers_context()
        forkserver.ensure_running()


def _scan_count(log: RobotLog) -> int:
    return len(log.scans) if log.scans is not None else 0


def acquire_all(
    session: Session, settings: Settings, ticks: np.ndarray, t0_s: float, workers: int | None = None
) -> dict[str, Acquired]:
    """Every robot's acquisition, in ``workers`` processes (None: :func:`default_workers`).

    Robots are independent until transmission and acquisition is deterministic, so any number of
    workers gives the serial result bit for bit. Workers come from a fork server (no fork of this
    process's threads, e.g. the progress spinner's) that has imported acquisition once.
    """
    names = sorted(session.robots)
    n = default_workers(len(names)) if workers is None else max(1, min(workers, len(names)))
    if n == 1:
        return {name: acquire(session.robots[name], settings.acquisition, ticks, t0_s) for name in names}
    ctx = _workers_context()
    # the longest recordings first, so that no worker is left alone with a long one at the end
    longest_first = sorted(names, key=lambda name: (-_scan_count(session.robots[name]), name))
    with ProcessPoolExecutor(n, mp_context=ctx, initializer=_one_thread) as pool:
        futures = {
            name: pool.submit(acquire, session.robots[name], settings.acquisition, ticks, t0_s)
            for name in longest_first
        }
        return {name: futures[name].result() for name in names}


def _inputs_hashes(session: Session) -> tuple[dict[str, str], ...]:
    out = []
    for rec in session.recordings:
        out.append({"path": rec.path, "sha256": file_sha256(Path(rec.path))})
    return tuple(out)


def file_sha256(path: Path) -> str:
    """sha256 of a file, or of a directory's files (sorted by name)."""
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        if path.is_dir():
            h.update(f.relative_to(path).as_posix().encode() + b"\0")
        with f.open("rb") as fh:
            while block := fh.read(1 << 20):
                h.update(block)
    return h.hexdigest()


def run(
    session: Session,
    settings: Settings,
    initial_poses: Mapping[str, Pose2D] | None = None,
    progress: Progress | None = None,
    read_s: float = 0.0,
    *,
    workers: int | None = None,
    clock: Stopwatch | None = None,
) -> RunResult:
    """Run the method of ``settings.method`` on a session.

    ``clock``: the command's stopwatch, whose laps so far (import, read) the timings carry on from;
    without one, the timings start with a ``read`` lap of ``read_s``. ``workers``: acquisition
    processes (:func:`acquire_all`).
    """
    say = progress or (lambda _stage: None)
    if clock is None:
        clock = Stopwatch(time.perf_counter() - read_s)
        clock.lap("read")
    warnings: Counter[str] = Counter()
    if not session.robots:
        raise InputError("no robot found in the recordings", ",".join(r.path for r in session.recordings))

    for rec in session.recordings:  # what the reader recovered, dropped or reordered
        warnings.update(f"reader: {Path(rec.path).name}: {w}" for w in rec.warnings)
    t0_s = session.start_ns * 1e-9
    duration_s = session.duration_s
    period = settings.transmission.period_s
    ticks = np.arange(0.0, duration_s + 1e-9, period) if period > 0 else np.array([duration_s])

    say("acquisition")
    acquired = acquire_all(session, settings, ticks, t0_s, workers)
    for name, a in acquired.items():
        warnings.update({f"{name}: {k}": v for k, v in a.warnings.items()})
    clock.lap("acquisition")

    say("merging: frames")
    grids = {n: a.grid for n, a in acquired.items()}
    known = known_poses(session, settings, initial_poses)
    if settings.merging.frames == "known":
        missing = sorted(set(grids) - set(known))
        if missing:
            raise UsageError(f"merging.frames is 'known' but no initial pose for {', '.join(missing)}")
    if settings.method == "uipm":
        # known poses only move the finished estimate onto the world (for scoring), never guide it
        baseline_grid, frames = uipm(grids, settings.merging, known=known, seed=settings.seed)
    else:
        frames = resolve_frames(grids, known, settings.merging)
    placed = {n: f.pose for n, f in frames.items() if f.placed}
    for n, f in frames.items():
        if not f.placed:
            reason = f" ({f.reason})" if f.reason else ""
            warnings[f"{n}: could not be placed in the world{reason}; left out of the global map"] += 1
    clock.lap("frames")

    say("transmission")
    order = robot_order(sorted(session.robots), settings)
    spans = {
        n: ((log.start_ns - session.start_ns) * 1e-9, (log.end_ns - session.start_ns) * 1e-9)
        for n, log in session.robots.items()
    }
    resolution = settings.acquisition.resolution_m
    windows = {n: a.windows for n, a in acquired.items() if n in placed}
    rep = replay(
        windows,
        session.network,
        {n: s for n, s in spans.items() if n in placed},
        [n for n in order if n in placed],
        settings.transmission,
        lambda: EvidenceMap(resolution, placed),
        end_s=duration_s,
        message_times_s={n: _message_times_s(session.robots[n], session.start_ns) for n in placed},
    )
    clock.lap("transmission")

    say("merging")
    paths_world = {n: acquired[n].ekf.in_frame(placed[n]).xy for n in placed}
    layers: tuple[LayerChange, ...] = ()
    if settings.method == "mso":
        evidence = rep.global_map
        assert isinstance(evidence, EvidenceMap)  # replay hands back the map new_map made
        global_grid, layers = apply_mlif(evidence, paths_world, settings.merging.layers)
    elif settings.method == "kipm":
        global_grid = kipm(grids, frames)
    else:
        global_grid = baseline_grid
    clock.lap("merging")

    robots: dict[str, RobotResult] = {}
    for n, a in acquired.items():
        log = session.robots[n]
        frame = frames.get(n, Frame.unplaced())
        gt = log.ground_truth.trajectory() if log.ground_truth is not None and len(log.ground_truth) else None
        robots[n] = RobotResult(
            name=n,
            ekf=a.ekf,
            grid=a.grid,
            frame=frame,
            odom=a.odom,
            laser=a.laser,
            ground_truth=gt,
            scans=a.scans,
            warnings=a.warnings,
        )

    say("metrics")
    result = RunResult(
        method=settings.method,
        settings=settings,
        settings_hash=config.settings_hash(settings),
        inputs=_inputs_hashes(session),
        robots=robots,
        global_grid=global_grid,
        transmission=rep.summary,
        layers=tuple(layers),
        reference=session.reference,
        warnings=warnings,
        session_duration_s=duration_s,
    )
    metrics = compute_run_metrics(result, paths_world, settings.metrics)
    clock.lap("metrics")
    return replace(result, metrics=metrics, timings_s=clock.timings())


def frames_yaml(frames: Mapping[str, Frame]) -> str:
    """``frames.yaml`` in initial_poses.yaml's format, emitted by a YAML emitter (names are data).

    Each frame's source and confidence are comments above, the names JSON-quoted (a comment holds no
    newline); an unplaced robot is only a comment.
    """
    notes = ["# source and confidence of each robot's frame:"]
    robots: dict[str, dict[str, list[float]]] = {}
    for n in sorted(frames):
        f = frames[n]
        if not f.placed:
            notes.append(f"# {json.dumps(n)}: could not be placed")
            continue
        robots[n] = {"initial_pose": [round(float(v), 6) + 0.0 for v in f.pose]}
        notes.append(f"# {json.dumps(n)}: {f.source}, confidence {f.confidence:.3f}")
    body = yaml.safe_dump({"robots": robots}, sort_keys=True, default_flow_style=None, allow_unicode=True)
    return "\n".join(notes) + "\n" + body


def write_run(result: RunResult, out: Path, force: bool = False, clock: Stopwatch | None = None) -> RunResult:
    """Write every output of a run into ``out``: built in ``.<out>.partial``, then swapped into place.

    ``out`` is checked first (``outdir.check_out``): an existing one is replaced only with ``force`` and
    only if msotool wrote it. Robot folders get safe, unique names (``outdir.robot_dirs``). Returns the
    result with the ``writing`` and ``figures`` laps of ``clock`` (default: carrying on from the
    result's timings) in its timings, as report.json has them.
    """
    from .io import outdir

    clock = clock or Stopwatch.carry_on(dict(result.timings_s))
    out = outdir.check_out(out, [r["path"] for r in result.inputs], force=force)
    written: list[RunResult] = []
    try:
        outdir.replace_dir(out, lambda tmp: written.append(_write_outputs(result, tmp, clock)))
    except OSError as exc:
        raise OutputError(f"cannot write the outputs: {exc.strerror or exc}", str(out)) from None
    return next((w for w in written if w is not None), result)  # None: a stand-in write_outputs


def _write_outputs(result: RunResult, tmp: Path, clock: Stopwatch) -> RunResult:
    from .io import atomic, outdir
    from .io.mapfile import save_map
    from .io.tum import save_tum
    from .report import write_outputs

    save_map(result.global_grid, tmp / "map.yaml")
    events = "".join(json.dumps(e.row(), sort_keys=True) + "\n" for e in result.transmission.events)
    atomic.write_text(tmp / "events.jsonl", events)
    atomic.write_text(tmp / "frames.yaml", frames_yaml({n: r.frame for n, r in result.robots.items()}))
    dirs = outdir.robot_dirs(result.robots)
    outdir.check_dirs(dirs)
    for n, r in result.robots.items():
        d = tmp / "robots" / dirs[n]
        d.mkdir(parents=True, exist_ok=True)
        save_map(r.grid, d / "map.yaml")
        for label, traj in (("odom", r.odom), ("laser", r.laser), ("ekf", r.ekf)):
            if traj is not None and len(traj):
                save_tum(d / f"{label}.tum", traj)
    clock.lap("writing")
    return write_outputs(result, tmp, clock)
