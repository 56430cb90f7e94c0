"""`msotool run` end to end on a simulated session: the OUT layout, report keys, determinism, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from msotool.io.mapfile import load_map
from msotool.io.tum import load_tum

ROOT = Path(__file__).resolve().parents[1]
OFFICE3 = ROOT / "sample_logs" / "office3"


def msotool(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "msotool", *args], capture_output=True, text=True)


@pytest.fixture(scope="module")
def office3_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "office3"
    proc = msotool("run", str(OFFICE3), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def test_out_layout(office3_run: Path) -> None:
    out = office3_run
    for name in (
        "map.pgm",
        "map.yaml",
        "report.json",
        "report.html",
        "events.jsonl",
        "frames.yaml",
        "session.mcap",
    ):
        assert (out / name).is_file(), name
    assert list((out / "figures").glob("*.png"))
    robots = sorted(p.name for p in (out / "robots").iterdir())
    assert robots == ["tb3_0", "tb3_1", "tb3_2"]
    for r in robots:
        grid = load_map(out / "robots" / r / "map.yaml")
        assert grid.known_cells > 1000
        ekf = load_tum(out / "robots" / r / "ekf.tum")
        assert len(ekf) > 10 and ekf.path_length_m() > 1.0
    assert not list(out.parent.glob(".*partial*"))


def test_report_has_the_contract_keys(office3_run: Path) -> None:
    report = json.loads((office3_run / "report.json").read_text())
    for key in (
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
    ):
        assert key in report, key
    assert report["method"] == "mso"
    t = report["timings_s"]
    assert t["read"] > 0 and t["total"] >= t["read"] + t["acquisition"]
    assert all(len(i["sha256"]) == 64 for i in report["inputs"])
    for r in report["robots"].values():
        assert set(r["ate_m"]) == {"odom", "laser", "ekf"}  # the simulator records ground truth
        assert r["scans"] > 0 and r["path_length_m"] > 0
    m = report["metrics"]
    assert 0.0 < m["sts"] <= 1.0  # the session folder has a reference map
    assert 0.0 <= m["fpr"] <= 1.0
    assert m["tegm_s"] > 0 and m["aer_cells_per_s"] > 0
    layers = report["merging"]["layers"]
    assert set(layers) == {"connectivity", "path_clearing", "voting", "smoothing"}
    grid = load_map(office3_run / "map.yaml")
    assert report["map"]["width"] == grid.width and report["map"]["height"] == grid.height
    assert report["map"]["free_cells"] == int(np.count_nonzero(grid.cells == 0))
    events = [json.loads(line) for line in (office3_run / "events.jsonl").read_text().splitlines()]
    assert {"send", "deliver"} <= {e["kind"] for e in events}
    frames = yaml.safe_load((office3_run / "frames.yaml").read_text())
    assert sorted(frames["robots"]) == ["tb3_0", "tb3_1", "tb3_2"]


def _files(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_one_acquisition_worker_gives_the_same_bytes(office3_run: Path, tmp_path: Path) -> None:
    """The default run acquires its robots in parallel processes; serially, every output is the same."""
    again = tmp_path / "again"
    proc = msotool("run", str(OFFICE3), "-o", str(again), "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    a, b = _files(office3_run), _files(again)
    assert sorted(a) == sorted(b)
    for name in ("map.pgm", "robots/tb3_1/ekf.tum", "robots/tb3_2/laser.tum", "session.mcap"):
        assert name in a, name
    for name in sorted(set(a) - {"report.json", "report.html"}):  # those two hold the timings
        assert a[name] == b[name], name
    ra, rb = json.loads(a["report.json"]), json.loads(b["report.json"])
    ra.pop("timings_s"), rb.pop("timings_s")
    assert ra == rb


def test_timings_add_up_to_the_whole_command(office3_run: Path) -> None:
    t = json.loads((office3_run / "report.json").read_text())["timings_s"]
    stages = ["import", "read", "acquisition", "frames", "transmission", "merging", "metrics"]
    assert list(t) == [*stages, "writing", "figures", "total"]
    assert all(v >= 0 for v in t.values())
    assert sum(v for k, v in t.items() if k != "total") == pytest.approx(t["total"], abs=1e-6)
    assert t["figures"] > 0 and t["import"] > 0


def test_existing_out_is_refused(office3_run: Path) -> None:
    proc = msotool("run", str(OFFICE3), "-o", str(office3_run))
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: ") and "--force" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("args", "code", "words"),
    [
        (["--set", "merging.layers.smothing=false"], 2, "did you mean merging.layers.smoothing"),
        (["--method", "best"], 2, "best"),
    ],
)
def test_bad_settings_exit_2(tmp_path: Path, args: list[str], code: int, words: str) -> None:
    proc = msotool("run", str(OFFICE3), "-o", str(tmp_path / "x"), *args)
    assert proc.returncode == code
    assert words in proc.stderr and "Traceback" not in proc.stderr


def test_missing_recording_exits_3(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    proc = msotool("run", str(empty), "-o", str(tmp_path / "x"))
    assert proc.returncode == 3
    assert proc.stderr.startswith(f"error: {empty}") and len(proc.stderr.strip().splitlines()) == 1


def test_an_error_in_a_worker_process_comes_back_whole() -> None:
    """Acquisition workers hand errors back through pickle: type, message and file survive."""
    import pickle

    from msotool.errors import InputError

    err = pickle.loads(pickle.dumps(InputError("no usable scans", "tb3_0.mcap")))
    assert type(err) is InputError and err.exit_code == 3
    assert str(err) == "tb3_0.mcap: no usable scans"


def test_workers_must_be_positive() -> None:
    proc = msotool("run", str(OFFICE3), "-o", "/nonexistent/never", "--workers", "0")
    assert proc.returncode == 2 and proc.stderr.startswith("error: ") and "--workers" in proc.stderr
