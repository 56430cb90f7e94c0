"""Sweeps: the cartesian product of settings over many recordings, as Dask tasks keyed by their inputs.

Each run is keyed by the hash of (its inputs' file hashes, its settings hash, msotool's version) and written
under ``OUT/runs/<key>/``; a run whose ``report.json`` exists is complete (outputs are moved into place only
when whole) and is not redone on resume. A failed run is recorded with its error and does not stop the
others. ``OUT/results.csv`` has a row per run; ``OUT/summary.md`` and ``OUT/summary.html`` compare them.
"""

from __future__ import annotations

import base64
import csv
import hashlib
import html
import io
import itertools
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import __version__, config, yamlsafe
from .errors import MsoError, SettingsError
from .io import atomic
from .report.figures import fig_sweep

METRICS = ("sts", "fpr", "ssim", "coverage", "tegm_s", "aer_cells_per_s")
_FIXED = ("key", "recording", "status", "error", "total_s")  # results.csv columns besides swept and metrics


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


def load_sweep(path: str | Path) -> tuple[list[str], dict[str, Any], dict[str, list[Any]]]:
    """(recordings, base settings, grid) of a SWEEP.yaml; recordings resolved against the file's folder."""
    path = Path(path)
    try:
        doc = yamlsafe.load_file(path) or {}
    except yamlsafe.YamlError as exc:
        raise SettingsError(f"sweep: {exc}", str(path)) from None
    if not isinstance(doc, dict):
        raise SettingsError("a sweep must be a mapping", str(path))
    unknown = set(doc) - {"recordings", "settings", "grid"}
    if unknown:
        raise SettingsError(f"unknown sweep key {sorted(unknown)[0]} (recordings, settings, grid)", str(path))
    recs = doc.get("recordings") or []
    if not isinstance(recs, list) or not recs:
        raise SettingsError("'recordings' must be a non-empty list", str(path))
    recordings = [str(p) if Path(p).is_absolute() else str(path.parent / p) for p in recs]
    base = doc.get("settings") or {}
    grid = doc.get("grid") or {}
    if not isinstance(base, dict) or not isinstance(grid, dict):
        raise SettingsError("'settings' and 'grid' must be mappings", str(path))
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise SettingsError(f"grid.{k} must be a non-empty list", str(path))
    return recordings, base, {str(k): list(v) for k, v in grid.items()}


def input_hash(recording: str) -> str:
    from .pipeline import file_sha256

    p = Path(recording)
    if not p.exists():
        return "missing:" + recording
    return file_sha256(p)


def expand(recordings: list[str], base: dict[str, Any], grid: dict[str, list[Any]]) -> list[RunSpec]:
    """Every (recording × grid combination) as a keyed run; settings are validated here, before any run."""
    keys = sorted(grid)
    specs = []
    hashes = {r: input_hash(r) for r in recordings}
    for rec in recordings:
        for values in itertools.product(*(grid[k] for k in keys)):
            swept = [_nested(k, v) for k, v in zip(keys, values, strict=True)]
            settings = config.for_run([rec], [base, *swept])
            blob = json.dumps([hashes[rec], config.settings_hash(settings), __version__])
            key = hashlib.sha256(blob.encode()).hexdigest()[:16]
            specs.append(RunSpec(key, rec, dict(zip(keys, values, strict=True)), config.to_dict(settings)))
    return specs


def run_one(spec: RunSpec, out_dir: str) -> dict[str, Any]:
    """Run one spec into ``out_dir/runs/<key>`` (a Dask task); returns its results row, never raises."""
    from . import pipeline
    from .io.recordings import open_session

    run_dir = Path(out_dir) / "runs" / spec.key
    row: dict[str, Any] = {"key": spec.key, "recording": spec.recording, **spec.swept}
    try:
        settings = config.from_dict(spec.settings)
        t_read = time.perf_counter()
        session = open_session([spec.recording], settings)
        # one acquisition process per run: the sweep's workers already use every core
        result = pipeline.run(session, settings, read_s=time.perf_counter() - t_read, workers=1)
        result = pipeline.write_run(result, run_dir, force=True)
        row.update(status="ok", error="", **{m: result.metrics.get(m) for m in METRICS})
        row["total_s"] = round(result.timings_s.get("total", 0.0), 3)
    except MsoError as exc:
        row.update(status="failed", error=str(exc))
    except Exception as exc:  # a bug in one run must not stop the sweep
        row.update(status="failed", error=f"internal error: {type(exc).__name__}: {exc}")
    if row["status"] == "failed":
        atomic.write_text(Path(out_dir) / "runs" / f"{spec.key}.error.json", json.dumps(row, indent=2))
    return row


def completed_row(spec: RunSpec, out_dir: Path) -> dict[str, Any] | None:
    """The results row of a run already complete under ``out_dir``, else None."""
    report = out_dir / "runs" / spec.key / "report.json"
    if not report.is_file():
        return None
    data = json.loads(report.read_text())
    row: dict[str, Any] = {
        "key": spec.key,
        "recording": spec.recording,
        **spec.swept,
        "status": "ok",
        "error": "",
    }
    row.update({m: data.get("metrics", {}).get(m) for m in METRICS})
    row["total_s"] = round(data.get("timings_s", {}).get("total", 0.0), 3)
    return row


def run_sweep(
    sweep_file: str | Path,
    out_dir: str | Path,
    workers: int = 2,
    scheduler: str | None = None,
    resume: bool = True,
) -> list[dict[str, Any]]:
    """Run a sweep on a Dask cluster (a LocalCluster of ``workers`` processes unless ``scheduler``)."""
    from dask.distributed import Client, LocalCluster

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    specs = expand(*load_sweep(sweep_file))
    rows: dict[str, dict[str, Any]] = {}
    todo = []
    for spec in specs:
        done = completed_row(spec, out) if resume else None
        if done is not None:
            rows[spec.key] = done
        else:
            todo.append(spec)
    if todo:
        if scheduler:
            client = Client(scheduler)
            cluster = None
        else:
            cluster = LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
            )
            client = Client(cluster)
        try:
            futures = [
                client.submit(run_one, s, str(out), key=f"msotool-run-{s.key}", pure=False) for s in todo
            ]
            for spec, fut in zip(todo, futures, strict=True):
                rows[spec.key] = fut.result()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    ordered = [rows[s.key] for s in specs]
    write_results(ordered, out)
    return ordered


def _columns(rows: list[dict[str, Any]]) -> list[str]:
    swept = sorted({k for r in rows for k in r} - {*_FIXED, *METRICS})
    return ["key", "recording", *swept, "status", *METRICS, "total_s", "error"]


def write_results(rows: list[dict[str, Any]], out: Path) -> None:
    """results.csv, summary.md and summary.html of a sweep."""
    cols = _columns(rows)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in cols})
    atomic.write_text(out / "results.csv", buf.getvalue())

    def fmt(v: Any) -> str:
        return f"{v:.4f}" if isinstance(v, float) else ("–" if v is None or v == "" else str(v))

    shown = [c for c in cols if c not in ("key", "error")]
    md = ["# Sweep summary", "", f"{len(rows)} runs, {sum(r['status'] == 'ok' for r in rows)} ok.", ""]
    md.append("| " + " | ".join(shown) + " |")
    md.append("|" + "---|" * len(shown))
    md += ["| " + " | ".join(fmt(r.get(c)) for c in shown) + " |" for r in rows]
    failed = [r for r in rows if r["status"] != "ok"]
    if failed:
        md += ["", "## Failed runs", ""] + [f"- `{r['key']}` {r['recording']}: {r['error']}" for r in failed]
    atomic.write_text(out / "summary.md", "\n".join(md) + "\n")

    head = "".join(f"<th>{html.escape(c)}</th>" for c in shown)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(fmt(r.get(c)))}</td>" for c in shown) + "</tr>" for r in rows
    )
    png = fig_sweep(rows, [c for c in cols if c not in (*_FIXED, *METRICS)])
    figure = ""
    if png is not None:
        atomic.write_bytes(out / "sweep.png", png)
        data = base64.b64encode(png).decode()
        figure = f"<p><img alt='metrics of each run' src='data:image/png;base64,{data}'></p>"
    page = (
        "<!doctype html><html><head><meta charset='utf-8'><title>msotool sweep</title><style>"
        "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}img{max-width:100%}"
        "td,th{border:1px solid #ccc;padding:4px 8px;text-align:right}</style></head><body>"
        f"<h1>Sweep summary</h1><p>{len(rows)} runs</p>{figure}"
        f"<table><tr>{head}</tr>{body}</table></body></html>"
    )
    atomic.write_text(out / "summary.html", page)
