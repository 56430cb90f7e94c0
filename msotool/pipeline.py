"""The one place that wires the stages: read → acquisition → transmission → merging → metrics.

``run`` is pure computation over a :class:`Session` and returns a :class:`RunResult`; ``write_run``
writes it into an output folder atomically (a killed run leaves no half-written folder).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from . import config
from .acquisition import Acquired, acquire
from .config import Settings
from .errors import InputError, OutputError, UsageError
from .merging import EvidenceMap, apply_mlif, kipm, map_growth, resolve_frames, uipm
from .metrics import compute_run_metrics
from .model import Frame, LayerChange, Pose2D, RobotLog, RobotResult, RunResult, Session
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
) -> RunResult:
    """Run the method of ``settings.method`` on a session (``read_s``: how long reading it took)."""
    say = progress or (lambda _stage: None)
    timings: dict[str, float] = {}
    warnings: Counter[str] = Counter()
    t_start = time.perf_counter()
    if not session.robots:
        raise InputError("no robot found in the recordings", ",".join(r.path for r in session.recordings))

    for rec in session.recordings:  # what the reader recovered, dropped or reordered
        warnings.update(f"reader: {Path(rec.path).name}: {w}" for w in rec.warnings)
    t0_s = session.start_ns * 1e-9
    duration_s = session.duration_s
    period = settings.transmission.period_s
    ticks = np.arange(0.0, duration_s + 1e-9, period) if period > 0 else np.array([duration_s])

    t = time.perf_counter()
    acquired: dict[str, Acquired] = {}
    for name in sorted(session.robots):
        say(f"acquisition: {name}")
        acquired[name] = acquire(session.robots[name], settings.acquisition, ticks, t0_s)
        warnings.update({f"{name}: {k}": v for k, v in acquired[name].warnings.items()})
    timings["acquisition"] = time.perf_counter() - t

    say("merging: frames")
    t = time.perf_counter()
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
    timings["frames"] = time.perf_counter() - t

    say("transmission")
    t = time.perf_counter()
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
    timings["transmission"] = time.perf_counter() - t

    say("merging")
    t = time.perf_counter()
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
    timings["merging"] = time.perf_counter() - t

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
            scan_log=log.scans,
            static_tf=log.static_tf,
        )

    say("metrics")
    t = time.perf_counter()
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
        start_s=t0_s,
        growth=map_growth(rep.delivered, resolution, placed, settings.transmission.broadcast_period_s),
    )
    metrics = compute_run_metrics(result, paths_world, settings.metrics)
    timings["metrics"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_start + read_s
    timings = {"read": read_s, **timings}
    return replace(result, metrics=metrics, timings_s=timings)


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


def write_run(result: RunResult, out: Path, force: bool = False) -> None:
    """Write every output of a run into ``out``: built in ``.<out>.partial``, then swapped into place.

    ``out`` is checked first (``outdir.check_out``): an existing one is replaced only with ``force`` and
    only if msotool wrote it. Robot folders get safe, unique names (``outdir.robot_dirs``).
    """
    from .io import outdir

    out = outdir.check_out(out, [r["path"] for r in result.inputs], force=force)
    try:
        outdir.replace_dir(out, lambda tmp: _write_outputs(result, tmp))
    except OSError as exc:
        raise OutputError(f"cannot write the outputs: {exc.strerror or exc}", str(out)) from None


def _write_outputs(result: RunResult, tmp: Path) -> None:
    from .io import atomic, outdir
    from .io.mapfile import save_map
    from .io.tum import robot_trajectories, save_tum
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
        for label, traj in robot_trajectories(r).items():
            save_tum(d / f"{label}.tum", traj)
    write_outputs(result, tmp)
