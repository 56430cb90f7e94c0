"""`msotool batch` on a real Dask LocalCluster: keyed runs, failures recorded, resume, results.csv, and the
comparison (aggregated, paired, ablation) checked against numbers computed here from results.csv alone."""

from __future__ import annotations

import csv
import html
import json
import re
import statistics
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from msotool import batchstats as stats
from msotool.batch import design, expand, load_sweep
from msotool.errors import SettingsError

METRICS = ("sts", "fpr", "ssim", "coverage", "tegm_s", "ate_m")
UP = {"sts": True, "fpr": False, "ssim": True, "coverage": True, "tegm_s": False, "ate_m": False}
VOTING = "merging.layers.voting"


def msotool(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "msotool", *args], capture_output=True, text=True)


def simulate(d: Path, seed: int) -> Path:
    proc = msotool(
        "simulate", "office", "-o", str(d), "--robots", "2", "--duration", "40", "--seed", str(seed)
    )
    assert proc.returncode == 0, proc.stderr
    return d


@pytest.fixture(scope="module")
def sessions(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("sim")
    return [simulate(root / "office2a", 3), simulate(root / "office2b", 4)]


@pytest.fixture(scope="module")
def swept(sessions: list[Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, int, str]:
    """Two sessions and a missing one × (method: mso, kipm) ∪ (voting: on, off); baseline kipm, voting on."""
    tmp = tmp_path_factory.mktemp("sweep")
    sweep = tmp / "sweep.yaml"
    doc = {
        "recordings": [*map(str, sessions), str(tmp / "missing")],
        "settings": {"transmission": {"period_s": 2.0}},
        "grid": [{"method": ["mso", "kipm"]}, {VOTING: [True, False]}],
        "baseline": {"method": "kipm", VOTING: True},
    }
    sweep.write_text(yaml.safe_dump(doc))
    out = tmp / "out"
    proc = msotool("batch", str(sweep), "-o", str(out), "--workers", "2")
    return sweep, out, proc.returncode, proc.stderr


def results(out: Path) -> list[dict[str, str]]:
    return list(csv.DictReader((out / "results.csv").open(encoding="utf-8")))


def test_keys_depend_on_inputs_and_settings(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    a.write_bytes(b"one")
    b.write_bytes(b"two")
    specs = expand([str(a), str(b)], {}, {"method": ["mso", "kipm"]})
    assert len({s.key for s in specs}) == 4
    again = expand([str(a), str(b)], {}, {"method": ["mso", "kipm"]})
    assert [s.key for s in again] == [s.key for s in specs]
    with pytest.raises(SettingsError, match="did you mean"):
        expand([str(a)], {}, {"merging.layers.votin": [True]})
    # a union of grids runs the point they share once, and every spec knows every swept key's value
    union = expand([str(a)], {}, [{"method": ["mso", "kipm"]}, {VOTING: [True, False]}])
    assert len(union) == 3
    assert {(s.swept["method"], s.swept[VOTING]) for s in union} == {
        ("mso", True),
        ("kipm", True),
        ("mso", False),
    }


def test_a_sweep_applies_each_session_folders_settings_under_its_own(tmp_path: Path) -> None:
    folder = tmp_path / "session"
    folder.mkdir()
    (folder / "msotool.yaml").write_text("seed: 7\ntransmission: {period_s: 0.5}\n")
    (spec,) = expand([str(folder)], {"transmission": {"latency_s": 0.2}}, {"transmission.period_s": [2.0]})
    # what `msotool run` would use for the folder, then the sweep's settings, then its grid
    assert spec.settings["seed"] == 7
    assert spec.settings["transmission"]["latency_s"] == 0.2
    assert spec.settings["transmission"]["period_s"] == 2.0


def test_bad_sweep_file(tmp_path: Path) -> None:
    f = tmp_path / "sweep.yaml"
    f.write_text("recordings: []\n")
    with pytest.raises(SettingsError, match="non-empty"):
        load_sweep(f)
    proc = msotool("batch", str(f), "-o", str(tmp_path / "out"))
    assert proc.returncode == 2 and proc.stderr.startswith("error: ")
    f.write_text("recordings: [x]\ngrid: {method: [mso, kipm]}\nbaseline: {method: uipm}\n")
    with pytest.raises(SettingsError, match="not one of the swept values"):
        load_sweep(f)
    f.write_text("recordings: [x]\ngrid: {method: [mso, kipm]}\nbaseline: {seed: 1}\n")
    proc = msotool("batch", str(f), "-o", str(tmp_path / "out"))
    assert proc.returncode == 2 and "baseline.seed is not a swept setting" in proc.stderr


def _rows(**cols: list[object]) -> list[dict[str, object]]:
    n = len(next(iter(cols.values())))
    return [{k: v[i] for k, v in cols.items()} | {"status": "ok"} for i in range(n)]


def test_paired_wins_respect_each_metric_direction() -> None:
    plan = stats.Design(({"method": ("mso", "kipm")},), {"method": "mso"}, {"method": "kipm"})
    rows = _rows(
        recording=["a", "a", "b", "b", "c", "c"],
        method=["mso", "kipm"] * 3,
        sts=[0.9, 0.8, 0.7, 0.6, 0.5, 0.55],  # mso higher on a and b (better), lower on c
        fpr=[0.01, 0.02, 0.01, 0.03, 0.02, 0.01],  # mso lower on a and b (better), higher on c
    )
    by = {p.metric: p for p in stats.paired(rows, plan)}
    for m in ("sts", "fpr"):
        assert (by[m].wins, by[m].ties, by[m].losses) == (2, 0, 1)
    assert by["sts"].mean == pytest.approx((0.1 + 0.1 - 0.05) / 3)
    lo, hi = by["sts"].ci  # type: ignore[misc]
    assert -0.05 - 1e-12 <= lo < by["sts"].mean < hi <= 0.1 + 1e-12  # within the differences' range
    assert stats.paired(rows, plan)[0].ci == by["sts"].ci  # fixed seed: the same interval every time
    tables = stats.aggregate(rows, plan)
    assert [g.best for g in tables[0].groups] == [frozenset({"sts", "fpr"}), frozenset()]


def test_ablation_contribution_is_on_minus_off() -> None:
    plan = stats.Design(({VOTING: (True, False)},), {VOTING: True}, {VOTING: True})
    rows = _rows(
        recording=["a", "a", "b", "b"], **{VOTING: [True, False, True, False]}, sts=[0.8, 0.7, 0.6, 0.62]
    )
    (c,) = stats.ablation(stats.paired(rows, plan))
    assert (c.key, c.metric, c.n, c.helps) == (VOTING, "sts", 2, 1)
    assert c.mean == pytest.approx(((0.8 - 0.7) + (0.6 - 0.62)) / 2)
    assert c.on_mean == pytest.approx(0.7) and c.off_mean == pytest.approx(0.66)


def test_sweep_on_a_local_cluster(swept: tuple[Path, Path, int, str]) -> None:
    _, out, code, stderr = swept
    assert code == 3, stderr  # the missing recording's runs failed: the sweep says so
    assert re.search(r"error: .*results\.csv: 3 of 9 runs failed", stderr)
    assert re.search(r"\d\d:\d\d:\d\d batch 9/9: done 6, failed 3, skipped 0", stderr), stderr
    rows = results(out)
    assert len(rows) == 9
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [r for r in rows if r["status"] == "failed"]
    assert len(ok) == 6 and len(failed) == 3 and all("missing" in r["error"] for r in failed)
    assert {(r["method"], r[VOTING]) for r in ok} == {("mso", "True"), ("kipm", "True"), ("mso", "False")}
    for r in ok:
        assert (out / "runs" / r["key"] / "map.yaml").is_file()
        assert 0.0 < float(r["sts"]) <= 1.0 and float(r["total_s"]) > 0 and float(r["acquisition_s"]) > 0
        assert float(r["ate_m"]) > 0  # the sessions have ground truth
    jl = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert [j["key"] for j in jl] == [r["key"] for r in rows] and isinstance(jl[0][VOTING], bool)
    for name in ("method", "merging_layers_voting"):
        assert (out / "figures" / f"{name}.png").read_bytes().startswith(b"\x89PNG")


def _mean_std(values: list[float]) -> tuple[float, float | None]:
    return statistics.mean(values), (statistics.stdev(values) if len(values) > 1 else None)


def test_aggregation_matches_results_csv(swept: tuple[Path, Path, int, str]) -> None:
    _, out, _, _ = swept
    rows = [r for r in results(out) if r["status"] == "ok"]
    summary = json.loads((out / "summary.json").read_text())
    tables = {tuple(t["keys"]): t for t in summary["aggregated"]}
    # grid 1 sweeps method with voting at its base (on); grid 2 voting with method at its base (mso)
    for key, other, base in (("method", VOTING, "True"), (VOTING, "method", "mso")):
        members = [r for r in rows if r[other] == base]
        groups = tables[(key,)]["groups"]
        for m in METRICS:
            means = {}
            for g in groups:
                label = str(g["values"][key])
                vals = [float(r[m]) for r in members if r[key] == label]
                mean, std = _mean_std(vals)
                means[label] = mean
                assert g["metrics"][m]["n"] == len(vals) == 2
                assert g["metrics"][m]["mean"] == pytest.approx(mean, rel=1e-12, abs=1e-15)
                assert g["metrics"][m]["std"] == pytest.approx(std, rel=1e-9, abs=1e-15)
            pick = max if UP[m] else min
            best = {lab for lab, v in means.items() if v == pick(means.values())}
            marked = {str(g["values"][key]) for g in groups if m in g["best"]}
            assert marked == (best if len(set(means.values())) > 1 else set()), (m, means)


def test_paired_matches_results_csv(swept: tuple[Path, Path, int, str]) -> None:
    _, out, _, _ = swept
    rows = [r for r in results(out) if r["status"] == "ok"]
    summary = json.loads((out / "summary.json").read_text())

    def at(rec: str, method: str, voting: str) -> dict[str, str]:
        (r,) = [r for r in rows if r["recording"] == rec and r["method"] == method and r[VOTING] == voting]
        return r

    recs = sorted({r["recording"] for r in rows})
    cases = {
        ("method", "mso"): ("mso", "True", "kipm", "True"),
        (VOTING, False): ("mso", "False", "mso", "True"),
    }
    for p in summary["paired"]:
        ((key, value),) = p["variant"].items()
        vm, vv, bm, bv = cases[(key, value)]
        if p["metric"] not in METRICS:
            continue
        d = {rec: float(at(rec, vm, vv)[p["metric"]]) - float(at(rec, bm, bv)[p["metric"]]) for rec in recs}
        assert p["n"] == 2 and p["diffs"] == pytest.approx(d, abs=1e-15)
        assert p["mean"] == pytest.approx(statistics.mean(d.values()), abs=1e-15)
        better = [x > 0 if UP[p["metric"]] else x < 0 for x in d.values() if x != 0]
        assert (p["wins"], p["losses"]) == (sum(better), len(better) - sum(better))
        lo, hi = p["ci"]
        assert min(d.values()) - 1e-15 <= lo <= p["mean"] <= hi <= max(d.values()) + 1e-15
        if all(x > 0 for x in d.values()) or all(x < 0 for x in d.values()):
            assert p["p_wilcoxon"] == pytest.approx(0.5)  # exact, two recordings of one sign: 2 × 1/4
    assert {next(iter(p["variant"].items())) for p in summary["paired"]} == {
        ("method", "mso"),
        (VOTING, False),
    }
    ablation = {a["metric"]: a for a in summary["ablation"]}
    for m in ("sts", "fpr"):
        on = [float(at(rec, "mso", "True")[m]) for rec in recs]
        off = [float(at(rec, "mso", "False")[m]) for rec in recs]
        assert ablation[m]["contribution"] == pytest.approx(
            statistics.mean(on) - statistics.mean(off), abs=1e-15
        )
    md = (out / "summary.md").read_text()
    for heading in ("## Ablation", "## Paired against the baseline", "## Aggregated", "## Failed runs"):
        assert heading in md


def test_resume_keeps_runs_and_bytes(swept: tuple[Path, Path, int, str]) -> None:
    sweep, out, _, _ = swept
    ok = [r for r in results(out) if r["status"] == "ok"]
    stamp = {r["key"]: (out / "runs" / r["key"] / "report.json").stat().st_mtime_ns for r in ok}
    names = ("results.csv", "results.jsonl", "summary.json", "summary.md", "summary.html")
    before = {n: (out / n).read_bytes() for n in names}
    proc = msotool("batch", str(sweep), "-o", str(out), "--workers", "1")
    assert proc.returncode == 3
    assert "skipped 6" in proc.stderr
    for key, t in stamp.items():
        assert (out / "runs" / key / "report.json").stat().st_mtime_ns == t
    for n in names:  # the same runs give the same summary, to the byte (bootstrap with a fixed seed)
        assert (out / n).read_bytes() == before[n], n


def test_summary_links_each_run_report(swept: tuple[Path, Path, int, str]) -> None:
    _, out, _, _ = swept
    page = (out / "summary.html").read_text()
    links = re.findall(r"href='([^']+)'", page)
    ok = [r for r in results(out) if r["status"] == "ok"]
    assert sorted(links) == sorted(f"runs/{r['key']}/report.html" for r in ok)
    assert all((out / link).is_file() for link in links)
    text = re.sub(r"data:[a-z/+]+;base64,[A-Za-z0-9+/=]+", "", page)  # base64 may spell anything
    assert "<script" not in text and "http" not in text.replace("http-equiv", "")


def test_no_report_skips_figures(sessions: list[Path], tmp_path: Path) -> None:
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump({"recordings": [str(sessions[0])], "grid": {"method": ["kipm"]}}))
    out = tmp_path / "out"
    proc = msotool("batch", str(sweep), "-o", str(out), "--workers", "1", "--no-report")
    assert proc.returncode == 0, proc.stderr
    (row,) = results(out)
    run = out / "runs" / row["key"]
    assert (run / "report.json").is_file() and (run / "map.yaml").is_file()
    assert not (run / "report.html").exists() and not (run / "figures").exists()
    assert float(row["sts"]) > 0
    page = (out / "summary.html").read_text()
    assert "href=" not in page and page.count("data:image/png;base64,") >= 2  # a plot and the thumbnail


def test_design_reads_grid_values_as_settings_hold_them(tmp_path: Path) -> None:
    f = tmp_path / "sweep.yaml"
    f.write_text(
        "recordings: [x]\ngrid: {transmission.period_s: [1, 2]}\nbaseline: {transmission.period_s: 2}\n"
    )
    plan = design(load_sweep(f))
    assert plan.grids[0]["transmission.period_s"] == (1.0, 2.0) and plan.base["transmission.period_s"] == 1.0
    assert plan.baseline == {"transmission.period_s": 2.0}


def test_summary_in_a_real_browser(swept: tuple[Path, Path, int, str], tmp_path: Path) -> None:
    """summary.html in headless chromium (as report.html): no load error, every image decodes, no network."""
    from test_report_browser import PROBE, run_chromium

    _, out, _, _ = swept
    probe = out / "probe.html"  # beside summary.html, so that its relative links resolve the same
    probe.write_text((out / "summary.html").read_text().replace("<head>", "<head>" + PROBE, 1))
    try:
        proc = run_chromium(
            ["--virtual-time-budget=10000", "--dump-dom", probe.as_uri()], tmp_path / "profile"
        )
    finally:
        probe.unlink()
    assert proc.returncode == 0, proc.stderr[-2000:]
    m = re.search(r'<pre id="__probe">(.*?)</pre>', proc.stdout, re.S)
    assert m, proc.stdout[-500:] + proc.stderr[-1500:]
    data = json.loads(html.unescape(m.group(1)))
    assert data["errors"] == [], data["errors"]
    ok = [r for r in results(out) if r["status"] == "ok"]
    thumbs = [i for i in data["images"] if i["alt"].startswith("map ")]
    plots = [i for i in data["images"] if not i["alt"].startswith("map ")]
    assert len(thumbs) == len(ok) and len(plots) == 2
    for img in data["images"]:
        assert img["complete"] and img["w"] > 0 and img["h"] > 0, img
    assert all(i["shown_w"] >= 600 for i in plots), plots  # the plots are shown large enough to read
    assert all(r.startswith("data:") for r in data["resources"]), data["resources"]
    assert data["scroll_width"] <= data["inner_width"], "the page scrolls sideways"
    assert data["title"] == "msotool sweep: 9 runs"
