"""`msotool batch` on a real Dask LocalCluster: keyed runs, failures recorded, resume, results.csv."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from msotool.batch import expand, load_sweep
from msotool.errors import SettingsError


def msotool(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "msotool", *args], capture_output=True, text=True)


@pytest.fixture(scope="module")
def short_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("sim") / "office2"
    proc = msotool("simulate", "office", "-o", str(d), "--robots", "2", "--duration", "40", "--seed", "3")
    assert proc.returncode == 0, proc.stderr
    return d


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


def test_sweep_on_a_local_cluster(short_session: Path, tmp_path: Path) -> None:
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(
        yaml.safe_dump(
            {
                "recordings": [str(short_session), str(tmp_path / "missing")],
                "settings": {"transmission": {"period_s": 2.0}},
                "grid": {"method": ["mso", "kipm"]},
            }
        )
    )
    out = tmp_path / "out"
    proc = msotool("batch", str(sweep), "-o", str(out), "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 4
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [r for r in rows if r["status"] == "failed"]
    assert {r["method"] for r in ok} == {"mso", "kipm"} and len(failed) == 2
    assert all("missing" in r["error"] for r in failed)
    for r in ok:
        assert (out / "runs" / r["key"] / "map.yaml").is_file()
        assert 0.0 < float(r["sts"]) <= 1.0
    assert "Sweep summary" in (out / "summary.md").read_text()
    assert (out / "sweep.png").read_bytes().startswith(b"\x89PNG")
    assert "data:image/png;base64," in (out / "summary.html").read_text()
    # resume: complete runs are not redone (their outputs keep their modification times)
    stamp = {r["key"]: (out / "runs" / r["key"] / "report.json").stat().st_mtime_ns for r in ok}
    proc = msotool("batch", str(sweep), "-o", str(out), "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    for key, t in stamp.items():
        assert (out / "runs" / key / "report.json").stat().st_mtime_ns == t
