"""A small, realistic RunResult built by hand (no pipeline): two rooms, two robots, a DSCT story.

Reusable by any test that needs a RunResult: ``make_run_result()``.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from msotool import se2
from msotool.config import Settings, settings_hash
from msotool.metrics import compute_map_metrics
from msotool.metrics.maps import cell_centres, resample
from msotool.model import (
    UNKNOWN,
    EventKind,
    Frame,
    Grid,
    LayerChange,
    Pose2D,
    RobotResult,
    RunResult,
    Trajectory,
    TransmissionEvent,
    TransmissionSummary,
)

T0_S = 1_700_000_000.0  # absolute stamp of the session start


def reference_grid(resolution_m: float = 0.05) -> Grid:
    """An 8 m × 5 m floor: two rooms split by a wall with a 1 m door, walls 0.1 m thick, outside unknown."""
    w, h = round(9.0 / resolution_m), round(6.0 / resolution_m)
    x = (np.arange(w) + 0.5) * resolution_m - 0.5  # origin at (-0.5, -0.5)
    y = (np.arange(h) + 0.5) * resolution_m - 0.5
    xx, yy = np.meshgrid(x, y)
    inside = (xx >= 0) & (xx <= 8.0) & (yy >= 0) & (yy <= 5.0)
    outer = inside & ((xx < 0.1) | (xx > 7.9) | (yy < 0.1) | (yy > 4.9))
    inner = inside & (np.abs(xx - 4.0) < 0.05) & ~((yy > 2.0) & (yy < 3.0))
    box = (np.abs(xx - 6.0) < 0.3) & (np.abs(yy - 1.2) < 0.3)  # a cupboard
    cells = np.full((h, w), UNKNOWN, np.int8)
    cells[inside] = 0
    cells[outer | inner | box] = 100
    return Grid(cells, resolution_m, (-0.5, -0.5, 0.0))


def _to_frame(frame: Pose2D, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    local = se2.transform_points(se2.invert(frame), np.column_stack([x, y]))
    return local[:, 0], local[:, 1]


def _event(row: dict[str, object]) -> TransmissionEvent:
    """A typed event from its events.jsonl row."""
    details = {k: v for k, v in row.items() if k not in ("t_s", "kind", "robot")}
    robot = row.get("robot")
    return TransmissionEvent(float(row["t_s"]), EventKind(row["kind"]), robot, details)  # type: ignore[arg-type]


def _truth(t: np.ndarray, centre: tuple[float, float], radius: tuple[float, float]) -> Trajectory:
    ang = 2 * np.pi * t / t[-1]
    x = centre[0] + radius[0] * np.cos(ang)
    y = centre[1] + radius[1] * np.sin(ang)
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    return Trajectory(T0_S + t, x, y, yaw)


def make_run_result(with_reference: bool = True, with_truth: bool = True) -> RunResult:
    """Two robots exploring the two rooms; tb3_0 fails at 45 s, tb3_1 takes over as master."""
    rng = np.random.default_rng(7)
    ref = reference_grid()
    settings = Settings()
    t = np.linspace(0.0, 60.0, 301)
    specs = {
        "tb3_0": ((2.0, 2.5), (1.3, 1.6), (0.7, 0.9, 0.0)),
        "tb3_1": ((5.8, 3.0), (1.2, 1.2), (7.0, 3.0, np.pi / 2)),
    }
    robots: dict[str, RobotResult] = {}
    paths_world = []
    for i, (name, (centre, radius, frame_pose)) in enumerate(specs.items()):
        truth = _truth(t, centre, radius)
        paths_world.append(truth.xy)
        # fused pose in the robot's map frame: truth expressed in the frame, plus small noise
        fx, fy = _to_frame(frame_pose, truth.x, truth.y)
        fyaw = truth.yaw - frame_pose[2]
        noise = rng.normal(0.0, 0.02, (2, t.size))
        ekf = Trajectory(truth.stamps, fx + noise[0], fy + noise[1], fyaw)
        drift = np.linspace(0.0, 0.6 + 0.2 * i, t.size)
        odom = Trajectory(truth.stamps, fx + drift, fy - 0.5 * drift, fyaw + 0.05 * drift)
        laser = Trajectory(truth.stamps, fx + 0.3 * drift, fy + 0.1 * drift, fyaw)
        # the robot's own map, in its map frame: what its lidar saw of the reference (4 m around its path)
        gshape = (140, 140)
        gorigin: Pose2D = (-3.5, -3.5, 0.0)
        own = Grid(np.zeros(gshape, np.int8), 0.05, gorigin)
        placed = Grid(own.cells, own.resolution, se2.compose(frame_pose, gorigin))
        cells = resample(ref, placed)
        cx, cy = cell_centres(placed)
        d = np.min(
            np.hypot(cx[..., None] - truth.x[None, None, ::10], cy[..., None] - truth.y[None, None, ::10]), -1
        )
        cells[d > 2.2] = UNKNOWN
        robots[name] = RobotResult(
            name=name,
            ekf=ekf,
            grid=Grid(cells, own.resolution, gorigin),
            frame=Frame(frame_pose, "known" if i == 0 else "estimated", 1.0 if i == 0 else 0.83),
            odom=odom,
            laser=laser,
            ground_truth=truth if with_truth else None,
            scans=int(t.size),
        )

    # the global map: the reference with an unexplored strip, a stray free blob outside, on a shifted grid
    g = Grid(np.zeros((130, 180), np.int8), 0.05, (-1.0, -0.75, 0.0))
    gcells = resample(ref, g)
    gx = (np.arange(g.width) + 0.5) * 0.05 - 1.0
    gy = (np.arange(g.height) + 0.5) * 0.05 - 0.75
    xx, yy = np.meshgrid(gx, gy)
    gcells[(xx > 7.0) & (yy > 4.0)] = UNKNOWN
    gcells[(np.hypot(xx - 3.0, yy - 5.4) < 0.2)] = 0  # a spurious free area beyond the wall
    gcells[(np.abs(xx - 2.0) < 0.05) & (np.abs(yy - 4.0) < 0.05)] = 100  # a speck of noise
    global_grid = Grid(gcells, 0.05, g.origin)

    changed = [np.zeros(gcells.shape, bool) for _ in range(4)]
    changed[0][(np.hypot(xx - 1.0, yy - 5.4) < 0.15)] = True
    changed[1][(np.abs(yy - 2.5) < 0.1) & (np.abs(xx - 3.0) < 1.0)] = True
    changed[2][rng.random(gcells.shape) < 0.004] = True
    changed[3][(np.abs(xx - 4.0) < 0.12) & (yy > 0) & (yy < 5)] = True
    layers = tuple(
        LayerChange(n, int(m.sum()), m)
        for n, m in zip(("connectivity", "path_clearing", "voting", "smoothing"), changed, strict=True)
    )

    cov_t = np.arange(0.0, 61.0, 1.0)
    final = global_grid.known_cells
    cov_cells = np.round(final * (1.0 - np.exp(-cov_t / 12.0)) / (1.0 - np.exp(-60.0 / 12.0))).astype(
        np.int64
    )
    events: list[dict[str, object]] = [
        {"t_s": 0.0, "kind": "join", "robot": "tb3_0"},
        {"t_s": 0.0, "kind": "join", "robot": "tb3_1"},
        {"t_s": 0.0, "kind": "master_change", "robot": "tb3_0", "from": None, "to": "tb3_0"},
    ]
    for k in range(1, 61):
        for r in ("tb3_0", "tb3_1"):
            if r == "tb3_0" and k > 45:
                continue
            if r == "tb3_1" and 20 <= k < 30:
                events.append({"t_s": float(k), "kind": "drop", "robot": r, "reason": "link_down"})
            else:
                events.append(
                    {"t_s": float(k), "kind": "deliver", "robot": r, "to": "tb3_0" if k <= 45 else r}
                )
    events += [
        {"t_s": 20.0, "kind": "link_down", "robot": "tb3_1"},
        {"t_s": 30.0, "kind": "link_up", "robot": "tb3_1"},
        {"t_s": 45.0, "kind": "exit", "robot": "tb3_0"},
        {"t_s": 48.0, "kind": "master_change", "from": "tb3_0", "to": "tb3_1"},
    ]
    events.sort(key=lambda e: float(e["t_s"]))  # type: ignore[arg-type]
    sent = sum(1 for e in events if e["kind"] in ("deliver", "drop"))
    dropped = sum(1 for e in events if e["kind"] == "drop")
    summary = TransmissionSummary(
        events=tuple(_event(e) for e in events),
        sent=sent,
        delivered=sent - dropped,
        dropped=dropped,
        bytes_sent=sent * 14_456,
        bytes_full_maps=sent * 80_000,
        master_changes=({"t_s": 48.0, "from": "tb3_0", "to": "tb3_1"},),
        joins=({"t_s": 0.0, "robot": "tb3_0"}, {"t_s": 0.0, "robot": "tb3_1"}),
        exits=({"t_s": 45.0, "robot": "tb3_0"},),
        coverage_t_s=cov_t,
        coverage_cells=cov_cells,
    )
    reference = ref if with_reference else None
    metrics = compute_map_metrics(
        global_grid, reference, np.vstack(paths_world), cov_t, cov_cells, settings.metrics, 60.0
    )
    return RunResult(
        method="mso",
        settings=settings,
        settings_hash=settings_hash(settings),
        inputs=({"path": "sample_logs/twin_rooms/tb3_0.mcap", "sha256": "0" * 64},),
        robots=robots,
        global_grid=global_grid,
        transmission=summary,
        layers=layers,
        reference=reference,
        metrics=metrics,
        timings_s={"read": 0.5, "acquisition": 3.2, "transmission": 0.4, "merging": 1.1, "total": 5.3},
        warnings=Counter({"scan: 3 messages with NaN ranges": 1}),
        session_duration_s=60.0,
    )
