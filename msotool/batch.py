"""Sweeps: grids of settings over many recordings, as Dask tasks keyed by their inputs.

Each run is keyed by the hash of (its inputs' file hashes, its settings hash, msotool's version) and written
under ``OUT/runs/<key>/``; a run whose ``report.json`` exists is complete (outputs are moved into place only
when whole) and is not redone on resume. A failed run is recorded with its error and does not stop the
others. ``OUT/results.csv`` (and ``results.jsonl``) has a row per run; ``OUT/summary.{json,md,html}``
compare them with :mod:`msotool.batchstats` (the numbers) and :mod:`msotool.report.summary` (the text).
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import __version__, config, yamlsafe
from . import batchstats as stats
from .errors import MsoError, SettingsError
from .io import atomic

METRICS = stats.METRICS
TIMINGS = (
    "read",
    "acquisition",
    "frames",
    "transmission",
    "merging",
    "metrics",
    "total",
)  # report's timings_s


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep."""

    key: str
    recording: str
    swept: dict[str, Any]  # the grid's values for this run, by dotted key
    settings: dict[str, Any]  # the full settings mapping (base + swept)


def _nested(dotted: str, value: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    cur = out
    parts = dotted.split(".")
    for p in parts[:-1]:
        cur = cur.setdefault(p, {})
    cur[parts[-1]] = value
    return out


@dataclass(frozen=True)
class Sweep:
    """A SWEEP.yaml: recordings, base settings, grids (each a cartesian product) and the baseline."""

    recordings: list[str]
    settings: dict[str, Any]
    grids: list[dict[str, list[Any]]]
    baseline: dict[str, Any]


def _grids(raw: Any, path: Path) -> list[dict[str, list[Any]]]:
    """``grid:`` as a list of grids: one mapping is one grid; a list of mappings is their union."""
    items = raw if isinstance(raw, list) else [raw or {}]
    grids = []
    for i, g in enumerate(items):
        where = f"grid[{i}]" if isinstance(raw, list) else "grid"
        if not isinstance(g, dict):
            raise SettingsError(f"{where} must be a mapping of setting -> list of values", str(path))
        for k, v in g.items():
            if not isinstance(v, list) or not v:
                raise SettingsError(f"{where}.{k} must be a non-empty list", str(path))
        grids.append({str(k): list(v) for k, v in g.items()})
    return grids


def _check_baseline(baseline: Any, grids: list[dict[str, list[Any]]], path: Path) -> dict[str, Any]:
    if not isinstance(baseline, dict):
        raise SettingsError("'baseline' must be a mapping of swept setting -> value", str(path))
    for k, v in baseline.items():
        lists = [g[k] for g in grids if k in g]
        if not lists:
            raise SettingsError(f"baseline.{k} is not a swept setting", str(path))
        if not any(stats.same(v, x) for vals in lists for x in vals):
            raise SettingsError(f"baseline.{k}: {v!r} is not one of the swept values", str(path))
    return {str(k): v for k, v in baseline.items()}


def load_sweep(path: str | Path) -> Sweep:
    """A SWEEP.yaml, its recordings resolved against the file's folder."""
    path = Path(path)
    try:
        doc = yamlsafe.load_file(path) or {}
    except yamlsafe.YamlError as exc:
        raise SettingsError(f"sweep: {exc}", str(path)) from None
    if not isinstance(doc, dict):
        raise SettingsError("a sweep must be a mapping", str(path))
    unknown = set(doc) - {"recordings", "settings", "grid", "baseline"}
    if unknown:
        raise SettingsError(
            f"unknown sweep key {sorted(unknown)[0]} (recordings, settings, grid, baseline)", str(path)
        )
    recs = doc.get("recordings") or []
    if not isinstance(recs, list) or not recs:
        raise SettingsError("'recordings' must be a non-empty list", str(path))
    recordings = [str(p) if Path(p).is_absolute() else str(path.parent / p) for p in recs]
    base = doc.get("settings") or {}
    if not isinstance(base, dict):
        raise SettingsError("'settings' must be a mapping", str(path))
    grids = _grids(doc.get("grid"), path)
    return Sweep(recordings, base, grids, _check_baseline(doc.get("baseline") or {}, grids, path))


def dotted(data: dict[str, Any], key: str) -> Any:
    """The value at a dotted key of a settings mapping."""
    cur: Any = data
    for part in key.split("."):
        cur = cur.get(part) if isinstance(cur, dict) else None
    return cur


def design(sweep: Sweep) -> stats.Design:
    """The sweep as batchstats sees it: grid values as the settings hold them (2 → 2.0), base values."""
    base = config.to_dict(config.for_run([], [sweep.settings]))

    def norm(k: str, v: Any) -> Any:
        return dotted(config.to_dict(config.for_run([], [sweep.settings, _nested(k, v)])), k)

    grids = tuple({k: tuple(norm(k, v) for v in vals) for k, vals in g.items()} for g in sweep.grids)
    keys = list(dict.fromkeys(k for g in sweep.grids for k in g))
    baseline = {k: norm(k, v) for k, v in sweep.baseline.items()}
    return stats.Design(grids, {k: dotted(base, k) for k in keys}, baseline)


def input_hash(recording: str) -> str:
    from .pipeline import file_sha256

    p = Path(recording)
    if not p.exists():
        return "missing:" + recording
    return file_sha256(p)


def expand(
    recordings: list[str], base: dict[str, Any], grid: dict[str, list[Any]] | list[dict[str, list[Any]]]
) -> list[RunSpec]:
    """Every (recording × grid point) as a keyed run, each once; settings are validated here, before any run.

    ``grid`` is one grid or a list of grids (their union: a point in several grids is run once). A spec's
    ``swept`` holds every swept key of every grid, with this run's value of it.
    """
    grids = grid if isinstance(grid, list) else [grid]
    every = list(dict.fromkeys(k for g in grids for k in g))
    specs: dict[str, RunSpec] = {}
    hashes = {r: input_hash(r) for r in recordings}
    for rec in recordings:
        for g in grids:
            keys = list(g)
            for values in itertools.product(*(g[k] for k in keys)):
                swept = [_nested(k, v) for k, v in zip(keys, values, strict=True)]
                settings = config.for_run([rec], [base, *swept])
                blob = json.dumps([hashes[rec], config.settings_hash(settings), __version__])
                key = hashlib.sha256(blob.encode()).hexdigest()[:16]
                full = config.to_dict(settings)
                specs.setdefault(key, RunSpec(key, rec, {k: dotted(full, k) for k in every}, full))
    return list(specs.values())


def run_one(spec: RunSpec, out_dir: str, report: bool = True) -> dict[str, Any]:
    """Run one spec into ``out_dir/runs/<key>`` (a Dask task); returns its results row, never raises.

    ``report=False`` skips the run's figures and report.html (``--no-report``).
    """
    from . import pipeline
    from .io.recordings import open_session

    run_dir = Path(out_dir) / "runs" / spec.key
    row: dict[str, Any] = {"key": spec.key, "recording": spec.recording, **spec.swept}
    try:
        settings = config.from_dict(spec.settings)
        t_read = time.perf_counter()
        session = open_session([spec.recording], settings)
        # one acquisition process per run: the sweep's workers already use every core
        result = pipeline.run(
            session, settings, read_s=time.perf_counter() - t_read, workers=1, release_recordings=True
        )
        pipeline.write_run(result, run_dir, force=True, figures=report)
        row = completed_row(spec, Path(out_dir)) or row  # the row a resume reads back: the same numbers
    except MsoError as exc:
        row.update(status="failed", error=str(exc))
    except Exception as exc:  # a bug in one run must not stop the sweep
        row.update(status="failed", error=f"internal error: {type(exc).__name__}: {exc}")
    if row["status"] == "failed":
        atomic.write_text(Path(out_dir) / "runs" / f"{spec.key}.error.json", json.dumps(row, indent=2))
    return row


def row_from_report(spec: RunSpec, report: dict[str, Any]) -> dict[str, Any]:
    """A completed run's results row from its report.json: swept values, every metric, every timing."""
    metrics = report.get("metrics", {})
    row: dict[str, Any] = {"key": spec.key, "recording": spec.recording, **spec.swept}
    row.update(status="ok", error="")
    row.update({m: metrics.get(m) for m in stats.METRICS if m != "ate_m"})
    ates = [r["ate_m"].get("ekf") for r in report.get("robots", {}).values() if r.get("ate_m")]
    ates = [a for a in ates if a is not None]
    row["ate_m"] = sum(ates) / len(ates) if ates else None  # the robots' mean EKF ATE (ground truth only)
    timings = report.get("timings_s", {})
    row.update({f"{t}_s": round(float(timings.get(t, 0.0)), 3) for t in TIMINGS})
    return row


def completed_row(spec: RunSpec, out_dir: Path) -> dict[str, Any] | None:
    """The results row of a run already complete under ``out_dir``, else None."""
    report = out_dir / "runs" / spec.key / "report.json"
    if not report.is_file():
        return None
    return row_from_report(spec, json.loads(report.read_text(encoding="utf-8")))


Progress = Callable[[dict[str, int], dict[str, Any] | None], None]


def _cluster(workers: int, scheduler: str | None) -> tuple[Any, Any]:
    from dask.distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster


def _submit_all(
    todo: list[RunSpec], out: Path, client: Any, report: bool, on_row: Callable[[dict[str, Any]], None]
) -> None:
    from dask.distributed import as_completed

    futures = [
        client.submit(run_one, s, str(out), report, key=f"msotool-run-{s.key}", pure=False) for s in todo
    ]
    for fut in as_completed(futures):
        on_row(fut.result())


def run_sweep(
    sweep_file: str | Path,
    out_dir: str | Path,
    workers: int = 2,
    scheduler: str | None = None,
    resume: bool = True,
    report: bool = True,
    progress: Progress | None = None,
) -> list[dict[str, Any]]:
    """Run a sweep on a Dask cluster (a LocalCluster of ``workers`` processes unless ``scheduler``).

    ``progress(counts, row)`` is told the counts (total, done, failed, skipped) before the first run
    (``row`` None) and after each run completes.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sweep = load_sweep(sweep_file)
    specs = expand(sweep.recordings, sweep.settings, sweep.grids)
    plan = design(sweep)
    rows: dict[str, dict[str, Any]] = {}
    for spec in specs:
        done = completed_row(spec, out) if resume else None
        if done is not None:
            rows[spec.key] = done
    todo = [s for s in specs if s.key not in rows]
    counts = {"total": len(specs), "done": 0, "failed": 0, "skipped": len(rows)}
    tell = progress or (lambda _c, _r: None)
    tell(dict(counts), None)

    def on_row(row: dict[str, Any]) -> None:
        rows[row["key"]] = row
        counts["done" if row["status"] == "ok" else "failed"] += 1
        tell(dict(counts), row)

    if todo:
        client, cluster = _cluster(workers, scheduler)
        try:
            _submit_all(todo, out, client, report, on_row)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    ordered = [rows[s.key] for s in specs]
    write_results(ordered, out, plan)
    return ordered


def columns(swept: list[str]) -> list[str]:
    """results.csv's columns: the run, every swept key, its status, every metric, every timing, its error."""
    return ["key", "recording", *swept, "status", *stats.METRICS, *(f"{t}_s" for t in TIMINGS), "error"]


def _cell(v: Any) -> Any:
    return "" if v is None else v


def results_csv(rows: list[dict[str, Any]], cols: list[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: _cell(r.get(c)) for c in cols})
    return buf.getvalue()


def results_jsonl(rows: list[dict[str, Any]], cols: list[str]) -> str:
    """One JSON object per run, typed (numbers, booleans, null): ``pandas.read_json(..., lines=True)``."""
    return "".join(json.dumps({c: r.get(c) for c in cols}, allow_nan=False) + "\n" for r in rows)


def _thumbnails(rows: list[dict[str, Any]], out: Path) -> dict[str, bytes]:
    """A small picture of each completed run's merged map (runs/<key>/map.yaml), by run key."""
    from .io.mapfile import load_map
    from .report.sweepfigs import thumbnail

    thumbs = {}
    for r in rows:
        path = out / "runs" / r["key"] / "map.yaml"
        if r["status"] == "ok" and path.is_file():
            try:
                thumbs[r["key"]] = thumbnail(load_map(path))
            except MsoError:  # a damaged map: the run's row still says what it measured
                continue
    return thumbs


def write_results(rows: list[dict[str, Any]], out: Path, plan: stats.Design) -> None:
    """results.csv, results.jsonl, summary.json, summary.md, summary.html and figures/ of a sweep."""
    from .report import summary, sweepfigs

    cols = columns(plan.keys)
    atomic.write_text(out / "results.csv", results_csv(rows, cols))
    atomic.write_text(out / "results.jsonl", results_jsonl(rows, cols))
    tables = stats.aggregate(rows, plan)
    pairs = stats.paired(rows, plan)
    contributions = stats.ablation(pairs)
    figures = sweepfigs.sweep_figures(rows, plan, tables)
    for name, png in figures.items():
        atomic.write_bytes(out / "figures" / f"{name}.png", png)
    reports = {r["key"] for r in rows if (out / "runs" / r["key"] / "report.html").is_file()}
    doc = summary.summary_dict(rows, plan, tables, pairs, contributions)
    atomic.write_text(out / "summary.json", json.dumps(doc, indent=2, allow_nan=False) + "\n")
    atomic.write_text(out / "summary.md", summary.render_md(rows, plan, tables, pairs, contributions))
    page = summary.render_html(
        rows, plan, tables, pairs, contributions, figures, _thumbnails(rows, out), reports
    )
    atomic.write_text(out / "summary.html", page)
