"""The numpy implementations the compiled kernels of msotool/acquisition/kernels.py replaced, kept as
their references: tests/test_kernels.py asserts the kernels give the same bits, bench/bench_kernels.py
times both."""

from __future__ import annotations

import math

import numpy as np

from msotool.acquisition.correlative import PRIOR_WIDTH, Correlation
from msotool.acquisition.submap import BLOCK, NORMAL_HALF, LikelihoodField

BATCH = 64  # coarse candidates the numpy search refined together


def search_window(
    field: LikelihoodField,
    points_xy: np.ndarray,
    guess: np.ndarray,
    linear_m: float,
    angular_rad: float,
    step: float,
) -> Correlation:
    res = field.resolution_m
    n_yaw = max(0, math.ceil(angular_rad / step))
    yaws = guess[2] + step * np.arange(-n_yaw, n_yaw + 1)
    n_lin = max(1, math.ceil(linear_m / (res * BLOCK)))
    coarse = np.arange(-n_lin, n_lin) * BLOCK  # fine-cell offsets of the coarse blocks' corners
    coarse_vals = field.block_max
    h, w = field.values.shape
    # per yaw, the points' cells with the guess's translation
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    px = c * points_xy[None, :, 0] - s * points_xy[None, :, 1] + guess[0]
    py = s * points_xy[None, :, 0] + c * points_xy[None, :, 1] + guess[1]
    col = np.floor((px - field.origin_xy[0]) / res).astype(np.int64)  # [Y, N]
    row = np.floor((py - field.origin_xy[1]) / res).astype(np.int64)
    n = points_xy.shape[0]
    # coarse bounds for every (yaw, dy, dx): [Y, C, C]
    rr = np.clip(row[:, None, :] + coarse[None, :, None], 0, h - 1)  # [Y, C, N]
    cc = np.clip(col[:, None, :] + coarse[None, :, None], 0, w - 1)
    bound = coarse_vals[rr[:, :, None, :], cc[:, None, :, :]].sum(axis=-1) / n  # [Y, Cy, Cx]
    # the motion prior (Olson's p(x | u)): a Gaussian as wide as the window; in a coarse block it is at
    # most its value at the block's offset nearest the guess
    sig_lin = PRIOR_WIDTH * max(linear_m, res) / res
    sig_ang = PRIOR_WIDTH * max(angular_rad, step)
    yaw_prior = np.exp(-0.5 * ((yaws - guess[2]) / sig_ang) ** 2)
    near = np.clip(0, coarse, coarse + BLOCK - 1).astype(np.float64)
    lin_prior = np.exp(-0.5 * (near / sig_lin) ** 2)
    bound = bound * yaw_prior[:, None, None] * lin_prior[None, :, None] * lin_prior[None, None, :]
    order = np.argsort(-bound, axis=None, kind="stable")
    best_score, best = -1.0, (n_yaw, 0, 0)
    fine = np.arange(BLOCK)
    for start in range(0, len(order), BATCH):
        idx = order[start : start + BATCH]
        vals = bound.ravel()[idx]
        if vals[0] <= best_score:
            break
        yi, cy, cx = np.unravel_index(idx, bound.shape)
        # the BLOCK × BLOCK fine offsets under each coarse candidate
        dy = coarse[cy][:, None, None] + fine[None, :, None]  # [B, F, 1]
        dx = coarse[cx][:, None, None] + fine[None, None, :]  # [B, 1, F]
        r = np.clip(row[yi][:, None, None, :] + dy[..., None], 0, h - 1)
        cl = np.clip(col[yi][:, None, None, :] + dx[..., None], 0, w - 1)
        scores = field.values[r, cl].sum(axis=-1) / n  # [B, F, F]
        scores = (
            scores
            * yaw_prior[yi][:, None, None]
            * np.exp(-0.5 * (dy / sig_lin) ** 2)
            * np.exp(-0.5 * (dx / sig_lin) ** 2)
        )
        scores = np.where(vals[:, None, None] > best_score, scores, -1.0)
        k = int(np.argmax(scores))
        b, fy, fx = np.unravel_index(k, scores.shape)
        if scores[b, fy, fx] > best_score:
            best_score = float(scores[b, fy, fx])
            best = (int(yi[b]), int(dy[b, fy, 0]), int(dx[b, 0, fx]))
    by, boy, box = best
    pose = np.array([guess[0] + box * res, guess[1] + boy * res, yaws[by]])
    return Correlation(pose, max(best_score, 0.0))


def beam_normals(xy: np.ndarray, ok: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """Unit normals (pointing to the sensor side) from a line fit over neighbouring valid beams."""
    n = len(xy)
    out = np.full((n, 2), np.nan)
    k = NORMAL_HALF
    if n < 2 * k + 1:
        return out
    idx = np.arange(n)[:, None] + np.arange(-k, k + 1)[None, :]
    valid = (idx >= 0) & (idx < n)
    idx = np.clip(idx, 0, n - 1)
    valid &= ok[idx]
    pts = xy[idx]  # [n, 2k+1, 2]
    wv = valid.astype(np.float64)[..., None]
    cnt = valid.sum(axis=1)
    mean = (pts * wv).sum(axis=1) / np.maximum(cnt, 1)[:, None]
    d = (pts - mean[:, None, :]) * wv
    sxx = np.sum(d[..., 0] ** 2, axis=1)
    syy = np.sum(d[..., 1] ** 2, axis=1)
    sxy = np.sum(d[..., 0] * d[..., 1], axis=1)
    # the smaller eigenvector of the scatter matrix is the normal; the ratio of eigenvalues says how line-like
    tr, det = sxx + syy, sxx * syy - sxy * sxy
    disc = np.sqrt(np.maximum(tr * tr / 4 - det, 0.0))
    lmin, lmax = tr / 2 - disc, tr / 2 + disc
    nx, ny = sxy, lmin - sxx
    bad = np.hypot(nx, ny) < 1e-12
    nx, ny = np.where(bad, lmin - syy, nx), np.where(bad, sxy, ny)
    norm = np.hypot(nx, ny)
    # a neighbourhood spread over more than a few beams' spacing at this range is a corner or a gap
    spread = np.sqrt(np.maximum(lmax, 0.0) / np.maximum(cnt, 1))
    line = (cnt >= k + 2) & (lmin <= 0.01 * np.maximum(lmax, 1e-12)) & (spread < 0.1 + 0.05 * ranges)
    good = ok & line & (norm > 0)
    nx, ny = nx / np.where(norm > 0, norm, 1), ny / np.where(norm > 0, norm, 1)
    flip = (nx * xy[:, 0] + ny * xy[:, 1]) > 0
    nx, ny = np.where(flip, -nx, nx), np.where(flip, -ny, ny)
    out[good, 0], out[good, 1] = nx[good], ny[good]
    return out


def icp_iterations(
    scan_xy: np.ndarray,
    init: np.ndarray,
    mxy: np.ndarray,
    mnor: np.ndarray,
    bounds: tuple[float, float],
    iterations: int,
    converged: float,
    huber_m: float,
    min_inliers: int,
) -> tuple[bool, np.ndarray, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """laser_odometry.icp's Gauss-Newton loop as it was in Python, a cKDTree associating and the
    compiled normal equations (held to numpy's above in tests/test_kernels.py) solving."""
    from scipy.spatial import cKDTree

    from msotool import se2
    from msotool.acquisition import kernels

    tree = cKDTree(mxy)
    x = np.array(init, dtype=np.float64)
    max_d = bounds[0]
    r, w, pk, hess = np.empty(0), np.empty(0), np.empty((0, 2)), np.zeros((3, 3))
    inl = 0
    for it in range(iterations):
        p = se2.transform_points(x, scan_xy)
        d, j = tree.query(p, distance_upper_bound=max_d)
        ok = np.isfinite(d)
        inl = int(ok.sum())
        if inl < min_inliers:
            return False, x, inl, r, w, pk, hess
        r, w, pk, hess, grad = kernels.point_to_line(p, j, ok, mxy, mnor, x, huber_m)
        step = -np.linalg.solve(hess + 1e-9 * np.eye(3), grad)
        x += step
        if np.abs(step).max() < converged:
            break
        if it == 3:
            max_d = max(0.5 * max_d, bounds[1])
    return True, x, inl, r, w, pk, hess


def field_score(field: LikelihoodField, points_xy: np.ndarray, pose: np.ndarray) -> float:
    """laser_odometry.field_score as numpy computed it: the field interpolated bilinearly at the points."""
    from msotool import se2

    if not len(points_xy):
        return 0.0
    xy = se2.transform_points(pose, points_xy)
    u = (xy[:, 0] - field.origin_xy[0]) / field.resolution_m - 0.5
    v = (xy[:, 1] - field.origin_xy[1]) / field.resolution_m - 0.5
    h, w = field.values.shape
    c0, r0 = np.clip(np.floor(u), 0, w - 2).astype(np.int64), np.clip(np.floor(v), 0, h - 2).astype(np.int64)
    fu, fv = np.clip(u - c0, 0.0, 1.0), np.clip(v - r0, 0.0, 1.0)
    f = field.values
    top = f[r0, c0] * (1 - fu) + f[r0, c0 + 1] * fu
    bottom = f[r0 + 1, c0] * (1 - fu) + f[r0 + 1, c0 + 1] * fu
    return float(np.mean(top * (1 - fv) + bottom * fv))
