"""The compiled kernels (msotool/acquisition/_compiled.py) against the numpy code they replaced
(tests/naive_kernels.py), on the searches, scans and local maps of a real recording (sample_logs/office3):
the same bits, or, for ICP's normal equations (summed in another order than BLAS's), to 1e-9."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import naive_kernels as naive
import numpy as np
import pytest
from acquisition_helpers import raycast
from scipy.spatial import cKDTree

from msotool import config, se2
from msotool.acquisition import correlative, kernels, laser_odometry
from msotool.acquisition.correlative import yaw_step
from msotool.acquisition.submap import NORMAL_HALF, PointIndex
from msotool.io.recordings import open_session

SESSION = Path(__file__).resolve().parents[1] / "sample_logs" / "office3"


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.fixture(scope="module")
def captured() -> dict[str, list]:
    """The first 250 scans of tb3_1 registered: every search's and ICP's inputs, and the scans."""
    settings = config.for_run([str(SESSION)], files=[], overrides=[])
    log = open_session([str(SESSION)], settings).robots["tb3_1"]
    out: dict[str, list] = {"search": [], "icp": []}
    search, icp = laser_odometry.search, laser_odometry.icp

    def spy_search(field, points, guess, window):  # type: ignore[no-untyped-def]
        out["search"].append((field, points, guess.copy(), window))
        return search(field, points, guess, window)

    def spy_icp(local_map, scan, init, guess, sm):  # type: ignore[no-untyped-def]
        _, mxy, mnor = local_map.tree()
        out["icp"].append((mxy, mnor, scan.xy, init.copy()))
        return icp(local_map, scan, init, guess, sm)

    mp = pytest.MonkeyPatch()
    mp.setattr(laser_odometry, "search", spy_search)
    mp.setattr(laser_odometry, "icp", spy_icp)
    try:
        scans = log.scans
        assert scans is not None
        order = np.arange(250)
        laser_odometry.laser_odometry(
            scans, order, (0.0, 0.0, 0.0), settings.acquisition.scanmatch, 0.05, None, Counter()
        )
    finally:
        mp.undo()
    out["scans"] = [(np.asarray(scans.ranges[i], np.float64), scans.angles, scans.range_min) for i in order]
    assert len(out["search"]) > 200 and len(out["icp"]) > 200
    return out


@pytest.mark.parametrize("n", [*range(1, 140), 239, 240, 241, 463, 464, 465, 911, 912, 913, 1000, 5000])
def test_pairwise_sum_is_numpys(n: int) -> None:
    a = (np.random.default_rng(n).random((4, n)) ** 3).astype(np.float32)
    ref = a.sum(axis=-1)  # a reduction along the last axis, as the correlative search's
    for k in range(4):
        got = np.float32(np.float32(0.0) + kernels._pairwise_sum32(np.ascontiguousarray(a[k]), 0, n))
        assert got.tobytes() == ref[k].tobytes()


def test_search_is_the_numpy_search(captured: dict[str, list]) -> None:
    checked = 0
    for field, points, guess, window in captured["search"][::2]:
        step = yaw_step(points, field.resolution_m)
        # the windows laser odometry searches, and a wide one (many coarse candidates, many yaws)
        for lin, ang in ((window.linear_m, window.angular_rad), (1.0, 0.4)):
            ref = naive.search_window(field, points, guess, lin, ang, step)
            got = correlative._search(field, points, guess, lin, ang, step)
            assert same_bits(got.pose, ref.pose) and got.score == ref.score
            checked += 1
    assert checked > 200


def test_beam_normals_are_the_numpy_normals(captured: dict[str, list]) -> None:
    for ranges, angles, rmin in captured["scans"]:
        ok = np.isfinite(ranges) & (ranges >= rmin) & (ranges <= 3.5)
        r = np.where(ok, ranges, 0.0)
        xy = np.column_stack([0.05 + r * np.cos(angles), -0.02 + r * np.sin(angles)])
        assert same_bits(kernels.beam_normals(xy, ok, r, NORMAL_HALF), naive.beam_normals(xy, ok, r))


@pytest.mark.parametrize("beams", [3, 5, 6, 90, 360])
def test_beam_normals_edge_cases(beams: int) -> None:
    """Synthetic scans: exact axis-aligned walls (zero scatter terms), no-returns, NaN, short scans."""
    angles = np.linspace(-np.pi, np.pi, beams, endpoint=False)
    ranges = raycast(np.array([6.0, 4.5, 0.0]), angles)
    ranges[::7] = np.nan
    ok = np.isfinite(ranges)
    r = np.where(ok, ranges, 0.0)
    for xy in (
        np.column_stack([r * np.cos(angles), r * np.sin(angles)]),
        np.column_stack([r, np.ones(beams)]),
    ):
        got = kernels.beam_normals(xy, ok, r, NORMAL_HALF)
        assert same_bits(got, naive.beam_normals(xy, ok, r))
    assert beams < 90 or np.isfinite(got).any()  # the walls of the dense scans are fitted


def test_point_index_answers_as_cKDTree(captured: dict[str, list]) -> None:
    for mxy, _, scan_xy, init in captured["icp"][::3]:
        tree, index = cKDTree(mxy), PointIndex(mxy, 0.1)
        p = se2.transform_points(init, scan_xy)
        far = p + np.array([50.0, -3.0])  # outside the grid: none found
        for bound in (0.3, 0.15, 0.05):
            for q in (p, far):
                d_ref, j_ref = tree.query(q, distance_upper_bound=bound)
                d, j = index.query(q, distance_upper_bound=bound)
                assert same_bits(d, d_ref) and same_bits(j, j_ref.astype(np.int64))
    d, j = PointIndex(np.zeros((0, 2)), 0.1).query(np.ones((3, 2)), 0.3)
    assert np.isinf(d).all() and (j == 0).all()


def test_normal_equations_match_numpys(captured: dict[str, list]) -> None:
    for mxy, mnor, scan_xy, init in captured["icp"]:
        p = se2.transform_points(init, scan_xy)
        d, j = cKDTree(mxy).query(p, distance_upper_bound=0.3)
        ok = np.isfinite(d)
        q, n, pk = mxy[j[ok]], mnor[j[ok]], p[ok]
        r = np.einsum("ij,ij->i", n, pk - q)
        jac = np.column_stack(
            [n[:, 0], n[:, 1], n[:, 1] * (pk[:, 0] - init[0]) - n[:, 0] * (pk[:, 1] - init[1])]
        )
        w = np.minimum(1.0, laser_odometry.HUBER_M / np.maximum(np.abs(r), 1e-12))
        hess, grad = (jac * w[:, None]).T @ jac, (jac * w[:, None]).T @ r
        got = kernels.point_to_line(p, j, ok, mxy, mnor, init, laser_odometry.HUBER_M)
        assert same_bits(got[0], r) and same_bits(got[1], w) and same_bits(got[2], pk)
        scale = max(float(np.abs(hess).max()), 1e-300)
        np.testing.assert_allclose(got[3], hess, rtol=1e-9, atol=1e-9 * scale)
        np.testing.assert_allclose(
            got[4], grad, rtol=1e-9, atol=1e-9 * max(float(np.abs(grad).max()), 1e-300)
        )


def test_icp_iterations_are_the_python_loop(captured: dict[str, list]) -> None:
    """The compiled ICP loop moves, associates and solves as the Python loop did, bit for bit."""
    sm = config.AcquisitionSettings().scanmatch
    args = (laser_odometry.ICP_ITERATIONS, laser_odometry.CONVERGED, laser_odometry.HUBER_M, sm.min_inliers)
    failed: Counter[tuple[bool, float]] = Counter()
    for mxy, mnor, scan_xy, init in captured["icp"]:
        for start in (init, init + np.array([0.12, -0.08, 0.05])):  # and from farther, fewer matched
            for bounds in ((sm.max_correspondence_m, 0.1), (0.04, 0.02)):
                ref = naive.icp_iterations(scan_xy, start, mxy, mnor, bounds, *args)
                index = PointIndex(mxy, 0.1).index
                got = kernels.icp_iterations(scan_xy, start.copy(), mxy, index, mnor, bounds, *args)
                assert got[0] == ref[0] and got[2] == ref[2]
                for a, b in zip(got[1:], ref[1:], strict=True):
                    assert not isinstance(a, np.ndarray) or same_bits(a, b)
                failed[start is init, bounds[0]] += not got[0]
                if got[0]:  # and the covariance's sums over the matches
                    x, r, w, pk = got[1], got[3], got[4], got[5]
                    ref_sums = (np.mean(np.sum((pk - x[:2]) ** 2, axis=1)), np.sum(w * r * r), np.sum(w))
                    sums = kernels.residual_moments(pk, x, r, w)
                    assert np.array(sums).tobytes() == np.array(ref_sums).tobytes()
    # both ends: converged, and too few matched (the first scan's local map is small; from 0.15 m off, a
    # 4 cm bound matches too few points of most scans)
    n = len(captured["icp"])
    assert 0 < failed[True, sm.max_correspondence_m] < n and 0 < failed[True, 0.04] < failed[False, 0.04] < n


def test_field_score_is_numpys(captured: dict[str, list]) -> None:
    """On the searches' fields and points, at the searched pose and off it (and off the field)."""
    rng = np.random.default_rng(5)
    for field, points, guess, _ in captured["search"]:
        for pose in (guess, guess + rng.normal(0, [0.3, 0.3, 0.2]), guess + np.array([40.0, 0.0, 1.0])):
            got = laser_odometry.field_score(field, points, pose)
            assert np.float64(got).tobytes() == np.float64(naive.field_score(field, points, pose)).tobytes()
    field = captured["search"][0][0]
    for n in (1, 7, 8, 127, 128, 129, 1000, 3000):  # every branch of numpy's pairwise sum
        pts = rng.normal(0, 2, (n, 2))
        assert laser_odometry.field_score(field, pts, guess) == naive.field_score(field, pts, guess)


def test_percentile95_is_numpys() -> None:
    rng = np.random.default_rng(3)
    for n in range(1, 400):
        v = rng.random(n) * rng.choice([1e-3, 1.0, 30.0])
        v[: n // 5] = v[0]  # repeated values
        assert np.float64(correlative.percentile95(v)).tobytes() == np.float64(np.percentile(v, 95)).tobytes()


def test_numba_and_gtsam_are_loaded_only_where_used() -> None:
    """The main process of a run with workers imports the pipeline but never calls a kernel nor builds a
    pose graph."""
    code = (
        "import sys, numpy as np, msotool.pipeline\n"
        "print('numba' in sys.modules, 'gtsam' in sys.modules)\n"
        "from msotool import pose_graph\nfrom msotool.acquisition import kernels\n"
        "kernels.beam_normals\n"
        "pose_graph.solve(np.zeros((1, 3)), [], [])\n"
        "print('numba' in sys.modules, 'gtsam' in sys.modules)\n"
    )
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, check=True)
    assert out.stdout.split() == ["False", "False", "True", "True"]


def test_the_workers_preload_the_kernels() -> None:
    """The fork server (msotool.workers, which imports nothing of msotool's) names the kernels' module,
    and GTSAM, which the pose graph imports only when it builds one."""
    from msotool import workers

    assert kernels.COMPILED in workers.PRELOAD
    assert "gtsam" in workers.PRELOAD
