"""report.html: one self-contained page (inline CSS, images as data URIs, no script, no network).

Pictures first and large, the numbers beside them. The markup is ``templates/report.html.j2`` (Jinja2 with
autoescape on: a robot name or a warning is text, never markup); this module turns a report dict into the
plain values the template shows.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping
from functools import cache
from importlib.resources import files
from typing import Any

import jinja2
from markupsafe import Markup, escape

_TEMPLATES = files(__package__).joinpath("templates")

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

CSS = "\n" + _TEMPLATES.joinpath("report.css").read_text(encoding="utf-8")  # summary.html shares it


def fmt_num(v: object, digits: int = 3) -> Markup:
    """A table cell's number: floats to ``digits`` places, ints with thousands commas, — for None."""
    if v is None:
        return Markup('<span class="na">—</span>')
    if isinstance(v, float):
        return escape(f"{v:.{digits}f}")
    if isinstance(v, int) and not isinstance(v, bool):
        return escape(f"{v:,}")
    return escape(v)


def metric_text(key: str, value: object) -> str | None:
    """A metric's value as text in its format (``METRIC_INFO``); None when it was not computable."""
    if value is None:
        return None
    fmt = METRIC_INFO.get(key, (key, "{:.4g}", "", ""))[1]
    try:
        return fmt.format(value)
    except (TypeError, ValueError):
        return str(value)


def flatten(d: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            out.extend(flatten(v, key + "."))
        else:
            out.append((key, v))
    return out


@cache
def _template() -> jinja2.Template:
    env = jinja2.Environment(
        loader=jinja2.FunctionLoader(lambda name: _TEMPLATES.joinpath(name).read_text(encoding="utf-8")),
        autoescape=True,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        undefined=jinja2.StrictUndefined,  # a name the page uses and the context lacks is a bug, not ""
    )
    env.filters["num"] = fmt_num
    return env.get_template("report.html.j2")


def prepare() -> None:
    """Compile the page's template now (it is cached): while the figures are drawn elsewhere, rather
    than after ``timings_s`` has stopped."""
    _template()


def _cards(metrics: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The headline metrics: the big number, its unit (after the first space) in small type."""
    cards = []
    for key in HEADLINE:
        if key not in metrics:
            continue
        label, _, better, definition = METRIC_INFO[key]
        text = metric_text(key, metrics[key])
        number, _, unit = (text or "").partition(" ")
        cards.append(
            {
                "label": label,
                "better": better,
                "definition": definition,
                "number": text if not unit else number,
                "unit": unit or None,
            }
        )
    return cards


def _metric_rows(metrics: Mapping[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for key, value in metrics.items():
        label, _, better, definition = METRIC_INFO.get(key, (key, "", "", ""))
        text = metric_text(key, value)
        rows.append({"label": label, "better": better, "text": text, "definition": definition})
    return rows


def _map_rows(mp: Mapping[str, Any]) -> list[tuple[str, str]]:
    cells = f"{mp.get('free_cells', 0):,} / {mp.get('occupied_cells', 0):,} / {mp.get('unknown_cells', 0):,}"
    return [
        ("size", f"{mp.get('width')} × {mp.get('height')} cells"),
        ("resolution", f"{mp.get('resolution')} m"),
        ("origin", ", ".join(f"{float(v):.2f}" for v in mp.get("origin", []))),
        ("free / occupied / unknown", cells),
    ]


def _robot_rows(robots: Mapping[str, Any], frames: Mapping[str, Any]) -> list[tuple[str, list[Any], int]]:
    """One row per quantity, one column per robot (fits beside the picture for a handful of robots)."""
    rs = list(robots.values())
    fs = [frames.get(n, {}) for n in robots]
    rows: list[tuple[str, list[Any], int]] = [
        ("scans", [r.get("scans") for r in rs], 3),
        ("path (m)", [r.get("path_length_m") for r in rs], 1),
    ]
    for kind, what in (("ATE", "ate_m"), ("RPE", "rpe_m")):
        for src, lab in (("odom", "wheel"), ("laser", "laser"), ("ekf", "EKF")):
            rows.append((f"{kind} {lab} (m)", [(r.get(what) or {}).get(src) for r in rs], 3))
    rows.append(("frame", [f.get("source", "?") for f in fs], 3))
    rows.append(("confidence", [float(f.get("confidence", 0.0)) for f in fs], 2))
    for i, lab in enumerate(("frame x (m)", "frame y (m)", "frame yaw (rad)")):
        rows.append((lab, [float(f.get("pose", [0.0, 0.0, 0.0])[i]) for f in fs], 2))
    return rows


def _tx_rows(tx: Mapping[str, Any]) -> list[tuple[str, Any]]:
    full = tx.get("bytes_full_maps")
    saved = f"{1.0 - tx.get('bytes_sent', 0) / full:.0%}" if full else None
    rows: list[tuple[str, Any]] = [
        (
            "windows sent / delivered / dropped",
            f"{tx.get('sent', 0):,} / {tx.get('delivered', 0):,} / {tx.get('dropped', 0):,}",
        ),
        ("bytes sent", tx.get("bytes_sent")),
        ("bytes as whole maps", full),
        ("saved by windows", saved),
    ]
    rows += [
        (f"master change at {float(mc.get('t_s', 0)):.1f} s", f"{mc.get('from')} → {mc.get('to')}")
        for mc in tx.get("master_changes", [])
    ]
    rows += [(f"join at {float(j.get('t_s', 0)):.1f} s", str(j.get("robot"))) for j in tx.get("joins", [])]
    rows += [(f"exit at {float(x.get('t_s', 0)):.1f} s", str(x.get("robot"))) for x in tx.get("exits", [])]
    return rows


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


def _settings(settings: Mapping[str, Any]) -> dict[str, Any]:
    """Every setting as JSON text, those that differ from the defaults first (with the default beside)."""
    from ..config import Settings, to_dict

    defaults = dict(flatten(to_dict(Settings())))
    rows = flatten(settings)
    changed = [(k, v) for k, v in rows if k not in defaults or defaults[k] != v]
    same = [(k, json.dumps(v)) for k, v in rows if (k, v) not in changed]
    marked = [(k, json.dumps(v), json.dumps(defaults.get(k))) for k, v in changed]
    return {"changed": marked, "same": same, "n_settings": len(rows)}


def render(report: Mapping[str, Any], figures: Mapping[str, bytes]) -> str:
    """The page's HTML text for a report dict and its figures (PNG bytes by name)."""
    robots: Mapping[str, Any] = report.get("robots", {})
    merging: Mapping[str, Any] = report.get("merging", {})
    duration = report.get("session_duration_s") or 0.0
    n_robots = f"{len(robots)} robot{'' if len(robots) == 1 else 's'}"
    layer_rows = [(n, v.get("cells_changed")) for n, v in merging.get("layers", {}).items()]
    return _template().render(
        title=f"msotool report: {str(report.get('method', '')).upper()}, {n_robots}, {duration:.0f} s",
        version=report.get("msotool_version", ""),
        settings_hash=str(report.get("settings_hash", ""))[:12],
        n_inputs=len(report.get("inputs", [])),
        glance=_glance(report),
        warnings=list(report.get("warnings", {})),
        cards=_cards(report.get("metrics", {})),
        metric_rows=_metric_rows(report.get("metrics", {})),
        map_rows=_map_rows(report.get("map", {})),
        has_reference="reference" in figures,
        figures={k: base64.b64encode(v).decode("ascii") for k, v in figures.items() if v is not None},
        robot_names=list(robots),
        robot_rows=_robot_rows(robots, merging.get("frames", {})),
        tx_rows=_tx_rows(report.get("transmission", {})),
        show_layers="layers" in figures or bool(layer_rows),
        layer_rows=layer_rows,
        timing_rows=[(k, float(v)) for k, v in report.get("timings_s", {}).items()],
        inputs=[(str(i.get("path")), str(i.get("sha256", ""))[:16]) for i in report.get("inputs", [])],
        **_settings(report.get("settings", {})),
    )
