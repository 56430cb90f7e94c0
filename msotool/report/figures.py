"""The report's figures as PNG bytes (matplotlib, Agg, no pyplot state; same inputs → same bytes).

Maps are drawn as nav2 shows them: free white, occupied black, unknown grey, in world metres.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import Any

import matplotlib
import matplotlib.style
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.transforms import Affine2D

from ..metrics.exploration import tegm_s
from ..metrics.maps import fpr_regions, free_mask, occupied_mask
from ..model import EventKind, Grid, RobotAt, RunResult, TransmissionEvent, TransmissionSummary

DPI = 120  # crisp when the page shows a 7-inch figure ~850 px wide
UNKNOWN_RGB = (206, 210, 216)
FREE_RGB = (255, 255, 255)
OCCUPIED_RGB = (25, 25, 25)
UNDECIDED_RGB = (150, 150, 150)
ROBOT_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2")
SOURCE_STYLES = {  # trajectory source -> (label, line style, width)
    "ground_truth": ("truth", "-", 3.2),
    "ekf": ("EKF (fused)", "-", 1.6),
    "laser": ("laser odometry", "--", 1.1),
    "odom": ("wheel odometry", ":", 1.3),
}
_RC = {
    "font.size": 10,
    "axes.titlesize": 12,
    "axes.titleweight": "bold",
    "axes.grid": False,
    "svg.hashsalt": "msotool",
    "path.simplify": True,
    "image.interpolation": "auto",
    "text.parse_math": False,  # robot names are data: a '$' in one is not mathtext
}


def robot_colour(i: int) -> str:
    return ROBOT_COLOURS[i % len(ROBOT_COLOURS)]


def map_rgb(cells: np.ndarray) -> np.ndarray:
    """uint8 RGB [h, w, 3] of grid cells, row 0 = the grid's row 0 (draw with origin="lower")."""
    img = np.empty((*cells.shape, 3), np.uint8)
    img[:] = UNDECIDED_RGB
    img[cells < 0] = UNKNOWN_RGB
    img[free_mask(cells)] = FREE_RGB
    img[occupied_mask(cells)] = OCCUPIED_RGB
    return img


def draw_grid(ax: Axes, grid: Grid, rgb: np.ndarray | None = None, alpha: float = 1.0) -> AxesImage:
    """Draw a grid (or an RGB image of its cells) at its origin, in world metres."""
    img = map_rgb(grid.cells) if rgb is None else rgb
    ox, oy, oyaw = grid.origin
    w, h = grid.width * grid.resolution, grid.height * grid.resolution
    im = ax.imshow(img, origin="lower", extent=(ox, ox + w, oy, oy + h), alpha=alpha, zorder=0)
    if abs(oyaw) > 1e-12:
        im.set_transform(Affine2D().rotate_around(ox, oy, oyaw) + ax.transData)
        c, s = np.cos(oyaw), np.sin(oyaw)
        xs = ox + np.array([0, w, w, 0]) * c - np.array([0, 0, h, h]) * s
        ys = oy + np.array([0, w, w, 0]) * s + np.array([0, 0, h, h]) * c
        ax.set_xlim(min(ax.get_xlim()[0], xs.min()), max(ax.get_xlim()[1], xs.max()))
        ax.set_ylim(min(ax.get_ylim()[0], ys.min()), max(ax.get_ylim()[1], ys.max()))
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return im


def known_bounds(grid: Grid, margin_m: float = 0.5) -> tuple[float, float, float, float] | None:
    """World (xmin, xmax, ymin, ymax) of the known cells (yaw-0 grids), with a margin; None if none known."""
    rows, cols = np.nonzero(grid.cells >= 0)
    if rows.size == 0 or abs(grid.origin[2]) > 1e-12:
        return None
    ox, oy, _ = grid.origin
    r = grid.resolution
    return (
        ox + cols.min() * r - margin_m,
        ox + (cols.max() + 1) * r + margin_m,
        oy + rows.min() * r - margin_m,
        oy + (rows.max() + 1) * r + margin_m,
    )


def _zoom(ax: Axes, grid: Grid, extra: Sequence[np.ndarray] = ()) -> None:
    b = known_bounds(grid)
    if b is None:
        return
    xmin, xmax, ymin, ymax = b
    for xy in extra:
        if len(xy):
            xmin, xmax = min(xmin, float(xy[:, 0].min()) - 0.3), max(xmax, float(xy[:, 0].max()) + 0.3)
            ymin, ymax = min(ymin, float(xy[:, 1].min()) - 0.3), max(ymax, float(xy[:, 1].max()) + 0.3)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)


def _png(fig: Figure) -> bytes:
    """The figure drawn once and encoded by OpenCV: the pixels ``savefig`` would give, in half the time.

    ``savefig`` lays a constrained-layout figure out in a draw of its own before the real one; one
    ``canvas.draw()`` does both. zlib level 3: the size of matplotlib's PNGs at a third of the time.
    """
    import cv2

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    bgr = cv2.cvtColor(np.asarray(canvas.buffer_rgba()), cv2.COLOR_RGBA2BGR)
    ok, png = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:  # pragma: no cover - OpenCV fails only without memory
        raise RuntimeError("cannot encode a figure as PNG")
    return png.tobytes()


def _figure(width_in: float, height_in: float) -> Figure:
    return Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")


def _rgb01(rgb: tuple[int, int, int]) -> tuple[float, float, float]:
    return (rgb[0] / 255, rgb[1] / 255, rgb[2] / 255)


def _legend_below(ax: Axes, handles: Sequence[Any]) -> None:
    """A legend under the axes, so that it never hides part of a map."""
    longest = max((len(str(h.get_label())) for h in handles), default=1)
    ncols = max(1, min(len(handles), 5, 80 // (longest + 6)))
    ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.09),
        ncols=ncols,
        fontsize=9,
        frameon=False,
    )


def view_bounds(grids: Sequence[Grid | None]) -> tuple[float, float, float, float] | None:
    """The union of the known areas of ``grids`` (world m), so that map pictures share one view."""
    bs = [b for g in grids if g is not None and (b := known_bounds(g)) is not None]
    if not bs:
        return None
    return (min(b[0] for b in bs), max(b[1] for b in bs), min(b[2] for b in bs), max(b[3] for b in bs))


def _map_figure(
    bounds: tuple[float, float, float, float] | None, width_in: float = 7.0
) -> tuple[Figure, Axes]:
    """A one-map figure whose height follows the map's aspect ratio (no wasted white bands)."""
    aspect = 0.75 if bounds is None else (bounds[3] - bounds[2]) / max(bounds[1] - bounds[0], 1e-9)
    fig = _figure(width_in, 0.9 + (width_in - 0.9) * min(max(aspect, 0.35), 1.6))
    return fig, fig.subplots()


def _set_view(ax: Axes, bounds: tuple[float, float, float, float] | None) -> None:
    if bounds is not None:
        ax.set_xlim(bounds[0], bounds[1])
        ax.set_ylim(bounds[2], bounds[3])


@dataclass
class MapView:
    """One picture of the map views: an image of a grid's cells, its title and its legend."""

    grid: Grid
    rgb: np.ndarray
    title: str
    legend: list[Any]


def _map_legend(extra: Sequence[Any] = ()) -> list[Any]:
    return [
        Patch(facecolor=_rgb01(FREE_RGB), edgecolor="0.5", label="free"),
        Patch(facecolor=_rgb01(OCCUPIED_RGB), label="occupied"),
        Patch(facecolor=_rgb01(UNKNOWN_RGB), label="unknown"),
        *extra,
    ]


def view_global(result: RunResult) -> MapView:
    """The global map; stray free cells (FPR's F_N: free, not reachable from any path) in orange."""
    g = result.global_grid
    rgb = map_rgb(g.cells)
    seeds = [r.ekf.in_frame(r.frame.pose).xy for r in result.robots.values() if r.frame.placed]
    extra: list[Any] = []
    if seeds:
        _, stray = fpr_regions(g, np.vstack(seeds))
        if stray.any():
            rgb[stray] = (255, 140, 0)
            extra.append(Patch(facecolor="#ff8c00", label="free, unreachable (FPR)"))
    title = f"global map ({result.method.upper()}): {g.width}×{g.height} cells @ {g.resolution:g} m"
    return MapView(g, rgb, title, _map_legend(extra))


def view_reference(result: RunResult) -> MapView | None:
    """The reference map (the same legend as the global map's keeps the two pictures the same size)."""
    ref = result.reference
    if ref is None:
        return None
    title = f"reference: {ref.width}×{ref.height} cells @ {ref.resolution:g} m"
    return MapView(ref, map_rgb(ref.cells), title, _map_legend())


COMPARE_COLOURS = {  # class -> (RGB, legend)
    "match": ((25, 25, 25), "wall in both (±1 cell)"),
    "missed": ((214, 39, 40), "reference wall the map lacks"),
    "extra": ((31, 119, 180), "wall the reference lacks"),
    "free": ((255, 255, 255), "known free"),
    "inside": ((120, 120, 120), "inside obstacles (not observable)"),
}


def view_compare(result: RunResult, tolerance_cells: int = 1) -> MapView | None:
    """Walls of the global map against the reference's, on the reference's grid; None without one."""
    from ..metrics.maps import grow_cells, observable_walls, resample

    ref = result.reference
    if ref is None:
        return None
    built = resample(result.global_grid, ref)
    a, b = occupied_mask(ref.cells), occupied_mask(built)
    seen = observable_walls(ref)
    a_near, b_near = grow_cells(a, tolerance_cells), grow_cells(b, tolerance_cells)
    rgb = np.empty((*ref.cells.shape, 3), np.uint8)
    rgb[:] = UNKNOWN_RGB
    rgb[free_mask(built)] = COMPARE_COLOURS["free"][0]
    rgb[a & ~seen] = COMPARE_COLOURS["inside"][0]
    rgb[b & ~a_near] = COMPARE_COLOURS["extra"][0]
    rgb[seen & ~b_near] = COMPARE_COLOURS["missed"][0]
    rgb[(seen & b_near) | (b & a_near & ~(a & ~seen))] = COMPARE_COLOURS["match"][0]
    handles = [Patch(facecolor=_rgb01(c), edgecolor="0.5", label=lab) for c, lab in COMPARE_COLOURS.values()]
    handles.append(Patch(facecolor=_rgb01(UNKNOWN_RGB), label="unknown in the map"))
    return MapView(ref, rgb, "global map against the reference", handles)


def draw_views(views: Sequence[MapView], bounds: tuple[float, float, float, float] | None) -> list[bytes]:
    """The views as PNGs in one shared view: one figure, its axes and ticks reused, only the image,
    title and legend swapped (a new figure per view would build the same axes again)."""
    if bounds is None:  # autoscaled to each image: nothing to share
        return [_one_view(v) for v in views]
    fig, ax = _map_figure(bounds)
    start = ax.get_position(original=True).frozen()
    out = []
    for v in views:
        # each view laid out from where a new figure starts (same pixels as a new figure); the public
        # set_position would take the axes out of the constrained layout
        ax._set_position(start, which="both")  # type: ignore[attr-defined]
        im = draw_grid(ax, v.grid, v.rgb)
        _set_view(ax, bounds)
        ax.set_title(v.title)
        _legend_below(ax, v.legend)
        out.append(_png(fig))
        im.remove()
        if (legend := ax.get_legend()) is not None:
            legend.remove()
    return out


def _one_view(v: MapView) -> bytes:
    fig, ax = _map_figure(None)
    draw_grid(ax, v.grid, v.rgb)
    ax.set_title(v.title)
    _legend_below(ax, v.legend)
    return _png(fig)


def map_figures(result: RunResult, tolerance_cells: int = 1) -> dict[str, bytes]:
    """global, reference and compare (the last two only with a reference), in the same view."""
    views = {
        "global": view_global(result),
        "reference": view_reference(result),
        "compare": view_compare(result, tolerance_cells),
    }
    shown = {k: v for k, v in views.items() if v is not None}
    pngs = draw_views(list(shown.values()), view_bounds([result.global_grid, result.reference]))
    return dict(zip(shown, pngs, strict=True))


def fig_robot_maps(result: RunResult) -> bytes:
    """Each robot's own map in its own map frame, with its fused path."""
    names = sorted(result.robots)
    ncols = min(len(names), 3) or 1
    nrows = max(1, -(-len(names) // ncols))
    fig = _figure(4.6 * ncols, 4.4 * nrows)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for i, name in enumerate(names):
        r = result.robots[name]
        ax = axes[i]
        draw_grid(ax, r.grid)
        if len(r.ekf):
            ax.plot(r.ekf.x, r.ekf.y, color=robot_colour(i), lw=1.4)
            ax.plot(r.ekf.x[:1], r.ekf.y[:1], "o", color=robot_colour(i), ms=6)
        _zoom(ax, r.grid, [r.ekf.xy])
        ax.set_title(f"{name}: {r.scans} scans, {r.grid.known_cells} known cells", color=robot_colour(i))
    for ax in axes[len(names) :]:
        ax.set_visible(False)
    return _png(fig)


def fig_trajectories(result: RunResult) -> bytes:
    """Every robot's wheel, laser, EKF and true trajectories over the global map, in the world frame."""
    g = result.global_grid
    fig, ax = _map_figure(view_bounds([g, result.reference]), 10.0)
    draw_grid(ax, g, alpha=0.55)
    all_xy: list[np.ndarray] = []
    robot_handles = []
    for i, name in enumerate(sorted(result.robots)):
        r = result.robots[name]
        col = robot_colour(i)
        robot_handles.append(Patch(facecolor=col, label=f"{name} ({r.frame.source})"))
        if r.ground_truth is not None and len(r.ground_truth):
            gt = r.ground_truth.xy
            ax.plot(gt[:, 0], gt[:, 1], color=col, alpha=0.3, lw=SOURCE_STYLES["ground_truth"][2], zorder=2)
            all_xy.append(gt)
        if not r.frame.placed:
            continue
        for src in ("odom", "laser", "ekf"):
            traj = getattr(r, src)
            if traj is None or not len(traj):
                continue
            xy = traj.in_frame(r.frame.pose).xy
            _, ls, lw = SOURCE_STYLES[src]
            ax.plot(xy[:, 0], xy[:, 1], color=col, ls=ls, lw=lw, zorder=3)
            all_xy.append(xy)
        start = r.ekf.in_frame(r.frame.pose).xy[:1]
        ax.plot(start[:, 0], start[:, 1], "o", color=col, ms=8, mec="white", zorder=4)
    style_handles = [
        Line2D([], [], color="0.2", ls=ls, lw=lw, alpha=0.35 if s == "ground_truth" else 1.0, label=lab)
        for s, (lab, ls, lw) in SOURCE_STYLES.items()
    ]
    _legend_below(ax, robot_handles + style_handles)
    bounds = view_bounds([g, result.reference])
    if bounds is not None and all_xy:
        xy = np.vstack(all_xy)
        bounds = (
            min(bounds[0], float(xy[:, 0].min()) - 0.3),
            max(bounds[1], float(xy[:, 0].max()) + 0.3),
            min(bounds[2], float(xy[:, 1].min()) - 0.3),
            max(bounds[3], float(xy[:, 1].max()) + 0.3),
        )
    _set_view(ax, bounds)
    ax.set_title("trajectories in the world frame (● start)")
    return _png(fig)


def fig_coverage(result: RunResult, fraction: float = 0.99) -> bytes:
    """Known cells of the master's global map over time, with TEGM marked."""
    tx = result.transmission
    fig = _figure(11.0, 3.8)
    ax = fig.subplots()
    t = np.asarray(tx.coverage_t_s, dtype=np.float64)
    k = np.asarray(tx.coverage_cells, dtype=np.float64)
    if t.size:
        ax.step(t, k, where="post", color="#1f77b4", lw=2, label="known cells (master's global map)")
        ax.fill_between(t, k, step="post", color="#1f77b4", alpha=0.12)
        tg = tegm_s(t, k, fraction)
        if tg is not None:
            ax.axvline(tg, color="#d62728", ls="--", lw=1.5)
            ax.axhline(fraction * k[-1], color="#d62728", ls=":", lw=1)
            ax.annotate(
                f"TEGM {tg:.1f} s ({fraction:.0%})",
                (tg, fraction * k[-1]),
                xytext=(-8, -18),
                textcoords="offset points",
                ha="right",
                color="#d62728",
                fontweight="bold",
                bbox={"boxstyle": "round,pad=0.2", "facecolor": "white", "edgecolor": "none", "alpha": 0.85},
            )
        for mc in tx.master_changes:
            ax.axvline(mc["t_s"], color="0.4", lw=1, ls="-.")
            ax.annotate(
                f"master → {mc['to']}",
                (mc["t_s"], 0),
                xytext=(4, 18),
                textcoords="offset points",
                fontsize=8,
                color="0.3",
            )
        ax.set_xlim(min(0.0, float(t[0])), max(float(t[-1]), result.session_duration_s))
        ax.set_ylim(0, max(1.0, float(k.max())) * 1.08)
        ax.legend(loc="lower right", fontsize=9)
    else:
        ax.text(0.5, 0.5, "no coverage timeline", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("time since session start (s)")
    ax.set_ylabel("known cells")
    ax.set_title("coverage over time")
    return _png(fig)


@dataclass
class RobotTimeline:
    """What the DSCT timeline shows of one robot."""

    alive: list[tuple[float, float]] = field(default_factory=list)
    master: list[tuple[float, float]] = field(default_factory=list)
    outages: list[tuple[float, float]] = field(default_factory=list)
    drops: list[float] = field(default_factory=list)
    deliveries: list[float] = field(default_factory=list)
    joins: list[float] = field(default_factory=list)
    exits: list[float] = field(default_factory=list)


def _event_last_heard(events: Sequence[TransmissionEvent], exit_: RobotAt) -> float | None:
    """``last_heard_s`` of the exit event matching a summary exit (same robot and time), if logged."""
    for e in events:
        if e.kind is EventKind.EXIT and e.robot == exit_["robot"] and e.t_s == exit_["t_s"]:
            v = e.details.get("last_heard_s")
            return float(v) if isinstance(v, (int, float)) else None
    return None


def _row(tl: dict[str, RobotTimeline], name: str | None) -> RobotTimeline | None:
    """The row of a robot an event names, added if new (every robot named gets a row); None for none."""
    if name is None:
        return None
    if name not in tl:
        tl[name] = RobotTimeline()
    return tl[name]


def timeline(result: RunResult) -> dict[str, RobotTimeline]:
    """Per robot: alive spans, master spans, link outages, drops, deliveries, joins, exits (s)."""
    tx = result.transmission
    end = max(
        [result.session_duration_s]
        + [e.t_s for e in tx.events]
        + [float(t) for t in np.asarray(tx.coverage_t_s)[-1:]]
    )
    names = sorted(result.robots)
    tl = {n: RobotTimeline() for n in names}
    for j in tx.joins:
        if (r := _row(tl, j["robot"])) is not None:
            r.joins.append(float(j["t_s"]))
    for x in tx.exits:
        if (r := _row(tl, x["robot"])) is not None:
            r.exits.append(float(x["t_s"]))
    open_outage, first_master = _read_events(tl, tx.events)
    for name, t in open_outage.items():
        tl[name].outages.append((t, end))
    _silences(tl, tx)
    _alive_spans(tl, end)
    _master_spans(tl, names, tx, first_master, end)
    return tl


def _read_events(
    tl: dict[str, RobotTimeline], events: Sequence[TransmissionEvent]
) -> tuple[dict[str, float], str | None]:
    """Outages, drops and deliveries into the rows; the outages still open at the end and the first master."""
    open_outage: dict[str, float] = {}
    first_master: str | None = None
    for e in events:
        t, name, r = e.t_s, e.robot, _row(tl, e.robot)
        if e.kind is EventKind.LINK_DOWN and name is not None:
            open_outage.setdefault(name, t)
        elif e.kind is EventKind.LINK_UP and name is not None and r is not None:
            if name in open_outage:
                r.outages.append((open_outage.pop(name), t))
        elif e.kind is EventKind.DROP and r is not None:
            r.drops.append(t)
        elif e.kind is EventKind.DELIVER and r is not None:
            r.deliveries.append(t)
        elif first_master is None and e.kind is EventKind.MASTER_CHANGE and e.details.get("from") is None:
            to = e.details.get("to")
            first_master = to if isinstance(to, str) else name
    return open_outage, first_master


def _silences(tl: dict[str, RobotTimeline], tx: TransmissionSummary) -> None:
    """Without link events, a robot's silence shows from when it was last heard until it is back (or, if it
    never comes back, until it was declared gone)."""
    explicit = {n for n, r in tl.items() if r.outages}
    for x in tx.exits:
        name, last = x["robot"], _event_last_heard(tx.events, x)
        if name in explicit or last is None:
            continue
        t_exit = float(x["t_s"])
        back = [j for j in tl[name].joins if j >= t_exit]
        tl[name].outages.append((last, min(back) if back else t_exit))


def _alive_spans(tl: dict[str, RobotTimeline], end: float) -> None:
    """Each robot alive from each join to the exit that follows it (or the next join, or the end)."""
    for r in tl.values():
        r.joins.sort()
        r.exits.sort()
        starts = r.joins or [0.0]
        for i, a in enumerate(starts):
            nxt = starts[i + 1] if i + 1 < len(starts) else math.inf
            stop = min([x for x in r.exits if a <= x <= nxt] or [min(nxt, end)])
            r.alive.append((a, stop))


def _master_spans(
    tl: dict[str, RobotTimeline],
    names: list[str],
    tx: TransmissionSummary,
    first_master: str | None,
    end: float,
) -> None:
    """The master spans: the first master (logged, else the first change's, else the first to join), then
    each change."""
    changes = sorted(tx.master_changes, key=lambda m: m["t_s"])
    current = first_master
    if current is None and changes:
        current = changes[0]["from"] or None
    if current is None and names:
        current = min(names, key=lambda n: (min(tl[n].joins) if tl[n].joins else 0.0, n))
    t_prev = 0.0
    for m in changes:
        t = float(m["t_s"])
        if current is not None and (r := _row(tl, current)) is not None:
            r.master.append((t_prev, t))
        current, t_prev = m["to"], t
    if current is not None and (r := _row(tl, current)) is not None:
        r.master.append((t_prev, end))


def fig_timeline(result: RunResult) -> bytes:
    """The DSCT timeline: who was master when, link outages, drops, deliveries, joins and exits."""
    tl = timeline(result)
    names = list(tl)
    fig = _figure(11.0, 1.2 + 0.75 * max(1, len(names)))
    ax = fig.subplots()
    for i, name in enumerate(names):
        y = len(names) - 1 - i
        r = tl[name]
        col = robot_colour(sorted(result.robots).index(name) if name in result.robots else i)
        ax.broken_barh([(a, b - a) for a, b in r.alive], (y - 0.12, 0.24), color="0.8", zorder=1)
        ax.broken_barh([(a, b - a) for a, b in r.master], (y - 0.32, 0.64), color=col, alpha=0.9, zorder=2)
        ax.broken_barh(
            [(a, b - a) for a, b in r.outages],
            (y - 0.4, 0.8),
            facecolor="none",
            edgecolor="#d62728",
            hatch="////",
            lw=1.2,
            zorder=3,
        )
        if r.deliveries:
            ax.plot(r.deliveries, [y + 0.42] * len(r.deliveries), "|", color="#2ca02c", ms=6, zorder=4)
        if r.drops:
            ax.plot(r.drops, [y + 0.42] * len(r.drops), "x", color="#d62728", ms=5, zorder=4)
        for t in r.joins:
            ax.plot([t], [y], ">", color="#2ca02c", ms=11, mec="black", zorder=5)
        for t in r.exits:
            ax.plot([t], [y], "X", color="#d62728", ms=12, mec="black", zorder=5)
    ax.set_yticks(range(len(names)), list(reversed(names)))
    ax.set_ylim(-0.7, len(names) - 0.3)
    ax.set_xlabel("time since session start (s)")
    ax.set_title("DSCT timeline")
    handles = [
        Patch(facecolor="0.5", label="master"),
        Patch(facecolor="0.8", label="in the network"),
        Patch(facecolor="none", edgecolor="#d62728", hatch="////", label="link outage / silent"),
        Line2D([], [], ls="", marker="|", color="#2ca02c", label="window delivered"),
        Line2D([], [], ls="", marker="x", color="#d62728", label="window dropped"),
        Line2D([], [], ls="", marker=">", color="#2ca02c", mec="black", label="join"),
        Line2D([], [], ls="", marker="X", color="#d62728", mec="black", label="exit"),
    ]
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.35), ncols=7, fontsize=8)
    return _png(fig)


def fig_layers(result: RunResult) -> bytes | None:
    """The cells each MLIF layer changed, in red over the (faded) global map; None without layers."""
    if not result.layers:
        return None
    g = result.global_grid
    n = len(result.layers)
    ncols = min(n, 2)
    nrows = -(-n // ncols)
    bounds = view_bounds([g])
    aspect = 0.75 if bounds is None else (bounds[3] - bounds[2]) / max(bounds[1] - bounds[0], 1e-9)
    fig = _figure(6.5 * ncols, (0.8 + 5.7 * min(max(aspect, 0.35), 1.6)) * nrows)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    base = map_rgb(g.cells).astype(np.float64)
    faded = (0.35 * base + 0.65 * 255).astype(np.uint8)
    for ax, lc in zip(axes, result.layers, strict=False):
        rgb = faded.copy()
        if lc.changed.shape == g.cells.shape:
            m = lc.changed.astype(bool)
            # grow the marks so single changed cells stay visible when the map is drawn small
            from scipy import ndimage

            grow = g.width // 500
            grown = ndimage.binary_dilation(m, iterations=grow) if grow and m.any() else m
            rgb[grown] = (214, 39, 40)
        draw_grid(ax, g, rgb)
        _set_view(ax, bounds)
        ax.set_title(f"{lc.name}: {lc.cells_changed:,} cells changed")
    for ax in axes[n:]:
        ax.set_visible(False)
    return _png(fig)


# what all_figures draws, in the page's order: "maps" is global, reference and compare (one shared view)
FIGURES = ("maps", "trajectories", "robots", "coverage", "timeline", "layers")


def all_figures(
    result: RunResult,
    tegm_fraction: float = 0.99,
    tolerance_cells: int = 1,
    only: Collection[str] | None = None,
) -> dict[str, bytes]:
    """name (without .png) → PNG bytes, in the order the page shows them; ``only``: of these FIGURES
    (each drawn as it is among all, so the same bytes)."""
    want = set(FIGURES if only is None else only)
    out: dict[str, bytes] = {}
    # the default style plus ours, whatever the user's matplotlibrc says: same inputs, same bytes
    with matplotlib.style.context(["default", _RC]):
        if "maps" in want:
            out |= map_figures(result, tolerance_cells)
        if "trajectories" in want:
            out["trajectories"] = fig_trajectories(result)
        if "robots" in want:
            out["robots"] = fig_robot_maps(result)
        if "coverage" in want:
            out["coverage"] = fig_coverage(result, tegm_fraction)
        if "timeline" in want:
            out["timeline"] = fig_timeline(result)
        layers = fig_layers(result) if "layers" in want else None
        if layers is not None:
            out["layers"] = layers
    return out
