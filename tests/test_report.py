"""report.json keys (docs/outputs.md), write_outputs' files, the page's self-containment, determinism."""

from __future__ import annotations

import base64
import json
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from report_helpers import make_run_result

from msotool.metrics.maps import free_mask, occupied_mask
from msotool.metrics.trajectory import ate_m
from msotool.report import report_dict, write_outputs

TOP_KEYS = {
    "msotool_version",
    "method",
    "settings",
    "settings_hash",
    "inputs",
    "robots",
    "transmission",
    "merging",
    "map",
    "metrics",
    "timings_s",
}


@pytest.fixture(scope="module")
def result():  # type: ignore[no-untyped-def]
    return make_run_result()


@pytest.fixture(scope="module")
def out_dir(result, tmp_path_factory) -> Path:  # type: ignore[no-untyped-def]
    d = tmp_path_factory.mktemp("report")
    write_outputs(result, d)
    return d


def test_report_dict_has_the_contract_keys(result) -> None:  # type: ignore[no-untyped-def]
    rep = report_dict(result)
    assert set(rep) >= TOP_KEYS
    assert {"sts", "fpr", "ssim", "coverage", "tegm_s", "aer_cells_per_s"} <= set(rep["metrics"])
    assert set(rep["transmission"]) >= {
        "sent", "delivered", "dropped", "bytes_sent", "bytes_full_maps", "master_changes", "joins", "exits",
    }  # fmt: skip
    assert set(rep["merging"]) >= {"frames", "layers"}
    assert set(rep["merging"]["layers"]) == {"connectivity", "path_clearing", "voting", "smoothing"}
    for f in rep["merging"]["frames"].values():
        assert set(f) >= {"pose", "source", "confidence"}
    assert set(rep["map"]) >= {
        "width", "height", "resolution", "origin", "free_cells", "occupied_cells", "unknown_cells",
    }  # fmt: skip
    json.dumps(rep, allow_nan=False)  # plain JSON, no NaN


def test_report_values_come_from_the_result(result) -> None:  # type: ignore[no-untyped-def]
    rep = report_dict(result)
    g = result.global_grid
    assert rep["map"]["free_cells"] == int(free_mask(g.cells).sum())
    assert rep["map"]["occupied_cells"] == int(occupied_mask(g.cells).sum())
    assert (
        rep["map"]["free_cells"] + rep["map"]["occupied_cells"] + rep["map"]["unknown_cells"] == g.cells.size
    )
    assert rep["map"]["width"] == g.width and rep["map"]["height"] == g.height
    assert rep["metrics"]["sts"] == pytest.approx(result.metrics["sts"])
    assert rep["transmission"]["dropped"] == result.transmission.dropped
    assert rep["transmission"]["master_changes"] == [{"t_s": 48.0, "from": "tb3_0", "to": "tb3_1"}]
    assert rep["merging"]["layers"]["smoothing"]["cells_changed"] == result.layers[3].cells_changed
    assert rep["merging"]["frames"]["tb3_1"]["source"] == "estimated"
    assert rep["warnings"] == ["scan: 3 messages with NaN ranges"]  # lines; a count shown only when > 1
    for name, r in result.robots.items():
        entry = rep["robots"][name]
        assert entry["scans"] == r.scans
        assert entry["path_length_m"] == pytest.approx(
            float(np.sum(np.hypot(np.diff(r.ekf.x), np.diff(r.ekf.y))))
        )
        assert set(entry["ate_m"]) == {"odom", "laser", "ekf"}
        assert entry["ate_m"]["odom"] == pytest.approx(ate_m(r.odom, r.ground_truth))
        assert entry["ate_m"]["ekf"] == pytest.approx(ate_m(r.ekf, r.ground_truth))
        # the helper's wheel odometry drifts most: the ordering proves the sources are not swapped
        assert entry["ate_m"]["ekf"] < entry["ate_m"]["laser"] < entry["ate_m"]["odom"]


def test_no_reference_no_truth_means_absent_keys_and_nulls() -> None:
    result = make_run_result(with_reference=False, with_truth=False)
    rep = report_dict(result)
    assert "sts" not in rep["metrics"] and "ssim" not in rep["metrics"] and "coverage" not in rep["metrics"]
    assert {"fpr", "tegm_s", "aer_cells_per_s"} <= set(rep["metrics"])
    assert all("ate_m" not in r for r in rep["robots"].values())
    # a metric that cannot be computed is null, never 0
    empty = replace(result, metrics={"fpr": None, "tegm_s": float("nan"), "aer_cells_per_s": None})
    rep = report_dict(empty)
    assert rep["metrics"]["fpr"] is None and rep["metrics"]["tegm_s"] is None
    assert '"fpr": null' in json.dumps(rep)


def test_write_outputs_files(out_dir: Path) -> None:
    names = {p.name for p in out_dir.iterdir()}
    assert {"report.json", "report.html", "session.mcap", "figures"} <= names
    figs = sorted(p.name for p in (out_dir / "figures").iterdir())
    assert figs == sorted(
        [
            "global.png",
            "reference.png",
            "compare.png",
            "trajectories.png",
            "robots.png",
            "coverage.png",
            "timeline.png",
            "layers.png",
        ]
    )
    for p in (out_dir / "figures").iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rep = json.loads((out_dir / "report.json").read_text())
    assert set(rep) >= TOP_KEYS
    assert not [p for p in out_dir.rglob("*.tmp")]  # atomic writes leave no temporaries


def test_html_is_self_contained_and_embeds_the_figures(out_dir: Path) -> None:
    page = (out_dir / "report.html").read_text(encoding="utf-8")
    srcs = re.findall(r'\bsrc="([^"]*)"', page)
    assert len(srcs) == len(list((out_dir / "figures").iterdir()))
    embedded = {base64.b64decode(s.split(",", 1)[1]) for s in srcs if s.startswith("data:image/png;base64,")}
    on_disk = {p.read_bytes() for p in (out_dir / "figures").iterdir()}
    assert embedded == on_disk  # the same figures, byte for byte
    assert not re.search(r'(src|href)="(https?:)?//', page)
    assert "<script" not in page.lower()
    assert "@import" not in page and "url(" not in page
    for word in ("StS", "FPR", "TEGM", "AER", "DSCT timeline", "MLIF", "tb3_0", "tb3_1", "Settings used"):
        assert word in page
    # every setting is on the page with its value
    assert "merging.layers.smoothing</code> = <b>true</b>" in page
    assert "metrics.tegm_fraction</code> = <b>0.99</b>" in page


def test_outputs_are_deterministic(result, out_dir: Path, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    write_outputs(result, tmp_path)
    for p in sorted(out_dir.rglob("*")):
        if p.is_file():
            assert (tmp_path / p.relative_to(out_dir)).read_bytes() == p.read_bytes(), p.name


def test_html_shows_rpe_warnings_first_and_marks_changed_settings() -> None:
    from msotool.config import Settings, to_dict
    from msotool.report.html import render

    settings = to_dict(Settings())
    settings["transmission"]["period_s"] = 2.5
    robot = {"scans": 10, "path_length_m": 3.0, "ate_m": {"ekf": 0.04}, "rpe_m": {"ekf": 0.0123}}
    report = {
        "method": "mso",
        "settings": settings,
        "robots": {"r0": robot},
        "warnings": ["r0: something odd"],
        "metrics": {"sts": 0.5},
    }
    page = render(report, {})
    assert "RPE EKF (m)" in page and "0.012" in page
    assert page.index("1 warning<") < page.index('class="cards"')  # warnings before the numbers
    assert "1 of " in page and "settings differ from the defaults" in page
    changed = page[page.index('<div class="changed">') :]
    assert changed.startswith('<div class="changed"><code>transmission.period_s</code> = <b>2.5</b>')
    assert "(default 1.0)" in changed
    assert "1 robot," in page and "1 robots" not in page  # the title of a single robot


def test_html_escapes_names_and_warnings_from_the_recordings() -> None:
    """A robot named, or a warning worded, like markup is shown as text: the page has no script."""
    from msotool.report.html import render

    evil = "<script>alert('x')</script>"
    report = {
        "method": "mso",
        "robots": {evil: {"scans": 1}},
        "warnings": [f"{evil}: laser odometry: match failed"],
        "merging": {"frames": {evil: {"source": evil}}, "layers": {evil: {"cells_changed": 3}}},
        "transmission": {"joins": [{"t_s": 0.0, "robot": evil}]},
        "inputs": [{"path": f"{evil}.mcap", "sha256": "ab"}],
        "settings": {"note": evil},
    }
    page = render(report, {})
    assert "<script" not in page.lower()
    assert "&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt;: laser odometry: match failed" in page
    assert page.count("&lt;script&gt;") >= 7  # robot column, frame, warning, layer, join, input, setting


def _all_files(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_figures_drawn_apart_are_the_serial_ones_byte_for_byte(tmp_path: Path) -> None:
    """`msotool run` draws the figures in a process of its own while it writes the rest: same files."""
    from msotool import pipeline
    from msotool.report import FiguresApart

    if not FiguresApart.available():
        pytest.skip("figures are drawn apart only with two cores and a fork server")
    result = make_run_result()
    serial = pipeline.write_run(result, tmp_path / "serial", apart=False)
    apart = pipeline.write_run(result, tmp_path / "apart", apart=True)
    a, b = _all_files(tmp_path / "serial"), _all_files(tmp_path / "apart")
    assert sorted(a) == sorted(b) and len([n for n in a if n.startswith("figures/")]) >= 6
    for name in sorted(set(a) - {"report.json", "report.html"}):  # those two hold the timings
        assert a[name] == b[name], name
    ra, rb = json.loads(a["report.json"]), json.loads(b["report.json"])
    ta, tb = ra.pop("timings_s"), rb.pop("timings_s")
    assert ra == rb
    # either way a writing and a figures lap (drawn, or waited for) carry on the result's timings
    for t, r in ((ta, serial), (tb, apart)):
        assert list(t)[-3:] == ["writing", "figures", "total"] and t == dict(r.timings_s)
        assert t["writing"] > result.timings_s.get("writing", 0.0) and t["figures"] > 0


def test_figures_drawn_by_processes_started_ahead_are_the_serial_ones(tmp_path: Path) -> None:
    """The drawing processes started during acquisition (matplotlib imported ahead) draw the same files,
    and a run uses them up (the next run's are its own)."""
    from msotool import pipeline
    from msotool.report import FiguresApart

    if not FiguresApart.available():
        pytest.skip("figures are drawn apart only with two cores and a fork server")
    result = make_run_result()
    serial = _all_files(pipeline.write_run(result, tmp_path / "serial", apart=False) and tmp_path / "serial")
    FiguresApart.start()
    started = list(FiguresApart._ready)
    assert len(started) == 2
    FiguresApart.start()  # once: the same processes
    assert FiguresApart._ready == started
    pipeline.write_run(result, tmp_path / "ahead", apart=True)
    assert FiguresApart._ready == []
    ahead = _all_files(tmp_path / "ahead")
    assert sorted(serial) == sorted(ahead)
    for name in sorted(set(serial) - {"report.json", "report.html"}):
        assert serial[name] == ahead[name], name


def test_a_failing_figure_is_raised_from_the_drawing_process(tmp_path: Path) -> None:
    """An error while drawing apart comes back as itself, and the half-written output goes."""
    from msotool import pipeline

    result = make_run_result()
    bad = replace(result, settings=None)  # draw_figures reads result.settings: fails in the child
    with pytest.raises(AttributeError) as caught:
        pipeline.write_run(bad, tmp_path / "out", apart=True)
    assert "draw_figures" in str(caught.value.__cause__)  # the drawing process's own traceback
    assert sorted(p.name for p in tmp_path.iterdir()) == []
