"""A sweep's numbers: aggregation per swept value, paired comparison against a baseline, MLIF's ablation.

Pure computation over results rows (one mapping per run, as ``results.csv`` holds them): no files, no
figures. A sweep's *design* is a list of grids (each a cartesian product of swept values) over base values:
a run belongs to a grid when every swept key outside that grid has its base value. Differences are always
``variant − baseline``; a metric's direction (:data:`HIGHER_IS_BETTER`) decides what "better" means.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

METRICS = (
    "sts",
    "fpr",
    "ssim",
    "coverage",
    "occupied_precision",
    "occupied_recall",
    "tegm_s",
    "aer_cells_per_s",
    "ate_m",
)
HIGHER_IS_BETTER = {
    "sts": True,
    "fpr": False,
    "ssim": True,
    "coverage": True,
    "occupied_precision": True,
    "occupied_recall": True,
    "tegm_s": False,
    "aer_cells_per_s": True,
    "ate_m": False,
}
CONFIDENCE = 0.95
RESAMPLES = 10_000
SEED = 0  # the bootstrap's seed: the same rows give the same intervals, to the byte

Row = Mapping[str, Any]
Point = tuple[tuple[str, Any], ...]  # (key, value) of each swept key of one grid, in the grid's order


@dataclass(frozen=True)
class Design:
    """What was swept: the grids, every swept key's base value, and the baseline's values (maybe none)."""

    grids: tuple[dict[str, tuple[Any, ...]], ...]
    base: dict[str, Any]
    baseline: dict[str, Any] = field(default_factory=dict)

    @property
    def keys(self) -> list[str]:
        """Every swept key, in order of first appearance."""
        return list(dict.fromkeys(k for g in self.grids for k in g))


@dataclass(frozen=True)
class Stat:
    """Mean, sample standard deviation (n − 1; None below 2) and count of one metric over runs."""

    mean: float | None
    std: float | None
    n: int


@dataclass(frozen=True)
class Group:
    """One row of an aggregated table: the runs sharing ``point``'s values."""

    point: Point
    runs: int
    failed: int
    stats: dict[str, Stat]
    best: frozenset[str]  # the metrics this row is best at (ties all marked)


@dataclass(frozen=True)
class Table:
    """Runs of one grid grouped by ``keys`` (all of the grid's keys, or one of them)."""

    grid: int
    keys: tuple[str, ...]
    groups: tuple[Group, ...]


@dataclass(frozen=True)
class Paired:
    """One metric of one grid point against its baseline point, per recording both completed."""

    variant: Point
    baseline: Point
    metric: str
    pairs: tuple[tuple[str, float, float], ...]  # (recording, variant's value, baseline's value)
    mean: float | None
    ci: tuple[float, float] | None
    wins: int
    ties: int
    losses: int
    p_wilcoxon: float | None

    @property
    def diffs(self) -> tuple[tuple[str, float], ...]:
        """(recording, variant − baseline)."""
        return tuple((rec, v - b) for rec, v, b in self.pairs)

    @property
    def n(self) -> int:
        return len(self.pairs)


def number(v: Any) -> float | None:
    """A metric cell as a float (None for empty, null or non-finite; CSV text is parsed)."""
    if v is None or v == "" or isinstance(v, bool):
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def same(a: Any, b: Any) -> bool:
    """Swept values compare as settings do: 2 == 2.0; a CSV's text equals the value it was written from."""
    if isinstance(a, str) != isinstance(b, str):
        return str(a) == str(b) or (number(a) is not None and number(a) == number(b))
    return bool(a == b)


def in_grid(row: Row, design: Design, g: int) -> bool:
    """Whether a run belongs to grid ``g``: its values in the grid's lists, every other key at its base."""
    grid = design.grids[g]
    for k in design.keys:
        if k in grid:
            if not any(same(row.get(k), v) for v in grid[k]):
                return False
        elif not same(row.get(k), design.base.get(k)):
            return False
    return True


def stat(values: Sequence[float]) -> Stat:
    if not values:
        return Stat(None, None, 0)
    arr = np.asarray(values, dtype=np.float64)
    std = float(arr.std(ddof=1)) if arr.size > 1 else None
    return Stat(float(arr.mean()), std, int(arr.size))


def _best(stats: Sequence[dict[str, Stat]], metric: str) -> set[int]:
    means = [(i, m) for i, s in enumerate(stats) if (m := s[metric].mean) is not None]
    if len(means) < 2 or len({m for _, m in means}) == 1:  # all tied: nothing to mark
        return set()
    pick = max if HIGHER_IS_BETTER.get(metric, True) else min
    target = pick(m for _, m in means)
    return {i for i, m in means if m == target}


def group(rows: Sequence[Row], keys: Sequence[str], values: Sequence[Sequence[Any]], grid: int = 0) -> Table:
    """Aggregate ``rows`` per combination of ``values`` of ``keys``: every metric's mean, std, count."""
    points = [tuple(zip(keys, combo, strict=True)) for combo in itertools.product(*values)]
    members = [[r for r in rows if all(same(r.get(k), v) for k, v in p)] for p in points]
    stats = []
    for rs in members:
        ok = [r for r in rs if r.get("status") == "ok"]
        stats.append({m: stat([x for x in (number(r.get(m)) for r in ok) if x is not None]) for m in METRICS})
    best = {m: _best(stats, m) for m in METRICS}
    groups = tuple(
        Group(
            p,
            len(rs),
            sum(r.get("status") != "ok" for r in rs),
            st,
            frozenset(m for m in METRICS if i in best[m]),
        )
        for i, (p, rs, st) in enumerate(zip(points, members, stats, strict=True))
    )
    return Table(grid, tuple(keys), groups)


def aggregate(rows: Sequence[Row], design: Design) -> list[Table]:
    """Per grid: a table per combination of its keys (when it has several) and one per key."""
    tables = []
    for g, grid in enumerate(design.grids):
        members = [r for r in rows if in_grid(r, design, g)]
        keys = list(grid)
        if len(keys) > 1:
            tables.append(group(members, keys, [grid[k] for k in keys], g))
        tables += [group(members, [k], [grid[k]], g) for k in keys]
    return tables


def bootstrap_ci(
    diffs: Sequence[float], confidence: float = CONFIDENCE, resamples: int = RESAMPLES, seed: int = SEED
) -> tuple[float, float] | None:
    """Percentile bootstrap interval of the mean of ``diffs`` (resampled with replacement, fixed seed)."""
    d = np.asarray(diffs, dtype=np.float64)
    if d.size == 0:
        return None
    if d.size == 1 or bool(np.all(d == d[0])):
        return float(d[0]), float(d[0])
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, d.size, size=(resamples, d.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(lo), float(hi)


def wilcoxon_p(diffs: Sequence[float]) -> float | None:
    """Two-sided Wilcoxon signed-rank p-value (exact for few recordings); None when every difference is 0."""
    from scipy import stats

    d = [x for x in diffs if x != 0.0]
    if not d:
        return None
    return float(stats.wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)


def compare(
    variant: Point, baseline: Point, metric: str, pairs: Sequence[tuple[str, float, float]]
) -> Paired:
    """The paired statistics of (recording, variant value, baseline value) triples of one metric."""
    d = [v - b for _, v, b in pairs]
    sign = 1.0 if HIGHER_IS_BETTER.get(metric, True) else -1.0
    return Paired(
        variant,
        baseline,
        metric,
        tuple(pairs),
        float(np.mean(d)) if d else None,
        bootstrap_ci(d),
        sum(sign * x > 0 for x in d),
        sum(x == 0 for x in d),
        sum(sign * x < 0 for x in d),
        wilcoxon_p(d),
    )


def _by_recording(rows: Sequence[Row], point: Point) -> dict[str, Row]:
    return {
        str(r["recording"]): r
        for r in rows
        if r.get("status") == "ok" and all(same(r.get(k), v) for k, v in point)
    }


def baseline_pairs(design: Design, g: int) -> list[tuple[Point, Point]]:
    """(variant, baseline) points of grid ``g``: each point against itself with the baseline's values."""
    grid = design.grids[g]
    base_keys = [k for k in grid if k in design.baseline]
    if not base_keys:
        return []
    out = []
    for combo in itertools.product(*grid.values()):
        point = tuple(zip(grid, combo, strict=True))
        partner = tuple((k, design.baseline[k] if k in base_keys else v) for k, v in point)
        if not all(same(a[1], b[1]) for a, b in zip(point, partner, strict=True)):
            out.append((point, partner))
    return out


def paired(rows: Sequence[Row], design: Design) -> list[Paired]:
    """Every grid point against its baseline point, for every metric both have on some recording."""
    out: list[Paired] = []
    for g in range(len(design.grids)):
        members = [r for r in rows if in_grid(r, design, g)]
        for variant, base in baseline_pairs(design, g):
            vr, br = _by_recording(members, variant), _by_recording(members, base)
            for m in METRICS:
                pairs = [
                    (rec, number(vr[rec].get(m)), number(br[rec].get(m)))
                    for rec in sorted(vr.keys() & br.keys())
                ]
                full = [(rec, v, b) for rec, v, b in pairs if v is not None and b is not None]
                if full:
                    out.append(compare(variant, base, m, full))
    return out


@dataclass(frozen=True)
class Contribution:
    """What switching one boolean setting on adds to a metric: (on − off), paired per recording."""

    key: str
    metric: str
    on_mean: float | None
    off_mean: float | None
    mean: float | None
    ci: tuple[float, float] | None
    helps: int  # recordings on which the switch made the metric better
    n: int


def ablation(results: Sequence[Paired], metrics: Sequence[str] = METRICS) -> list[Contribution]:
    """The ablation table: every one-key comparison of a boolean switched off against it on (baseline)."""
    out = []
    for p in results:
        if len(p.variant) != 1 or p.metric not in metrics:
            continue
        (key, value), (_, base) = p.variant[0], p.baseline[0]
        if not (value is False and base is True) or p.mean is None:
            continue
        on = [b for _, _, b in p.pairs]
        off = [v for _, v, _ in p.pairs]
        ci = None if p.ci is None else (-p.ci[1], -p.ci[0])
        out.append(
            Contribution(key, p.metric, float(np.mean(on)), float(np.mean(off)), -p.mean, ci, p.losses, p.n)
        )
    return out


def series(
    rows: Sequence[Row], design: Design, g: int, key: str, metric: str
) -> dict[str, list[float | None]]:
    """Per recording, ``metric`` at each of grid ``g``'s values of ``key`` (the mean over its other keys)."""
    members = [r for r in rows if in_grid(r, design, g) and r.get("status") == "ok"]
    out: dict[str, list[float | None]] = {}
    for rec in sorted({str(r["recording"]) for r in members}):
        line = []
        for v in design.grids[g][key]:
            xs = [
                number(r.get(metric)) for r in members if str(r["recording"]) == rec and same(r.get(key), v)
            ]
            vals = [x for x in xs if x is not None]
            line.append(float(np.mean(vals)) if vals else None)
        out[rec] = line
    return out
