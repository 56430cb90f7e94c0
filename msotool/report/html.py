"""report.html: one self-contained page (inline CSS, images as data URIs, no script, no network).

Pictures first and large, the numbers beside them.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Mapping
from typing import Any

# metric key -> (label, format, which way is better, definition)
METRIC_INFO: dict[str, tuple[str, str, str, str]] = {
    "sts": (
        "StS",
        "{:.3f}",
        "↑",
        "Pearson correlation with the reference (eq. 11; free 0, unknown 0.5, occupied 1)",
    ),
    "fpr": (
        "FPR",
        "{:.3f}",
        "↓",
        "free cells not connected to the robots' paths, over all free cells (eq. 12)",
    ),
    "ssim": ("SSIM", "{:.3f}", "↑", "structural similarity with the reference (same encoding as StS)"),
    "coverage": ("coverage", "{:.1%}", "↑", "share of the reference's free cells the map knows"),
    "occupied_precision": ("occ. precision", "{:.1%}", "↑", "built walls within 1 cell of a reference wall"),
    "occupied_recall": ("occ. recall", "{:.1%}", "↑", "reference walls within 1 cell of a built wall"),
    "tegm_s": ("TEGM", "{:.1f} s", "↓", "time until the global map held 99% of its final known cells"),
    "aer_cells_per_s": ("AER", "{:.1f} cells/s", "↑", "known cells gained per second (eq. 13)"),
}
HEADLINE = ("sts", "fpr", "ssim", "coverage", "tegm_s", "aer_cells_per_s")

CSS = """
*{box-sizing:border-box}
body{font-family:"DejaVu Sans",Verdana,Arial,sans-serif;margin:0;background:#f3f4f6;color:#1f2937;
  font-size:14px}
header{background:#1f2937;color:#fff;padding:14px 24px}
header h1{margin:0;font-size:22px}
header p{margin:4px 0 0;color:#d1d5db}
main{padding:16px 24px;max-width:1900px;margin:0 auto}
section{background:#fff;border-radius:8px;box-shadow:0 1px 3px rgba(0,0,0,.12);padding:14px 18px;
  margin:0 0 16px}
h2{margin:0 0 10px;font-size:18px;color:#111827}
.cards{display:flex;flex-wrap:wrap;gap:10px;margin:0 0 16px}
.card{background:#fff;border-radius:8px;box-shadow:0 1px 3px rgba(0,0,0,.12);padding:10px 16px;
  min-width:150px;flex:1}
.card .k{font-size:13px;color:#6b7280}
.card .v{font-size:28px;font-weight:bold;color:#111827}
.card .na{color:#9ca3af}
.card .unit{font-size:15px;font-weight:normal;color:#4b5563}
.row{display:flex;gap:18px;align-items:flex-start;flex-wrap:wrap}
.fig{flex:3 1 640px;min-width:0}
.side{flex:1 1 320px;min-width:280px;overflow-x:auto}
.half{flex:1 1 560px;min-width:0}
.settings{column-width:300px;column-gap:24px;font-size:12px;line-height:1.6}
.settings div{break-inside:avoid;border-bottom:1px solid #f3f4f6}
.settings div.changed{background:#fef3c7}
td:first-child{white-space:nowrap}
img{width:100%;max-width:100%;height:auto;display:block;border:1px solid #e5e7eb;border-radius:4px}
table{border-collapse:collapse;width:100%;font-size:13px}
th,td{text-align:left;padding:4px 8px;border-bottom:1px solid #e5e7eb;vertical-align:top}
th{background:#f9fafb;color:#374151}
td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
.muted{color:#6b7280;font-size:12px}
.warn{color:#92400e;background:#fef3c7;padding:6px 10px;border-radius:4px}
details summary{cursor:pointer;font-weight:bold;margin:6px 0}
code{font-size:12px}
"""


def esc(v: object) -> str:
    return html.escape(str(v), quote=True)


def fmt_metric(key: str, value: object) -> str:
    if value is None:
        return '<span class="na" title="not computable">—</span>'
    fmt = METRIC_INFO.get(key, (key, "{:.4g}", "", ""))[1]
    try:
        return esc(fmt.format(value))
    except (TypeError, ValueError):
        return esc(value)


def fmt_num(v: object, digits: int = 3) -> str:
    if v is None:
        return '<span class="na">—</span>'
    if isinstance(v, float):
        return esc(f"{v:.{digits}f}")
    if isinstance(v, int) and not isinstance(v, bool):
        return esc(f"{v:,}")
    return esc(v)


def img_tag(png: bytes | None, alt: str) -> str:
    if png is None:
        return f'<p class="muted">({esc(alt)}: nothing to show)</p>'
    data = base64.b64encode(png).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{esc(alt)}">'


def _table(head: list[str], rows: list[list[str]], num: tuple[int, ...] = (1,)) -> str:
    """A table; the columns in ``num`` are right-aligned numbers."""
    th = "".join(f"<th>{h}</th>" for h in head)
    body = "".join(
        "<tr>" + "".join(f"<td{' class=num' if i in num else ''}>{c}</td>" for i, c in enumerate(r)) + "</tr>"
        for r in rows
    )
    return f"<table><tr>{th}</tr>{body}</table>"


def flatten(d: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            out.extend(flatten(v, key + "."))
        else:
            out.append((key, v))
    return out


def _card_value(key: str, value: object) -> str:
    """The big number of a card; its unit (after the first space) in small type."""
    text = fmt_metric(key, value)
    if value is None or " " not in text:
        return text
    number, unit = text.split(" ", 1)
    return f'{number} <span class="unit">{unit}</span>'


def _cards(metrics: Mapping[str, Any]) -> str:
    cards = []
    for key in HEADLINE:
        if key not in metrics:
            continue
        label, _, better, definition = METRIC_INFO[key]
        cards.append(
            f'<div class="card" title="{esc(definition)}"><div class="k">{esc(label)} '
            f'<span class="muted">({better} better)</span></div>'
            f'<div class="v">{_card_value(key, metrics[key])}</div></div>'
        )
    return f'<div class="cards">{"".join(cards)}</div>'


def _metrics_table(metrics: Mapping[str, Any]) -> str:
    rows = []
    for key, value in metrics.items():
        label, _, better, definition = METRIC_INFO.get(key, (key, "", "", ""))
        rows.append(
            [
                f"<b>{esc(label)}</b> {better}",
                fmt_metric(key, value),
                f'<span class="muted">{esc(definition)}</span>',
            ]
        )
    return _table(["metric", "value", "definition"], rows)


def _map_sections(
    figures: Mapping[str, bytes], metrics: Mapping[str, Any], map_rows: list[list[str]]
) -> list[str]:
    """The global map beside the reference, then the comparison beside the numbers."""
    numbers = (
        f"<h2>Metrics</h2>{_metrics_table(metrics)}"
        f'<h2 style="margin-top:14px">Global map</h2>{_table(["", ""], map_rows)}'
    )
    if "reference" not in figures:
        numbers += '<p class="muted">No reference map given: StS, SSIM and coverage are not computed.</p>'
        return [
            '<section><h2>Global map</h2><div class="row">',
            f'<div class="fig">{img_tag(figures.get("global"), "global map")}</div>',
            f'<div class="side">{numbers}</div></div></section>',
        ]
    return [
        '<section><h2>Global map and reference</h2><div class="row">',
        f'<div class="half">{img_tag(figures.get("global"), "global map")}</div>',
        f'<div class="half">{img_tag(figures.get("reference"), "reference map")}</div></div></section>',
        '<section><h2>Map against the reference</h2><div class="row">',
        f'<div class="half">{img_tag(figures.get("compare"), "walls against the reference")}</div>',
        f'<div class="half">{numbers}</div></div></section>',
    ]


def _glance(report: Mapping[str, Any]) -> str:
    """One line of what happened: windows, drops, master changes, exits, the reference."""
    tx = report.get("transmission", {})
    bits = [
        f"{tx.get('sent', 0)} windows sent, {tx.get('dropped', 0)} dropped",
        f"{len(tx.get('master_changes', []))} master change(s)",
        f"{len(tx.get('exits', []))} exit(s)",
        "reference map given" if "reference" in report else "no reference map",
    ]
    return " · ".join(bits)


def _settings_html(settings: Mapping[str, Any]) -> str:
    """Every setting, those that differ from the defaults first and marked (the defaults noted beside)."""
    from ..config import Settings, to_dict

    defaults = dict(flatten(to_dict(Settings())))
    rows = flatten(settings)
    changed = [(k, v) for k, v in rows if k not in defaults or defaults[k] != v]
    same = [(k, v) for k, v in rows if (k, v) not in changed]
    head = f'<p class="muted">{len(changed)} of {len(rows)} settings differ from the defaults (marked).</p>'
    marked = "".join(
        f'<div class="changed"><code>{esc(k)}</code> = <b>{esc(json.dumps(v))}</b> '
        f'<span class="muted">(default {esc(json.dumps(defaults.get(k)))})</span></div>'
        for k, v in changed
    )
    plain = "".join(f"<div><code>{esc(k)}</code> = <b>{esc(json.dumps(v))}</b></div>" for k, v in same)
    return f'{head}<div class="settings">{marked}{plain}</div>'


def render(report: Mapping[str, Any], figures: Mapping[str, bytes]) -> str:
    """The page's HTML text for a report dict and its figures (PNG bytes by name)."""
    m = report.get("metrics", {})
    robots: Mapping[str, Any] = report.get("robots", {})
    tx: Mapping[str, Any] = report.get("transmission", {})
    mp: Mapping[str, Any] = report.get("map", {})
    merging: Mapping[str, Any] = report.get("merging", {})
    duration = report.get("session_duration_s") or 0.0
    n_robots = f"{len(robots)} robot{'' if len(robots) == 1 else 's'}"
    title = f"msotool report: {str(report.get('method', '')).upper()}, {n_robots}, {duration:.0f} s"

    map_rows = [
        ["size", esc(f"{mp.get('width')} × {mp.get('height')} cells")],
        ["resolution", esc(f"{mp.get('resolution')} m")],
        ["origin", esc(", ".join(f"{float(v):.2f}" for v in mp.get("origin", [])))],
        [
            "free / occupied / unknown",
            esc(
                f"{mp.get('free_cells', 0):,} / {mp.get('occupied_cells', 0):,} / "
                f"{mp.get('unknown_cells', 0):,}"
            ),
        ],
    ]

    # one column per robot: fits beside the picture for a handful of robots
    names = list(robots)
    frames = merging.get("frames", {})

    def per_robot(label: str, cell: Any) -> list[str]:
        return [label] + [cell(n, robots[n], frames.get(n, {})) for n in names]

    robot_rows = [
        per_robot("scans", lambda n, r, f: fmt_num(r.get("scans"))),
        per_robot("path (m)", lambda n, r, f: fmt_num(r.get("path_length_m"), 1)),
        *[
            per_robot(f"ATE {lab} (m)", lambda n, r, f, s=s: fmt_num((r.get("ate_m") or {}).get(s)))
            for s, lab in (("odom", "wheel"), ("laser", "laser"), ("ekf", "EKF"))
        ],
        *[
            per_robot(f"RPE {lab} (m)", lambda n, r, f, s=s: fmt_num((r.get("rpe_m") or {}).get(s)))
            for s, lab in (("odom", "wheel"), ("laser", "laser"), ("ekf", "EKF"))
        ],
        per_robot("frame", lambda n, r, f: esc(f.get("source", "?"))),
        per_robot("confidence", lambda n, r, f: fmt_num(float(f.get("confidence", 0.0)), 2)),
        *[
            per_robot(lab, lambda n, r, f, i=i: fmt_num(float(f.get("pose", [0.0, 0.0, 0.0])[i]), 2))
            for i, lab in enumerate(("frame x (m)", "frame y (m)", "frame yaw (rad)"))
        ],
    ]
    robots_table = _table(
        [""] + [f"<b>{esc(n)}</b>" for n in names], robot_rows, num=tuple(range(1, len(names) + 1))
    )

    saved = 1.0 - tx.get("bytes_sent", 0) / tx["bytes_full_maps"] if tx.get("bytes_full_maps") else None
    tx_rows = [
        [
            "windows sent / delivered / dropped",
            esc(f"{tx.get('sent', 0):,} / {tx.get('delivered', 0):,} / {tx.get('dropped', 0):,}"),
        ],
        ["bytes sent", fmt_num(tx.get("bytes_sent"))],
        ["bytes as whole maps", fmt_num(tx.get("bytes_full_maps"))],
        ["saved by windows", esc(f"{saved:.0%}") if saved is not None else '<span class="na">—</span>'],
    ]
    for mc in tx.get("master_changes", []):
        tx_rows.append(
            [f"master change at {float(mc.get('t_s', 0)):.1f} s", esc(f"{mc.get('from')} → {mc.get('to')}")]
        )
    for j in tx.get("joins", []):
        tx_rows.append([f"join at {float(j.get('t_s', 0)):.1f} s", esc(j.get("robot"))])
    for x in tx.get("exits", []):
        tx_rows.append([f"exit at {float(x.get('t_s', 0)):.1f} s", esc(x.get("robot"))])

    layer_rows = [[esc(n), fmt_num(v.get("cells_changed"))] for n, v in merging.get("layers", {}).items()]
    settings_html = _settings_html(report.get("settings", {}))
    timing_rows = [[esc(k), fmt_num(float(v), 2)] for k, v in report.get("timings_s", {}).items()]
    input_rows = [
        [esc(i.get("path")), f"<code>{esc(str(i.get('sha256', ''))[:16])}…</code>"]
        for i in report.get("inputs", [])
    ]
    warnings = report.get("warnings", {})
    warn_html = (
        f'<section><h2>{len(warnings)} warning{"" if len(warnings) == 1 else "s"}</h2><p class="warn">'
        + "<br>".join(esc(w) for w in warnings)
        + "</p></section>"
        if warnings
        else ""
    )

    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{esc(title)}</title><style>{CSS}</style></head><body>",
        f"<header><h1>{esc(title)}</h1><p>msotool {esc(report.get('msotool_version', ''))} · settings "
        f"<code>{esc(str(report.get('settings_hash', ''))[:12])}</code> · "
        f"{len(report.get('inputs', []))} input(s) · {esc(_glance(report))}</p></header><main>",
        warn_html,  # first: what went wrong is what a reader must see
        _cards(m),
        *_map_sections(figures, m, map_rows),
        '<section><h2>Trajectories</h2><div class="row">',
        f'<div class="fig">{img_tag(figures.get("trajectories"), "trajectories over the global map")}</div>',
        f'<div class="side"><h2>Robots</h2>{robots_table}'
        '<p class="muted">ATE: position RMSE after SE(2) alignment (Umeyama, no scale) against the recorded '
        "ground truth; RPE: translation RMSE of relative motions <code>metrics.rpe_delta_m</code> of path "
        "apart; — where a robot has none.</p></div></div></section>",
        '<section><h2>Coverage and DSCT timeline</h2><div class="row"><div class="fig">',
        img_tag(figures.get("coverage"), "coverage over time"),
        img_tag(figures.get("timeline"), "DSCT timeline"),
        f'</div><div class="side"><h2>Transmission</h2>{_table(["", ""], tx_rows)}</div></div></section>',
        f"<section><h2>Each robot's own map</h2>{img_tag(figures.get('robots'), 'robot maps')}</section>",
    ]
    if "layers" in figures or layer_rows:
        parts.append(
            '<section><h2>MLIF layers: the cells each layer changed</h2><div class="row">'
            f'<div class="fig">{img_tag(figures.get("layers"), "MLIF layer changes")}</div>'
            f'<div class="side">{_table(["layer", "cells changed"], layer_rows)}</div></div></section>'
        )
    parts += [
        '<section><h2>Settings, inputs, timings</h2><div class="row">',
        f'<div class="fig"><h2>Settings used</h2>{settings_html}</div>',
        f'<div class="side"><h2>Inputs</h2>{_table(["path", "sha256"], input_rows)}'
        f'<h2 style="margin-top:14px">Timings (s)</h2>{_table(["stage", "s"], timing_rows)}</div>',
        "</div></section></main></body></html>",
    ]
    return "\n".join(parts) + "\n"
