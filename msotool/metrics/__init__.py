"""metrics stage: maps (maps.py), exploration efficiency (exploration.py), trajectories (trajectory.py)."""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from .. import se2
from ..config import MetricsSettings
from ..errors import MsoError
from ..model import Grid, RobotResult, RunResult, Trajectory
from . import exploration, maps
from .trajectory import ate_m, rpe_m

TRAJECTORY_SOURCES = ("odom", "laser", "ekf")
TrajectoryErrors = dict[str, dict[str, float | None]]  # {"ate_m": {source: m}, "rpe_m": {source: m}}


def compute_map_metrics(
    grid: Grid,
    reference: Grid | None,
    seeds_xy: np.ndarray,
    coverage_t_s: np.ndarray,
    coverage_cells: np.ndarray,
    settings: MetricsSettings | None = None,
    duration_s: float | None = None,
) -> dict[str, float | None]:
    """``RunResult.metrics``: report.json's metrics block (docs/outputs.md, Metrics; plus extras).

    ``seeds_xy``: the robots' fused paths in the world frame, stacked [N, 2] (FPR's seeds).
    ``sts``, ``ssim``, ``coverage`` and the occupied precision/recall only with a ``reference``;
    ``duration_s``: the exploration time for AER (default: the coverage timeline's span).
    """
    s = settings or MetricsSettings()
    out: dict[str, float | None] = {}
    if reference is not None:
        out["sts"] = maps.sts(grid, reference)
    out["fpr"] = maps.fpr(grid, seeds_xy)
    if reference is not None:
        out["ssim"] = maps.ssim(grid, reference)
        out["coverage"] = maps.coverage(grid, reference)
        p, r = maps.occupied_precision_recall(grid, reference, s.precision_tolerance_cells)
        out["occupied_precision"] = p
        out["occupied_recall"] = r
        out["occupied_off_reference"] = maps.occupied_off_reference(grid, reference)
    out["tegm_s"] = exploration.tegm_s(coverage_t_s, coverage_cells, s.tegm_fraction)
    out["aer_cells_per_s"] = exploration.aer_cells_per_s(coverage_t_s, coverage_cells, duration_s)
    return out


def evaluate_maps(
    built: Grid, reference: Grid, align: bool = False, tolerance_cells: int = 1
) -> dict[str, object]:
    """``msotool evaluate``: the map metrics of any built map against a reference, placed by their origins.

    ``align``: first move the built map to where it fits the reference best
    (:func:`maps.align_to_reference`) and score it there. FPR needs the robots' paths and is not part of
    this.
    """
    alignment: dict[str, object] | None = None
    placed = built
    if align:
        placed, alignment = _alignment(built, reference)
    prec, rec = maps.occupied_precision_recall(placed, reference, tolerance_cells)
    return {
        "built": _grid_info(built),
        "reference": _grid_info(reference),
        "alignment": alignment,
        "metrics": {
            "sts": maps.sts(placed, reference),
            "ssim": maps.ssim(placed, reference),
            "coverage": maps.coverage(placed, reference),
            "occupied_precision": prec,
            "occupied_recall": rec,
        },
    }


def _alignment(built: Grid, reference: Grid) -> tuple[Grid, dict[str, object]]:
    """The built map where it fits the reference best, if that placement verifies
    (:func:`maps.placement_fit`); else the map as placed by its origins, with the reason and the rejected
    placement (``found: false``)."""
    placed, score = maps.align_to_reference(built, reference)
    if score is None:
        return built, {"found": False, "reason": "no placement has a defined StS (a map is all one value)"}
    # the correction moves the built map from where its origin put it to where it fits
    c = se2.compose(placed.origin, se2.invert(built.origin))
    footprint, wall_fit = maps.placement_fit(placed, reference)
    best: dict[str, object] = {
        "origin": [float(v) for v in placed.origin],
        "correction": [float(v) for v in c],
        "sts": score,
        "footprint": footprint,
        "wall_fit": wall_fit,
    }
    reason = maps.placement_shortfall(footprint, wall_fit)
    if reason is not None:
        return built, {
            "found": False,
            "reason": f"the best placement does not verify: {reason}",
            "best": best,
        }
    return placed, {"found": True, **best}


def _grid_info(grid: Grid) -> dict[str, object]:
    return {
        "width": grid.width,
        "height": grid.height,
        "resolution": grid.resolution,
        "origin": [float(v) for v in grid.origin],
        **maps.cell_counts(grid),
    }


def compute_run_metrics(
    result: RunResult, paths_world: Mapping[str, np.ndarray], settings: MetricsSettings | None = None
) -> dict[str, float | None]:
    """:func:`compute_map_metrics` of a run: its global grid, reference, fused world paths and coverage.

    AER's duration is the session's (``result.session_duration_s``) when known, else the timeline's span.
    """
    seeds = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in paths_world.values()]
    tx = result.transmission
    return compute_map_metrics(
        result.global_grid,
        result.reference,
        np.vstack(seeds) if seeds else np.zeros((0, 2)),
        tx.coverage_t_s,
        tx.coverage_cells,
        settings,
        result.session_duration_s if result.session_duration_s > 0 else None,
    )


def robot_metrics(robot: RobotResult, settings: MetricsSettings | None = None) -> TrajectoryErrors:
    """ATE and RPE (m) of each of a robot's trajectories (odom, laser, ekf) against its ground truth.

    ``{}`` without ground truth; a source is left out where the robot has no such trajectory (or a single
    pose), and is None where too few stamps are in common with the ground truth to compute it.
    """
    gt = robot.ground_truth
    if gt is None:
        return {}
    ate: dict[str, float | None] = {}
    rpe: dict[str, float | None] = {}
    if len(gt) >= 2:
        delta_m = (settings or MetricsSettings()).rpe_delta_m
        for src in TRAJECTORY_SOURCES:
            traj: Trajectory | None = getattr(robot, src)
            if traj is None or len(traj) < 2:
                continue
            ate[src] = _or_none(ate_m, traj, gt)
            rpe[src] = _or_none(rpe_m, traj, gt, delta_m)
    return {"ate_m": ate, "rpe_m": rpe}


def _or_none(metric: Callable[..., float], *args: object) -> float | None:
    try:
        return metric(*args)
    except (ValueError, MsoError):  # too few stamps in common: not computable
        return None


__all__ = [
    "TRAJECTORY_SOURCES",
    "TrajectoryErrors",
    "compute_map_metrics",
    "compute_run_metrics",
    "evaluate_maps",
    "exploration",
    "maps",
    "robot_metrics",
]
