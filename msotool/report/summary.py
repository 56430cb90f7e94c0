"""A sweep's summary: summary.json (every number), summary.md (the tables) and summary.html (one page).

Text only: the numbers come from :mod:`msotool.batchstats`, the pictures as PNG bytes; nothing is read or
written here. summary.html is self-contained (inline CSS, images as data URIs, no script); its only links
are to each run's own report.html under ``runs/<key>/``.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping, Sequence
from typing import Any

from .. import batchstats as stats
from .html import CSS
from .sweepfigs import LABELS, figure_name, short, value_label

ABLATION_METRICS = ("sts", "fpr", "ssim", "coverage")
EXTRA_CSS = """
.scroll{overflow-x:auto}
td.best{font-weight:bold;background:#dcfce7}
.thumbs{display:flex;flex-wrap:wrap;gap:10px}
.thumbs figure{margin:0;width:210px}
.thumbs img{width:208px}
.thumbs figcaption{font-size:12px;color:#374151;overflow-wrap:anywhere}
.fail{color:#991b1b}
"""

Rows = Sequence[stats.Row]


def fmt(v: float | None, signed: bool = False) -> str:
    if v is None:
        return "–"
    v += 0.0  # -0.0 (a negated tie) reads as 0
    return f"{v:+.4g}" if signed else f"{v:.4g}"


def point_text(point: stats.Point) -> str:
    return ", ".join(f"{k}={value_label(v)}" for k, v in point)


def ci_text(ci: tuple[float, float] | None) -> str:
    return "–" if ci is None else f"[{fmt(ci[0], True)}, {fmt(ci[1], True)}]"


def shown_metrics(rows: Rows) -> list[str]:
    """The metrics some completed run has a value of."""
    ok = [r for r in rows if r.get("status") == "ok"]
    return [m for m in stats.METRICS if any(stats.number(r.get(m)) is not None for r in ok)]


def _spread(std: float) -> str:
    """Two significant digits, without an exponent for a spread of 10 or more (± 320, not ± 3.2e+02)."""
    return f"{std:.0f}" if std >= 10 else f"{std:.2g}"


def stat_text(s: stats.Stat, ok: int) -> str:
    if s.mean is None:
        return "–"
    text = fmt(s.mean) + ("" if s.std is None else f" ± {_spread(s.std)}")
    return text if s.n == ok else f"{text} (n={s.n})"


def _summary_line(rows: Rows) -> str:
    ok = sum(r.get("status") == "ok" for r in rows)
    recs = len({str(r.get("recording")) for r in rows})
    return f"{len(rows)} runs over {recs} recordings: {ok} ok, {len(rows) - ok} failed."


def _group_dict(g: stats.Group) -> dict[str, Any]:
    return {
        "values": dict(g.point),
        "runs": g.runs,
        "failed": g.failed,
        "metrics": {m: {"mean": s.mean, "std": s.std, "n": s.n} for m, s in g.stats.items() if s.n},
        "best": sorted(g.best),
    }


def _paired_dict(p: stats.Paired) -> dict[str, Any]:
    return {
        "variant": dict(p.variant),
        "baseline": dict(p.baseline),
        "metric": p.metric,
        "n": p.n,
        "mean": p.mean,
        "ci": None if p.ci is None else list(p.ci),
        "wins": p.wins,
        "ties": p.ties,
        "losses": p.losses,
        "p_wilcoxon": p.p_wilcoxon,
        "diffs": dict(p.diffs),
    }


def _contribution_dict(c: stats.Contribution) -> dict[str, Any]:
    return {
        "key": c.key,
        "metric": c.metric,
        "on_mean": c.on_mean,
        "off_mean": c.off_mean,
        "contribution": c.mean,
        "ci": None if c.ci is None else list(c.ci),
        "helps": c.helps,
        "n": c.n,
    }


def summary_dict(
    rows: Rows,
    plan: stats.Design,
    tables: Sequence[stats.Table],
    pairs: Sequence[stats.Paired],
    contributions: Sequence[stats.Contribution],
) -> dict[str, Any]:
    """Every aggregated, paired and ablation number as JSON data (summary.json)."""
    return {
        "runs": len(rows),
        "ok": sum(r.get("status") == "ok" for r in rows),
        "recordings": sorted({str(r.get("recording")) for r in rows}),
        "grids": [{k: list(v) for k, v in g.items()} for g in plan.grids],
        "base": plan.base,
        "baseline": plan.baseline,
        "confidence": stats.CONFIDENCE,
        "aggregated": [
            {"grid": t.grid, "keys": list(t.keys), "groups": [_group_dict(g) for g in t.groups]}
            for t in tables
        ],
        "paired": [_paired_dict(p) for p in pairs],
        "ablation": [_contribution_dict(c) for c in contributions],
    }


# --- the tables, as (header, rows, bold cells) ------------------------------------------------------------

Cells = tuple[list[str], list[list[str]], set[tuple[int, int]]]


def aggregated_cells(table: stats.Table, metrics: Sequence[str]) -> Cells:
    head = [*table.keys, "runs", *(LABELS.get(m, m) for m in metrics)]
    body, bold = [], set()
    for i, g in enumerate(table.groups):
        ok = g.runs - g.failed
        runs = f"{ok}" if not g.failed else f"{ok} (+{g.failed} failed)"
        body.append(
            [*(value_label(v) for _, v in g.point), runs, *(stat_text(g.stats[m], ok) for m in metrics)]
        )
        bold |= {(i, len(table.keys) + 1 + j) for j, m in enumerate(metrics) if m in g.best}
    return head, body, bold


def paired_cells(pairs: Sequence[stats.Paired]) -> Cells:
    head = ["variant", "baseline", "metric", "n", "mean Δ", "95% CI", "wins / ties / losses", "Wilcoxon p"]
    body = [
        [
            point_text(p.variant),
            point_text(p.baseline),
            LABELS.get(p.metric, p.metric),
            str(p.n),
            fmt(p.mean, True),
            ci_text(p.ci),
            f"{p.wins} / {p.ties} / {p.losses}",
            "–" if p.p_wilcoxon is None else f"{p.p_wilcoxon:.3g}",
        ]
        for p in pairs
    ]
    return head, body, set()


def paired_wide_cells(pairs: Sequence[stats.Paired]) -> Cells:
    """A row per (variant, baseline), a column per headline metric: Δ [CI], wins/ties/losses, p."""
    metrics = [m for m in ABLATION_METRICS if any(p.metric == m for p in pairs)]
    points = list(dict.fromkeys((p.variant, p.baseline) for p in pairs))
    by = {(p.variant, p.baseline, p.metric): p for p in pairs}
    head = ["variant", "baseline", "recordings", *(f"Δ {LABELS.get(m, m)}" for m in metrics)]
    body = []
    for v, b in points:
        cells = []
        for m in metrics:
            p = by.get((v, b, m))
            pv = "" if p is None or p.p_wilcoxon is None else f" · p {p.p_wilcoxon:.2g}"
            cells.append(
                "–"
                if p is None
                else f"{fmt(p.mean, True)} {ci_text(p.ci)} · {p.wins}/{p.ties}/{p.losses}{pv}"
            )
        n = max((p.n for p in pairs if p.variant == v and p.baseline == b), default=0)
        body.append([point_text(v), point_text(b), str(n), *cells])
    return head, body, set()


def ablation_cells(contributions: Sequence[stats.Contribution]) -> Cells:
    metrics = [m for m in ABLATION_METRICS if any(c.metric == m for c in contributions)]
    keys = list(dict.fromkeys(c.key for c in contributions))
    by = {(c.key, c.metric): c for c in contributions}
    head = ["switch", "recordings"]
    for m in metrics:
        label = LABELS.get(m, m)
        head += [f"{label} on / off", f"{label} on − off [95% CI] · helps on"]
    body = []
    for k in keys:
        n = max(c.n for c in contributions if c.key == k)
        line = [k, str(n)]
        for m in metrics:
            c = by.get((k, m))
            if c is None:
                line += ["–", "–"]
                continue
            line += [
                f"{fmt(c.on_mean)} / {fmt(c.off_mean)}",
                f"{fmt(c.mean, True)} {ci_text(c.ci)} · {c.helps}/{c.n}",
            ]
        body.append(line)
    return head, body, set()


def runs_cells(rows: Rows, plan: stats.Design, metrics: Sequence[str]) -> Cells:
    head = ["recording", *plan.keys, "status", *(LABELS.get(m, m) for m in metrics), "total (s)", "key"]
    body = [
        [
            short(str(r.get("recording"))),
            *(value_label(r.get(k)) for k in plan.keys),
            str(r.get("status")),
            *(fmt(stats.number(r.get(m))) for m in metrics),
            fmt(stats.number(r.get("total_s"))),
            str(r.get("key")),
        ]
        for r in rows
    ]
    return head, body, set()


# --- summary.md ---------------------------------------------------------------------------------------------


def md_table(cells: Cells) -> list[str]:
    head, body, bold = cells
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, line in enumerate(body):
        shown = [f"**{c}**" if (i, j) in bold else c for j, c in enumerate(line)]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in shown) + " |")
    return lines


def _grid_title(plan: stats.Design, table: stats.Table) -> str:
    return f"Grid {table.grid + 1} ({', '.join(plan.grids[table.grid])}): per {' × '.join(table.keys)}"


ABLATION_NOTE = (
    "Each switch's contribution is the metric with it on minus the metric with it off, paired per "
    "recording (mean, 95% bootstrap interval); for FPR (lower is better) a negative contribution helps. "
    "'helps on' counts the recordings on which switching it on made the metric better."
)
PAIRED_NOTE = (
    "Δ = variant − baseline per recording that both completed: its mean, [95% percentile bootstrap "
    "interval of the mean] (10 000 resamples, fixed seed), wins/ties/losses by the metric's direction, and "
    "the two-sided Wilcoxon signed-rank p (exact; with 3 recordings it cannot go below 0.25). Every metric, "
    "and each recording's Δ, is in summary.json."
)
AGG_NOTE = (
    "Mean ± standard deviation over runs (n − 1); the best value of each metric in bold (↑ higher, ↓ lower)."
)


def render_md(
    rows: Rows,
    plan: stats.Design,
    tables: Sequence[stats.Table],
    pairs: Sequence[stats.Paired],
    contributions: Sequence[stats.Contribution],
) -> str:
    """summary.md: ablation, paired and aggregated tables, then every run and every failure."""
    metrics = shown_metrics(rows)
    md = ["# Sweep summary", "", _summary_line(rows), ""]
    if contributions:
        md += ["## Ablation", "", ABLATION_NOTE, "", *md_table(ablation_cells(contributions)), ""]
    if pairs:
        md += ["## Paired against the baseline", "", f"Baseline: {point_text(tuple(plan.baseline.items()))}."]
        md += ["", PAIRED_NOTE, "", *md_table(paired_wide_cells(pairs)), ""]
    md += ["## Aggregated", "", AGG_NOTE, ""]
    for t in tables:
        md += [f"### {_grid_title(plan, t)}", "", *md_table(aggregated_cells(t, metrics)), ""]
    md += ["## Runs", "", *md_table(runs_cells(rows, plan, metrics)), ""]
    failed = [r for r in rows if r.get("status") != "ok"]
    if failed:
        md += ["## Failed runs", ""]
        md += [f"- `{r['key']}` {r['recording']}: {r.get('error', '')}" for r in failed]
        md.append("")
    return "\n".join(md)


# --- summary.html -------------------------------------------------------------------------------------------


def esc(v: object) -> str:
    return html.escape(str(v), quote=True)


BEST = " class='best'"


def html_table(cells: Cells) -> str:
    head, body, bold = cells
    th = "".join(f"<th>{esc(h)}</th>" for h in head)
    trs = "".join(
        "<tr>"
        + "".join(f"<td{BEST if (i, j) in bold else ''}>{esc(c)}</td>" for j, c in enumerate(line))
        + "</tr>"
        for i, line in enumerate(body)
    )
    return f"<div class='scroll'><table><tr>{th}</tr>{trs}</table></div>"


def _img(png: bytes, alt: str) -> str:
    return f"<img alt='{esc(alt)}' src='data:image/png;base64,{base64.b64encode(png).decode()}'>"


def _caption(row: stats.Row, plan: stats.Design) -> str:
    changed = [
        f"{k}={value_label(row.get(k))}" for k in plan.keys if not stats.same(row.get(k), plan.base.get(k))
    ]
    return ", ".join(changed) or "base settings"


def gallery(rows: Rows, plan: stats.Design, thumbs: Mapping[str, bytes], reports: set[str]) -> str:
    """Every run's merged map, a row per recording; each links to its report.html where there is one."""
    parts = []
    for rec in dict.fromkeys(str(r.get("recording")) for r in rows):
        figs = []
        for r in rows:
            if str(r.get("recording")) != rec or r["key"] not in thumbs:
                continue
            img = _img(thumbs[r["key"]], f"map {short(rec)} {_caption(r, plan)}")
            if r["key"] in reports:
                img = f"<a href='runs/{esc(r['key'])}/report.html'>{img}</a>"
            sts = stats.number(r.get("sts"))
            note = "" if sts is None else f" · StS {sts:.3f}"
            figs.append(f"<figure>{img}<figcaption>{esc(_caption(r, plan) + note)}</figcaption></figure>")
        if figs:
            parts.append(f"<h3>{esc(short(rec))}</h3><div class='thumbs'>{''.join(figs)}</div>")
    return "".join(parts)


def _section(title: str, body: str) -> str:
    return f"<section><h2>{esc(title)}</h2>{body}</section>"


def render_html(
    rows: Rows,
    plan: stats.Design,
    tables: Sequence[stats.Table],
    pairs: Sequence[stats.Paired],
    contributions: Sequence[stats.Contribution],
    figures: Mapping[str, bytes],
    thumbs: Mapping[str, bytes],
    reports: set[str],
) -> str:
    """summary.html's text: the answer first (ablation, paired), then per-value tables with their figures."""
    metrics = shown_metrics(rows)
    parts = []
    if contributions:
        parts.append(
            _section(
                "Ablation",
                f"<p class='muted'>{esc(ABLATION_NOTE)}</p>" + html_table(ablation_cells(contributions)),
            )
        )
    if pairs:
        base = esc(point_text(tuple(plan.baseline.items())))
        note = f"<p>Baseline: <b>{base}</b>.</p><p class='muted'>{esc(PAIRED_NOTE)}</p>"
        every = f"<details><summary>every metric</summary>{html_table(paired_cells(pairs))}</details>"
        parts.append(
            _section("Paired against the baseline", note + html_table(paired_wide_cells(pairs)) + every)
        )
    for t in tables:
        name = figure_name(plan, t.grid, t.keys[0]) if len(t.keys) == 1 else ""
        fig = _img(figures[name], f"{t.keys[0]} against every metric") if name in figures else ""
        body = f"<p class='muted'>{esc(AGG_NOTE)}</p>" + html_table(aggregated_cells(t, metrics)) + fig
        parts.append(_section(_grid_title(plan, t), body))
    parts.append(_section("Merged maps", gallery(rows, plan, thumbs, reports)))
    parts.append(_section("Runs", html_table(runs_cells(rows, plan, metrics))))
    failed = [r for r in rows if r.get("status") != "ok"]
    if failed:
        items = "".join(
            f"<li class='fail'><code>{esc(r['key'])}</code> {esc(r['recording'])}: {esc(r.get('error', ''))}"
            "</li>"
            for r in failed
        )
        parts.append(_section("Failed runs", f"<ul>{items}</ul>"))
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>"
        "<meta name='viewport' content='width=device-width, initial-scale=1'>"
        f"<title>msotool sweep: {len(rows)} runs</title><style>{CSS}{EXTRA_CSS}</style></head><body>"
        f"<header><h1>msotool sweep summary</h1><p>{esc(_summary_line(rows))}</p></header>"
        f"<main>{''.join(parts)}</main></body></html>\n"
    )
