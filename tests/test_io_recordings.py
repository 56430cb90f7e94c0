"""The recording reader on files written here with rosbags' writers, and on the real shared recordings."""

from __future__ import annotations

import json
import math
import pickle
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from io_helpers import (
    GRID_T,
    ODOM_T,
    SCAN_T,
    STRING_T,
    T0_NS,
    Rec,
    downgrade_to_v4,
    grid_msg,
    odom_msg,
    ranges_for,
    robot_recs,
    scan_msg,
    string_msg,
    write,
)

from msotool.cli import main
from msotool.config import RobotSettings, Settings, TopicOverrides
from msotool.errors import InputError
from msotool.io import inspect_paths, open_session
from msotool.io.convert import OdomAcc
from msotool.io.mapfile import save_map
from msotool.io.sidecars import save_dropouts, save_initial_poses
from msotool.model import Grid, LinkOutage, NetworkEvents, PackedGrid, Scans

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
REAL = SHARED / "data" / "real"
FORMATS = ["rosbag2", "rosbag2-mcap", "rosbag1", "mcap"]


def _name(fmt: str) -> str:
    return {"rosbag2": "bag_sql", "rosbag2-mcap": "bag_mcap", "rosbag1": "run.bag", "mcap": "run.mcap"}[fmt]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "msotool", *args], capture_output=True, text=True, timeout=60, check=False
    )


@pytest.mark.parametrize("fmt", FORMATS)
def test_one_robot_round_trip(tmp_path: Path, fmt: str) -> None:
    ros1 = fmt == "rosbag1"
    path = write(tmp_path / _name(fmt), fmt, robot_recs("", ros1=ros1, scans=20, odoms=50, beams=90))
    session = open_session([str(path)])
    stem = path.stem if path.is_file() else path.name
    assert list(session.robots) == [stem]
    log = session.robots[stem]
    assert log.topics.scan == "/scan" and log.topics.odom == "/odom"
    assert log.scans is not None and log.odom is not None
    assert log.scans.ranges.shape == (20, 90) and log.scans.ranges.dtype == np.float32
    expected = np.stack([ranges_for(i, 90) for i in range(20)])
    np.testing.assert_array_equal(log.scans.ranges, expected)  # NaN == NaN position-wise here
    np.testing.assert_allclose(log.scans.stamps, (T0_NS + 1_000_000 + np.arange(20) * 100_000_000) * 1e-9)
    assert log.scans.angle_min == pytest.approx(-math.pi / 2)
    assert log.scans.angle_increment == pytest.approx(math.pi / 89)
    assert log.scans.frame_id == "laser"
    i = np.arange(50)
    np.testing.assert_allclose(log.odom.x, 0.1 * i)
    np.testing.assert_allclose(log.odom.y, -0.05 * i)
    np.testing.assert_allclose(log.odom.yaw, 0.01 * i, atol=1e-12)
    np.testing.assert_allclose(log.odom.vx, 0.5)
    np.testing.assert_allclose(log.odom.wz, 0.1)
    np.testing.assert_allclose(log.odom.pose_cov[0], np.diag([0.01, 0.02, 0.03]))
    np.testing.assert_allclose(log.odom.twist_cov[0], np.diag([0.01, 0.03]))
    assert log.odom.child_frame_id == "base_link"
    # the scan mount, composed along base_link -> mount -> laser
    mount = [t for t in log.static_tf if t.child == "laser"]
    assert len(mount) == 1 and mount[0].parent == "base_link"
    assert (mount[0].x, mount[0].y, mount[0].yaw) == pytest.approx((0.15, 0.02, math.pi / 2))
    assert session.start_ns == T0_NS
    assert log.start_ns == T0_NS + 1_000_000  # first scan (tf_static is not a data topic)
    assert session.recordings[0].format == fmt.split("-")[0]
    assert session.recordings[0].messages == 1 + 20 + 50
    assert session.recordings[0].end_ns == T0_NS + 2_000_000 + 49 * 40_000_000  # the last odometry message
    assert session.end_ns == session.recordings[0].end_ns
    assert not log.warnings


def test_rosbag1_three_namespaced_robots(tmp_path: Path) -> None:
    recs: list[Rec] = []
    for k in (1, 2, 3):
        recs += robot_recs(
            f"robot{k}", ros1=True, scans=5 + k, odoms=10, beams=30, extra_odom=("base_pose_ground_truth",)
        )
    path = write(tmp_path / "three.bag", "rosbag1", recs)
    report = inspect_paths([str(path)])
    assert sorted(report["robots"]) == ["robot1", "robot2", "robot3"]
    assert report["recordings"][0]["robots"] == ["robot1", "robot2", "robot3"]
    for k in (1, 2, 3):
        r = report["robots"][f"robot{k}"]
        assert r["topics"]["scan"] == f"/robot{k}/scan"
        assert r["topics"]["odom"] == f"/robot{k}/odom"
        assert r["topics"]["ground_truth"] == f"/robot{k}/base_pose_ground_truth"
        assert r["counts"] == {"scan": 5 + k, "odom": 10, "ground_truth": 10}
        assert r["rate_hz"]["scan"] == pytest.approx(10.0)
        assert r["rate_hz"]["odom"] == pytest.approx(25.0)
    session = open_session([str(path)])
    # each robot keeps only its own prefixed static transforms
    assert {t.child for t in session.robots["robot2"].static_tf} == {"robot2/laser", "robot2/mount"}


def test_session_folder_of_three_mcaps_with_sidecars(tmp_path: Path) -> None:
    folder = tmp_path / "session"
    folder.mkdir()
    for k in range(3):
        write(
            folder / f"tb3_{k}.mcap",
            "mcap",
            robot_recs("", t0_ns=T0_NS + k * 10**9, scans=8, odoms=12, beams=40),
        )
    (folder / "notes.txt").write_text("not a recording")
    save_initial_poses(
        folder / "initial_poses.yaml", {"tb3_0": (0.0, 0.0, 0.0), "tb3_1": (2.0, 4.0, -1.5708)}
    )
    save_dropouts(
        folder / "dropouts.yaml", NetworkEvents((LinkOutage("tb3_1", 3.0, 4.5),), {"tb3_0": 6.0}, {})
    )
    (folder / "msotool.yaml").write_text("seed: 3\n")
    ref_cells = np.full((6, 8), -1, dtype=np.int8)
    ref_cells[2:4, 1:7] = 0
    ref_cells[0, :] = 100
    save_map(Grid(ref_cells, 0.1, (-0.4, -0.3, 0.0)), folder / "reference.yaml")
    session = open_session([str(folder)])
    assert session.reference is not None
    np.testing.assert_array_equal(session.reference.cells, ref_cells)
    assert session.reference.origin[:2] == pytest.approx((-0.4, -0.3))
    assert sorted(session.robots) == ["tb3_0", "tb3_1", "tb3_2"]
    assert session.start_ns == T0_NS
    assert session.robots["tb3_2"].start_ns == T0_NS + 2 * 10**9 + 1_000_000
    assert session.initial_poses == {"tb3_0": (0.0, 0.0, 0.0), "tb3_1": (2.0, 4.0, -1.5708)}
    assert session.network is not None and session.network.outages[0].robot == "tb3_1"
    assert session.network.failures == {"tb3_0": 6.0}
    assert session.settings_file == str(folder / "msotool.yaml")
    out = _cli("inspect", "--json", str(folder))
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert sorted(report["robots"]) == ["tb3_0", "tb3_1", "tb3_2"]
    assert [r["format"] for r in report["recordings"]] == ["mcap"] * 3
    assert all(r["counts"] == {"scan": 8, "odom": 12} for r in report["robots"].values())
    table = _cli("inspect", str(folder))
    assert table.returncode == 0 and "tb3_1" in table.stdout and "Robots" in table.stdout


def test_roles_by_name_and_recorded_map(tmp_path: Path) -> None:
    recs = robot_recs("tb3_0", scans=6, odoms=10, beams=20, extra_odom=("odom_rf2o", "ground_truth"))
    cells = np.full((4, 5), -1, dtype=np.int8)
    cells[1, 2], cells[3, 4] = 0, 100
    for j in range(3):
        t = T0_NS + 10_000_000 + j * 500_000_000
        recs.append(Rec("/tb3_0/map", GRID_T, t, grid_msg(t, cells, 0.05, (-1.0, 2.0))))
    path = write(tmp_path / "roles", "rosbag2", recs)
    log = open_session([str(path)]).robots["tb3_0"]
    assert log.topics.laser_odom == "/tb3_0/odom_rf2o"
    assert log.topics.ground_truth == "/tb3_0/ground_truth"
    assert log.topics.map == "/tb3_0/map"
    assert log.laser_odom is not None and len(log.laser_odom) == 10
    assert len(log.maps) == 3
    assert log.maps[0].grid.cells is log.maps[2].grid.cells  # unchanged maps share one array
    grid = log.maps[0].grid
    np.testing.assert_array_equal(grid.cells, cells)
    assert grid.resolution == pytest.approx(0.05) and grid.origin[:2] == pytest.approx((-1.0, 2.0))
    # kept packed (a run mapping from scans never unpacks them); workers receive them packed
    packed = log.maps[0].map
    assert isinstance(packed, PackedGrid) and len(packed.data) < cells.size + 20
    assert not grid.cells.flags.writeable  # one array for every user: none may change it
    again = pickle.loads(pickle.dumps(log.maps[0]))
    np.testing.assert_array_equal(again.grid.cells, cells)
    assert again.grid.origin == grid.origin and again.size == cells.size


def test_settings_override_topics(tmp_path: Path) -> None:
    recs = robot_recs("", scans=5, odoms=5, beams=20)
    for i in range(4):
        t = T0_NS + 5_000_000 + i * 10**8
        recs.append(Rec("/front/scan_raw", SCAN_T, t, scan_msg(t, ranges_for(i, 33))))
    path = write(tmp_path / "bot.mcap", "mcap", recs)
    assert open_session([str(path)]).robots["bot"].scans.ranges.shape == (5, 20)  # type: ignore[union-attr]
    settings = Settings(robots={"bot": RobotSettings(topics=TopicOverrides(scan="/front/scan_raw"))})
    session = open_session([str(path)], settings)
    assert list(session.robots) == ["bot"]  # /front/scan_raw alone made a robot "front"; now it is bot's
    log = session.robots["bot"]
    assert log.topics.scan == "/front/scan_raw"
    assert log.scans is not None and log.scans.ranges.shape == (4, 33)
    # settings naming the robot differently take over the recording's robot
    renamed = Settings(robots={"alpha": RobotSettings(topics=TopicOverrides(scan="/scan"))})
    session = open_session([str(path)], renamed)
    assert sorted(session.robots) == ["alpha", "front"]  # "bot" is now "alpha"; /front/ is its own namespace
    assert session.robots["alpha"].topics.odom == "/odom"
    bad = Settings(robots={"bot": RobotSettings(topics=TopicOverrides(odom="/front/scan_raw"))})
    with pytest.raises(InputError, match="expected nav_msgs/Odometry"):
        open_session([str(path)], bad)


def test_damaged_rows_are_dropped_reordered_and_counted(tmp_path: Path) -> None:
    recs = []
    stamps_ms = [0, 100, 200, 150, 300, 300, 400, 500]  # one backwards, one repeated
    for i, ms in enumerate(stamps_ms):
        t = T0_NS + ms * 1_000_000
        recs.append(Rec("/scan", SCAN_T, T0_NS + i * 10**8, scan_msg(t, ranges_for(i, 50))))
    t_bad = T0_NS + 600_000_000
    # ranges disagree with the declared angles (50 beams declared, 40 given)
    recs.append(
        Rec(
            "/scan",
            SCAN_T,
            t_bad,
            scan_msg(t_bad, ranges_for(9, 40), beams_declared=50, angle_increment=math.pi / 49),
        )
    )
    for i in range(10):
        t = T0_NS + i * 50_000_000
        x = math.nan if i == 3 else (math.inf if i == 7 else 0.1 * i)
        recs.append(Rec("/odom", ODOM_T, t, odom_msg(t, x, 0.0, 0.0)))
    path = write(
        tmp_path / "damaged.bag", "rosbag1", [Rec(r.topic, r.msgtype, r.log_ns, _to_ros1(r)) for r in recs]
    )
    log = open_session([str(path)]).robots["damaged"]
    assert log.scans is not None and log.odom is not None
    assert len(log.scans) == 7  # 8 good-shaped scans, one repeated stamp dropped; the 40-beam one dropped
    assert np.all(np.diff(log.scans.stamps) > 0)
    assert len(log.odom) == 8 and np.isfinite(log.odom.x).all()
    assert log.warnings["scan_stamps_reordered"] == 1
    assert log.warnings["scan_stamps_repeated_dropped"] == 1
    assert log.warnings["scan_beams_changed_dropped"] == 1
    assert log.warnings["odom_nonfinite_dropped"] == 2
    report = inspect_paths([str(path)])
    assert report["robots"]["damaged"]["warnings"]["odom_nonfinite_dropped"] == 2
    assert any("nonfinite" in w for w in report["recordings"][0]["warnings"])


def test_scans_whose_beam_count_varies_are_resampled_onto_the_majoritys_angles(tmp_path: Path) -> None:
    """Some lidar drivers (LD06, YDLidar, RPLidar S2) publish a few beams more or fewer each turn over the
    same field of view: every scan is kept, each beam at the reference angle nearest its own."""

    def wall(angles: np.ndarray) -> np.ndarray:  # a room's ranges as a smooth function of the angle
        return (3.0 + np.cos(2.0 * angles)).astype(np.float32)

    recs = []
    counts = [360, 358, 360, 361, 360, 357, 360, 4000]  # the last: another resolution, dropped
    for i, n in enumerate(counts):
        t = T0_NS + i * 10**8
        inc = 2 * math.pi / n
        ranges = wall(-math.pi + inc * np.arange(n))
        ranges[5] = np.inf  # a no-return: it loses to a return falling on the same beam, never to NaN
        recs.append(Rec("/scan", SCAN_T, t, scan_msg(t, ranges, angle_min=-math.pi, angle_increment=inc)))
    log = open_session([str(write(tmp_path / "varying.mcap", "mcap", recs))]).robots["varying"]
    assert log.scans is not None and log.scans.ranges.shape == (7, 360)
    assert log.warnings["scan_beams_changed_resampled"] == 3
    assert log.warnings["scan_beams_changed_dropped"] == 1
    assert np.all(np.diff(log.scans.stamps) > 0) and "scan_stamps_reordered" not in log.warnings
    angles = log.scans.angles
    got = log.scans.ranges
    finite = np.isfinite(got)
    assert finite.sum(axis=1).min() >= 355  # a beam or two can fall between the reference's
    error = np.abs(got - wall(angles)[None, :])[finite]
    assert error.max() < 2.0 * (2 * math.pi / 357)  # the slope of the walls times half a beam, at most


def test_scan_angles_disagreeing_with_length_are_dropped(tmp_path: Path) -> None:
    recs = []
    for i in range(6):
        t = T0_NS + i * 10**8
        declared = 61 if i == 2 else 50  # same length, angles that describe 61 beams
        recs.append(
            Rec(
                "/scan",
                SCAN_T,
                t,
                scan_msg(t, ranges_for(i, 50), beams_declared=declared, angle_increment=math.pi / 49),
            )
        )
    path = write(tmp_path / "angles.mcap", "mcap", recs)
    log = open_session([str(path)]).robots["angles"]
    assert log.scans is not None and len(log.scans) == 5
    assert log.warnings["scan_beams_mismatch_dropped"] == 1
    assert 2 * 10**8 + T0_NS not in set(log.scans.log_ns.tolist())


def _to_ros1(rec: Rec) -> object:
    """Rebuild a ROS 2 test message with the ROS 1 typestore (header seq)."""
    from io_helpers import NOETIC
    from io_helpers import odom_msg as om
    from io_helpers import scan_msg as sm

    m = rec.msg
    stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
    if rec.msgtype == SCAN_T:
        return sm(
            stamp,
            m.ranges,
            ros1=True,
            angle_min=m.angle_min,
            angle_increment=m.angle_increment,
            beams_declared=round((m.angle_max - m.angle_min) / m.angle_increment) + 1,
        )
    p = m.pose.pose
    _ = NOETIC
    return om(stamp, p.position.x, p.position.y, 0.0, ros1=True)


@pytest.mark.parametrize("fmt", ["mcap", "rosbag2-mcap"])
def test_truncated_mcap_yields_complete_messages(tmp_path: Path, fmt: str) -> None:
    # ~3.3 MB of scans: rosbags closes a chunk every MiB, so a cut keeps the first chunks whole
    recs = robot_recs("", scans=400, odoms=0, beams=2000)
    path = write(tmp_path / ("cut.mcap" if fmt == "mcap" else "cut"), fmt, recs)
    file = path if path.is_file() else next(path.glob("*.mcap"))
    data = file.read_bytes()
    file.write_bytes(data[: int(len(data) * 0.7)])
    session = open_session([str(path)])
    log = session.robots["cut"]
    assert log.scans is not None
    n = len(log.scans)
    assert 100 < n < 400
    # exactly the first n scans, intact
    np.testing.assert_array_equal(log.scans.ranges, np.stack([ranges_for(i, 2000) for i in range(n)]))
    (warning,) = session.recordings[0].warnings
    assert f"recovered {n + 1} messages" in warning  # + the tf_static message
    assert f"file truncated at byte {int(len(data) * 0.7)}" in warning


@pytest.mark.parametrize("compression", [None, "bz2", "lz4"])
def test_truncated_rosbag1_is_recovered_by_chunk_scan(tmp_path: Path, compression: str | None) -> None:
    recs = robot_recs("", ros1=True, scans=300, odoms=300, beams=1000)
    path = write(tmp_path / "cut.bag", "rosbag1", recs, compression=compression)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.8)])
    session = open_session([str(path)])
    log = session.robots["cut"]
    assert log.scans is not None and 0 < len(log.scans) < 300
    np.testing.assert_array_equal(log.scans.ranges[-1], ranges_for(len(log.scans) - 1, 1000))
    assert "by scanning chunks" in session.recordings[0].warnings[0]


def _bad_inputs(tmp: Path) -> dict[str, Path]:
    rng = np.random.default_rng(0)
    out: dict[str, Path] = {}
    for name in ("empty.mcap", "empty.bag", "empty.db3"):
        (tmp / name).write_bytes(b"")
        out[name] = tmp / name
    for name in ("random.mcap", "random.bag", "random.db3"):
        (tmp / name).write_bytes(rng.bytes(5000))
        out[name] = tmp / name
    (tmp / "text.bag").write_text("this is a text file\n" * 20)
    out["text.bag"] = tmp / "text.bag"
    (tmp / "nothing").mkdir()
    (tmp / "nothing" / "readme.txt").write_text("no recordings here")
    out["nothing"] = tmp / "nothing"
    out["strings.mcap"] = write(
        tmp / "strings.mcap", "mcap", [Rec("/chatter", STRING_T, T0_NS, string_msg("hi"))]
    )
    out["missing.mcap"] = tmp / "missing.mcap"
    (tmp / "magic_then_junk.mcap").write_bytes(b"\x89MCAP0\r\n" + rng.bytes(3000))
    out["magic_then_junk.mcap"] = tmp / "magic_then_junk.mcap"
    (tmp / "magic_then_junk.bag").write_bytes(b"#ROSBAG V2.0\n" + rng.bytes(3000))
    out["magic_then_junk.bag"] = tmp / "magic_then_junk.bag"
    (tmp / "badmeta").mkdir()
    (tmp / "badmeta" / "metadata.yaml").write_text("rosbag2_bagfile_information: [not, a, mapping]\n")
    out["badmeta"] = tmp / "badmeta"
    (tmp / "notes.yaml").write_text("a: 1\n")
    out["notes.yaml"] = tmp / "notes.yaml"
    return out


def test_bad_inputs_exit_3_with_one_line(tmp_path: Path) -> None:
    runner = CliRunner()
    for name, path in _bad_inputs(tmp_path).items():
        res = runner.invoke(main, ["inspect", str(path)])
        lines = res.stderr.strip().splitlines()
        assert res.exit_code == 3, (name, res.stderr, res.exception)
        assert len(lines) == 1 and lines[0].startswith("error: ") and str(path) in lines[0], (
            name,
            res.stderr,
        )
        assert res.stdout == ""
        with pytest.raises(InputError):
            open_session([str(path)])
    # and once through a real process, as a user runs it
    for name in ("empty.mcap", "text.bag"):
        path = tmp_path / name
        res = _cli("inspect", "--json", str(path))
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 3 and len(lines) == 1 and lines[0].startswith(f"error: {path}: "), res.stderr
        assert res.stdout == ""


@pytest.fixture
def turtlebot4() -> Path:
    path = REAL / "olin_mac_turtlebot4" / "macfirst_floor_take_2"
    if not path.is_dir():
        pytest.skip(f"real recordings absent ({path} not found; they live in ../shared in CI)")
    return path


@pytest.fixture
def demo_bag() -> Path:
    path = REAL / "laser_scan_matcher_demo" / "demo.bag"
    if not path.is_file():
        pytest.skip(f"real recordings absent ({path} not found; they live in ../shared in CI)")
    return path


def test_real_turtlebot4_rosbag2_v4(turtlebot4: Path) -> None:
    out = _cli("inspect", "--json", str(turtlebot4))
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    (name,) = report["robots"]
    robot = report["robots"][name]
    assert robot["counts"] == {"scan": 357, "odom": 920}
    assert report["recordings"][0]["messages"] == 2425
    log = open_session([str(turtlebot4)]).robots[name]
    assert log.scans is not None and log.scans.ranges.shape == (357, 720)
    assert log.scans.frame_id == "rplidar_link"
    mount = next(t for t in log.static_tf if t.child == "rplidar_link")
    assert mount.parent == "base_link" and mount.yaw == pytest.approx(math.pi / 2)
    assert log.odom is not None and abs(log.odom.x[0]) > 1.0  # odometry does not start at the origin
    assert log.scans.range_max == pytest.approx(12.0)
    # the rplidar's sweep: 720 beams in 0.134 s
    assert log.scans.time_increment_s * 720 == pytest.approx(0.134, abs=0.002)


def test_real_demo_bag_with_bad_index(demo_bag: Path) -> None:
    session = open_session([str(demo_bag)])
    log = session.robots["demo"]
    assert log.scans is not None and log.scans.ranges.shape == (360, 681)
    assert log.odom is None
    assert np.all(np.diff(log.scans.stamps) > 0)
    assert "recovered 360 messages" in session.recordings[0].warnings[0]
    assert log.scans.angle_increment * 680 == pytest.approx(math.radians(239.0), abs=0.01)
    assert log.scans.time_increment_s * 681 == pytest.approx(0.0665, abs=0.001)  # a Hokuyo URG's sweep


@pytest.mark.parametrize(
    ("increments", "expected"),
    [
        ([1e-4, 1e-4, 2e-4, math.nan, 1e-4], 1e-4),  # the median of the finite ones
        ([-2e-4] * 5, -2e-4),  # taken last to first, as declared
        ([0.05] * 5, 0.0),  # 90 beams over 4.5 s: no sweep, a bad field
        ([math.inf, math.nan] * 2, 0.0),
    ],
)
def test_scan_time_increment_is_read_robustly(
    tmp_path: Path, increments: list[float], expected: float
) -> None:
    recs = [
        Rec(
            "/scan",
            SCAN_T,
            T0_NS + i * 100_000_000,
            scan_msg(T0_NS + i * 100_000_000, ranges_for(i, 90), time_increment=dt),
        )
        for i, dt in enumerate(increments)
    ]
    path = write(tmp_path / "one.mcap", "mcap", recs)
    scans = open_session([str(path)]).robots["one"].scans
    assert scans is not None and scans.time_increment_s == pytest.approx(expected)


def test_scan_time_increment_survives_the_writer(tmp_path: Path) -> None:
    from msotool.io.writer import Laser, RobotRecording, write_robot_mcap

    stamps = 1.0 + 0.1 * np.arange(5)
    scans = Scans(
        stamps,
        (stamps * 1e9).astype(np.int64),
        np.full((5, 90), 2.0, np.float32),
        -1.5,
        0.03,
        0.1,
        10.0,
        "laser",
        time_increment_s=-1.5e-4,
    )
    write_robot_mcap(tmp_path / "r.mcap", RobotRecording("r", (Laser("scan", scans),)))
    back = open_session([str(tmp_path / "r.mcap")]).robots["r"].scans
    assert back is not None and back.time_increment_s == pytest.approx(-1.5e-4)


def test_bad_sidecar_in_session_folder_exits_3_naming_it(tmp_path: Path) -> None:
    folder = tmp_path / "session"
    folder.mkdir()
    write(folder / "tb3_0.mcap", "mcap", robot_recs("", scans=3, odoms=3, beams=10))
    (folder / "dropouts.yaml").write_text("links:\n  - {robot: tb3_0, start: 9, end: 1}\n")
    res = _cli("inspect", str(folder))
    assert res.returncode == 3
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("error: ") and str(folder / "dropouts.yaml") in line and "start <= end" in line


def test_db3_file_and_metadata_paths_open_their_rosbag2_dir(tmp_path: Path) -> None:
    bag = write(tmp_path / "bag", "rosbag2", robot_recs("", scans=4, odoms=6, beams=12))
    (db3,) = bag.glob("*.db3")
    for p in (db3, bag / "metadata.yaml", bag):
        session = open_session([str(p)])
        assert list(session.robots) == ["bag"] and len(session.robots["bag"].scans or ()) == 4
        assert session.recordings[0].path == str(bag)


def test_robot_split_over_two_bags_is_joined_in_time_order(tmp_path: Path) -> None:
    recs = robot_recs("tb3_0", ros1=True, scans=20, odoms=30, beams=16)
    first = [r for r in recs if r.log_ns < T0_NS + 10**9]
    second = [r for r in recs if r.log_ns >= T0_NS + 10**9]
    a = write(tmp_path / "part_b.bag", "rosbag1", first)  # names sort opposite to time order
    b = write(tmp_path / "part_a.bag", "rosbag1", second)
    session = open_session([str(b), str(a)])
    log = session.robots["tb3_0"]
    assert log.scans is not None and log.odom is not None
    assert len(log.scans) == 20 and len(log.odom) == 30
    assert np.all(np.diff(log.scans.stamps) > 0) and np.all(np.diff(log.odom.stamps) > 0)
    np.testing.assert_array_equal(log.scans.ranges, np.stack([ranges_for(i, 16) for i in range(20)]))
    assert [r.robots for r in session.recordings] == [("tb3_0",), ("tb3_0",)]
    assert session.start_ns == T0_NS


def test_unindexed_rosbag1_is_read_by_scanning(tmp_path: Path) -> None:
    """A bag whose recorder died before writing the index (index_pos 0 in the bag header)."""
    path = write(tmp_path / "crash.bag", "rosbag1", robot_recs("", ros1=True, scans=12, odoms=20, beams=30))
    data = bytearray(path.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = bytes(8)
    path.write_bytes(bytes(data))
    session = open_session([str(path)])
    log = session.robots["crash"]
    assert log.scans is not None and len(log.scans) == 12
    assert log.odom is not None and len(log.odom) == 20
    assert "recovered 33 messages by scanning chunks" in session.recordings[0].warnings[0]


def test_rosbag2_version_4_without_message_definitions(tmp_path: Path) -> None:
    bag = write(tmp_path / "foxy", "rosbag2", robot_recs("", scans=5, odoms=7, beams=10))
    downgrade_to_v4(bag)
    from rosbags.highlevel import AnyReader
    from rosbags.highlevel.anyreader import AnyReaderError

    with pytest.raises(AnyReaderError, match="no type definitions"):  # rosbags alone needs a typestore
        AnyReader([bag]).open()
    log = open_session([str(bag)]).robots["foxy"]
    assert log.scans is not None and log.scans.ranges.shape == (5, 10)
    np.testing.assert_array_equal(log.scans.ranges[4], ranges_for(4, 10))
    assert log.odom is not None and log.odom.x[6] == pytest.approx(0.6)


def test_inspect_reports_gaps_and_rates(tmp_path: Path) -> None:
    recs = []
    times_s = [0.1 * i for i in range(30)] + [6.0 + 0.1 * i for i in range(30)]  # silent from 2.9 s to 6.0 s
    for i, ts in enumerate(times_s):
        t = T0_NS + round(ts * 1e9)
        recs.append(Rec("/scan", SCAN_T, t, scan_msg(t, ranges_for(i, 20))))
    path = write(tmp_path / "gappy.mcap", "mcap", recs)
    robot = inspect_paths([str(path)])["robots"]["gappy"]
    (gap,) = robot["gaps"]
    assert gap["topic"] == "scan"
    assert gap["start_s"] == pytest.approx(2.9) and gap["duration_s"] == pytest.approx(3.1)
    assert robot["duration_s"] == pytest.approx(8.9)
    assert robot["rate_hz"]["scan"] == pytest.approx(59 / 8.9, rel=1e-3)
    assert robot["counts"] == {"scan": 60}


def _topics(report: dict, name: str) -> dict[str, dict]:  # type: ignore[type-arg]
    (rec,) = [r for r in report["recordings"] if Path(r["path"]).name == name]
    return {t["topic"]: t for t in rec["topics"]}


def test_inspect_lists_every_topic_with_type_count_and_rate(turtlebot4: Path, demo_bag: Path) -> None:
    # as `ros2 bag info` does: not only the scan and odometry topics msotool uses
    topics = _topics(inspect_paths([str(turtlebot4)]), turtlebot4.name)
    counts = {t: v["messages"] for t, v in topics.items()}
    assert counts == {
        "/cmd_vel": 192,
        "/odom": 920,
        "/robot_description": 1,
        "/scan": 357,
        "/tf": 953,
        "/tf_static": 2,
    }
    assert topics["/tf"]["type"] == "tf2_msgs/msg/TFMessage"
    assert topics["/scan"]["rate_hz"] == pytest.approx(7.7, abs=0.1)
    assert topics["/odom"]["rate_hz"] == pytest.approx(20.0, abs=0.5)
    assert topics["/robot_description"]["rate_hz"] is None  # one message has no rate
    # a ROS 1 bag read by scanning its chunks counts its topics too
    demo = _topics(inspect_paths([str(demo_bag)]), demo_bag.name)
    assert demo["/scan"]["messages"] == 360 and demo["/scan"]["rate_hz"] == pytest.approx(10.0, abs=0.1)
    (robot,) = inspect_paths([str(turtlebot4)])["robots"].values()
    assert any(t.endswith("-> rplidar_link") for t in robot["tf_static"])  # the tf tree's lidar mount
    printed = _cli("-q", "inspect", str(turtlebot4))
    assert (
        printed.returncode == 0
        and "/cmd_vel" in printed.stdout
        and "geometry_msgs/msg/Twist" in printed.stdout
    )


def test_inspect_searches_folders_recursively(tmp_path: Path) -> None:
    deep = tmp_path / "field" / "day1" / "robot_a"
    deep.mkdir(parents=True)
    write(deep / "r0.mcap", "mcap", robot_recs("", scans=4, odoms=6, beams=12))
    write(tmp_path / "field" / "day1" / "r1_bag", "rosbag2", robot_recs("", scans=3, odoms=5, beams=12))
    (tmp_path / "field" / ".git").mkdir()  # hidden folders are not searched
    write(tmp_path / "field" / ".git" / "r9.mcap", "mcap", robot_recs("", scans=3, odoms=3, beams=12))
    report = inspect_paths([str(tmp_path / "field")])
    # robot_a/ holds only a storage file: it reads as a rosbag2 folder without metadata, as at the top
    assert sorted(Path(r["path"]).name for r in report["recordings"]) == ["r1_bag", "robot_a"]
    assert sorted(report["robots"]) == ["r1_bag", "robot_a"]
    r0 = _topics(report, "robot_a")
    (rec,) = [r for r in report["recordings"] if Path(r["path"]).name == "robot_a"]
    assert sum(t["messages"] for t in r0.values()) == rec["messages"] == 4 + 6 + 1  # scans, odom, tf_static


def _odometry_fields(msg: Any) -> tuple[Any, ...]:
    p, t = msg.pose, msg.twist
    return (
        msg.header.stamp.sec,
        msg.header.stamp.nanosec,
        msg.header.frame_id,
        msg.child_frame_id,
        p.pose.position.x,
        p.pose.position.y,
        p.pose.position.z,
        p.pose.orientation.x,
        p.pose.orientation.y,
        p.pose.orientation.z,
        p.pose.orientation.w,
        t.twist.linear.x,
        t.twist.linear.y,
        t.twist.linear.z,
        t.twist.angular.x,
        t.twist.angular.y,
        t.twist.angular.z,
        p.covariance.tolist(),
        t.covariance.tolist(),
    )


def _office3_raw(keep: Callable[[str | None, str], bool]) -> list[bytes]:
    """The CDR bytes of office3's tb3_0 messages that ``keep(schema name, topic)`` takes."""
    from mcap.reader import make_reader

    raws = []
    root = Path(__file__).resolve().parents[1] / "sample_logs" / "office3"
    with open(root / "tb3_0.mcap", "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            if keep(schema.name if schema is not None else None, channel.topic):
                raws.append(bytes(message.data))
    return raws


def _assert_malformed_left_to_rosbags(fast: Any, raw: bytes, word: int) -> None:
    """A fast decoder returns None (rosbags decides) for ``raw`` cut off or longer by ``word`` bytes,
    big-endian, or with its frame id's NUL overwritten."""
    assert fast.decode(raw[:-word]) is None  # cut off
    assert fast.decode(raw + b"\0" * word) is None  # longer than the message
    assert fast.decode(raw[:1] + b"\0" + raw[2:]) is None  # big-endian
    no_nul = bytearray(raw)
    no_nul[16 + int.from_bytes(raw[12:16], "little") - 1] = ord("x")
    assert fast.decode(bytes(no_nul)) is None


def test_odometry_straight_from_cdr_is_rosbags_own_decoding() -> None:
    """Every Odometry of office3 and odd frame ids (alignment) decode as rosbags decodes them; what is
    not a plain little-endian Odometry is left to rosbags (None)."""
    from rosbags.typesys import Stores, get_typestore

    from msotool.io.cdr_odometry import TYPE, OdometryDecoder

    ts = get_typestore(Stores.ROS2_HUMBLE)
    fast = OdometryDecoder(ts)
    raws = _office3_raw(lambda _schema, topic: topic.endswith(("/odom", "/ground_truth")))
    for frame, child in [("", "b"), ("o", ""), ("odom", "base_link"), ("αβ", "x" * 7)]:
        msg = odom_msg(123_456_789, 1.5, -2.0, 0.3, 0.2, -0.1, frame=frame, child=child)
        raws.append(ts.serialize_cdr(msg, TYPE))
    assert len(raws) > 3000
    quick, generic = OdomAcc("/odom"), OdomAcc("/odom")
    for k, raw in enumerate(raws):
        numbers = fast.decode(raw)
        msg = ts.deserialize_cdr(raw, TYPE)
        assert _odometry_numbers(numbers) == _odometry_fields(msg)
        quick.add(k, numbers)
        generic.add(k, msg)
    # the accumulator makes the same rows of the numbers as of rosbags' messages, to the bit
    assert quick.rows.array().tobytes() == generic.rows.array().tobytes()
    assert (quick.frame_id, quick.child_frame_id) == (generic.frame_id, generic.child_frame_id)
    _assert_malformed_left_to_rosbags(fast, raws[0], 8)


def _odometry_numbers(m: Any) -> tuple[Any, ...]:
    """:func:`_odometry_fields` of the fast decoder's numbers."""
    d = m.numbers
    head = (m.sec, m.nanosec, m.frame_id, m.child_frame_id)
    return (*head, *d[:7].tolist(), *d[43:49].tolist(), d[7:43].tolist(), d[49:85].tolist())


def _scan_fields(m: object) -> tuple[object, ...]:
    h = m.header  # type: ignore[attr-defined]
    floats = tuple(getattr(m, f) for f in ("angle_min", "angle_max", "angle_increment", "time_increment"))
    floats += tuple(getattr(m, f) for f in ("scan_time", "range_min", "range_max"))
    arrays = tuple((a.dtype.str, a.tobytes()) for a in (m.ranges, m.intensities))  # type: ignore[attr-defined]
    return (h.stamp.sec, h.stamp.nanosec, h.frame_id, *floats, *arrays)


def test_laserscan_straight_from_cdr_is_rosbags_own_decoding() -> None:
    """Every LaserScan of office3 and of odd shapes (frame ids of every length mod 4, no intensities, no
    beams, NaN and inf) decodes as rosbags decodes it; what is not a plain little-endian LaserScan is left
    to rosbags (None)."""
    from rosbags.typesys import Stores, get_typestore

    from msotool.io.cdr_laserscan import TYPE, LaserScanDecoder

    ts = get_typestore(Stores.ROS2_HUMBLE)
    fast = LaserScanDecoder(ts)
    raws = _office3_raw(lambda schema, _topic: schema == TYPE)
    assert len(raws) > 500
    scan, header, time_ = (
        ts.types[TYPE],
        ts.types["std_msgs/msg/Header"],
        ts.types["builtin_interfaces/msg/Time"],
    )
    for frame, beams, with_intensities in [
        ("", 3, True),
        ("l", 0, False),
        ("las", 5, False),
        ("αβγ", 7, True),
    ]:
        ranges = np.array([1.0, np.nan, np.inf, -np.inf, 0.5, 2.0, 3.0][:beams], dtype=np.float32)
        intens = np.arange(beams if with_intensities else 0, dtype=np.float32)
        h = header(stamp=time_(sec=-3, nanosec=999_999_999), frame_id=frame)
        msg = scan(h, -1.5, 1.5, 0.01, 1e-4, 0.1, 0.12, 3.5, ranges, intens)
        raws.append(ts.serialize_cdr(msg, TYPE))
    for raw in raws:
        assert _scan_fields(fast.decode(raw)) == _scan_fields(ts.deserialize_cdr(raw, TYPE))
    _assert_malformed_left_to_rosbags(fast, raws[0], 4)
