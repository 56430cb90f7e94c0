"""Simulator: worlds, determinism, scans vs floor plan, odometry drift, formats, shipped sample logs."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from scipy import ndimage

from msotool.cli import main
from msotool.io.mapfile import load_map
from msotool.io.sidecars import load_dropouts, load_initial_poses
from msotool.se2 import wrap as wrap_angle
from msotool.sim.explore import INFLATION_M
from msotool.sim.people import PERSON_RADIUS_M
from msotool.sim.recorder import robot_topics, write_session
from msotool.sim.robot import NO_DRIFT, RADIUS_M
from msotool.sim.scenario import DT_S, SimSession, simulate
from msotool.sim.worlds import WORLDS

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_logs"
TS2 = get_typestore(Stores.ROS2_HUMBLE)


@pytest.fixture(scope="module")
def short_office() -> SimSession:
    return simulate("office3", duration_s=20.0, seed=11)


def _read(path: Path) -> dict[str, list[tuple[int, object]]]:
    """Every message of one recording, deserialised by rosbags alone."""
    out: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([path], default_typestore=TS2) as r:
        for c, t, raw in r.messages():
            out.setdefault(c.topic, []).append((t, r.deserialize(raw, c.msgtype)))
    return out


@pytest.mark.parametrize("name", sorted(WORLDS))
def test_world_is_navigable(name: str) -> None:
    """Starts and people's routes are clear, and all free space is one region a robot can reach."""
    w = WORLDS[name]()
    starts = np.array([s[:2] for s in w.starts])
    assert np.all(w.clearance_m(starts) > INFLATION_M + 0.05)
    for route in w.routes:
        pts = np.vstack([route, route[:1]])
        samples = np.vstack([np.linspace(a, b, 50) for a, b in itertools.pairwise(pts)])
        assert np.all(w.clearance_m(samples) > PERSON_RADIUS_M + 0.1)
    ref = w.reference(0.05)
    trav = ndimage.distance_transform_edt(ref.cells != 100) * ref.resolution > INFLATION_M
    trav &= ref.cells == 0
    labels, _ = ndimage.label(trav)
    r, c = ref.world_to_cell(starts[:, 0], starts[:, 1])
    start_labels = set(labels[r, c].tolist())
    assert len(start_labels) == 1 and 0 not in start_labels
    # nearly all free space is within a robot's reach of the starts' region (the lidar sees the rest)
    reach = ndimage.distance_transform_edt(labels != labels[r[0], c[0]]) * ref.resolution <= INFLATION_M + 0.1
    free = ref.cells == 0
    assert np.count_nonzero(reach & free) > 0.97 * np.count_nonzero(free)


def test_same_seed_same_messages(tmp_path: Path) -> None:
    a = simulate("office3", duration_s=6.0, seed=5)
    b = simulate("office3", duration_s=6.0, seed=5)
    c = simulate("office3", duration_s=6.0, seed=6)
    for name in a.robots:
        ra, rb_, rc = a.robots[name], b.robots[name], c.robots[name]
        np.testing.assert_array_equal(ra.scans, rb_.scans)
        np.testing.assert_array_equal(ra.odom, rb_.odom)
        np.testing.assert_array_equal(ra.gt, rb_.gt)
        assert not np.array_equal(np.nan_to_num(ra.scans, posinf=9), np.nan_to_num(rc.scans, posinf=9))
    write_session(a, tmp_path / "a")
    write_session(b, tmp_path / "b")
    for p in sorted((tmp_path / "a").iterdir()):
        assert p.read_bytes() == (tmp_path / "b" / p.name).read_bytes(), p.name


def _expected_ranges(
    ref_cells: np.ndarray,
    res: float,
    origin: tuple[float, float],
    x: float,
    y: float,
    angles: np.ndarray,
    rmax: float,
) -> np.ndarray:
    """Distance to the first occupied reference cell along each beam, by marching in 1 cm steps."""
    steps = np.arange(0.0, rmax + 0.05, 0.01)
    px = x + np.cos(angles)[:, None] * steps
    py = y + np.sin(angles)[:, None] * steps
    cols = np.floor((px - origin[0]) / res).astype(int)
    rows = np.floor((py - origin[1]) / res).astype(int)
    inside = (rows >= 0) & (rows < ref_cells.shape[0]) & (cols >= 0) & (cols < ref_cells.shape[1])
    occ = np.zeros_like(inside)
    occ[inside] = ref_cells[rows[inside], cols[inside]] == 100
    first = np.where(occ.any(axis=1), np.argmax(occ, axis=1), -1)
    return np.where(first >= 0, steps[np.maximum(first, 0)], np.inf)


def test_scans_match_floor_plan(short_office: SimSession) -> None:
    """Recorded beams agree with a ray cast in the reference map from the ground-truth pose; people and
    other robots can only shorten a beam."""
    s = short_office
    ref = s.reference
    angles = s.lidar.angles
    rng = np.random.default_rng(0)
    agree = total = 0
    for r in s.robots.values():
        idx = np.searchsorted(r.gt_t, r.scan_t)
        for j in rng.choice(len(r.scan_t), size=min(15, len(r.scan_t)), replace=False):
            x, y, yaw = r.gt[idx[j], :3]
            sx, sy = x + s.lidar.offset_x_m * math.cos(yaw), y + s.lidar.offset_x_m * math.sin(yaw)
            beams = rng.choice(angles.size, size=60, replace=False)
            exp = _expected_ranges(
                ref.cells, ref.resolution, ref.origin[:2], sx, sy, yaw + angles[beams], 3.5
            )
            got = r.scans[j, beams].astype(np.float64)
            ok = ~np.isnan(got) & (exp > 0.15) & (exp < 3.4)
            # a beam is never (noticeably) longer than the walls allow
            assert np.all(got[ok] < exp[ok] + 0.08), np.column_stack([got[ok], exp[ok]])[
                got[ok] >= exp[ok] + 0.08
            ]
            agree += int(np.count_nonzero(np.abs(got[ok] - exp[ok]) < 0.08))
            total += int(np.count_nonzero(ok))
            far = np.isnan(exp) | (exp > 3.6)
            assert np.all(np.isinf(got[far & ~np.isnan(got)]) | (got[far & ~np.isnan(got)] < 3.5))
    assert total > 500
    assert agree / total > 0.93


def test_people_appear_in_scans_not_in_reference(short_office: SimSession) -> None:
    """A beam pointing at a visible walker reads the distance to it; the reference is the bare floor plan."""
    s = short_office
    assert s.people
    np.testing.assert_array_equal(s.reference.cells, s.world.reference(0.05).cells)
    checked = 0
    for r in s.robots.values():
        idx = np.searchsorted(r.gt_t, r.scan_t)
        for j, t in enumerate(r.scan_t):
            x, y, yaw = r.gt[idx[j], :3]
            sx, sy = x + s.lidar.offset_x_m * math.cos(yaw), y + s.lidar.offset_x_m * math.sin(yaw)
            for w in s.people:
                px, py = w.position(float(t))
                d = math.hypot(px - sx, py - sy)
                bearing = math.atan2(py - sy, px - sx) - yaw
                beam = round((bearing % (2 * math.pi)) / s.lidar.angle_increment) % s.lidar.beams
                a = yaw + s.lidar.angles[beam]
                wall = _expected_ranges(
                    s.reference.cells,
                    s.reference.resolution,
                    s.reference.origin[:2],
                    sx,
                    sy,
                    np.array([a]),
                    3.5,
                )[0]
                if PERSON_RADIUS_M + 0.2 < d < 3.0 and wall > d + 0.5 and np.isfinite(r.scans[j, beam]):
                    # the beam passes within half a degree of the centre: it hits the near side of the disc
                    # (or something nearer, e.g. another robot)
                    got = float(r.scans[j, beam])
                    assert got < d - PERSON_RADIUS_M + 0.06
                    checked += abs(got - (d - PERSON_RADIUS_M)) < 0.06
    assert checked >= 5


def _poses(msgs: list[tuple[int, object]]) -> tuple[np.ndarray, np.ndarray]:
    """Log times (ns) and planar poses of nav_msgs/Odometry messages."""
    rows = []
    for _, m in msgs:
        p = m.pose.pose  # type: ignore[attr-defined]
        rows.append((p.position.x, p.position.y, 2 * math.atan2(p.orientation.z, p.orientation.w)))
    return np.array([t for t, _ in msgs], dtype=np.int64), np.array(rows)


def test_odometry_drift_as_configured(tmp_path: Path) -> None:
    """From the written MCAP, read by rosbags: the drift-free robot's odometry is its true motion; the others
    show their configured scale error and yaw bias."""
    sess = simulate("office3", duration_s=30.0, seed=2)
    write_session(sess, tmp_path)
    truth = yaml.safe_load((tmp_path / "simulation.yaml").read_text())["robots"]
    seen_drift_free = seen_drifting = False
    for name, r in sess.robots.items():
        msgs = _read(tmp_path / f"{name}.mcap")
        od_t, od = _poses(msgs[f"/{name}/odom"])
        gt_t, gt = _poses(msgs[f"/{name}/ground_truth"])
        at = np.searchsorted(od_t, gt_t)  # odometry at the (10 Hz) ground-truth stamps
        assert np.array_equal(od_t[at], gt_t)
        od = od[at]
        x0, y0, yaw0 = r.initial_pose
        c, s_ = math.cos(yaw0), math.sin(yaw0)
        od_w = np.column_stack(
            [x0 + c * od[:, 0] - s_ * od[:, 1], y0 + s_ * od[:, 0] + c * od[:, 1], od[:, 2] + yaw0]
        )
        cfg = truth[name]["odometry_error"]
        err = np.hypot(*(od_w[:, :2] - gt[:, :2]).T)
        if cfg["drift_free"]:
            assert r.profile == NO_DRIFT
            assert err.max() < 1e-6
            seen_drift_free = True
            continue
        seen_drifting = True
        slip = np.zeros(len(gt), dtype=bool)
        t = (gt_t - sess.t0_ns) * 1e-9
        for a, b in truth[name]["slips_s"]:
            slip |= (t >= a - 2 * DT_S) & (t <= b + 2 * DT_S)
        ds_gt = np.hypot(*np.diff(gt[:, :2], axis=0).T)
        ds_od = np.hypot(*np.diff(od[:, :2], axis=0).T)
        dyaw_gt = wrap_angle(np.diff(gt[:, 2]))
        dyaw_od = wrap_angle(np.diff(od[:, 2]))
        use = ~slip[1:] & ~slip[:-1] & (ds_gt > 1e-3)
        assert use.sum() > 50
        scale = ds_od[use].sum() / ds_gt[use].sum() - 1.0
        assert abs(scale - cfg["scale"]) < 0.005
        bias = np.degrees(np.mean((dyaw_od[use] - dyaw_gt[use]) / np.diff(t)[use]))
        assert abs(bias - cfg["yaw_bias_deg_per_s"]) < 0.15 * abs(cfg["yaw_bias_deg_per_s"]) + 0.05
        assert err[-1] > 0.05  # the drift is visible in the position
    assert seen_drift_free and seen_drifting


def test_other_formats_read_back(tmp_path: Path) -> None:
    sess = simulate("office3", robots=2, duration_s=4.0, seed=1)
    counts = {}
    for fmt in ("mcap", "rosbag2", "rosbag1"):
        paths = write_session(sess, tmp_path / fmt, fmt=fmt)
        for p in paths:
            msgs = _read(p)
            name = p.stem if fmt != "rosbag2" else p.name
            assert set(msgs) == set(robot_topics(name))
            counts[(fmt, name)] = {k: len(v) for k, v in msgs.items()}
            scan = msgs[f"/{name}/scan"][3][1]
            np.testing.assert_array_equal(np.asarray(scan.ranges), sess.robots[name].scans[3])  # type: ignore[attr-defined]
            t, first = msgs[f"/{name}/odom"][0]
            assert first.header.stamp.sec * 10**9 + first.header.stamp.nanosec == t  # type: ignore[attr-defined]
    for name in sess.robots:
        assert counts[("mcap", name)] == counts[("rosbag2", name)] == counts[("rosbag1", name)]


def test_cli_simulate(tmp_path: Path) -> None:
    runner = CliRunner()
    res = runner.invoke(
        main, ["simulate", "office", "--robots", "2", "--duration", "3", "-o", str(tmp_path / "s")]
    )
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (tmp_path / "s").glob("*.mcap")) == ["tb3_0.mcap", "tb3_1.mcap"]
    res = runner.invoke(main, ["simulate", "nowhere", "-o", str(tmp_path / "x")])
    assert res.exit_code == 2 and "unknown scenario" in res.output
    res = runner.invoke(main, ["simulate", "office", "--duration", "3", "-o", str(tmp_path / "s")])
    assert res.exit_code == 2  # not empty


SESSIONS = {"office3": 3, "office5": 5, "building7": 7}


@pytest.mark.parametrize("session", sorted(SESSIONS))
def test_sample_log(session: str) -> None:
    """Each shipped session: rosbags reads every recording with the documented topics and types; sidecars
    agree with the recordings (failures end them, late joins start them, initial poses are the first
    ground-truth poses)."""
    folder = SAMPLES / session
    if not folder.is_dir():
        pytest.skip(f"{folder} not generated (see sample_logs/README.md)")
    files = sorted(folder.glob("*.mcap"))
    assert len(files) == SESSIONS[session]
    net = load_dropouts(folder / "dropouts.yaml")
    poses = load_initial_poses(folder / "initial_poses.yaml")
    ref = load_map(folder / "reference.yaml")
    assert ref.known_cells > 0 and set(poses) == {f.stem for f in files}
    sim = yaml.safe_load((folder / "simulation.yaml").read_text())
    t0, duration = sim["start_ns"], sim["duration_s"]
    spans = {}
    for f in files:
        name = f.stem
        with AnyReader([f], default_typestore=TS2) as r:
            types = {c.topic: c.msgtype for c in r.connections}
            assert types == robot_topics(name)
            assert all(c.msgcount > 0 for c in r.connections)
            spans[name] = ((r.start_time - t0) * 1e-9, (r.end_time - t0) * 1e-9)
            gt = [c for c in r.connections if c.topic.endswith("ground_truth")]
            _, stamp, raw = next(r.messages(connections=gt))
            m = r.deserialize(raw, gt[0].msgtype)
            yaw = 2 * math.atan2(m.pose.pose.orientation.z, m.pose.pose.orientation.w)
            x, y, yaw0 = poses[name]
            assert abs(m.pose.pose.position.x - x) < 1e-9 and abs(m.pose.pose.position.y - y) < 1e-9
            assert abs(wrap_angle(yaw - yaw0)) < 1e-6
            assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == stamp
    assert min(a for a, _ in spans.values()) == 0.0
    for name, (a, b) in spans.items():
        assert abs(a - net.joins.get(name, 0.0)) < 1e-6
        end = net.failures.get(name, duration)
        assert end - DT_S - 1e-6 <= b <= end + 1e-6
    assert "tb3_0" in net.failures  # the master fails
    assert len(net.failures) >= 2 and net.outages
    if SESSIONS[session] >= 5:
        assert net.joins
    assert len({round(p[2], 3) for p in poses.values()}) == len(poses)  # different headings


def test_sample_logs_size() -> None:
    if not SAMPLES.is_dir():
        pytest.skip("sample_logs/ not generated")
    total = sum(p.stat().st_size for p in SAMPLES.rglob("*") if p.is_file())
    assert total <= 25 * 1024 * 1024


def _map_agreement(sess: SimSession, name: str) -> float:
    """Share of the occupied cells of a robot's last recorded map that lie on (within 2 cells of) a wall of
    the reference, once placed in the world at the robot's initial pose."""
    r = sess.robots[name]
    grid = r.maps[-1][1]
    rows, cols = np.nonzero(grid.cells == 100)
    mx = grid.origin[0] + (cols + 0.5) * grid.resolution
    my = grid.origin[1] + (rows + 0.5) * grid.resolution
    x0, y0, yaw0 = r.initial_pose
    wx = x0 + math.cos(yaw0) * mx - math.sin(yaw0) * my
    wy = y0 + math.sin(yaw0) * mx + math.cos(yaw0) * my
    ref = sess.reference
    near_wall = ndimage.binary_dilation(ref.cells == 100, iterations=2)
    rr, cc = ref.world_to_cell(wx, wy)
    inside = (rr >= 0) & (rr < ref.height) & (cc >= 0) & (cc < ref.width)
    return float(np.mean(inside & near_wall[np.clip(rr, 0, ref.height - 1), np.clip(cc, 0, ref.width - 1)]))


def test_recorded_maps_fit_the_floor_plan(short_office: SimSession) -> None:
    """SLAM-like /map grids line up with the reference; built from drifting odometry they do not."""
    for name, r in short_office.robots.items():
        assert len(r.maps) >= int(r.end_s - r.start_s)  # about 1 Hz
        assert _map_agreement(short_office, name) > 0.95
        sizes = {m.cells.shape for _, m in r.maps}
        assert len(sizes) > 1  # the map grows
    drifting = simulate("office3", duration_s=20.0, seed=11, map_poses="odom")
    assert _map_agreement(drifting, "tb3_1") > 0.95  # drift-free odometry: still right
    for name in ("tb3_0", "tb3_2"):
        assert _map_agreement(drifting, name) < _map_agreement(short_office, name) - 0.1


def test_robots_stay_clear_of_walls(short_office: SimSession) -> None:
    for r in short_office.robots.values():
        assert np.all(short_office.world.clearance_m(r.gt[:, :2]) >= RADIUS_M)


def _beam_range(s: SimSession, x: float, y: float, yaw: float, angle: float) -> float:
    """The floor plan's range along one beam of a lidar whose base is at (x, y, yaw)."""
    sx, sy = x + s.lidar.offset_x_m * math.cos(yaw), y + s.lidar.offset_x_m * math.sin(yaw)
    ref = s.reference
    return float(
        _expected_ranges(ref.cells, ref.resolution, ref.origin[:2], sx, sy, np.array([yaw + angle]), 3.5)[0]
    )


def test_a_sweeping_lidar_takes_its_beams_along_the_path(tmp_path: Path) -> None:
    """With ``sweep`` an LDS-01 takes its 360 beams over the 0.2 s of a turn of its head, from the scan's
    stamp on: each beam agrees with the floor plan seen from where the robot was at that beam's time, and a
    turning robot's scan does not agree with it seen from the stamp's pose alone."""
    s = simulate("office3", duration_s=20.0, seed=11, sweep=True)
    assert s.lidar.sweep_s == pytest.approx(0.2)
    angles, dt = s.lidar.angles, s.lidar.time_increment_s
    rng = np.random.default_rng(0)
    along = at_stamp = total = 0
    for r in s.robots.values():
        unwrapped = np.column_stack([r.gt[:, 0], r.gt[:, 1], np.unwrap(r.gt[:, 2])])

        def pose(t: float, truth: np.ndarray = unwrapped, stamps: np.ndarray = r.gt_t) -> list[float]:
            return [float(np.interp(t, stamps, truth[:, k])) for k in range(3)]

        turning = np.flatnonzero(np.abs(np.interp(r.scan_t, r.gt_t, r.gt[:, 4])) > 1.0)
        for j in rng.choice(turning, size=min(8, len(turning)), replace=False):
            for b in rng.choice(angles.size, size=60, replace=False):
                got = float(r.scans[j, b])
                expected = _beam_range(s, *pose(r.scan_t[j] + b * dt), angles[b])
                if np.isnan(got) or not 0.15 < expected < 3.4:
                    continue
                total += 1
                along += int(abs(got - expected) < 0.08)
                at_stamp += int(abs(got - _beam_range(s, *pose(r.scan_t[j]), angles[b])) < 0.08)
    assert total > 300
    assert along / total > 0.9, (along / total, at_stamp / total, total)
    assert at_stamp / total < 0.6  # 0.98 against 0.42 at seed 11
    write_session(s, tmp_path)
    from msotool.io.recordings import open_session

    scans = open_session([str(tmp_path)]).robots["tb3_0"].scans
    assert scans is not None and scans.time_increment_s == pytest.approx(0.2 / 360)
    assert yaml.safe_load((tmp_path / "simulation.yaml").read_text())["lidar"]["sweep_s"] == pytest.approx(
        0.2
    )
