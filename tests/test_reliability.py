"""Reliability (docs/reliability.md): nothing deleted or written outside OUT; nothing lost silently."""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from corpus import (
    CASES,
    PEAK_RSS_BYTES,
    Case,
    bad_scan_recording,
    chunked_mcap,
    hostile_names_session,
    run_bounded,
    session,
    snapshot,
    tiny_robot,
)
from io_helpers import T0_NS, Rec, write

from msotool import config, pipeline
from msotool.config import Settings
from msotool.errors import InputError, UsageError
from msotool.io import convert, outdir
from msotool.io.recordings import open_session
from msotool.io.sidecars import load_initial_poses
from msotool.progress import LINE_PREFIX


def one_line_error(stderr: str) -> str:
    lines = [
        ln
        for ln in stderr.splitlines()
        if ln.strip() and "Warning" not in ln and "savefig" not in ln and not re.match(LINE_PREFIX, ln)
    ]  # finished stages' progress lines may precede the one error line
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: ")
    return lines[0]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return session(tmp_path_factory.mktemp("tiny") / "sess")


@pytest.fixture(scope="module")
def tiny_result(tiny: Path) -> pipeline.RunResult:
    settings = Settings()
    return pipeline.run(open_session([str(tiny)], settings), settings)


# --- --force


@pytest.mark.parametrize("out", [".", ""])
def test_out_that_is_the_working_directory_is_refused(tiny: Path, out: str) -> None:
    before = snapshot(tiny)
    done = run_bounded("run", ".", "-o", out, "--force", cwd=tiny)
    assert done.code == 2
    assert "working directory" in one_line_error(done.stderr) or "empty" in done.stderr
    assert snapshot(tiny) == before


@pytest.mark.parametrize("which", ["input", "parent"])
def test_out_that_is_an_input_or_holds_one_is_refused(tiny: Path, which: str) -> None:
    out = tiny if which == "input" else tiny.parent
    before = snapshot(tiny.parent)
    done = run_bounded("run", str(tiny), "-o", str(out), "--force")
    assert done.code == 2
    assert "holds the input" in one_line_error(done.stderr)
    assert snapshot(tiny.parent) == before


def test_out_that_is_an_input_file_is_refused(tiny: Path) -> None:
    rec = tiny / "r0.mcap"
    with pytest.raises(UsageError, match="holds the input"):
        outdir.check_out(rec, [str(rec)], force=True)


def test_force_replaces_only_a_folder_msotool_wrote(tiny_result: pipeline.RunResult, tmp_path: Path) -> None:
    mine = tmp_path / "thesis"
    mine.mkdir()
    (mine / "chapter1.tex").write_text("precious")
    with pytest.raises(UsageError, match=r"only a folder msotool wrote"):
        pipeline.write_run(tiny_result, mine, force=True)
    assert (mine / "chapter1.tex").read_text() == "precious"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]  # no .partial either
    out = tmp_path / "out"
    pipeline.write_run(tiny_result, out)
    assert (out / outdir.MARKER).is_file()
    (out / "note").write_text("x")
    pipeline.write_run(tiny_result, out, force=True)  # ours: replaced whole
    assert not (out / "note").exists() and (out / "report.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "thesis"]


def test_force_refuses_a_file_and_a_symlink(tiny_result: pipeline.RunResult, tmp_path: Path) -> None:
    f = tmp_path / "f"
    f.write_text("keep")
    link = tmp_path / "link"
    link.symlink_to(tmp_path)
    for p in (f, link):
        with pytest.raises(UsageError, match="not a folder"):
            pipeline.write_run(tiny_result, p, force=True)
    assert f.read_text() == "keep" and link.is_symlink()


def test_a_failure_inside_a_run_keeps_the_old_output_and_leaves_no_partial(
    tiny_result: pipeline.RunResult, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "out"
    pipeline.write_run(tiny_result, out)
    before = snapshot(out)

    def broken(*_a: object, **_k: object) -> None:  # a failure in the figures, after the maps were written
        raise ValueError("figure failed")

    monkeypatch.setattr("msotool.report.write_outputs", broken)
    with pytest.raises(ValueError, match="figure failed"):
        pipeline.write_run(tiny_result, out, force=True)
    assert snapshot(out) == before  # the old output is untouched: removed only after the new one is whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_killed_runs_partial_is_replaced_but_a_users_folder_of_that_name_is_not(
    tiny_result: pipeline.RunResult, tmp_path: Path
) -> None:
    stale = tmp_path / ".out.partial"
    stale.mkdir()
    (stale / outdir.MARKER).write_text("")
    pipeline.write_run(tiny_result, tmp_path / "out")
    assert not stale.exists()
    users = tmp_path / ".again.partial"
    users.mkdir()
    (users / "keep").write_text("x")
    with pytest.raises(UsageError, match="not written by msotool"):
        pipeline.write_run(tiny_result, tmp_path / "again")
    assert (users / "keep").read_text() == "x"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_parent_is_exit_3_before_any_work(tiny: Path, tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    done = run_bounded("run", str(tiny), "-o", str(ro / "out"))
    assert done.code == 3 and "cannot write" in one_line_error(done.stderr)


def test_out_parent_that_is_a_file_is_one_line(tiny: Path, tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("")
    done = run_bounded("run", str(tiny), "-o", str(f / "out"))
    assert done.code == 3 and "cannot write" in one_line_error(done.stderr)
    assert f.read_text() == ""


# --- names


@pytest.fixture(scope="module")
def hostile_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, list[str], object]:
    root = tmp_path_factory.mktemp("names")
    abs_target = root / "abs" / "dir"
    names = hostile_names_session(root / "sess", abs_target)
    before = snapshot(root)
    out = root / "work" / "out"
    out.parent.mkdir()
    done = run_bounded("-v", "run", str(root / "sess"), "-o", str(out))
    assert done.code == 0, done.stderr
    return root, out, names, (before, done)


def test_hostile_robot_names_write_nothing_outside_out(hostile_run: tuple) -> None:  # type: ignore[type-arg]
    root, out, _names, (before, _done) = hostile_run
    changed = [p for p, m in snapshot(root).items() if before.get(p) != m]
    assert changed and all(out in p.parents for p in changed), [p for p in changed if out not in p.parents]
    assert not (root / "abs").exists() and not (root / "x").exists()
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [
            *(".msotool-output", "events.jsonl", "figures", "frames.yaml", "map.pgm", "map.yaml"),
            *("report.html", "report.json", "robots", "session.mcap"),
        ]
    )


def test_hostile_robot_names_are_safe_unique_folders(hostile_run: tuple) -> None:  # type: ignore[type-arg]
    _root, out, names, _ = hostile_run
    report = json.loads((out / "report.json").read_text())
    assert sorted(report["robots"]) == names  # the real names, as data
    dirs = [report["robots"][n]["dir"] for n in names]
    assert len(set(dirs)) == len(names)
    on_disk = sorted(p.name for p in (out / "robots").iterdir())
    assert on_disk == sorted(d.removeprefix("robots/") for d in dirs)
    for d in on_disk:
        assert len(d) <= outdir.NAME_MAX and not d.startswith(".") and d.isascii()
        assert (out / "robots" / d / "map.yaml").is_file() and (out / "robots" / d / "ekf.tum").is_file()


def test_frames_yaml_is_yaml_with_the_real_names(hostile_run: tuple) -> None:  # type: ignore[type-arg]
    _root, out, names, _ = hostile_run
    doc = yaml.safe_load((out / "frames.yaml").read_text(encoding="utf-8"))
    assert sorted(doc["robots"]) == names
    assert doc["robots"]["a: {initial_pose: [0, 0, 0]}"] == {"initial_pose": [3.0, 0.0, 0.0]}
    assert sorted(load_initial_poses(out / "frames.yaml")) == names  # reusable as --initial-poses


def test_html_escapes_names(hostile_run: tuple) -> None:  # type: ignore[type-arg]
    _root, out, _names, _ = hostile_run
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "$\\alpha^2$" in page and "a: {initial_pose" in page


def test_the_run_stays_within_its_memory(hostile_run: tuple) -> None:  # type: ignore[type-arg]
    _root, _out, _names, (_before, done) = hostile_run
    assert done.peak_rss_bytes is not None and done.peak_rss_bytes < PEAK_RSS_BYTES


@pytest.mark.parametrize(
    "name", ["..", ".", "/abs", "../../x", "x" * 300, "$m$", "a:b", "new\nline", "ünï", "", "CON", "a/b"]
)
def test_safe_name_is_one_plain_component(name: str) -> None:
    d = outdir.safe_name(name)
    assert d not in ("", ".", "..") and "/" not in d and not d.startswith(".")
    assert len(d) <= outdir.NAME_MAX and d.isascii()
    outdir.check_dirs({name: d})


def test_robot_dirs_are_unique_even_case_insensitively() -> None:
    dirs = outdir.robot_dirs(["tb3", "TB3", "a/b", "a_b", "a?b"])
    assert len({d.lower() for d in dirs.values()}) == 5
    assert dirs["TB3"] == "TB3" and dirs["a_b"] == "a_b"


def test_simulate_force_overwrites_only_what_simulate_wrote(tmp_path: Path) -> None:
    real = tmp_path / "tb3_0.mcap"
    real.write_bytes(b"a real recording")
    (tmp_path / "initial_poses.yaml").write_text("robots: {}\n")
    done = run_bounded("simulate", "office3", "--duration", "3", "-o", str(tmp_path), "--force")
    assert done.code == 2 and outdir.MARKER in one_line_error(done.stderr)
    assert real.read_bytes() == b"a real recording"
    fresh = tmp_path / "sim"
    for _ in range(2):  # a folder simulate wrote may be overwritten
        done = run_bounded("simulate", "office3", "--duration", "3", "-o", str(fresh), "--force")
        assert done.code == 0, done.stderr
    assert (fresh / outdir.MARKER).is_file() and (fresh / "tb3_0.mcap").stat().st_size > 1000


# --- MCAP damage


def _rows(session_: object, robot: str = "rec") -> int:
    """Scans plus odometry messages read of a robot (the tiny robot has 60 + 150)."""
    log = session_.robots[robot]  # type: ignore[attr-defined]
    return len(log.scans or ()) + len(log.odom or ())


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_a_chunk_with_a_bad_crc_is_skipped_and_reading_goes_on(tmp_path: Path, compression: str) -> None:
    path = tmp_path / "rec.mcap"
    offsets = chunked_mcap(path, tiny_robot("", scans=60), compression=compression)
    assert len(offsets) >= 6
    data = bytearray(path.read_bytes())
    data[offsets[2] + 9 + 60] ^= 0xFF  # a bit flip inside the third chunk's records
    path.write_bytes(bytes(data))
    session = open_session([str(path)])
    assert 180 < _rows(session) < 210  # the damaged chunk's few messages are lost, not the chunks after it
    (w,) = [w for w in session.recordings[0].warnings if "damaged" in w]
    assert "1 damaged records skipped" in w


def test_broken_framing_resyncs_at_the_next_chunk(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    offsets = chunked_mcap(path, tiny_robot("", scans=60))
    data = bytearray(path.read_bytes())
    data[offsets[3] : offsets[3] + 9] = b"\xee" * 9  # opcode and length of the fourth chunk destroyed
    path.write_bytes(bytes(data))
    session = open_session([str(path)])
    assert 180 < _rows(session) < 210
    assert any("bytes of broken framing skipped" in w for w in session.recordings[0].warnings)


def test_a_chunk_bomb_is_refused_without_allocating(tmp_path: Path) -> None:
    """A chunk declaring 2**40 uncompressed bytes: skipped, not decompressed."""
    path = tmp_path / "rec.mcap"
    offsets = chunked_mcap(path, tiny_robot("", scans=60))
    data = bytearray(path.read_bytes())
    at = offsets[3] + 9 + 16  # uncompressed_size
    data[at : at + 8] = (1 << 40).to_bytes(8, "little")
    path.write_bytes(bytes(data))
    done = run_bounded("inspect", "--json", str(path))
    assert done.code == 0, done.stderr
    assert done.peak_rss_bytes is not None and done.peak_rss_bytes < PEAK_RSS_BYTES
    report = json.loads(done.stdout)
    assert any("1 damaged records" in w for w in report["recordings"][0]["warnings"])


def test_a_recording_with_no_readable_message_is_left_out_not_the_run(tmp_path: Path) -> None:
    sess = session(tmp_path / "sess")
    bad = sess / "r2.mcap"
    offsets = chunked_mcap(bad, tiny_robot("r2"))
    data = bytearray(bad.read_bytes())
    for off in offsets:  # every chunk damaged
        data[off + 9 + 60] ^= 0xFF
    bad.write_bytes(bytes(data))
    session_ = open_session([str(sess)])
    assert sorted(session_.robots) == ["r0", "r1"]
    (info,) = [r for r in session_.recordings if r.path == str(bad)]
    assert info.warnings and info.warnings[0].startswith("left out: no readable message")
    with pytest.raises(InputError, match="no readable message"):
        open_session([str(bad)])  # alone, it is an error (exit 3)


# --- warnings


def test_every_reader_warning_reaches_report_html_and_run_v(tmp_path: Path) -> None:
    sess = session(tmp_path / "sess")
    rec = sess / "r1.mcap"
    offsets = chunked_mcap(rec, tiny_robot("r1", scans=40))
    data = bytearray(rec.read_bytes())
    data[offsets[2] + 9 + 60] ^= 0xFF
    rec.write_bytes(bytes(data))
    out = tmp_path / "out"
    done = run_bounded("-v", "run", str(sess), "-o", str(out))
    assert done.code == 0, done.stderr
    line = "reader: r1.mcap: r1.mcap: 1 damaged records skipped (CRC, size or decompression)"
    assert line in json.loads((out / "report.json").read_text())["warnings"]
    assert line in (out / "report.html").read_text()
    assert f"warning: {line}" in done.stderr


def test_a_topic_with_no_decodable_message_is_a_warning(tmp_path: Path) -> None:
    recs = tiny_robot("")
    # the odometry topic declared as Odometry but holding strings: nothing of it decodes
    from io_helpers import ODOM_T, string_msg

    bad = [Rec("/odom", ODOM_T, r.log_ns, string_msg("x")) for r in recs if r.topic == "/odom"]
    keep = [r for r in recs if r.topic != "/odom"]
    path = tmp_path / "rec.mcap"
    _write_mixed(path, keep, bad)
    session_ = open_session([str(path)])
    warnings = session_.robots["rec"].warnings
    assert warnings["odom_undecodable_dropped"] == len(bad)
    assert warnings["odom_topic_/odom_has_no_decodable_message"] == 1


def _write_mixed(path: Path, recs: list[Rec], lying: list[Rec]) -> None:
    """An MCAP whose ``lying`` messages are serialized as std_msgs/String but declared as their msgtype."""
    from io_helpers import HUMBLE, STRING_T
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start("ros2", "corpus")
        channels: dict[str, int] = {}
        for r in sorted(recs + lying, key=lambda r: r.log_ns):
            if r.topic not in channels:
                sid = w.register_schema(r.msgtype, "ros2msg", HUMBLE.generate_msgdef(r.msgtype)[0].encode())
                channels[r.topic] = w.register_channel(r.topic, "cdr", sid)
            real_type = STRING_T if r in lying else r.msgtype
            w.add_message(
                channels[r.topic], r.log_ns, HUMBLE.serialize_cdr(r.msg, real_type).tobytes(), r.log_ns
            )
        w.finish()


# --- one robot twice


def test_two_recordings_of_one_robot_at_the_same_time_are_an_error(tmp_path: Path) -> None:
    sess = session(tmp_path / "sess", robots=("r0",))
    write(sess / "copy.mcap", "mcap", tiny_robot("r0"))  # the same namespace, recorded at the same time
    done = run_bounded("run", str(sess), "-o", str(tmp_path / "out"))
    assert done.code == 3
    line = one_line_error(done.stderr)
    assert "robot 'r0' is in two recordings" in line and "copy.mcap" in line and "r0.mcap" in line
    assert not (tmp_path / "out").exists()


# --- rosbag2 without metadata


@pytest.mark.parametrize("fmt", ["rosbag2", "rosbag2-mcap"])
@pytest.mark.parametrize("how", ["direct", "in a session folder"])
def test_rosbag2_without_metadata_is_read_with_a_warning(tmp_path: Path, fmt: str, how: str) -> None:
    sess = tmp_path / "sess"
    sess.mkdir()
    bag = write(sess / "tb3_4", fmt, tiny_robot("tb3_4"))
    (bag / "metadata.yaml").unlink()  # what a killed `ros2 bag record` leaves
    session_ = open_session([str(bag if how == "direct" else sess)])
    assert _rows(session_, "tb3_4") == 20 + 50
    (info,) = session_.recordings
    assert info.warnings[0].startswith("no metadata.yaml (a recording not closed?): read its storage file")


def test_a_bare_db3_file_is_read(tmp_path: Path) -> None:
    bag = write(tmp_path / "bag", "rosbag2", tiny_robot(""))
    (db3,) = bag.glob("*.db3")
    alone = tmp_path / "rec.db3"
    db3.rename(alone)
    assert _rows(open_session([str(alone)])) == 20 + 50


@pytest.mark.parametrize("special", ["/dev/null", "/dev/zero", "fifo"])
def test_special_files_are_refused_with_exit_3(tmp_path: Path, special: str) -> None:
    path = special
    if special == "fifo":
        path = str(tmp_path / "rec.mcap")
        os.mkfifo(path)
    for cmd in (["inspect", path], ["run", path, "-o", str(tmp_path / "out")]):
        done = run_bounded(*cmd, timeout_s=60)
        assert done.code == 3 and "device, FIFO or socket" in one_line_error(done.stderr)


# --- the corpus


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_corpus_case(case: Case, tmp_path: Path) -> None:
    """Each case: the right exit code, one line naming the problem, bounded memory, nothing outside OUT."""
    args = case.build(tmp_path)
    before = snapshot(tmp_path)
    done = run_bounded(*args, cwd=tmp_path, timeout_s=90)
    assert done.code == case.code, done.stderr
    if case.code:
        assert case.words in one_line_error(done.stderr)
    else:
        assert case.words in done.stdout + done.stderr
    assert done.peak_rss_bytes is not None and done.peak_rss_bytes < PEAK_RSS_BYTES
    changed = [p for p, m in snapshot(tmp_path).items() if before.get(p) != m]
    assert all((tmp_path / "out") in p.parents for p in changed), changed


# --- bad numbers


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("angle_increment", 0.0),
        ("angle_increment", math.nan),
        ("range_max", math.nan),
        ("angle_min", math.inf),
    ],
)
def test_a_scan_with_unusable_geometry_is_dropped_and_counted(
    tmp_path: Path, field: str, value: float
) -> None:
    path = bad_scan_recording(tmp_path / "rec.mcap", field, value)
    log = open_session([str(path)]).robots["rec"]
    assert len(log.scans or ()) == 19 and log.warnings["scan_bad_geometry_dropped"] == 1
    assert (
        log.scans is not None and math.isfinite(log.scans.angle_increment) and log.scans.angle_increment > 0
    )


def test_absurd_poses_and_times_are_dropped_and_counted(tmp_path: Path) -> None:
    from io_helpers import ODOM_T, odom_msg

    recs = tiny_robot("")
    odoms = [r for r in recs if r.topic == "/odom"]
    far = odoms[3]
    recs[recs.index(far)] = Rec(far.topic, ODOM_T, far.log_ns, odom_msg(far.log_ns, 1e30, 0.0, 0.0, 0.0, 0.0))
    year_2500 = 16_725_225_600 * 10**9  # (year 3000 does not fit in a uint64 of ns)
    late = odoms[7]
    recs[recs.index(late)] = Rec(late.topic, ODOM_T, year_2500, late.msg)
    path = write(tmp_path / "rec.mcap", "mcap", recs)
    session_ = open_session([str(path)])
    log = session_.robots["rec"]
    assert len(log.odom or ()) == 48
    assert log.warnings["odom_absurd_pose_dropped"] == 1 and log.warnings["odom_log_time_absurd_dropped"] == 1
    assert session_.duration_s < 10  # the year-2500 message does not stretch the session
    done = run_bounded("run", str(path), "-o", str(tmp_path / "out"))
    assert done.code == 0, done.stderr


@pytest.mark.parametrize("kind", ["bz2", "lz4"])
def test_an_intact_compressed_bag_is_read_by_the_bounded_indexed_reader(tmp_path: Path, kind: str) -> None:
    from io_helpers import robot_recs

    from msotool.io import rosbag1_recover

    path = write(tmp_path / "rec.bag", "rosbag1", robot_recs("", ros1=True), compression=kind)
    session_ = open_session([str(path)])
    assert _rows(session_) == 20 + 50 and session_.recordings[0].warnings == ()
    import bz2

    import lz4.frame

    packed = bz2.compress(bytes(11)) if kind == "bz2" else lz4.frame.compress(bytes(11))
    with pytest.raises(ValueError, match="beyond its declared 10 bytes"):
        rosbag1_recover.decompress(kind, packed, 10)


def _grid_recording(path: Path, maps: int, side: int) -> Path:
    import numpy as np
    from io_helpers import GRID_T, grid_msg

    recs = tiny_robot("")
    for i in range(maps):  # each map differs from the one before (a growing SLAM map)
        cells = np.zeros((side, side), dtype=np.int8)
        cells.flat[i] = 100
        t = T0_NS + 10_000_000 + i * 100_000_000
        recs.append(Rec("/map", GRID_T, t, grid_msg(t, cells, 0.05, (0.0, 0.0))))
    return write(path, "mcap", recs)


def test_an_occupancy_grid_over_the_cell_budget_is_dropped_and_counted(tmp_path: Path) -> None:
    path = _grid_recording(tmp_path / "rec.mcap", maps=3, side=100)
    log = open_session([str(path)], config.load(overrides=["limits.max_cells=5000"])).robots["rec"]
    assert log.warnings["map_too_many_cells_dropped"] == 3 and not log.maps
    log = open_session([str(path)]).robots["rec"]  # the default budget keeps them
    assert len(log.maps or ()) == 3 and "map_too_many_cells_dropped" not in log.warnings


def test_recorded_maps_are_thinned_to_a_bounded_number_of_cells(tmp_path: Path) -> None:
    path = _grid_recording(tmp_path / "rec.mcap", maps=20, side=10)
    log = open_session([str(path)], config.load(overrides=["limits.max_cells=100"])).robots["rec"]
    maps = log.maps or ()
    assert 4 <= len(maps) <= convert.MAPS_KEPT_CELLS  # never more than 8 budgets' worth of cells
    assert maps[-1].grid.cells.flat[19] == 100  # the newest map is kept
    assert log.warnings["map_thinned_dropped"] == 20 - len(maps)


def test_a_reference_map_is_checked_against_limits_max_cells(tmp_path: Path) -> None:
    from corpus import big_png

    from msotool.io import mapfile

    assert mapfile.MAX_CELLS == convert.MAX_CELLS == Settings().limits.max_cells
    big_png(tmp_path / "m.png", side=200)
    (tmp_path / "m.yaml").write_text("image: m.png\nresolution: 0.05\norigin: [0, 0, 0]\n")
    assert mapfile.load_map(tmp_path / "m.yaml").cells.shape == (200, 200)
    with pytest.raises(InputError, match=r"200 x 200 pixels is over limits.max_cells \(39999\)"):
        mapfile.load_map(tmp_path / "m.yaml", max_cells=39_999)


def test_merge_and_evaluate_read_maps_up_to_the_limit_set_and_say_how_to_raise_it(tmp_path: Path) -> None:
    """A real campus's robot map (6162 x 6169 cells, the Radish freiburg-campus split) is over the default
    limit: ``merge`` and ``evaluate`` must honour ``--set limits.max_cells`` as ``run`` does, and the error
    must say what to set."""
    from corpus import big_png

    big_png(tmp_path / "m.png", side=200)
    (tmp_path / "m.yaml").write_text("image: m.png\nresolution: 0.05\norigin: [0, 0, 0]\n")
    m = str(tmp_path / "m.yaml")
    merge = ["merge", f"a={m}", f"b={m}", "-o", str(tmp_path / "out")]
    for args in (merge, ["evaluate", m, "--reference", m]):
        refused = run_bounded(*args, "--set", "limits.max_cells=39999")
        assert refused.code == 3, refused.stderr
        assert refused.stderr.startswith("error: ")
        assert "--set limits.max_cells=40000 reads it" in refused.stderr
        allowed = run_bounded(*args, "--set", "limits.max_cells=40000")
        assert allowed.code == 0, allowed.stderr


def test_a_recordings_hash_covers_its_own_files_only(tmp_path: Path) -> None:
    bag = write(tmp_path / "sess" / "r0", "rosbag2", tiny_robot("r0"))
    (tmp_path / "sess" / "msotool.yaml").write_text("seed: 1\n")
    before = {p: pipeline.file_sha256(p) for p in (bag, tmp_path / "sess")}
    (bag / "core.dump").write_bytes(b"stray")  # not part of the recording
    assert {p: pipeline.file_sha256(p) for p in before} == before
    (db3,) = bag.glob("*.db3")
    db3.write_bytes(db3.read_bytes() + b"\0")
    (tmp_path / "sess" / "msotool.yaml").write_text("seed: 2\n")
    after = {p: pipeline.file_sha256(p) for p in before}
    assert after[bag] != before[bag] and after[tmp_path / "sess"] != before[tmp_path / "sess"]


def test_stamps_far_from_the_recordings_others_are_dropped_and_counted(tmp_path: Path) -> None:
    from io_helpers import ODOM_T, odom_msg

    month = 30 * 86400 * 10**9
    recs = tiny_robot("")
    odoms = [r for r in recs if r.topic == "/odom"]
    bad = odoms[5]  # a header stamp a month late (a clock jump), its log time fine
    recs[recs.index(bad)] = Rec(bad.topic, ODOM_T, bad.log_ns, odom_msg(bad.log_ns + month, 0, 0, 0, 0, 0))
    scans = [r for r in recs if r.topic == "/scan"]
    late = scans[3]  # a log time a month late (inside 1970-2100)
    recs[recs.index(late)] = Rec(late.topic, late.msgtype, late.log_ns + month, late.msg)
    session_ = open_session([str(write(tmp_path / "rec.mcap", "mcap", recs))])
    log = session_.robots["rec"]
    assert len(log.odom or ()) == 49 and log.warnings["odom_stamp_far_dropped"] == 1
    assert len(log.scans or ()) == 19 and log.warnings["scan_log_time_far_dropped"] == 1
    assert session_.duration_s < 10  # the late message does not stretch the session to a month


def test_the_beam_count_is_the_majoritys_not_the_first_scans(tmp_path: Path) -> None:
    from io_helpers import scan_msg

    recs = tiny_robot("")
    first = next(r for r in recs if r.topic == "/scan")
    bogus = scan_msg(first.log_ns, np.ones(2000, dtype=np.float32))  # 2000 beams, under MAX_BEAMS
    bogus.angle_increment = (bogus.angle_max - bogus.angle_min) / 1999
    recs[recs.index(first)] = Rec(first.topic, first.msgtype, first.log_ns, bogus)
    log = open_session([str(write(tmp_path / "rec.mcap", "mcap", recs))]).robots["rec"]
    assert log.scans is not None and log.scans.ranges.shape == (19, 90)
    assert log.warnings["scan_beams_changed_dropped"] == 1


# --- typos


def test_names_and_topics_no_recording_has_are_warnings(tmp_path: Path) -> None:
    sess = session(tmp_path / "sess")
    (sess / "dropouts.yaml").write_text("failures:\n  - {robot: r9, at: 1.0}\n")
    poses = {"robots": {"r0": {"initial_pose": [0, 0, 0]}, "R1": {"initial_pose": [1, 0, 0]}}}
    (sess / "initial_poses.yaml").write_text(yaml.safe_dump(poses))
    settings = {"robots": {"rO": {"number": 1}, "r1": {"topics": {"odom": "/r1/odometry"}}}}
    (sess / "msotool.yaml").write_text(yaml.safe_dump(settings))
    out = tmp_path / "out"
    done = run_bounded("run", str(sess), "-o", str(out))
    assert done.code == 0, done.stderr
    warnings = json.loads((out / "report.json").read_text())["warnings"]
    for typo in (
        "dropouts.yaml names robot 'r9', which no recording has (robots: r0, r1)",
        "initial_poses.yaml names robot 'R1'",
        "settings robots.<name> names robot 'rO'",
        "robots.r1.topics.odom: topic /r1/odometry is in no recording",
    ):
        assert any(w.startswith(typo) for w in warnings), (typo, warnings)


def test_two_robots_with_one_dsct_number_are_a_settings_error(tmp_path: Path) -> None:
    done = run_bounded(
        "run", str(session(tmp_path / "sess")), "-o", str(tmp_path / "out"),
        "--set", "robots.r0.number=2", "--set", "robots.r1.number=2",
    )  # fmt: skip
    assert done.code == 2
    assert "robots.r0.number and robots.r1.number are both 2" in one_line_error(done.stderr)


def test_a_reference_map_that_misses_the_built_map_is_a_warning(tmp_path: Path) -> None:
    from corpus import big_png

    sess = session(tmp_path / "sess")
    big_png(sess / "far.png", side=100)
    (sess / "reference.yaml").write_text("image: far.png\nresolution: 0.05\norigin: [500.0, 500.0, 0.0]\n")
    out = tmp_path / "out"
    done = run_bounded("run", str(sess), "-o", str(out))
    assert done.code == 0, done.stderr
    warnings = json.loads((out / "report.json").read_text())["warnings"]
    assert any(
        w.startswith("reference map ([500.0, 505.0] x [500.0, 505.0] m) does not overlap") for w in warnings
    )


def test_a_bag_record_header_without_its_time_field_is_skipped(tmp_path: Path) -> None:
    """Found by fuzzing: a message record whose header lost its ``time`` field raised KeyError."""
    from io_helpers import robot_recs

    path = write(tmp_path / "rec.bag", "rosbag1", robot_recs("", ros1=True))
    data = bytearray(path.read_bytes())
    at = 0
    for _ in range(10):  # the tenth message record (a scan or an odometry message)
        at = data.index(b"op=\x02", at + 1)
    at = data.index(b"time=", at)
    data[at : at + 5] = b"tima="
    path.write_bytes(bytes(data))
    session_ = open_session([str(path)])
    assert _rows(session_) == 20 + 50 - 1
    assert "1 records with a damaged header skipped" in session_.recordings[0].warnings[0]
