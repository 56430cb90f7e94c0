"""The one place that wires the stages: read → acquisition → frames → transmission → merging → metrics.

``run`` is pure computation over a :class:`Session` and returns a :class:`RunResult`; ``write_run``
writes it into an output folder atomically (a killed run leaves no half-written folder).
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import hashlib
import importlib
import json
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np
import yaml

from . import config
from .config import Settings
from .errors import InputError, OutputError, UsageError
from .io.recordings import reread_scans
from .model import (
    Frame,
    Grid,
    LayerChange,
    PackedGrid,
    Pose2D,
    RobotLog,
    RobotResult,
    RunResult,
    ScanPlayback,
    Session,
    Trajectory,
)
from .timing import Stopwatch
from .transmission import Replay, replay
from .workers import acquire_robot, default_workers, one_thread, usable_cores, workers_context

if TYPE_CHECKING:
    from .acquisition import Acquired
    from .merging import EvidenceMap

Progress = Callable[[str], None]


def import_later_stages() -> None:
    """Import acquisition's results' code, merging, metrics and the report's numbers: what comes after
    reading, which needs scipy's image and spatial modules (~0.7 s). Imported where first used, or ahead
    by :func:`acquire_all` once a worker has no robot left (this process would only wait)."""
    from . import acquisition, merging, metrics  # noqa: F401
    from .report import jsonreport  # noqa: F401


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


def typo_warnings(
    session: Session, settings: Settings, initial_poses: Mapping[str, Pose2D] | None
) -> list[str]:
    """Names and topics the settings and sidecars give that no recording has: typos, never ignored."""
    robots = set(session.robots)
    out: list[str] = []

    def unknown(where: str, names: Iterable[object]) -> None:
        for n in sorted({str(n) for n in names} - robots):
            out.append(
                f"{where} names robot {n!r}, which no recording has (robots: {', '.join(sorted(robots))})"[
                    :500
                ]
            )

    unknown("settings robots.<name>", settings.robots)
    unknown("initial_poses.yaml", session.initial_poses or {})
    unknown("--initial-poses", initial_poses or {})
    net = session.network
    if net is not None:
        unknown("dropouts.yaml", {o.robot for o in net.outages} | set(net.failures) | set(net.joins))
    topics = {row[0] for r in session.recordings for row in r.topics}
    for name, rs in sorted(settings.robots.items()):
        for role, topic in sorted(dataclasses.asdict(rs.topics).items()):
            if topic and topic not in topics:
                out.append(f"robots.{name}.topics.{role}: topic {topic} is in no recording")
    return out


def _reference_overlap(reference: Grid | None, grid: Grid) -> list[str]:
    """A reference map whose extent misses the built map's (a wrong origin, another building's map)."""
    if reference is None or not grid.known_cells:
        return []

    def box(g: Grid) -> tuple[float, float, float, float]:
        x, y = g.origin[0], g.origin[1]
        return x, y, x + g.width * g.resolution, y + g.height * g.resolution

    a, b = box(reference), box(grid)
    if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
        return []
    ref = f"[{a[0]:.1f}, {a[2]:.1f}] x [{a[1]:.1f}, {a[3]:.1f}] m"
    built = f"[{b[0]:.1f}, {b[2]:.1f}] x [{b[1]:.1f}, {b[3]:.1f}] m"
    return [f"reference map ({ref}) does not overlap the built map ({built}): its scores mean nothing"]


def _message_times_s(log: RobotLog, start_ns: int) -> np.ndarray:
    """When a robot's recording holds a message (scans and odometry), s from the session start."""
    parts = [s.log_ns for s in (log.scans, log.odom) if s is not None and len(s)]
    if not parts:
        return np.zeros(0)
    return (np.sort(np.concatenate(parts)) - start_ns) * 1e-9


@dataclass(frozen=True)
class Kept:
    """What the stages after acquisition need of one robot's recording: a small part of it."""

    message_times_s: np.ndarray  # when the recording holds a message (transmission's link model)
    ground_truth: Trajectory | None
    scans: ScanPlayback | None  # for session.mcap


def keep(log: RobotLog, start_ns: int) -> Kept:
    """The part of a robot's recording kept past its acquisition; its scans' ranges only where they
    cannot be read again from the recording."""
    gt = log.ground_truth.trajectory() if log.ground_truth is not None and len(log.ground_truth) else None
    playback = None
    if (sc := log.scans) is not None and len(sc):
        origin = log.scan_origin
        rows = {"rows": partial(reread_scans, origin)} if origin is not None else {"ranges": sc.ranges}
        geometry = (sc.angle_min, sc.angle_increment, sc.range_min, sc.range_max, sc.frame_id)
        playback = ScanPlayback(sc.stamps, *geometry, **rows)  # type: ignore[arg-type]
    return Kept(_message_times_s(log, start_ns), gt, playback)


def release(session: Session, name: str) -> None:
    """Drop a robot's recording from ``session`` once acquired (its arrays: scans, odometry, maps), keeping
    its name, topics, transforms and span: hour-long sessions then need no memory for what was read."""
    log = session.robots[name]
    session.robots[name] = replace(
        log, scans=None, odom=None, ground_truth=None, laser_odom=None, maps=(), scan_origin=None
    )


def _inputs_hashes(session: Session) -> tuple[dict[str, str], ...]:
    out = []
    for rec in session.recordings:
        out.append({"path": rec.path, "sha256": file_sha256(Path(rec.path))})
    return tuple(out)


def file_sha256(path: Path) -> str:
    """sha256 of a recording: a file, or a rosbag2 directory's own files (sorted by name), not the rest."""
    from .io.recordings import recording_files

    h = hashlib.sha256()
    for f in recording_files(path):
        if path.is_dir():
            h.update(f.relative_to(path).as_posix().encode() + b"\0")
        with f.open("rb") as fh:
            while block := fh.read(1 << 20):
                h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class FrameEstimate:
    """Where each robot's map frame sits in the world, from the acquired maps and the known poses."""

    frames: dict[str, Frame]
    placed: dict[str, Pose2D]  # the placed robots' frames
    baseline: Grid | None = None  # uipm's merged map: it estimates frames and merges in one step


def _input_warnings(
    session: Session, settings: Settings, initial_poses: Mapping[str, Pose2D] | None
) -> Counter[str]:
    """What the reader recovered, dropped or reordered, the settings' names that match no robot, and what
    loading the reference map found."""
    warnings: Counter[str] = Counter()
    for rec in session.recordings:
        warnings.update(f"reader: {Path(rec.path).name}: {w}" for w in rec.warnings)
    warnings.update(typo_warnings(session, settings, initial_poses))
    warnings.update(session.reference_warnings)
    return warnings


def _growth(settings: Settings, rep: Replay, estimate: FrameEstimate) -> tuple[tuple[float, PackedGrid], ...]:
    """The global map's known cells over time, from the windows as they were delivered."""
    from .merging import map_growth

    return map_growth(
        rep.delivered,
        settings.acquisition.resolution_m,
        estimate.placed,
        settings.transmission.broadcast_period_s,
    )


def run(
    session: Session,
    settings: Settings,
    initial_poses: Mapping[str, Pose2D] | None = None,
    progress: Progress | None = None,
    read_s: float = 0.0,
    *,
    workers: int | None = None,
    clock: Stopwatch | None = None,
    release_recordings: bool = False,
    on_idle_core: Callable[[], None] | None = None,
) -> RunResult:
    """Run the method of ``settings.method`` on a session.

    ``clock``: the command's stopwatch, whose laps so far (import, read) the timings carry on from;
    without one, the timings start with a ``read`` lap of ``read_s``. ``workers``: acquisition
    processes (:func:`acquire_all`). ``release_recordings``: drop each robot's recording from
    ``session`` as soon as it is acquired (:func:`release`; the session cannot be run again), so that
    memory does not grow with the recordings' length; the outputs are the same. ``on_idle_core``:
    called once acquisition leaves a core idle (:func:`acquire_all`), e.g. to start the report's work.
    """
    say = progress or (lambda _stage: None)
    if clock is None:
        clock = Stopwatch(time.perf_counter() - read_s)
        clock.lap("read")
    if not session.robots:
        raise InputError("no robot found in the recordings", ",".join(r.path for r in session.recordings))
    warnings = _input_warnings(session, settings, initial_poses)
    kept = {n: keep(log, session.start_ns) for n, log in session.robots.items()}
    acquired = acquire_all(session, settings, warnings, say, workers, release_recordings, on_idle_core)
    clock.lap("acquisition")
    say("merging: frames")
    estimate = estimate_frames(session, settings, acquired, initial_poses, warnings)
    clock.lap("frames")
    sent, paths_world = acquired, {n: acquired[n].ekf.in_frame(p).xy for n, p in estimate.placed.items()}
    corrected: dict[str, Trajectory] = {}
    if settings.method == "mso" and settings.merging.correct_drift and len(estimate.placed) > 1:
        say("merging: drift")
        sent, corrected = drift_corrected(session, settings, acquired, estimate.placed, warnings)
        paths_world = {n: t.xy for n, t in corrected.items()}
        clock.lap("drift")
    say("transmission")
    rep = transmit(session, settings, sent, estimate.placed, kept)
    clock.lap("transmission")
    say("merging")
    global_grid, layers = merge(settings, sent, estimate, rep, paths_world)
    clock.lap("merging")
    warnings.update(_reference_overlap(session.reference, global_grid))
    robots = robot_results(session, acquired, estimate.frames, kept, corrected)
    say("metrics")
    result = RunResult(
        method=settings.method,
        settings=settings,
        settings_hash=config.settings_hash(settings),
        inputs=_inputs_hashes(session),
        robots=robots,
        global_grid=global_grid,
        transmission=rep.summary,
        layers=layers,
        reference=session.reference,
        warnings=warnings,
        session_duration_s=session.duration_s,
        start_s=session.start_ns * 1e-9,
        growth=_growth(settings, rep, estimate),
    )
    from .metrics import compute_run_metrics, robot_metrics

    metrics = compute_run_metrics(result, paths_world, settings.metrics)
    per_robot = {n: robot_metrics(r, settings.metrics) for n, r in sorted(robots.items())}
    clock.lap("metrics")
    return replace(result, metrics=metrics, robot_metrics=per_robot, timings_s=clock.timings())


def drift_corrected(
    session: Session,
    settings: Settings,
    acquired: Mapping[str, Acquired],
    placed: Mapping[str, Pose2D],
    warnings: Counter[str],
) -> tuple[dict[str, Acquired], dict[str, Trajectory]]:
    """The robots' windows with the drift across robots corrected (:func:`merging.drift.correct_drift`;
    the unplaced robots' as they were), and the placed robots' fused paths in the world, corrected.

    A correction after which the robots' windows disagree on more cells (one robot's wall, another's free
    space) than before is not applied: its links agreed with each other but not with the maps (on the
    Radish infinite-corridor split, robots 4-8 m off their truth: 42 % more such cells, and a worse map;
    18-54 % fewer on the seven other sessions measured, where it stays applied).
    """
    from .merging.drift import RobotPath, correct_drift, corrected_windows, disagreeing_cells

    paths = {
        n: RobotPath(
            a.ekf.stamps, a.ekf.in_frame(placed[n]).poses, a.grid, placed[n], 0.5 * a.window_m, a.loops
        )
        for n, a in acquired.items()
        if n in placed
    }
    corrections, links = correct_drift(paths, settings.acquisition.loop_closure)
    as_placed = {n: Trajectory(p.stamps, *p.poses.T) for n, p in paths.items()}
    if not any(c.moved for c in corrections.values()):
        return dict(acquired), as_placed
    start_s = session.start_ns * 1e-9
    sent = {
        n: replace(a, windows=corrected_windows(a.windows, placed[n], corrections[n], start_s))
        if n in corrections
        else a
        for n, a in acquired.items()
    }
    res = settings.acquisition.resolution_m
    before = disagreeing_cells({n: a.windows for n, a in acquired.items()}, placed, res)
    after = disagreeing_cells({n: a.windows for n, a in sent.items()}, placed, res)
    if after >= before:
        warnings["merging: drift correction not applied: the robots' maps disagree more with it (cells)"] += (
            after - before
        )
        return dict(acquired), as_placed
    warnings["merging: drift corrected where the robots' maps meet (links)"] += links
    world = {n: corrections[n].apply(p.stamps, p.poses) for n, p in paths.items()}
    return sent, {n: Trajectory(p.stamps, *world[n].T) for n, p in paths.items()}


def tick_times_s(session: Session, settings: Settings) -> np.ndarray:
    """The transmission ticks, s from the session start (one at its end without a period)."""
    period = settings.transmission.period_s
    duration_s = session.duration_s
    return np.arange(0.0, duration_s + 1e-9, period) if period > 0 else np.array([duration_s])


def _scan_count(log: RobotLog) -> int:
    return len(log.scans) if log.scans is not None else 0


def trim_heap() -> None:
    """Give the C heap's free memory back to the system (glibc's ``malloc_trim``; nothing elsewhere).

    Reading leaves the heap fragmented with what it freed (the accumulators' growing buffers, a message
    object per message): after the recordings are released, glibc would keep about half of what they took
    (45 of 90 MB for a 30-minute office3 session), growing with the session's length.
    """
    with contextlib.suppress(OSError, AttributeError):  # not glibc
        ctypes.CDLL("libc.so.6").malloc_trim(0)


class _Handoff:
    """A robot's recording on its way to a worker: pickled as the RobotLog it holds, which it then lets
    go of. The executor keeps a call's arguments until its result is back; this way not the recording."""

    def __init__(self, log: RobotLog) -> None:
        self._log: RobotLog | None = log

    def __reduce__(self) -> tuple[type[RobotLog], tuple[object, ...]]:
        log, self._log = self._log, None
        if log is None:
            raise RuntimeError("a recording is handed to one worker, once")
        return RobotLog, tuple(getattr(log, f.name) for f in dataclasses.fields(log))


def acquire_all(
    session: Session,
    settings: Settings,
    warnings: Counter[str],
    say: Progress | None = None,
    workers: int | None = None,
    release_recordings: bool = False,
    on_idle: Callable[[], None] | None = None,
) -> dict[str, Acquired]:
    """The acquisition stage for every robot (by name), in ``workers`` processes (None:
    :func:`default_workers`); their warnings prefixed with the robot's. ``release_recordings``:
    :func:`release` each robot's recording once a worker has it, or once acquired here. ``on_idle``:
    called once, when a core has no acquisition left to run (a worker with no robot to take, or at once
    where this process acquires alone and has a core beside it).

    Robots are independent until transmission and acquisition is deterministic, so any number of
    workers gives the serial result bit for bit (progress and warnings in the same order too).
    Workers come from a fork server (no fork of this process's threads, e.g. the progress
    spinner's) that has imported acquisition once.
    """
    ticks = tick_times_s(session, settings)
    t0_s = session.start_ns * 1e-9
    names = sorted(session.robots)
    n = default_workers(len(names)) if workers is None else max(1, min(workers, len(names)))
    acquired: dict[str, Acquired] = {}
    with contextlib.ExitStack() as stack:
        queue = None
        if n > 1:
            pool = stack.enter_context(
                ProcessPoolExecutor(n, mp_context=workers_context(), initializer=one_thread)
            )

            def submit(log: RobotLog) -> Future[Acquired]:
                return pool.submit(acquire_robot, log, settings.acquisition, ticks, t0_s)

            queue = _Queue(n, session, submit, partial(_when_idle, on_idle))
            queue.start(release_recordings)
        elif on_idle is not None and usable_cores() > 1:
            on_idle()
        for name in names:
            if say is not None:
                say(f"acquisition: {name}")
            if queue is not None:
                acquired[name] = queue.result(name)
            else:
                acquired[name] = acquire_robot(session.robots[name], settings.acquisition, ticks, t0_s)
                if release_recordings:
                    release(session, name)
            if release_recordings:
                trim_heap()  # the recording's memory, and first what reading freed
            warnings.update({f"{name}: {k}": v for k, v in acquired[name].warnings.items()})
    return acquired


def _when_idle(on_idle: Callable[[], None] | None) -> None:
    """A core has no acquisition left to run: the caller's work there first (another process's), then
    this process's imports of the later stages (with both cores busy they would slow a worker down),
    and the compiled kernels, which the drift correction's search for links uses (1-2 s to load)."""
    if on_idle is not None:
        on_idle()
    import_later_stages()
    from .acquisition.kernels import COMPILED

    importlib.import_module(COMPILED)


class _Queue:
    """The robots' acquisitions on a pool, one call per worker at a time, the longest recordings first
    (no worker is left alone with a long one at the end). A call waiting for a worker would hold its
    robot's recording, pickled, here."""

    def __init__(
        self,
        workers: int,
        session: Session,
        submit: Callable[[RobotLog], Future[Acquired]],
        on_idle: Callable[[], None] | None = None,
    ) -> None:
        self.workers, self.session, self.submit, self.on_idle = workers, session, submit, on_idle
        self.waiting = sorted(session.robots, key=lambda name: (-_scan_count(session.robots[name]), name))
        self.futures: dict[str, Future[Acquired]] = {}
        self.release = False

    def start(self, release_recordings: bool) -> None:
        self.release = release_recordings
        while self.waiting and len(self.futures) < self.workers:
            self._submit()
        self._idle()

    def _idle(self) -> None:
        """Call ``on_idle`` (once) when no robot waits and a core has nothing to do (with more workers
        than cores, the cores are shared until fewer robots are left than cores)."""
        idle, running = self.on_idle, sum(not f.done() for f in self.futures.values())
        if idle is not None and not self.waiting and running < min(self.workers, usable_cores()):
            self.on_idle = None
            idle()

    def _submit(self) -> None:
        name = self.waiting.pop(0)
        # acquisition uses no ground truth: it stays here (a worker gets its own copy of the rest)
        log = cast(RobotLog, _Handoff(replace(self.session.robots[name], ground_truth=None)))
        self.futures[name] = self.submit(log)
        del log
        if self.release:  # from here only the hand-off holds it, until it is pickled
            release(self.session, name)

    def result(self, name: str) -> Acquired:
        """The robot's result, submitting the others' calls as workers come free."""
        while name not in self.futures or not self.futures[name].done():
            running = [f for f in self.futures.values() if not f.done()]
            if running:
                wait(running, return_when=FIRST_COMPLETED)
            while self.waiting and sum(not f.done() for f in self.futures.values()) < self.workers:
                self._submit()
            self._idle()
        return self.futures[name].result()


def estimate_frames(
    session: Session,
    settings: Settings,
    acquired: Mapping[str, Acquired],
    initial_poses: Mapping[str, Pose2D] | None,
    warnings: Counter[str],
) -> FrameEstimate:
    """Each robot's frame in the world: known poses, estimated from the maps, or unplaced (warned)."""
    from .merging import resolve_frames, uipm

    grids = {n: a.grid for n, a in acquired.items()}
    known = known_poses(session, settings, initial_poses)
    if settings.merging.frames == "known":
        missing = sorted(set(grids) - set(known))
        if missing:
            raise UsageError(f"merging.frames is 'known' but no initial pose for {', '.join(missing)}")
    baseline = None
    if settings.method == "uipm":
        # known poses only move the finished estimate onto the world (for scoring), never guide it
        baseline, frames = uipm(grids, settings.merging, known=known, seed=settings.seed)
    else:
        frames = resolve_frames(grids, known, settings.merging)
    for n, f in frames.items():
        if not f.placed:
            reason = f" ({f.reason})" if f.reason else ""
            warnings[f"{n}: could not be placed in the world{reason}; left out of the global map"] += 1
        elif baseline is None and f.source == "estimated" and f.confidence < 0.5:
            # MSO's confidence is a probability (UIPM's is m-explore's inlier ratio): more likely off
            warnings[
                f"{n}: placed from the maps with confidence {f.confidence:.2f} (the probability that it lies "
                "within 0.1 m / 2° of its true place): its map and the others' disagree, or it is off"
            ] += 1
    return FrameEstimate(frames, {n: f.pose for n, f in frames.items() if f.placed}, baseline)


def transmit(
    session: Session,
    settings: Settings,
    acquired: Mapping[str, Acquired],
    placed: Mapping[str, Pose2D],
    kept: Mapping[str, Kept],
) -> Replay:
    """The transmission stage over the placed robots' windows, into an evidence map in the world frame."""
    order = robot_order(sorted(session.robots), settings)
    spans = {
        n: ((log.start_ns - session.start_ns) * 1e-9, (log.end_ns - session.start_ns) * 1e-9)
        for n, log in session.robots.items()
    }
    from .merging import EvidenceMap

    resolution = settings.acquisition.resolution_m
    return replay(
        {n: a.windows for n, a in acquired.items() if n in placed},
        session.network,
        {n: s for n, s in spans.items() if n in placed},
        [n for n in order if n in placed],
        settings.transmission,
        lambda: EvidenceMap(resolution, dict(placed)),
        end_s=session.duration_s,
        message_times_s={n: kept[n].message_times_s for n in placed},
    )


def merge(
    settings: Settings,
    acquired: Mapping[str, Acquired],
    estimate: FrameEstimate,
    rep: Replay,
    paths_world: Mapping[str, np.ndarray],
) -> tuple[Grid, tuple[LayerChange, ...]]:
    """The global map by the settings' method, and (mso) what each MLIF layer changed."""
    from .merging import apply_mlif, kipm

    if settings.method == "mso":
        evidence = _evidence(settings, acquired, estimate, rep)
        grid, layers = apply_mlif(evidence, paths_world, settings.merging.layers)
        return grid, tuple(layers)
    if settings.method == "kipm":
        return kipm({n: a.grid for n, a in acquired.items()}, estimate.frames), ()
    assert estimate.baseline is not None  # uipm merged while it estimated the frames
    return estimate.baseline, ()


def _evidence(
    settings: Settings, acquired: Mapping[str, Acquired], estimate: FrameEstimate, rep: Replay
) -> EvidenceMap:
    """What MLIF filters: the windows that reached the master; a lone robot's whole map.

    A lone robot is its own master and sends nothing: its windows are only the crops it would have
    sent, and a long-range lidar sees far beyond them.
    """
    from .merging import EvidenceMap

    if len(acquired) == 1 and len(estimate.placed) == 1:
        ((name, a),) = acquired.items()
        evidence = EvidenceMap(settings.acquisition.resolution_m, dict(estimate.placed))
        evidence.merge_grid(name, a.grid)
        return evidence
    global_map = rep.global_map
    assert isinstance(global_map, EvidenceMap)  # replay hands back the map new_map made
    return global_map


def robot_results(
    session: Session,
    acquired: Mapping[str, Acquired],
    frames: Mapping[str, Frame],
    kept: Mapping[str, Kept],
    corrected: Mapping[str, Trajectory] | None = None,
) -> dict[str, RobotResult]:
    """What the run made of each robot, with its ground truth (world frame) where it has one, and its
    path in the world as the drift correction left it (where it ran)."""
    robots: dict[str, RobotResult] = {}
    for n, a in acquired.items():
        path = (corrected or {}).get(n)
        robots[n] = RobotResult(
            name=n,
            ekf=a.ekf,
            grid=a.grid,
            frame=frames.get(n, Frame.unplaced()),
            odom=a.odom,
            laser=a.laser,
            ground_truth=kept[n].ground_truth,
            scans=a.scans,
            warnings=a.warnings,
            scan_log=kept[n].scans,
            static_tf=session.robots[n].static_tf,
            window_m=a.window_m,
            corrected=path,
        )
    return robots


def frames_yaml(frames: Mapping[str, Frame]) -> str:
    """``frames.yaml`` in initial_poses.yaml's format, emitted by a YAML emitter (names are data).

    Each frame's source and confidence are comments above, the names JSON-quoted (a comment holds no
    newline); an unplaced robot is only a comment, with the reason it was not placed.
    """
    notes = ["# source and confidence of each robot's frame:"]
    robots: dict[str, dict[str, list[float]]] = {}
    for n in sorted(frames):
        f = frames[n]
        if not f.placed:
            why = f": {' '.join(f.reason.split())}" if f.reason else ""  # one line: a comment ends at one
            notes.append(f"# {json.dumps(n)}: could not be placed{why}")
            continue
        robots[n] = {"initial_pose": [round(float(v), 6) + 0.0 for v in f.pose]}
        notes.append(f"# {json.dumps(n)}: {f.source}, confidence {f.confidence:.3f}")
    body = yaml.safe_dump({"robots": robots}, sort_keys=True, default_flow_style=None, allow_unicode=True)
    return "\n".join(notes) + "\n" + body


def write_run(
    result: RunResult,
    out: Path,
    force: bool = False,
    figures: bool = True,
    clock: Stopwatch | None = None,
    apart: bool = False,
) -> RunResult:
    """Write every output of a run into ``out``: built in ``.<out>.partial``, then swapped into place.

    ``out`` is checked first (``outdir.check_out``): an existing one is replaced only with ``force`` and
    only if msotool wrote it. Robot folders get safe, unique names (``outdir.robot_dirs``).
    ``figures=False`` leaves out report.html and figures/ (a sweep that only needs the numbers).
    ``apart``: draw the figures in another process while this one writes the rest, where there is a core
    for it (the same bytes). Returns the result with the ``writing`` (and ``figures``) laps of ``clock``
    (default: carrying on from the result's timings) in its timings, as report.json has them.
    """
    from .io import outdir

    clock = clock or Stopwatch.carry_on(dict(result.timings_s))
    out = outdir.check_out(out, [r["path"] for r in result.inputs], force=force)
    written: list[RunResult] = []

    def build(tmp: Path) -> None:
        written.append(_write_outputs(result, tmp, figures, clock, apart))

    try:
        outdir.replace_dir(out, build)
    except OSError as exc:
        raise OutputError(f"cannot write the outputs: {exc.strerror or exc}", str(out)) from None
    return next((w for w in written if w is not None), result)  # None: a stand-in write_outputs


def _write_outputs(result: RunResult, tmp: Path, figures: bool, clock: Stopwatch, apart: bool) -> RunResult:
    from .io import atomic, outdir
    from .io.mapfile import save_map
    from .io.tum import robot_trajectories, save_tum
    from .report import FiguresApart, write_outputs

    drawing = FiguresApart(result, tmp) if figures and apart and FiguresApart.available() else None
    try:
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
        clock.lap("writing")
        return write_outputs(result, tmp, figures=figures, clock=clock, apart=drawing)
    finally:
        if drawing is not None:
            drawing.close()  # waited for already, unless something here failed first
