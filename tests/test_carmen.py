"""convert carmen and split on the real CARMEN logs (../shared/data/real), read back with rosbags and mcap."""

from __future__ import annotations

import gzip
import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from skimage.transform import hough_line

from msotool.cli import main
from msotool.io.carmen import ConvertOptions, convert_file, flaser_angles, read_log
from msotool.io.mapfile import load_map
from msotool.model import Grid
from msotool.tools.split import even_segments, interpolate_pose, parse_segments

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "data" / "real"
CSAIL = REAL / "mit_csail" / "mit-csail.clf"
CSAIL_TRUTH = REAL / "mit_csail" / "csail.corrected.log"
RADISH = sorted((REAL / "radish_corrected_logs").glob("*.log.gz"))
BROKEN_STAMPS = {"belgioioso", "freiburg-campus", "orebro", "infinite-corridor"}
HUMBLE = get_typestore(Stores.ROS2_HUMBLE)
SEGMENTS = "0:0.42,0.30:0.72,0.60:1.0"


def _need(path: Path) -> None:
    if not path.exists():
        pytest.skip(f"{path} is absent (the shared real recordings are not mounted)")


def _lines(path: Path) -> list[list[str]]:
    """The log's lines as fields, read independently of msotool."""
    opener: Any = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", encoding="latin-1") as fh:
        return [ln.split() for ln in fh if ln.strip()]


def _read_rosbags(path: Path) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    with AnyReader([path], default_typestore=HUMBLE) as reader:
        for conn, _t, raw in reader.messages():
            out.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return out


def _read_mcap(path: Path) -> Counter[str]:
    """Message counts per topic by the mcap library, each message decoded as CDR by its schema name."""
    counts: Counter[str] = Counter()
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            assert schema is not None and channel.message_encoding == "cdr"
            HUMBLE.deserialize_cdr(message.data, schema.name)
            counts[channel.topic] += 1
    return counts


def _stem(path: Path) -> str:
    return path.name.split("-corrected")[0]


@pytest.mark.parametrize("log", [CSAIL, *RADISH], ids=lambda p: _stem(Path(p)))
def test_every_log_converts_and_reads_back(log: Path, tmp_path: Path) -> None:
    _need(log)
    out = tmp_path / "out.mcap"
    rec, warnings = convert_file(log, out, ConvertOptions())
    fields = _lines(log)
    flaser = [f for f in fields if f[0] == "FLASER"]
    n_odom = sum(f[0] == "ODOM" for f in fields) or len(flaser)  # the clf's odometry is in its FLASER lines
    msgs = _read_rosbags(out)
    assert _read_mcap(out) == Counter({t: len(m) for t, m in msgs.items()})
    assert len(msgs["/r0/scan"]) == len(flaser)
    assert len(msgs["/r0/odom"]) == n_odom
    assert "/r0/ground_truth" not in msgs and len(msgs["/tf_static"]) == 1
    beams = int(flaser[0][1])
    top = max(float(v) for f in flaser for v in f[2 : 2 + beams])
    sentinels = sum(float(v) == top for f in flaser for v in f[2 : 2 + beams])
    scans = msgs["/r0/scan"]
    ranges = np.stack([np.asarray(s.ranges) for s in scans])
    assert ranges.shape == (len(flaser), beams)
    s0 = scans[0]
    assert s0.angle_min == pytest.approx(-math.pi / 2)
    step = {180: 1.0, 181: 1.0, 360: 0.5, 361: 0.5}[beams]
    assert s0.angle_increment == pytest.approx(math.radians(step), rel=1e-6)
    # every reading of the sentinel value is a no-return; every finite reading lies within range_max
    assert np.count_nonzero(np.isposinf(ranges)) >= sentinels > 0
    assert np.nanmax(ranges[np.isfinite(ranges)]) <= s0.range_max < top
    stamps = np.array([s.header.stamp.sec + s.header.stamp.nanosec * 1e-9 for s in scans])
    assert np.all(np.diff(stamps) > 0)
    synthesized = any("synthesized" in w for w in warnings)
    assert synthesized == (_stem(log) in BROKEN_STAMPS)
    if not synthesized:  # the log's own stamps, to the microsecond
        tail = 2 + beams + 6
        assert stamps == pytest.approx([float(f[tail]) for f in flaser], abs=1e-6)
    assert rec.odom is not None


def test_csail_with_truth_has_406_poses_at_raw_stamps_and_straight_thin_walls(tmp_path: Path) -> None:
    _need(CSAIL)
    out = tmp_path / "csail.mcap"
    result = CliRunner().invoke(
        main, ["convert", "carmen", str(CSAIL), "--truth", str(CSAIL_TRUTH), "-o", str(out)]
    )
    assert result.exit_code == 0, result.output
    msgs = _read_rosbags(out)
    gt = msgs["/r0/ground_truth"]
    assert len(gt) == 406 and len(msgs["/r0/scan"]) == 1988

    def t(m: Any) -> int:
        return int(m.header.stamp.sec) * 10**9 + int(m.header.stamp.nanosec)

    scan_ns = {t(m) for m in msgs["/r0/scan"]}
    assert all(t(m) in scan_ns for m in gt)  # the corrected poses sit at raw scans' stamps
    first = next(f for f in _lines(CSAIL_TRUTH) if f[0] == "FLASER")
    p = gt[0].pose.pose.position
    assert (p.x, p.y) == pytest.approx((float(first[-6]), float(first[-5])))
    session = tmp_path / "session"
    result = CliRunner().invoke(main, ["split", str(out), "--segments", SEGMENTS, "-o", str(session)])
    assert result.exit_code == 0, result.output
    ref = load_map(session / "reference.yaml")
    _, separation = main_wall_directions_deg(ref)
    assert abs(separation - 90.0) <= 1.0
    occ = ref.cells >= 65
    import cv2

    interior = cv2.erode(occ.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert occ.sum() > 5000  # the floor's walls are there ...
    assert interior.sum() <= 0.02 * occ.sum()  # ... one or two cells thick


def main_wall_directions_deg(grid: Grid) -> tuple[float, float]:
    """The strongest line direction (deg) of the occupied cells and the separation of the strongest one
    at least 30° from it."""
    occ = grid.cells >= 65
    theta = np.linspace(-np.pi / 2, np.pi / 2, 720, endpoint=False)
    acc, angles, _ = hough_line(occ, theta=theta)
    strength = acc.max(axis=0).astype(np.float64)
    i1 = int(np.argmax(strength))
    d = np.abs(np.degrees(angles - angles[i1]))
    d = np.minimum(d, 180.0 - d)
    i2 = int(np.argmax(np.where(d > 30.0, strength, 0.0)))
    return float(np.degrees(angles[i1])), float(d[i2])


def test_split_csail_into_three_then_run_scores_every_robot(tmp_path: Path) -> None:
    _need(CSAIL)
    rec = tmp_path / "csail.mcap"
    convert_file(CSAIL, rec, ConvertOptions(), CSAIL_TRUTH)
    session = tmp_path / "session"
    runner = CliRunner()
    result = runner.invoke(main, ["split", str(rec), "--segments", SEGMENTS, "-o", str(session)])
    assert result.exit_code == 0, result.output
    names = ["r0", "r1", "r2"]
    assert sorted(p.name for p in session.iterdir()) == sorted(
        [f"{n}.mcap" for n in names]
        + [".msotool-output", "initial_poses.yaml", "reference.pgm", "reference.yaml", "split.yaml"]
    )
    info = yaml.safe_load((session / "split.yaml").read_text())["robots"]
    poses = yaml.safe_load((session / "initial_poses.yaml").read_text())["robots"]
    starts = []
    for n in names:
        msgs = _read_rosbags(session / f"{n}.mcap")
        assert set(msgs) == {"/tf_static", f"/{n}/scan", f"/{n}/odom", f"/{n}/ground_truth"}
        assert len(msgs[f"/{n}/scan"]) == info[n]["scans"] > 700
        o = msgs[f"/{n}/odom"][0].pose.pose
        assert (o.position.x, o.position.y, o.orientation.z) == pytest.approx((0, 0, 0), abs=1e-9)
        s = msgs[f"/{n}/scan"][0].header.stamp
        starts.append(s.sec + s.nanosec * 1e-9)
        # the stretch starts at a scan with a corrected pose of its own, and that pose is its initial pose
        # (interpolated over a second of turning, r2's was 11° off and turned its whole map)
        g = msgs[f"/{n}/ground_truth"][0]
        assert g.header.stamp.sec + g.header.stamp.nanosec * 1e-9 == pytest.approx(starts[-1], abs=1e-3)
        p = g.pose.pose
        x, y, yaw = poses[n]["initial_pose"]
        assert (p.position.x, p.position.y) == pytest.approx((x, y), abs=1e-6)
        assert 2 * math.atan2(p.orientation.z, p.orientation.w) == pytest.approx(yaw, abs=1e-6)
        assert not info[n]["initial_pose_interpolated"]
    assert max(starts) - min(starts) < 1e-6  # every robot starts at the session's start
    out = tmp_path / "run"
    result = runner.invoke(main, ["run", str(session), "-o", str(out), "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads((out / "report.json").read_text())
    for n in names:
        ate = report["robots"][n]["ate_m"]
        assert set(ate) == {"odom", "laser", "ekf"} and ate["odom"] is not None and 0 < ate["odom"] < 20
        # CARMEN stamps a scan and its odometry alike: no stamp shift, and every source is scored
        assert not any("scan stamps" in w for w in report["robots"][n]["warnings"])
        assert ate["laser"] is not None and ate["ekf"] is not None
        assert ate["ekf"] < ate["odom"]
    assert report["metrics"]["sts"] is not None and -1.0 <= report["metrics"]["sts"] <= 1.0


# -- small logs written here: the other line kinds, the options, the errors ----------------------------


def _write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def _robotlaser(
    t: float, ranges: list[float], laser: tuple[float, float, float], robot: tuple[float, ...]
) -> str:
    r = " ".join(f"{v:g}" for v in ranges)
    lp = " ".join(f"{v:g}" for v in laser)
    rp = " ".join(f"{v:g}" for v in robot)
    head = f"ROBOTLASER1 0 -1.5708 3.14159 0.785398 20.0 0.01 0 {len(ranges)} {r} 0"
    return f"{head} {lp} {rp} 0 0 0 0 0 {t} host {t}"


def test_robotlaser_rawlaser_odom_lines_with_their_own_geometry(tmp_path: Path) -> None:
    lines = [
        "PARAM robot_frontlaser_offset 0.2 nohost 0",
        "ODOM 0 0 0 0 0 0 10.0 host 10.0",
        _robotlaser(10.1, [1, 2, 20, 3, 4], (0.2, 0, 0), (0, 0, 0)),
        "RAWLASER1 0 -1.5708 3.14159 0.785398 20.0 0.01 0 5 1 2 20 3 4 0 10.1 host 10.1",
        "NEFF 3 0 host 0",
        "ODOM 0.5 0 0.1 0 0 0 10.2 host 10.2",
        _robotlaser(10.3, [1, 2, 25, 3, 0], (0.7, 0, 0.1), (0.5, 0, 0.1)),
        "RAWLASER1 0 -1.5708 3.14159 0.785398 20.0 0.01 0 5 1 2 20 3 4 0 10.3 host 10.3",
    ]
    log = _write(tmp_path / "a.log", lines)
    _, warnings = convert_file(log, tmp_path / "a.mcap", ConvertOptions(robot="bot"))
    assert any("RAWLASER1" in w and "skipped" in w for w in warnings)  # the same scans twice: one kept
    msgs = _read_rosbags(tmp_path / "a.mcap")
    scans = msgs["/bot/scan"]
    assert len(scans) == 2 and len(msgs["/bot/odom"]) == 2  # the ODOM lines, not the scans' poses
    assert scans[0].angle_min == pytest.approx(-1.5708) and scans[0].angle_increment == pytest.approx(
        0.785398
    )
    r1 = np.asarray(scans[1].ranges)
    assert np.isposinf(r1[2]) and np.isnan(r1[4]) and r1[3] == pytest.approx(3.0)  # >= 20 m: no return
    tf = msgs["/tf_static"][0].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("bot/base_link", "bot/laser")
    assert tf.transform.translation.x == pytest.approx(0.2)  # laser pose minus robot pose


def test_flaser_angles_follow_carmen() -> None:
    assert flaser_angles(180) == (pytest.approx(-math.pi / 2), pytest.approx(math.pi / 180))
    assert flaser_angles(361)[1] == pytest.approx(math.pi / 360)
    assert flaser_angles(91)[1] == pytest.approx(math.pi / 90)


def _flaser(t: float, pose: tuple[float, float, float], n: int = 4) -> str:
    r = " ".join(["2.5"] * (n - 1) + ["50"])
    p = " ".join(f"{v:g}" for v in pose)
    return f"FLASER {n} {r} {p} {p} {t} host {t}"


def test_poses_as_ground_truth_with_reproducible_drifting_odometry(tmp_path: Path) -> None:
    lines = [_flaser(1.0 + 0.2 * i, (0.1 * i, 0.0, 0.01 * i)) for i in range(50)]
    log = _write(tmp_path / "c.log", lines)
    opts = ConvertOptions(poses_as="ground_truth", odom_noise=(0.05, 2.0), seed=7)
    a, _ = convert_file(log, tmp_path / "a.mcap", opts)
    convert_file(log, tmp_path / "b.mcap", opts)
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()
    assert a.ground_truth is not None and a.odom is not None and len(a.odom) == len(a.ground_truth) == 50
    gt_len, odom_len = a.ground_truth.path_length_m(), a.odom.path_length_m()
    assert odom_len == pytest.approx(1.05 * gt_len, rel=0.02)  # the scale error
    turned = a.odom.yaw[-1] - a.ground_truth.yaw[-1]
    assert turned == pytest.approx(math.radians(2.0) * 49 * 0.2, abs=0.05)  # the yaw bias over 9.8 s
    c, _ = convert_file(
        log, tmp_path / "c.mcap", ConvertOptions(poses_as="ground_truth", odom_noise=(0.05, 2.0), seed=8)
    )
    assert c.odom is not None and not np.array_equal(c.odom.x, a.odom.x)


def test_broken_stamps_use_line_order_at_the_given_rate(tmp_path: Path) -> None:
    lines = ["ODOM 0 0 0 0 0 0 0 host 0"]
    for i in range(4):
        lines += [_flaser(0.0, (i, 0, 0)), "ODOM 0 0 0 0 0 0 0 host 0", "ODOM 0 0 0 0 0 0 0 host 0"]
    log = _write(tmp_path / "b.log", lines)
    rec, warnings = convert_file(log, tmp_path / "b.mcap", ConvertOptions(rate_hz=2.0))
    assert any("synthesized" in w for w in warnings)
    s = rec.lasers[0].scans.stamps
    assert np.diff(s) == pytest.approx([0.5, 0.5, 0.5])
    assert rec.odom is not None and np.all(np.diff(rec.odom.stamps) > 0)
    assert rec.odom.stamps[1] == pytest.approx(s[0] + 0.5 / 3)  # two ODOM lines share the gap evenly


def test_bad_lines_are_input_errors_naming_the_line(tmp_path: Path) -> None:
    log = _write(tmp_path / "bad.log", [_flaser(1.0, (0, 0, 0)), "FLASER 4 1 2 3 0 0 0 0 0 0 2.0 host 2.0"])
    result = CliRunner().invoke(main, ["convert", "carmen", str(log), "-o", str(tmp_path / "o.mcap")])
    assert result.exit_code == 3
    assert result.output.strip().startswith(f"error: {log}: line 2: FLASER:")
    assert not (tmp_path / "o.mcap").exists()
    missing = CliRunner().invoke(
        main, ["convert", "carmen", str(tmp_path / "no.log"), "-o", str(tmp_path / "o.mcap")]
    )
    assert missing.exit_code == 3 and "no such file" in missing.output
    bad = CliRunner().invoke(
        main, ["split", str(tmp_path / "x.mcap"), "--segments", "0.5:0.2", "-o", str(tmp_path / "s")]
    )
    assert bad.exit_code == 2 and "--segments" in bad.output


def test_even_segments_and_parsing() -> None:
    segs = even_segments(3, 0.3)
    length = 1 / 2.4
    assert segs[0] == pytest.approx((0.0, length)) and segs[-1][1] == pytest.approx(1.0)
    assert segs[1][0] == pytest.approx(0.7 * length)  # 30 % of each stretch is shared with the next
    assert parse_segments(SEGMENTS) == ((0.0, 0.42), (0.3, 0.72), (0.6, 1.0))


def test_interpolated_initial_pose_turns_the_short_way() -> None:
    from msotool.model import Trajectory

    traj = Trajectory(np.array([0.0, 1.0]), np.array([0.0, 2.0]), np.array([0.0, 0.0]), np.array([3.0, -3.0]))
    (x, _y, yaw), inside = interpolate_pose(traj, 0.5)
    assert inside and x == pytest.approx(1.0)
    assert abs(abs(yaw) - math.pi) < 0.2  # through ±pi, not through 0
    assert interpolate_pose(traj, 2.0) == ((2.0, 0.0, pytest.approx(-3.0)), False)


def test_read_log_counts_kinds(tmp_path: Path) -> None:
    log = read_log(_write(tmp_path / "k.log", ["# comment", _flaser(1.0, (0, 0, 0)), "SYNC 1 host 1"]))
    assert len(log.lasers) == 1 and log.skipped == Counter({"comment": 1, "SYNC": 1})


def test_split_force_replaces_only_its_own_folder_and_never_over_its_input(tmp_path: Path) -> None:
    lines = [_flaser(1.0 + 0.2 * i, (0.1 * i, 0.0, 0.01 * i), n=30) for i in range(60)]
    rec = tmp_path / "c.mcap"
    opts = ConvertOptions(poses_as="ground_truth", odom_noise=(0.05, 2.0), seed=7)
    convert_file(_write(tmp_path / "c.log", lines), rec, opts)
    session, mine = tmp_path / "session", tmp_path / "mine"
    args = ["split", str(rec), "--robots", "2", "-o"]
    assert CliRunner().invoke(main, [*args, str(session)]).exit_code == 0
    assert (session / ".msotool-output").is_file() and (session / "r0.mcap").is_file()
    again = CliRunner().invoke(main, [*args, str(session), "--force"])
    assert again.exit_code == 0, again.output
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    refused = CliRunner().invoke(main, [*args, str(mine), "--force"])
    assert refused.exit_code == 2 and "msotool wrote" in refused.output
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    over_input = CliRunner().invoke(main, [*args, str(tmp_path), "--force"])
    assert over_input.exit_code == 2 and "holds the input" in over_input.output
    assert rec.is_file()
