"""Top-level simulation: robots exploring a world with people walking and a network that fails.

``simulate(...)`` returns a :class:`SimSession` of arrays; ``msotool.sim.recorder`` turns it into recordings.
Times inside the session are seconds from its start ``t0_ns`` (the first message of all recordings).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..errors import UsageError
from ..model import Grid, LinkOutage, NetworkEvents, Pose2D
from . import robot as rb
from .explore import plan_to_frontier
from .lidar import LIDARS, RATE_RANGE_HZ, LidarSpec, cast_glass, cast_rays, lidar_spec, measure
from .mapping import LogOddsGrid
from .people import PERSON_RADIUS_M, Walker, make_walkers
from .worlds import WORLDS, World

EPOCH_NS = 1_700_000_000 * 10**9
DT_S = 0.05  # 20 Hz: odometry, ground truth and tf rate
PLAN_EVERY = 4  # exploration decisions at 5 Hz, whatever the lidar rate
MAP_EVERY = 20  # 1 Hz map
GT_EVERY = 2  # 10 Hz ground truth (keeps the sample logs small)
ROBOT_DISC_M = 0.09  # what other robots' lidars see of a robot
REPLAN_S = 2.0
ACC_MPS2 = 0.5  # acceleration limits
ALPHA_RPS2 = 3.75
TRAIL_STEPS = 24  # 1.2 s of true poses: the longest sweep (an LDS-01 at 1 Hz) and a step to spare


@dataclass(frozen=True)
class Preset:
    world: str
    robots: int
    duration_s: float
    seed: int
    lidar: str = "lds01"
    v_max_mps: float = rb.V_MAX_MPS
    faults: bool = False  # wheel-odometry stalls and yaw glitches besides the drift


PRESETS: dict[str, Preset] = {
    "office3": Preset("office", 3, 180.0, 3),
    "office5": Preset("office", 5, 180.0, 5),
    "building7": Preset("building", 7, 300.0, 7),
    "office": Preset("office", 3, 180.0, 0),
    "building": Preset("building", 7, 300.0, 0),
    "rooms": Preset("rooms", 3, 180.0, 0),
    # a Pioneer-like robot with a SICK LMS in a large building, its wheels stalling and glitching
    "campus": Preset("campus", 4, 300.0, 0, "sick", 0.5, True),
}


@dataclass
class SimRobot:
    """One robot's recorded streams. Rows of ``odom`` (at ``odom_t``, s) and ``gt`` (at ``gt_t``): x, y, yaw,
    vx, wz."""

    name: str
    index: int
    profile: rb.DriftProfile
    initial_pose: Pose2D  # world frame
    start_s: float
    end_s: float  # last message time
    odom_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    odom: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    gt_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gt: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    scan_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scans: np.ndarray = field(default_factory=lambda: np.zeros((0, 360), dtype=np.float32))
    maps: list[tuple[float, Grid]] = field(default_factory=list)
    slips: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    stalls: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (start, end) s
    glitches: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (time s, yaw step rad)


@dataclass
class SimSession:
    scenario: str
    world: World
    seed: int
    duration_s: float
    t0_ns: int
    lidar: LidarSpec
    robots: dict[str, SimRobot]
    network: NetworkEvents
    reference: Grid
    initial_poses: dict[str, Pose2D]
    people: tuple[Walker, ...] = ()
    log_every_m: float | None = None  # scans (and odometry) logged only after this much travel


@dataclass
class _Robot:
    """A robot's state during the simulation."""

    i: int
    rng: np.random.Generator
    start_s: float
    end_s: float
    profile: rb.DriftProfile
    pose: list[float]  # true pose, world frame
    slips: np.ndarray
    explore: LogOddsGrid  # from true poses, world frame: drives exploration decisions
    slam: LogOddsGrid  # from SLAM-like poses, the robot's map frame: recorded on /<ns>/map
    stalls: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    glitches: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    pending: tuple[float, float] = (0.0, 0.0)  # encoder motion held back by a stall
    odom: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    v: float = 0.0  # true velocities
    w: float = 0.0
    vc: float = 0.0  # wheel (commanded) velocities
    wc: float = 0.0
    meas: tuple[float, float] = (0.0, 0.0)  # velocities the encoders reported over the last step
    slam_err: np.ndarray = field(default_factory=lambda: np.zeros(3))
    path: np.ndarray | None = None
    idx: int = 0
    next_plan: float = 0.0
    blocked: list[tuple[float, float]] = field(default_factory=list)
    stopped_s: float = 0.0
    goal_since: float = 0.0
    best_d: float = np.inf
    rows_t: list[float] = field(default_factory=list)
    rows_o: list[tuple[float, ...]] = field(default_factory=list)
    rows_g: list[tuple[float, ...]] = field(default_factory=list)
    rows_gt: list[float] = field(default_factory=list)
    scan_t: list[float] = field(default_factory=list)
    scans: list[np.ndarray] = field(default_factory=list)
    maps: list[tuple[float, Grid]] = field(default_factory=list)
    last_slam: tuple[float, float, float, float] = (np.inf, np.inf, 0.0, -np.inf)  # x, y, yaw, t
    # the last steps' true poses (t, x, y, yaw): where a sweeping lidar's beams were taken
    trail: deque[tuple[float, float, float, float]] = field(default_factory=lambda: deque(maxlen=TRAIL_STEPS))


@dataclass(frozen=True)
class _Ctx:
    """What every step of one simulation needs."""

    world: World
    lidar: LidarSpec
    angles: np.ndarray
    map_poses: str
    v_max: float
    walkers: tuple[Walker, ...]


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def plan_network(names: list[str], duration_s: float) -> NetworkEvents:
    """Link outages, the master's failure (the least-numbered robot, at 60%), one explorer failure and, with
    four or more robots, a late join."""
    n, d = len(names), duration_s
    outages = []
    if n >= 2:
        outages.append(LinkOutage(names[1], round(0.25 * d, 1), round(0.33 * d, 1)))
    if n >= 3:
        outages.append(LinkOutage(names[2], round(0.45 * d, 1), round(0.51 * d, 1)))
    if n >= 5:
        outages.append(LinkOutage(names[3], round(0.70 * d, 1), round(0.78 * d, 1)))
    failures: dict[str, float] = {}
    joins: dict[str, float] = {}
    if n >= 2:
        failures[names[0]] = round(0.6 * d, 1)
    if n >= 4:
        failures[names[n - 2]] = round(0.8 * d, 1)
        joins[names[n - 1]] = round(0.15 * d, 1)
    elif n == 3:
        failures[names[2]] = round(0.85 * d, 1)
    return NetworkEvents(tuple(outages), failures, joins)


def _controller(
    x: float, y: float, yaw: float, path: np.ndarray, idx: int, v_max: float = rb.V_MAX_MPS
) -> tuple[float, float, int, bool]:
    """Pure pursuit: (v, w, new progress index, goal reached)."""
    k = min(idx + 25, len(path))
    d = np.hypot(path[idx:k, 0] - x, path[idx:k, 1] - y)
    idx = idx + int(np.argmin(d))
    if math.hypot(path[-1, 0] - x, path[-1, 1] - y) < 0.25:
        return 0.0, 0.0, idx, True
    ahead = np.hypot(path[idx:, 0] - x, path[idx:, 1] - y)
    far = np.flatnonzero(ahead > 0.35)
    tx, ty = path[idx + int(far[0])] if far.size else path[-1]
    e = (math.atan2(ty - y, tx - x) - yaw + math.pi) % (2 * math.pi) - math.pi
    w = max(-1.8, min(1.8, 2.5 * e))
    v = 0.0 if abs(e) > 0.6 else v_max * (1.0 - abs(e) / 0.8)
    return v, w, idx, False


def _check(
    scenario: str, map_poses: str, lidar: str | None, scan_rate_hz: float | None, log_every_m: float | None
) -> Preset:
    if map_poses not in ("slam", "odom"):
        raise UsageError(f"map_poses must be 'slam' or 'odom', not {map_poses!r}")
    if scenario not in PRESETS:
        raise UsageError(f"unknown scenario {scenario!r}; choose one of {', '.join(PRESETS)}")
    if lidar is not None and lidar not in LIDARS:
        raise UsageError(f"unknown lidar {lidar!r}; choose one of {', '.join(LIDARS)}")
    lo, hi = RATE_RANGE_HZ
    if scan_rate_hz is not None and not lo <= scan_rate_hz <= hi:
        raise UsageError(f"--scan-rate must be {lo:g}..{hi:g} Hz")
    if log_every_m is not None and not (math.isfinite(log_every_m) and log_every_m > 0):
        raise UsageError("--log-every-m must be a positive distance")
    return PRESETS[scenario]


def check_options(
    scenario: str,
    robots: int | None = None,
    duration_s: float | None = None,
    map_poses: str = "slam",
    lidar: str | None = None,
    scan_rate_hz: float | None = None,
    log_every_m: float | None = None,
) -> tuple[Preset, World, int, float]:
    """:func:`simulate`'s options checked (UsageError) before any work: its preset, world, robots and
    duration. The CLI calls it before it shows progress, so a wrong option is the only line printed."""
    pre = _check(scenario, map_poses, lidar, scan_rate_hz, log_every_m)
    world = WORLDS[pre.world]()  # cheap: a few walls and routes
    n = pre.robots if robots is None else robots
    dur = pre.duration_s if duration_s is None else float(duration_s)
    if not 1 <= n <= len(world.starts):
        raise UsageError(f"--robots must be 1..{len(world.starts)} for world {world.name!r}")
    if not (math.isfinite(dur) and dur > 0):
        raise UsageError("--duration must be positive")
    return pre, world, n, dur


def simulate(
    scenario: str,
    robots: int | None = None,
    seed: int | None = None,
    duration_s: float | None = None,
    map_poses: str = "slam",
    lidar: str | None = None,
    scan_rate_hz: float | None = None,
    log_every_m: float | None = None,
    faults: bool | None = None,
    sweep: bool = False,
) -> SimSession:
    """Simulate SCENARIO (a preset like ``office3``, or a world name) and return every robot's streams.

    ``map_poses`` says which poses build the recorded ``/<ns>/map``: ``"slam"`` (the true pose in the
    robot's frame plus a small, slowly varying error, as a SLAM node would publish) or ``"odom"`` (the
    drifting wheel odometry). ``lidar`` (``LIDARS``), ``scan_rate_hz`` (1-40) and ``faults`` (wheel stalls
    and yaw glitches) override the preset's; ``log_every_m`` keeps a scan and its odometry only after that
    much travel by odometry, as CARMEN loggers do; with ``sweep`` the lidar takes its beams one after
    another as its head turns (:func:`lidar.sweeping`), from the scan's stamp on (REP 117), while the
    robot moves."""
    pre, world, n, dur = check_options(
        scenario, robots, duration_s, map_poses, lidar, scan_rate_hz, log_every_m
    )
    seed = pre.seed if seed is None else seed
    spec = lidar_spec(lidar or pre.lidar, scan_rate_hz, sweep)
    faulty = pre.faults if faults is None else faults
    names = [f"tb3_{i}" for i in range(n)]
    net = plan_network(names, dur)
    seqs = np.random.SeedSequence(seed).spawn(n + 1)
    walkers = make_walkers(world.routes, np.random.default_rng(seqs[n]))
    c = _Ctx(world, spec, spec.angles, map_poses, pre.v_max_mps, walkers)
    states = [_new_robot(c, i, name, net, dur, seqs[i], faulty) for i, name in enumerate(names)]
    _run(c, states, dur)
    out = {name: _finish(s, name, world, spec) for s, name in zip(states, names, strict=True)}
    if log_every_m is not None:
        for r in out.values():
            _log_by_distance(r, log_every_m)
    poses: dict[str, Pose2D] = {name: world.starts[i] for i, name in enumerate(names)}
    return SimSession(
        scenario,
        world,
        seed,
        dur,
        EPOCH_NS,
        spec,
        out,
        net,
        world.reference(0.05),
        poses,
        walkers,
        log_every_m,
    )


def _new_robot(
    c: _Ctx, i: int, name: str, net: NetworkEvents, dur: float, seq: np.random.SeedSequence, faulty: bool
) -> _Robot:
    world = c.world
    rng = np.random.default_rng(seq)
    start_s, end_s = net.joins.get(name, 0.0), net.failures.get(name, dur)
    profile = rb.profile_for(i, faulty)
    reach = max(world.width_m, world.height_m) + 4.0
    mr = c.lidar.map_range_m
    s = _Robot(
        i=i,
        rng=rng,
        start_s=start_s,
        end_s=end_s,
        profile=profile,
        pose=list(world.starts[i]),
        slips=rb.slip_intervals(profile, start_s, end_s, rng),
        explore=LogOddsGrid(-1.0, -1.0, world.width_m + 2, world.height_m + 2, 0.1, mr),
        slam=LogOddsGrid(-reach, -reach, 2 * reach, 2 * reach, 0.05, mr),
    )
    s.stalls, s.glitches = rb.fault_events(profile, start_s, end_s, rng)
    return s


def _finish(s: _Robot, name: str, world: World, spec: LidarSpec) -> SimRobot:
    r = SimRobot(name, s.i, s.profile, world.starts[s.i], s.start_s, s.end_s)
    r.odom_t = np.array(s.rows_t, dtype=np.float64)
    r.odom = np.array(s.rows_o, dtype=np.float64).reshape(-1, 5)
    r.gt_t = np.array(s.rows_gt, dtype=np.float64)
    r.gt = np.array(s.rows_g, dtype=np.float64).reshape(-1, 5)
    r.scan_t = np.array(s.scan_t, dtype=np.float64)
    r.scans = np.array(s.scans, dtype=np.float32).reshape(-1, spec.beams)
    r.maps = s.maps
    r.slips = s.slips
    r.stalls, r.glitches = s.stalls, s.glitches
    r.end_s = float(r.odom_t[-1]) if r.odom_t.size else r.start_s
    return r


def _due_scans(k: int, rate_hz: float) -> list[float]:
    """Fractions of step k (0 = its start) at which a scan is due: scans are stamped j / rate."""
    lo = math.ceil(k * DT_S * rate_hz - 1e-6)
    hi = math.ceil((k + 1) * DT_S * rate_hz - 1e-6)
    return [min(max((j / rate_hz - k * DT_S) / DT_S, 0.0), 1.0) for j in range(lo, hi)]


def _run(c: _Ctx, states: list[_Robot], dur: float) -> None:
    """Step every robot at 20 Hz: record, scan (at the scan's own stamps), plan and move."""
    steps = round(dur / DT_S)
    tau, sig_xy, sig_yaw = 5.0, 0.02, 0.004  # SLAM pose error: Ornstein-Uhlenbeck, ~2 cm, ~0.2 deg
    a_ou = math.exp(-DT_S / tau)
    b_ou = math.sqrt(1 - a_ou * a_ou)
    for k in range(steps + 1):
        t = round(k * DT_S, 6)
        present = [s for s in states if s.start_s <= t]
        active = [s for s in present if t <= s.end_s]
        people = np.array([w.position(t) for w in c.walkers]).reshape(-1, 2)
        due = _due_scans(k, c.lidar.rate_hz)
        for s in active:
            x, y, yaw = s.pose
            # record the state at t (velocities: those of the last step)
            s.rows_t.append(t)
            s.rows_o.append((*s.odom, *s.meas))
            s.trail.append((t, x, y, yaw))
            if k % GT_EVERY == 0 or not s.rows_gt or t >= s.end_s:
                s.rows_gt.append(t)
                s.rows_g.append((x, y, yaw, s.v, s.w))
            err = s.slam_err
            err *= a_ou
            err += b_ou * np.array([sig_xy, sig_xy, sig_yaw]) * s.rng.standard_normal(3)
            if due and due[0] < 1e-6:
                _scan(c, s, t, (x, y, yaw), present, people)
            if k % PLAN_EVERY == 0:
                _plan(s, t, x, y, active, k % MAP_EVERY == 0)
            if t >= s.end_s or k == steps:
                continue
            _move(c, s, t, present, people)
            for f in due:
                stamp = round(t + f * DT_S, 6)
                if f >= 1e-6 and stamp <= s.end_s:  # a scan between two steps sees the pose in between
                    nx, ny, nyaw = s.pose
                    pose = (x + f * (nx - x), y + f * (ny - y), wrap(yaw + f * wrap(nyaw - yaw)))
                    ppl = np.array([w.position(stamp) for w in c.walkers]).reshape(-1, 2)
                    _scan(c, s, stamp, pose, present, ppl)
        if all(t > s.end_s for s in states):
            break


def _ranges(
    c: _Ctx, s: _Robot, sxy: np.ndarray, yaw: float | np.ndarray, present: list[_Robot], people: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(measured ranges, ranges for the robot's exploration map): glass that gives no return hides nothing
    from the lidar, but exploration treats it as the wall it is (a stand-in for bumpers and sonars)."""
    world, lidar = c.world, c.lidar
    others = [o for o in present if o is not s]
    discs = np.vstack([people, np.array([o.pose[:2] for o in others]).reshape(-1, 2)])
    radii = np.concatenate([np.full(len(people), PERSON_RADIUS_M), np.full(len(others), ROBOT_DISC_M)])
    if world.legs.shape[0]:
        discs = np.vstack([discs, world.legs[:, :2]])
        radii = np.concatenate([radii, world.legs[:, 2]])
    dirs = np.column_stack([np.cos(yaw + c.angles), np.sin(yaw + c.angles)])
    true_r = cast_rays(sxy, dirs, world.boxes, discs, radii, lidar.range_max_m)
    if not world.glass.shape[0]:
        meas = measure(true_r, lidar, s.rng)
        return meas, meas
    gd, returns = cast_glass(sxy, dirs, world.glass, lidar.range_max_m)
    front = gd < true_r
    meas = measure(np.where(front & returns, gd, true_r), lidar, s.rng)
    return meas, np.where(front, np.round(gd, 3), meas).astype(np.float32)


def _scan(
    c: _Ctx, s: _Robot, t: float, pose: tuple[float, float, float], present: list[_Robot], people: np.ndarray
) -> None:
    """One scan at ``t`` from the true ``pose``: recorded, and integrated into the robot's two maps."""
    x, y, yaw = pose
    lidar = c.lidar
    sx = x + lidar.offset_x_m * math.cos(yaw)
    sy = y + lidar.offset_x_m * math.sin(yaw)
    stamp = t
    if lidar.sweep_s > 0.0:
        stamp = round(t - lidar.sweep_s, 6)
        if stamp < s.start_s:
            return
        origins, yaws = _sweep_origins(lidar, s.trail, t, pose)
        meas, plan_r = _ranges(c, s, origins, yaws, present, people)
    else:
        meas, plan_r = _ranges(c, s, np.array([sx, sy]), yaw, present, people)
    s.scan_t.append(stamp)
    s.scans.append(meas)
    mr = lidar.map_range_m
    # exploration decisions use the robot's map built from its true poses (a stand-in for a
    # well-tuned SLAM); the recorded /map uses SLAM-like noisy poses in the robot's own frame
    s.explore.integrate(sx, sy, yaw, c.angles, plan_r, mr)
    err = s.slam_err
    x0, y0, yaw0 = c.world.starts[s.i]
    c0, s0 = math.cos(-yaw0), math.sin(-yaw0)
    mx = c0 * (sx - x0) - s0 * (sy - y0) + err[0]
    my = s0 * (sx - x0) + c0 * (sy - y0) + err[1]
    myaw = yaw - yaw0 + err[2]
    if c.map_poses == "odom":
        ox, oy, myaw = s.odom
        mx = ox + lidar.offset_x_m * math.cos(myaw)
        my = oy + lidar.offset_x_m * math.sin(myaw)
    # like gmapping/slam_toolbox, the SLAM map takes a scan after some motion (or a while)
    moved = math.hypot(x - s.last_slam[0], y - s.last_slam[1]) > 0.05
    turned = abs(wrap(yaw - s.last_slam[2])) > 0.05
    if moved or turned or t - s.last_slam[3] >= 1.0:
        s.slam.integrate(mx, my, myaw, c.angles, meas, mr)
        s.last_slam = (x, y, yaw, t)


def _sweep_origins(
    lidar: LidarSpec,
    trail: deque[tuple[float, float, float, float]],
    t: float,
    pose: tuple[float, float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """Where the lidar was [B, 2] and where it faced [B] at each beam of the sweep that ends at ``t`` (the
    base at ``pose`` then): on the base's true path (``trail``, the last steps' (t, x, y, yaw)), between
    its steps (the world's people and robots are where they are at ``t``: a sweep is too short to tell)."""
    rows = np.array([*trail, (t, *pose)])
    rows = rows[np.r_[np.diff(rows[:, 0]) > 0, True]]  # the current pose may repeat the last step's
    times = t - lidar.sweep_s + np.arange(lidar.beams) * lidar.time_increment_s
    x = np.interp(times, rows[:, 0], rows[:, 1])
    y = np.interp(times, rows[:, 0], rows[:, 2])
    yaws = np.interp(times, rows[:, 0], np.unwrap(rows[:, 3]))
    origins = np.column_stack([x + lidar.offset_x_m * np.cos(yaws), y + lidar.offset_x_m * np.sin(yaws)])
    return origins, yaws


def _plan(s: _Robot, t: float, x: float, y: float, active: list[_Robot], record_map: bool) -> None:
    """Record the robot's map (at 1 Hz) and pick its next frontier when due."""
    if record_map:
        s.maps.append((t, s.slam.to_grid()))
    if s.path is None or t >= s.next_plan or s.stopped_s > 2.0:
        claimed = [
            (float(o.path[-1, 0]), float(o.path[-1, 1])) for o in active if o is not s and o.path is not None
        ]
        s.path = plan_to_frontier(s.explore, x, y, s.blocked, claimed)
        s.idx = 0
        s.next_plan = t + REPLAN_S
        s.stopped_s = 0.0
        if s.path is None:
            s.next_plan = t + 5.0  # people may have hidden a frontier: look again later
        else:
            gd = float(np.hypot(*(s.path[-1] - (x, y))))
            if gd < s.best_d - 0.2:
                s.best_d, s.goal_since = gd, t
            elif t - s.goal_since > 12.0:  # no progress towards frontiers: give this one up
                s.blocked.append((float(s.path[-1, 0]), float(s.path[-1, 1])))
                s.path, s.best_d, s.goal_since = None, np.inf, t


def _move(c: _Ctx, s: _Robot, t: float, present: list[_Robot], people: np.ndarray) -> None:
    """One 50 ms step: follow the path, stop for people and robots, move, and integrate the odometry."""
    x, y, yaw = s.pose
    v_cmd = w_cmd = 0.0
    if s.path is not None:
        v_cmd, w_cmd, s.idx, reached = _controller(x, y, yaw, s.path, s.idx, c.v_max)
        if reached:
            s.path, s.best_d = None, np.inf
    # stop for people and robots in front
    obst = np.vstack([people, np.array([o.pose[:2] for o in present if o is not s]).reshape(-1, 2)])
    if obst.shape[0] and v_cmd > 0:
        rel = obst - (x, y)
        dist = np.hypot(rel[:, 0], rel[:, 1])
        bearing = (np.arctan2(rel[:, 1], rel[:, 0]) - yaw + np.pi) % (2 * np.pi) - np.pi
        if np.any((dist < 0.55) & (np.abs(bearing) < 0.9)):
            v_cmd = 0.0
            s.stopped_s += DT_S
    v = max(s.vc - ACC_MPS2 * DT_S, min(s.vc + ACC_MPS2 * DT_S, v_cmd))
    w = max(s.wc - ALPHA_RPS2 * DT_S, min(s.wc + ALPHA_RPS2 * DT_S, w_cmd))
    v = max(-c.v_max, min(c.v_max, v))
    w = max(-rb.W_MAX_RPS, min(rb.W_MAX_RPS, w))
    ds_w, dyaw_w = v * DT_S, w * DT_S
    slipping = bool(np.any((s.slips[:, 0] <= t) & (t < s.slips[:, 1])))
    nx, ny, nyaw = rb.integrate(x, y, yaw, ds_w, dyaw_w)
    if c.world.clearance_m(np.array([[nx, ny]]))[0] < rb.RADIUS_M:
        v, ds_w, nx, ny = 0.0, 0.0, x, y  # bumper: the motors stop
    mds, mdyaw = rb.odom_increment(s.profile, ds_w, dyaw_w, DT_S, s.rng)
    if s.stalls.shape[0] or s.glitches.shape[0]:
        mds, mdyaw = _faults(s, t, mds, mdyaw)
    s.vc, s.wc = v, w
    if slipping:  # the wheels turn, the robot stays
        s.v, s.w = 0.0, 0.0
    else:
        s.pose = [nx, ny, nyaw]
        s.v, s.w = v, w
    s.odom = list(rb.integrate(s.odom[0], s.odom[1], s.odom[2], mds, mdyaw))
    s.meas = (mds / DT_S, mdyaw / DT_S)


def _faults(s: _Robot, t: float, mds: float, mdyaw: float) -> tuple[float, float]:
    """A stall holds the encoders' motion back and reports it all at once when it ends; a glitch adds a
    yaw step the robot never turned."""
    if np.any((s.stalls[:, 0] <= t) & (t < s.stalls[:, 1])):
        s.pending = (s.pending[0] + mds, s.pending[1] + mdyaw)
        mds, mdyaw = 0.0, 0.0
    elif s.pending != (0.0, 0.0):
        mds, mdyaw = mds + s.pending[0], mdyaw + s.pending[1]
        s.pending = (0.0, 0.0)
    hit = (s.glitches[:, 0] >= t) & (s.glitches[:, 0] < t + DT_S)
    return mds, mdyaw + float(np.sum(s.glitches[hit, 1]))


def _log_by_distance(r: SimRobot, every_m: float) -> None:
    """Keep the first scan and then each scan after ``every_m`` of travel by odometry; odometry only at the
    kept scans' stamps (a CARMEN logger writes them together). Ground truth and maps stay as they are."""
    if r.scan_t.size == 0 or r.odom_t.size == 0:
        return
    ts = r.scan_t
    yaw = np.unwrap(r.odom[:, 2])
    odom = np.column_stack([np.interp(ts, r.odom_t, r.odom[:, j]) for j in range(5)])
    odom[:, 2] = (np.interp(ts, r.odom_t, yaw) + math.pi) % (2 * math.pi) - math.pi
    keep = [0]
    for i in range(1, ts.size):
        j = keep[-1]
        if math.hypot(odom[i, 0] - odom[j, 0], odom[i, 1] - odom[j, 1]) >= every_m:
            keep.append(i)
    r.scan_t, r.scans = ts[keep], r.scans[keep]
    r.odom_t, r.odom = ts[keep], odom[keep]
