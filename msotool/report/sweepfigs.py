"""A sweep's figures as PNG bytes: each metric against each swept value, and map thumbnails.

A numeric swept value (``transmission.period_s``) gets a line per recording plus their mean; a categorical
one (``method``, a layer's switch) a bar per value (the mean, ± one std) with each recording as a dot.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import matplotlib.style
import numpy as np
from matplotlib.figure import Figure

from .. import batchstats as stats
from ..model import Grid
from .figures import _RC, _figure, _png, known_bounds, map_rgb, robot_colour

PLOT_METRICS = ("sts", "fpr", "ssim", "coverage", "tegm_s", "ate_m")
LABELS = {
    "sts": "StS ↑",
    "fpr": "FPR ↓",
    "ssim": "SSIM ↑",
    "coverage": "coverage ↑",
    "occupied_precision": "wall precision ↑",
    "occupied_recall": "wall recall ↑",
    "tegm_s": "TEGM (s) ↓",
    "aer_cells_per_s": "AER (cells/s) ↑",
    "ate_m": "ATE EKF (m) ↓",
}


def short(recording: str) -> str:
    """A recording's label: its last path component (a session folder's name)."""
    return str(recording).rstrip("/").split("/")[-1] or str(recording)


def value_label(v: Any) -> str:
    """A swept value as YAML writes it: true/false, 1.0, kipm."""
    if isinstance(v, bool):
        return "true" if v else "false"
    return "null" if v is None else str(v)


def slug(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", key).strip("_")


def is_numeric(values: Sequence[Any]) -> bool:
    return len(values) > 1 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def thumbnail(grid: Grid, width_in: float = 1.8, height_in: float = 1.4) -> bytes:
    """A small picture of a map, zoomed to its known cells, without axes."""
    with matplotlib.style.context(["default", _RC]):
        fig = Figure(figsize=(width_in, height_in), dpi=80)  # no layout engine: the map fills the picture
        ax = fig.add_axes((0, 0, 1, 1))
        ox, oy, _ = grid.origin
        w, h = grid.width * grid.resolution, grid.height * grid.resolution
        ax.imshow(
            map_rgb(grid.cells), origin="lower", extent=(ox, ox + w, oy, oy + h), interpolation="nearest"
        )
        b = known_bounds(grid, margin_m=0.2)
        if b is not None:
            ax.set_xlim(b[0], b[1])
            ax.set_ylim(b[2], b[3])
        ax.set_axis_off()
        return _png(fig)


def _metrics_with_data(rows: Sequence[stats.Row]) -> list[str]:
    return [m for m in PLOT_METRICS if any(stats.number(r.get(m)) is not None for r in rows)]


def _plot_key(
    rows: Sequence[stats.Row], plan: stats.Design, g: int, key: str, table: stats.Table, metrics: list[str]
) -> bytes:
    """One figure: a panel per metric of ``key``'s values in grid ``g`` (lines if numeric, else bars)."""
    values = plan.grids[g][key]
    numeric = is_numeric(values)
    x = np.asarray(values, dtype=np.float64) if numeric else np.arange(len(values), dtype=np.float64)
    fig = _figure(3.1 * len(metrics), 2.9)
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    for ax, m in zip(axes, metrics, strict=True):
        lines = stats.series(rows, plan, g, key, m)
        mean = np.array([np.nan if gr.stats[m].mean is None else gr.stats[m].mean for gr in table.groups])
        std = np.array([gr.stats[m].std or 0.0 for gr in table.groups])
        if numeric:
            for i, (rec, ys) in enumerate(lines.items()):
                y = np.array([np.nan if v is None else v for v in ys])
                ax.plot(x, y, "o-", lw=1.0, ms=3, color=robot_colour(i), alpha=0.8, label=short(rec))
            ax.plot(x, mean, "s-", lw=2.4, color="black", label="mean")
        else:
            ax.bar(x, mean, yerr=std, color="#9ecae1", edgecolor="#3182bd", capsize=3, label="mean ± std")
            for i, (rec, ys) in enumerate(lines.items()):
                y = np.array([np.nan if v is None else v for v in ys])
                jitter = (i - (len(lines) - 1) / 2) * 0.08
                ax.plot(x + jitter, y, "o", ms=4, color=robot_colour(i), label=short(rec))
            ax.set_xticks(x, [value_label(v) for v in values], rotation=20 if len(values) > 3 else 0)
        ax.set_title(LABELS.get(m, m))
        ax.set_xlabel(key.split(".")[-1])
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    return _png(fig)


def figure_name(plan: stats.Design, grid: int, key: str) -> str:
    """A swept key's figure name: the key, prefixed by its grid when several grids sweep it."""
    several = sum(key in g for g in plan.grids) > 1
    return f"grid{grid + 1}-{slug(key)}" if several else slug(key)


def sweep_figures(
    rows: Sequence[stats.Row], plan: stats.Design, tables: Sequence[stats.Table]
) -> dict[str, bytes]:
    """:func:`figure_name` → PNG, one per swept key of each grid."""
    metrics = _metrics_with_data([r for r in rows if r.get("status") == "ok"])
    if not metrics:
        return {}
    out: dict[str, bytes] = {}
    with matplotlib.style.context(["default", _RC]):
        for t in tables:
            if len(t.keys) != 1:
                continue
            key = t.keys[0]
            out[figure_name(plan, t.grid, key)] = _plot_key(rows, plan, t.grid, key, t, metrics)
    return out
