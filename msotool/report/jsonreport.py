"""report.json (docs/outputs.md): stable keys, extras added freely, never renamed."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .. import __version__
from ..config import to_dict
from ..metrics import compute_run_metrics, robot_metrics
from ..metrics.maps import cell_counts
from ..model import RunResult


def jsonable(value: Any) -> Any:
    """Plain JSON data: numpy scalars and arrays become Python numbers and lists; NaN and ±inf become null."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    return value


def warning_lines(counts: Mapping[str, int]) -> list[str]:
    """Warnings as sorted lines, each with its count when it happened more than once."""
    return [f"{k} (×{n})" if n > 1 else k for k, n in sorted(counts.items())]


def robots_block(result: RunResult) -> dict[str, Any]:
    """report.json's ``robots``: each robot's folder, map, warnings and (with ground truth) its
    trajectories' ATE and RPE, as the metrics stage computed them."""
    from ..io.outdir import robot_dirs

    dirs = robot_dirs(result.robots)
    errors = result.robot_metrics or {
        n: robot_metrics(r, result.settings.metrics) for n, r in result.robots.items()
    }
    out: dict[str, Any] = {}
    for name in sorted(result.robots):
        r = result.robots[name]
        entry: dict[str, Any] = {"scans": r.scans, "path_length_m": r.ekf.path_length_m()}
        entry["dir"] = f"robots/{dirs[name]}"  # the robot's folder in OUT (the name made safe)
        entry.update(errors.get(name, {}))  # ate_m and rpe_m, with ground truth only
        entry["ground_truth"] = r.ground_truth is not None
        if r.window_m is not None:
            entry["window_m"] = r.window_m
        if r.drift_shift_m is not None:
            entry["drift_shift_m"] = r.drift_shift_m
        entry["map"] = {"width": r.grid.width, "height": r.grid.height, **cell_counts(r.grid)}
        entry["warnings"] = dict(sorted(r.warnings.items()))
        out[name] = entry
    return out


def report_dict(result: RunResult) -> dict[str, Any]:
    """The report of a run as JSON data, with the keys docs/outputs.md lists (and a few extras)."""
    ms = result.settings.metrics
    tx = result.transmission
    metrics = dict(result.metrics) if result.metrics else compute_run_metrics(result, {}, ms)
    for key in ("fpr", "tegm_s", "aer_cells_per_s"):
        metrics.setdefault(key, None)
    g = result.global_grid
    report: dict[str, Any] = {
        "msotool_version": __version__,
        "method": result.method,
        "settings": to_dict(result.settings),
        "settings_hash": result.settings_hash,
        "inputs": list(result.inputs),
        "robots": robots_block(result),
        "transmission": {
            "sent": tx.sent,
            "delivered": tx.delivered,
            "dropped": tx.dropped,
            "bytes_sent": tx.bytes_sent,
            "bytes_full_maps": tx.bytes_full_maps,
            "master_changes": list(tx.master_changes),
            "joins": list(tx.joins),
            "exits": list(tx.exits),
            "events": len(tx.events),
        },
        "merging": {
            "frames": {
                n: {
                    "pose": list(result.robots[n].frame.pose),
                    "source": result.robots[n].frame.source,
                    "confidence": result.robots[n].frame.confidence,
                    **({"reason": r} if (r := result.robots[n].frame.reason) else {}),
                }
                for n in sorted(result.robots)
            },
            "layers": {lc.name: {"cells_changed": lc.cells_changed} for lc in result.layers},
        },
        "map": {
            "width": g.width,
            "height": g.height,
            "resolution": g.resolution,
            "origin": list(g.origin),
            **cell_counts(g),
            "known_cells": g.known_cells,
        },
        "metrics": metrics,
        "timings_s": dict(result.timings_s),
        "session_duration_s": result.session_duration_s,
        "warnings": warning_lines(result.warnings),
    }
    if result.reference is not None:
        ref = result.reference
        report["reference"] = {
            "width": ref.width,
            "height": ref.height,
            "resolution": ref.resolution,
            "origin": list(ref.origin),
            **cell_counts(ref),
        }
    return jsonable(report)  # type: ignore[no-any-return]


def dumps(report: Mapping[str, Any]) -> str:
    """report.json's text: indented, keys in the contract's order, a final newline."""
    return json.dumps(report, indent=2, allow_nan=False) + "\n"
