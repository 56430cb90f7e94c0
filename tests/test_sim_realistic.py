"""Realistic simulation: lidar models, glass and chair legs, scan rates, logging by distance, wheel stalls and
yaw glitches, and a SICK-lidar campus session that `msotool run` must handle (EKF beats drifting wheels)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from msotool.cli import main
from msotool.se2 import wrap as wrap_angle
from msotool.sim.lidar import LIDARS, cast_glass, cast_rays, measure
from msotool.sim.recorder import write_session
from msotool.sim.scenario import DT_S, simulate
from msotool.sim.worlds import campus

ROOT = Path(__file__).resolve().parents[1]
TS2 = get_typestore(Stores.ROS2_HUMBLE)


def _scans(path: Path, topic: str) -> list[tuple[int, object]]:
    with AnyReader([path], default_typestore=TS2) as r:
        conns = [c for c in r.connections if c.topic == topic]
        return [(t, r.deserialize(raw, c.msgtype)) for c, t, raw in r.messages(connections=conns)]


@pytest.mark.parametrize(
    ("name", "beams", "first_deg", "last_deg", "step_deg"),
    [("lds01", 360, 0.0, 359.0, 1.0), ("sick", 361, -90.0, 90.0, 0.5), ("hokuyo", 1081, -135.0, 135.0, 0.25)],
)
def test_lidar_models(name: str, beams: int, first_deg: float, last_deg: float, step_deg: float) -> None:
    spec = LIDARS[name]
    a = np.degrees(spec.angles)
    assert spec.beams == a.size == beams
    assert a[0] == pytest.approx(first_deg) and a[-1] == pytest.approx(last_deg)
    assert np.degrees(spec.angle_increment) == pytest.approx(step_deg)


def test_sick_fades_beyond_30_m_and_never_returns_nan() -> None:
    """Targets beyond the SICK's reliable 30 m return less and less often (+inf: no return), never NaN;
    ranges come in centimetre steps."""
    spec = LIDARS["sick"]
    rng = np.random.default_rng(0)
    true = np.repeat([10.0, 40.0, 70.0, 90.0], 4000)
    r = measure(true, spec, rng).astype(np.float64).reshape(4, -1)
    returned = np.isfinite(r).mean(axis=1)
    assert returned[0] == 1.0 and 0.7 < returned[1] < 0.9 and 0.1 < returned[2] < 0.3 and returned[3] == 0
    assert not np.isnan(r).any() and np.all(r[~np.isfinite(r)] == np.inf)
    fin = r[np.isfinite(r)]
    assert np.allclose(fin * 100, np.round(fin * 100), atol=1e-3)
    assert abs(float(np.std(r[0])) - spec.sigma_m) < 0.002


def test_glass_returns_only_near_normal_incidence() -> None:
    pane = np.array([[5.0, -5.0, 5.05, 5.0]])
    angles = np.radians([0.0, 5.0, 20.0, 45.0])
    dirs = np.column_stack([np.cos(angles), np.sin(angles)])
    dist, returns = cast_glass(np.zeros(2), dirs, pane, 30.0)
    np.testing.assert_allclose(dist, 5.0 / np.cos(angles))
    assert returns.tolist() == [True, True, False, False]
    # a wall behind the glass: what the oblique beams see instead
    wall = np.array([[8.0, -20.0, 8.1, 20.0]])
    behind = cast_rays(np.zeros(2), dirs, wall, np.zeros((0, 2)), np.zeros(0), 30.0)
    np.testing.assert_allclose(behind, 8.0 / np.cos(angles))


def test_campus_world_has_clutter_glass_and_long_corridors() -> None:
    """Glass panes and chair legs are obstacles of the floor plan (the reference map and the bumpers know
    them); the corridors are longer than the SICK's reliable range."""
    w = campus()
    assert w.width_m * w.height_m >= 2000 and w.glass.shape[0] >= 4 and w.legs.shape[0] >= 100
    ref = w.reference(0.05)
    for x0, y0, x1, y1 in w.glass:
        r, c = ref.world_to_cell(np.array([(x0 + x1) / 2]), np.array([(y0 + y1) / 2]))
        assert ref.cells[r[0], c[0]] == 100
    lr, lc = ref.world_to_cell(w.legs[:, 0], w.legs[:, 1])
    assert np.all(ref.cells[lr, lc] == 100)
    assert np.all(w.clearance_m(w.legs[:, :2]) == 0.0)
    # looking east down the south corridor from the first start: the far wall is beyond 30 m
    x, y, _ = w.starts[0]
    far = cast_rays(np.array([x, y]), np.array([[1.0, 0.0]]), w.boxes, w.legs[:, :2], w.legs[:, 2], 80.0)
    assert far[0] > LIDARS["sick"].reliable_m


def test_campus_scans_in_the_recording(tmp_path: Path) -> None:
    """A SICK session's scans as recorded: 180° at 0.5°, 80 m declared, returns beyond an LDS-01's 3.5 m
    (down the corridor), no-returns as +inf and no NaN; people, glass and legs do not break the recording."""
    sess = simulate("campus", robots=1, duration_s=4.0)
    write_session(sess, tmp_path)
    msgs = _scans(tmp_path / "tb3_0.mcap", "/tb3_0/scan")
    assert len(msgs) == 21  # 5 Hz, 0..4 s
    m = msgs[0][1]
    assert m.angle_min == pytest.approx(-math.pi / 2) and m.angle_max == pytest.approx(math.pi / 2)  # type: ignore[attr-defined]
    assert m.range_max == 80.0 and m.scan_time == pytest.approx(0.2)  # type: ignore[attr-defined]
    r = np.array([np.asarray(mm.ranges) for _, mm in msgs], dtype=np.float64)  # type: ignore[attr-defined]
    assert r.shape[1] == 361 and not np.isnan(r).any()
    assert np.nanmax(np.where(np.isfinite(r), r, np.nan)) > 20.0
    assert np.all(r[np.isfinite(r)] <= 80.0)
    doc = yaml.safe_load((tmp_path / "simulation.yaml").read_text())
    assert doc["lidar"]["model"] == "sick" and doc["lidar"]["rate_hz"] == 5.0


@pytest.mark.parametrize("rate", [1.0, 8.0, 40.0])
def test_scan_rates(rate: float) -> None:
    """Scans are stamped every 1/rate s (also between the 20 Hz steps), each seen from the true pose at its
    stamp: nearly every beam reads what the walls give from the ground truth interpolated there (the 10 Hz
    ground truth is interpolated, so beams grazing an edge may differ)."""
    sess = simulate("office", robots=1, duration_s=4.0, seed=3, lidar="hokuyo", scan_rate_hz=rate)
    r = sess.robots["tb3_0"]
    np.testing.assert_allclose(r.scan_t, np.arange(r.scan_t.size) / rate, atol=1e-6)
    assert r.scan_t.size == math.floor(4.0 * rate + 1e-9) + 1
    assert r.scans.shape[1] == 1081
    lid = sess.lidar
    for j in range(0, r.scan_t.size, max(1, r.scan_t.size // 6)):
        t = r.scan_t[j]
        x, y = (np.interp(t, r.gt_t, r.gt[:, k]) for k in (0, 1))
        yaw = float(np.interp(t, r.gt_t, np.unwrap(r.gt[:, 2])))
        sx, sy = x + lid.offset_x_m * math.cos(yaw), y + lid.offset_x_m * math.sin(yaw)
        a = yaw + lid.angles
        walls = cast_rays(
            np.array([sx, sy]),
            np.column_stack([np.cos(a), np.sin(a)]),
            sess.world.boxes,
            np.zeros((0, 2)),
            np.zeros(0),
            lid.range_max_m,
        )
        got = r.scans[j].astype(np.float64)
        ok = np.isfinite(got) & np.isfinite(walls)
        assert np.mean(got[ok] > walls[ok] + 0.06) < 0.05
        assert np.mean(np.abs(got[ok] - walls[ok]) < 0.05) > 0.85


def test_log_every_m(tmp_path: Path) -> None:
    """Logging by distance: a scan and its odometry only after 0.5 m of travel by odometry, as CARMEN
    loggers do; both share their stamps in the recording; ground truth stays at 10 Hz."""
    sess = simulate("office", robots=1, duration_s=40.0, seed=3, log_every_m=0.5)
    r = sess.robots["tb3_0"]
    np.testing.assert_array_equal(r.odom_t, r.scan_t)
    step = np.hypot(*np.diff(r.odom[:, :2], axis=0).T)
    assert r.scan_t.size >= 5
    assert np.all(step >= 0.5) and np.all(step < 0.5 + 0.25 * 0.2 + 0.01)  # at most one scan's motion more
    assert np.all(np.diff(r.scan_t) >= 0.5 / 0.25 - 1e-6)  # 0.22 m/s: 0.5 m take over 2 s
    write_session(sess, tmp_path)
    odom = _scans(tmp_path / "tb3_0.mcap", "/tb3_0/odom")
    scans = _scans(tmp_path / "tb3_0.mcap", "/tb3_0/scan")
    assert [t for t, _ in odom] == [t for t, _ in scans]
    assert len(_scans(tmp_path / "tb3_0.mcap", "/tb3_0/ground_truth")) == round(40.0 / 0.1) + 1
    assert yaml.safe_load((tmp_path / "simulation.yaml").read_text())["lidar"]["log_every_m"] == 0.5


def test_stalls_and_yaw_glitches() -> None:
    """A stall: the odometry stands still while the robot moves, then catches the missed motion up in one
    step; a glitch: one step of the odometry's yaw the robot never turned. Without faults, neither."""
    sess = simulate("office", robots=1, duration_s=40.0, seed=25, faults=True)
    r = sess.robots["tb3_0"]
    assert r.stalls.shape[0] >= 1 and r.glitches.shape[0] >= 1
    od, gt = r.odom, r.gt
    gt_at = np.column_stack([np.interp(r.odom_t, r.gt_t, gt[:, k]) for k in (0, 1)])
    for a, b in r.stalls:
        inside = (r.odom_t > a + DT_S) & (r.odom_t <= b)
        assert np.ptp(od[inside, 0]) == 0.0 and np.ptp(od[inside, 1]) == 0.0
        moved = float(np.hypot(*(gt_at[inside][-1] - gt_at[inside][0])))
        after = int(np.flatnonzero(r.odom_t > b)[0])
        jump = float(np.hypot(*(od[after + 1, :2] - od[after, :2])))  # the catch-up step
        if moved > 0.05:
            assert jump > 0.8 * moved
    for t, step in r.glitches:
        k = int(np.flatnonzero(r.odom_t > t)[0])  # the first row after the glitch
        dyaw_od = wrap_angle(od[k, 2] - od[k - 1, 2])
        dyaw_gt = wrap_angle(
            np.interp(r.odom_t[k], r.gt_t, np.unwrap(gt[:, 2]))
            - np.interp(r.odom_t[k - 1], r.gt_t, np.unwrap(gt[:, 2]))
        )
        assert abs(dyaw_od - dyaw_gt - step) < 0.02
        assert math.radians(30) <= abs(step) <= math.radians(85)
    plain = simulate("office", robots=1, duration_s=5.0, seed=25)
    assert plain.robots["tb3_0"].stalls.size == plain.robots["tb3_0"].glitches.size == 0


def test_sample_scenarios_unchanged(tmp_path: Path) -> None:
    """The new models leave the shipped sessions' scenarios as they were: office3 simulated again is the
    shipped folder byte for byte (recordings and sidecars)."""
    folder = ROOT / "sample_logs" / "office3"
    if not folder.is_dir():
        pytest.skip(f"{folder} not generated (see sample_logs/README.md)")
    write_session(simulate("office3"), tmp_path)
    shipped = sorted(p.name for p in folder.iterdir())
    assert shipped == sorted(p.name for p in tmp_path.iterdir() if p.name != ".msotool-output")
    for name in shipped:
        assert (tmp_path / name).read_bytes() == (folder / name).read_bytes(), name


def test_cli_simulate_options(tmp_path: Path) -> None:
    runner = CliRunner()
    args = ["simulate", "office", "--robots", "1", "--duration", "2", "--lidar", "sick", "--scan-rate", "10"]
    res = runner.invoke(main, [*args, "-o", str(tmp_path / "s")])
    assert res.exit_code == 0, res.output
    doc = yaml.safe_load((tmp_path / "s" / "simulation.yaml").read_text())
    assert doc["lidar"]["model"] == "sick" and doc["lidar"]["rate_hz"] == 10.0
    for bad, words in (
        (["--scan-rate", "50"], "--scan-rate must be 1..40 Hz"),
        (["--scan-rate", "0.5"], "--scan-rate must be 1..40 Hz"),
        (["--log-every-m", "0"], "--log-every-m must be a positive distance"),
        (["--lidar", "velodyne"], "Invalid value"),
    ):
        res = runner.invoke(main, ["simulate", "office", "--duration", "2", *bad, "-o", str(tmp_path / "x")])
        assert res.exit_code == 2 and words in res.output, res.output


def test_campus_sick_session_ekf_beats_drifting_wheels(tmp_path: Path) -> None:
    """A SICK LMS in a 60 x 40 m building with glass, chairs and 60 m corridors, wheels that drift, slip,
    stall and glitch (seed 26: tb3_0 slips, stalls and turns 34° it never turned): every ATE is computed and
    the EKF is within 0.6 x the drifting wheels' ATE."""
    sim = tmp_path / "campus"
    cmd = [sys.executable, "-m", "msotool", "-q"]
    args = ["simulate", "campus", "--robots", "2", "--duration", "60", "--seed", "26", "-o", str(sim)]
    proc = subprocess.run([*cmd, *args], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    truth = yaml.safe_load((sim / "simulation.yaml").read_text())
    assert truth["lidar"]["model"] == "sick" and truth["robots"]["tb3_0"]["yaw_glitches"]
    out = tmp_path / "run"
    proc = subprocess.run([*cmd, "run", str(sim), "-o", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    robots = json.loads((out / "report.json").read_text())["robots"]
    drifting = 0
    for name, r in robots.items():
        ate = r["ate_m"]
        assert all(ate.get(k) is not None for k in ("odom", "laser", "ekf")), (name, ate)
        if ate["odom"] > 0.2:
            drifting += 1
            assert ate["ekf"] <= 0.6 * ate["odom"], (name, ate)
    assert drifting >= 1
