"""`msotool run` end to end on a simulated session: the OUT layout, report keys, determinism, exit codes."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from evo_helpers import evo_ape_rmse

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
        assert r["window_m"] == 6.0  # auto: twice the LDS-01's useful range (3 m), as the default was
    assert report["settings"]["acquisition"]["window_m"] == "auto"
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
    stages = ["import", "read", "acquisition", "frames", "drift", "transmission", "merging", "metrics"]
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


def test_a_single_robots_global_map_is_its_whole_map(tmp_path: Path) -> None:
    # windows of 1 m hold a fraction of what the lidar saw; a lone robot sends none, so its map is whole
    out = tmp_path / "one"
    layers = [f"merging.layers.{k}=false" for k in ("connectivity", "path_clearing", "voting", "smoothing")]
    sets = [a for kv in ["acquisition.window_m=1", *layers] for a in ("--set", kv)]
    proc = msotool("-q", "run", str(OFFICE3 / "tb3_0.mcap"), "-o", str(out), *sets)
    assert proc.returncode == 0, proc.stderr
    world, own = load_map(out / "map.yaml"), load_map(out / "robots" / "tb3_0" / "map.yaml")
    assert own.known_cells > 10_000
    assert world.known_cells == own.known_cells
    assert np.count_nonzero(world.cells == 100) == np.count_nonzero(own.cells == 100)
    # with the layers on, they only filter that map (leaks and specks), never crop it
    proc = msotool("-q", "run", str(OFFICE3 / "tb3_0.mcap"), "-o", str(tmp_path / "on"), "--set", sets[1])
    assert proc.returncode == 0, proc.stderr
    assert load_map(tmp_path / "on" / "map.yaml").known_cells >= 0.97 * own.known_cells


def test_missing_recording_exits_3(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    proc = msotool("run", str(empty), "-o", str(tmp_path / "x"))
    assert proc.returncode == 3
    assert proc.stderr.startswith(f"error: {empty}") and len(proc.stderr.strip().splitlines()) == 1


def _evo_commands() -> list[str]:
    """The evo commands README.md and docs/ show, as written."""
    import re

    docs = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    text = "\n".join(p.read_text(encoding="utf-8") for p in docs)
    return sorted(set(re.findall(r"`(evo_[a-z]+ [^`]+)`", text)))


def _rmse(stdout: str) -> float:
    import re

    m = re.search(r"rmse\s+([0-9.]+)", stdout)
    assert m, stdout
    return float(m.group(1))


def test_the_docs_evo_commands_run_as_written_on_office3(office3_run: Path) -> None:
    import shutil

    if shutil.which("evo_ape") is None:
        pytest.skip("evo's command-line tools are not on PATH (pip install evo)")
    commands = _evo_commands()
    assert any("world_gt.tum world_ekf.tum" in c for c in commands) and any("-a" in c for c in commands)
    report = json.loads((office3_run / "report.json").read_text())
    folder = office3_run / "robots" / "tb3_0"
    for cmd in commands:
        proc = subprocess.run(["bash", "-c", cmd], cwd=folder, capture_output=True, text=True)
        assert proc.returncode == 0, (cmd, proc.stderr[-2000:])
        if cmd == "evo_ape tum gt.tum ekf.tum -a":  # what report.json calls ATE, to evo's printed digits
            assert _rmse(proc.stdout) == pytest.approx(report["robots"]["tb3_0"]["ate_m"]["ekf"], abs=2e-6)
        if cmd == "evo_ape tum world_gt.tum world_ekf.tum":  # no alignment needed: a few cm, not metres
            assert _rmse(proc.stdout) < 0.1


def test_world_trajectories_need_no_alignment_in_evo(office3_run: Path) -> None:
    report = json.loads((office3_run / "report.json").read_text())
    for name in ("tb3_0", "tb3_1", "tb3_2"):
        d = office3_run / "robots" / name
        for own in ("gt", "ekf", "odom", "laser"):
            assert (d / f"{own}.tum").is_file() and (d / f"world_{own}.tum").is_file()
        world = evo_ape_rmse(d / "world_gt.tum", d / "world_ekf.tum")
        local = evo_ape_rmse(d / "gt.tum", d / "ekf.tum")
        mixed = evo_ape_rmse(d / "world_gt.tum", d / "ekf.tum")  # what evo said before: metres off
        aligned = report["robots"][name]["ate_m"]["ekf"]
        # the known frame is the truth's start: both pairs are one rigid motion apart, the same error
        assert world == pytest.approx(local, abs=1e-3), name
        assert aligned - 1e-6 <= world < mixed and mixed > 3.0, (name, world, aligned, mixed)
        assert np.allclose(load_tum(d / "gt.tum").poses[0], 0.0, atol=0.05)  # it starts at the map's origin


def test_session_mcap_plays_back_the_session_with_a_tf_tree(office3_run: Path) -> None:
    from collections import Counter

    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    out = office3_run
    report = json.loads((out / "report.json").read_text())
    robots = sorted(report["robots"])
    counts: Counter[str] = Counter()
    static: list[tuple[str, str]] = []
    moving: set[tuple[str, str]] = set()
    maps: list[object] = []
    with AnyReader([out / "session.mcap"]) as reader:
        span_s = (reader.end_time - reader.start_time) * 1e-9
        for conn, _t, raw in reader.messages():
            counts[conn.topic] += 1
            if conn.topic in ("/tf_static", "/tf", "/map"):
                msg = reader.deserialize(raw, conn.msgtype)
                if conn.topic == "/map":
                    maps.append(msg)
                    continue
                pairs = {(t.header.frame_id, t.child_frame_id) for t in msg.transforms}
                static.extend(pairs) if conn.topic == "/tf_static" else moving.update(pairs)
    assert span_s == pytest.approx(report["session_duration_s"], abs=1.0)  # playback runs the session
    # the tf tree: map → <name>/map (its frame) → <name>/base_footprint (fused poses) → <name>/base_scan
    assert {("map", f"{n}/map") for n in robots} <= set(static)
    assert moving == {(f"{n}/map", f"{n}/base_footprint") for n in robots}
    assert {(f"{n}/base_footprint", f"{n}/base_scan") for n in robots} <= set(static)
    ekf_poses = sum(len(load_tum(out / "robots" / n / "ekf.tum")) for n in robots)
    assert counts["/tf"] == ekf_poses and counts["/tf_static"] == 1
    events = (out / "events.jsonl").read_text().splitlines()
    assert counts["/rosout"] == len(events)
    for n in robots:
        assert counts[f"/{n}/scan"] == report["robots"][n]["scans"]  # 5 Hz scans: all of them
        assert counts[f"/{n}/map"] == 1 and counts[f"/{n}/path"] > 5
    # the map grew: more and more known cells, and the last /map is map.yaml
    known = [int(np.count_nonzero(np.asarray(m.data) >= 0)) for m in maps]  # type: ignore[attr-defined]
    assert len(maps) > 10 and known[0] < known[len(known) // 2] < known[-1]
    final = load_map(out / "map.yaml")
    last = np.asarray(maps[-1].data, dtype=np.int8).reshape(final.height, final.width)  # type: ignore[attr-defined]
    assert np.array_equal(last, final.cells)
    with (out / "session.mcap").open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    qos = {ch.topic: ch.metadata["offered_qos_profiles"] for ch in summary.channels.values()}
    assert set(qos) == set(counts)
    for topic, text in qos.items():  # maps and static transforms latched, like map_server's
        latched = topic in ("/map", "/tf_static") or topic.endswith("/map")
        assert yaml.safe_load(text)[0]["durability"] == (1 if latched else 2), topic


def test_the_foxglove_layout_shows_topics_session_mcap_has(office3_run: Path) -> None:
    from mcap.reader import make_reader

    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    with open(office3_run / "session.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    have = {c.topic for c in summary.channels.values()}
    panels = layout["configById"]
    shown = set(panels["3D!msotool"]["topics"]) | {panels["Log!msotool"]["topicToRender"]}
    assert shown == have - {"/tf", "/tf_static"}  # every topic but the transforms, which place them
    assert panels["3D!msotool"]["followTf"] == "map"
    leaves = {layout["layout"]["first"], layout["layout"]["second"]}
    assert leaves == set(panels)


def test_merge_saved_nav2_maps_with_known_or_mexplore_or_estimated_poses(
    office3_run: Path, tmp_path: Path
) -> None:
    maps = [str(office3_run / "robots" / n / "map.yaml") for n in ("tb3_0", "tb3_1", "tb3_2")]
    poses = OFFICE3 / "initial_poses.yaml"
    known = msotool("-q", "merge", *maps, "-o", str(tmp_path / "known"), "--initial-poses", str(poses))
    assert known.returncode == 0, known.stderr
    # m-explore's own parameters (a ROS 2 params file of from_map_server) give the very same map
    truth = yaml.safe_load(poses.read_text())["robots"]
    params = {"known_init_poses": True, "world_frame": "world"}
    for n, entry in truth.items():
        for axis, v in zip(("x", "y", "yaw"), entry["initial_pose"], strict=True):
            params[f"/{n}/map_merge/init_pose_{axis}"] = v
    mx = tmp_path / "params.yaml"
    mx.write_text(yaml.safe_dump({"map_merge": {"ros__parameters": params}}))
    mexplore = msotool("-q", "merge", *maps, "-o", str(tmp_path / "mx"), "--initial-poses", str(mx))
    assert mexplore.returncode == 0, mexplore.stderr
    assert (tmp_path / "mx" / "map.pgm").read_bytes() == (tmp_path / "known" / "map.pgm").read_bytes()
    summary = json.loads((tmp_path / "mx" / "merge.json").read_text())
    assert summary["world_frame"] == "world" and set(summary["layers"]) == {"voting", "smoothing"}
    merged = load_map(tmp_path / "known" / "map.yaml")
    assert merged.known_cells > max(load_map(m).known_cells for m in maps)
    ref = load_map(OFFICE3 / "reference.yaml")
    from msotool.metrics import evaluate_maps

    assert evaluate_maps(merged, ref)["metrics"]["sts"] > 0.55  # type: ignore[index]
    est = msotool("-q", "merge", *maps, "-o", str(tmp_path / "est"), "--estimate")
    assert est.returncode == 0, est.stderr
    frames = json.loads((tmp_path / "est" / "merge.json").read_text())["frames"]
    assert {f["source"] for f in frames.values()} == {"estimated"}
    assert [0.0, 0.0, 0.0] in [f["pose"] for f in frames.values()]  # the anchor map defines the world
    both = msotool("merge", *maps, "-o", str(tmp_path / "x"), "--estimate", "--initial-poses", str(poses))
    assert both.returncode == 2 and both.stderr.startswith("error: ") and len(both.stderr.splitlines()) == 1


def test_a_placement_below_min_confidence_is_reported_unplaced_with_the_reason(
    office3_run: Path, tmp_path: Path
) -> None:
    maps = [str(office3_run / "robots" / n / "map.yaml") for n in ("tb3_0", "tb3_1", "tb3_2")]
    est = msotool("-q", "merge", *maps, "-o", str(tmp_path / "est"), "--estimate")
    assert est.returncode == 0, est.stderr
    notes = (tmp_path / "est" / "frames.yaml").read_text()
    conf = {n: float(v) for n, v in re.findall(r'# "(\w+)": estimated, confidence ([\d.]+)', notes)}
    assert len(conf) == 3  # the anchor (confidence 1) and two placed by the maps, above the default
    anchor = max(conf, key=lambda n: conf[n])
    placed = sorted(n for n in conf if n != anchor)
    # a threshold above the placements' confidence: each is reported unplaced, saying its confidence
    bar = 0.9999
    assert all(conf[n] < bar for n in placed), conf
    strict = msotool(
        "-q", "merge", *maps, "-o", str(tmp_path / "strict"), "--set", f"merging.min_confidence={bar}"
    )
    assert strict.returncode == 0, strict.stderr
    frames = json.loads((tmp_path / "strict" / "merge.json").read_text())["frames"]
    assert frames[anchor]["source"] == "estimated" and "reason" not in frames[anchor]
    assert frames[anchor]["confidence"] == 1.0  # the anchor defines the world
    notes = (tmp_path / "strict" / "frames.yaml").read_text()
    for n in placed:
        assert frames[n]["source"] == "unplaced"
        assert re.fullmatch(rf"confidence 0\.\d\d < {bar}", frames[n]["reason"]), frames[n]
        assert frames[n]["reason"] == f"confidence {frames[n]['confidence']:.2f} < {bar}"
        assert f'# "{n}": could not be placed: {frames[n]["reason"]}\n' in notes
        assert n not in yaml.safe_load(notes)["robots"]
    bad = msotool("merge", *maps, "-o", str(tmp_path / "bad"), "--set", "merging.min_confidence=1.5")
    assert bad.returncode == 2 and bad.stderr.startswith("error: ") and "min_confidence" in bad.stderr


def test_an_error_in_a_worker_process_comes_back_whole() -> None:
    """Acquisition workers hand errors back through pickle: type, message and file survive."""
    import pickle

    from msotool.errors import InputError

    err = pickle.loads(pickle.dumps(InputError("no usable scans", "tb3_0.mcap")))
    assert type(err) is InputError and err.exit_code == 3
    assert str(err) == "tb3_0.mcap: no usable scans"


def test_every_robot_has_a_worker_up_to_two_per_core() -> None:
    """Three robots on two cores share both to the end instead of leaving one idle for a robot's length;
    past two robots per core, one worker per core (the idle tail is then a small share)."""
    from msotool.workers import default_workers

    assert [default_workers(n, cores=2) for n in (1, 2, 3, 4, 5, 7)] == [1, 2, 3, 4, 2, 2]
    assert default_workers(3, cores=1) == 1 and default_workers(2, cores=1) == 1
    assert default_workers(0, cores=2) == 1


def test_workers_must_be_positive() -> None:
    proc = msotool("run", str(OFFICE3), "-o", "/nonexistent/never", "--workers", "0")
    assert proc.returncode == 2 and proc.stderr.startswith("error: ") and "--workers" in proc.stderr


def _on_a_terminal(*args: str) -> tuple[int, str]:
    """``msotool ARGS`` with stderr on a pseudo-terminal (where progress is rich): exit code and stderr."""
    import os
    import pty

    leader, follower = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "msotool", *args], stderr=follower, stdout=subprocess.DEVNULL
    )
    os.close(follower)
    chunks = []
    while True:
        try:
            data = os.read(leader, 4096)
        except OSError:  # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(leader)
    return proc.wait(), b"".join(chunks).decode("utf-8", "replace")


def test_a_setting_out_of_range_is_the_only_line_printed(tmp_path: Path) -> None:
    args = ("run", str(OFFICE3), "-o", str(tmp_path / "x"), "--set", "acquisition.resolution_m=0")
    proc = msotool(*args)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        "error: acquisition.resolution_m: 0.0 is out of range (must be ≥ 0.005 and ≤ 10)"
    ]
    assert proc.stdout == ""
    code, err = _on_a_terminal(*args)  # no spinner drawn before it either
    assert code == 2 and err.strip().splitlines() == proc.stderr.splitlines()
    assert not (tmp_path / "x").exists()


def test_missing_option_files_are_reported_before_the_recordings_are_read(tmp_path: Path) -> None:
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"not an mcap file")  # reading it would fail too, but only once reading starts
    for option in ("--reference", "--initial-poses", "--dropouts"):
        missing = tmp_path / f"missing{option}.yaml"
        proc = msotool("run", str(broken), "-o", str(tmp_path / "x"), option, str(missing))
        assert proc.returncode == 3, proc.stderr
        assert proc.stderr.startswith(f"error: {missing}") and len(proc.stderr.splitlines()) == 1
    code, err = _on_a_terminal("run", str(tmp_path / "nothing.mcap"), "-o", str(tmp_path / "x"))
    assert code == 3 and err.strip().splitlines() == [
        f"error: {tmp_path / 'nothing.mcap'}: no such file or directory"
    ]


@pytest.mark.parametrize(
    ("command", "code"),
    [
        (["inspect", "{missing}"], 3),
        (["evaluate", "{missing}", "--reference", str(OFFICE3 / "reference.yaml")], 3),
        (["merge", "{missing}", str(OFFICE3 / "reference.yaml"), "-o", "{tmp}/m"], 3),
        (["batch", "{missing}", "-o", "{tmp}/b"], 2),
    ],
)
def test_every_command_says_a_missing_input_before_any_progress(
    tmp_path: Path, command: list[str], code: int
) -> None:
    missing = tmp_path / "missing.yaml"
    args = [a.format(missing=missing, tmp=tmp_path) for a in command]
    got, err = _on_a_terminal(*args)
    assert got == code
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {missing}: "), err


@pytest.mark.parametrize(
    ("args", "out", "words"),
    [
        (["--robots", "9"], "new", "error: --robots must be 1..5 for world 'office'"),
        (["--duration", "-1"], "new", "error: --duration must be positive"),
        ([], "mine", "output directory exists and is not empty (use --force to overwrite)"),
    ],
)
def test_simulate_says_a_wrong_option_before_any_progress(
    tmp_path: Path, args: list[str], out: str, words: str
) -> None:
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine\n")
    got, err = _on_a_terminal("simulate", "office3", *args, "-o", str(tmp_path / out))
    assert got == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and words in lines[0], err
    assert not (tmp_path / "new").exists()


def test_no_report_writes_all_but_the_figures_and_the_page(office3_run: Path, tmp_path: Path) -> None:
    """`--no-report` (for sweeps): no figures/ nor report.html; report.json and every map, trajectory and
    session.mcap the full run's, byte for byte; its timings have no figures lap."""
    bare = tmp_path / "bare"
    proc = msotool("run", str(OFFICE3), "-o", str(bare), "--no-report")
    assert proc.returncode == 0, proc.stderr
    full, numbers = _files(office3_run), _files(bare)
    assert not (bare / "figures").exists() and not (bare / "report.html").exists()
    assert sorted(numbers) == sorted(n for n in full if not n.startswith("figures/") and n != "report.html")
    for name in sorted(set(numbers) - {"report.json"}):
        assert numbers[name] == full[name], name
    ra, rb = json.loads(full["report.json"]), json.loads(numbers["report.json"])
    ta, tb = ra.pop("timings_s"), rb.pop("timings_s")
    assert ra == rb and ra["metrics"] == rb["metrics"] and ra["metrics"]
    assert "figures" not in tb and "figures" in ta
    assert sum(v for k, v in tb.items() if k != "total") == pytest.approx(tb["total"], abs=1e-6)
