"""Compiled inner loops of laser odometry (numba): the correlative search's scores, beam normals, the ICP's
association and the occupancy grid's hit update.

Each kernel computes what the numpy expression it replaces computes, in the same floating-point order, so
results are identical to the bit (tests/test_kernels.py holds them against those expressions). That is
why the sums of float32 likelihoods go through :func:`_pairwise_sum32`, numpy's own summation order, and
why nothing here is compiled with ``fastmath`` (it would let LLVM reorder sums). ``cache=True`` keeps the
compiled code next to this file, so only the first run on a machine pays the compilation.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

_PW_BLOCK = 128  # numpy's pairwise summation block (PW_BLOCKSIZE)


@njit(cache=True)
def _block_sum(a: np.ndarray, lo: int, n: int, zero: Any) -> Any:
    """numpy's sum of at most 128 ``a[lo : lo + n]`` (float32 or float64; ``zero`` its -0.0 in ``a``'s
    type): in order below 8, else eight accumulators."""
    if n < 8:
        res = zero
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def _block_sum32(a: np.ndarray, lo: int, n: int) -> np.float32:
    return _block_sum(a, lo, n, np.float32(-0.0))


@njit(cache=True)
def _stack_sum(a: np.ndarray, lo: int, n: int, zero: Any) -> Any:
    """numpy's pairwise sum of ``a[lo : lo + n]`` of any length (see :func:`_pairwise_sum32`), with an
    explicit stack (numba's cache cannot hold a recursive function)."""
    if n <= _PW_BLOCK:
        return _block_sum(a, lo, n, zero)
    los, ns, stage = np.empty(64, np.int64), np.empty(64, np.int64), np.zeros(64, np.int64)
    vals = np.empty_like(a[:64])
    top, nv = 0, 0
    los[0], ns[0] = lo, n
    while top >= 0:
        m = ns[top]
        if m <= _PW_BLOCK:
            vals[nv] = _block_sum(a, los[top], m, zero)
            nv += 1
            top -= 1
        elif stage[top] < 2:
            half = m // 2
            half -= half % 8
            first = stage[top] == 0
            stage[top] += 1
            los[top + 1] = los[top] if first else los[top] + half
            ns[top + 1] = half if first else m - half
            stage[top + 1] = 0
            top += 1
        else:
            vals[nv - 2] = vals[nv - 2] + vals[nv - 1]
            nv -= 1
            top -= 1
    return vals[0]


@njit(cache=True)
def _halves(lo: int, n: int) -> tuple[int, int, int]:
    half = n // 2
    half -= half % 8
    return lo + half, half, n - half


@njit(cache=True)
def _sum240(a: np.ndarray, lo: int, n: int) -> np.float32:
    if n <= _PW_BLOCK:
        return _block_sum32(a, lo, n)
    mid, n1, n2 = _halves(lo, n)
    return _block_sum32(a, lo, n1) + _block_sum32(a, mid, n2)


@njit(cache=True)
def _sum464(a: np.ndarray, lo: int, n: int) -> np.float32:
    if n <= _PW_BLOCK:
        return _block_sum32(a, lo, n)
    mid, n1, n2 = _halves(lo, n)
    return _sum240(a, lo, n1) + _sum240(a, mid, n2)


@njit(cache=True)
def _sum912(a: np.ndarray, lo: int, n: int) -> np.float32:
    if n <= _PW_BLOCK:
        return _block_sum32(a, lo, n)
    mid, n1, n2 = _halves(lo, n)
    return _sum464(a, lo, n1) + _sum464(a, mid, n2)


@njit(cache=True)
def _pairwise_sum32(a: np.ndarray, lo: int, n: int) -> np.float32:
    """numpy's pairwise sum of float32 ``a[lo : lo + n]``: above 128, the sum of its two halves (the
    first a multiple of 8). Unrolled by level (each level holds halves up to the one below's limit: 128,
    240, 464, 912) so that the scan-sized sums allocate nothing."""
    if n <= 912:
        return _sum912(a, lo, n)
    return _stack_sum(a, lo, n, np.float32(-0.0))


@njit(cache=True)
def _pairwise_sum64(a: np.ndarray) -> float:
    """numpy's pairwise sum of a float64 array (the same order as :func:`_pairwise_sum32`, in float64)."""
    return _stack_sum(a, 0, a.shape[0], -0.0)


@njit(cache=True)
def field_score(
    values: np.ndarray, origin_x: float, origin_y: float, res: float, xy: np.ndarray, pose: np.ndarray
) -> float:
    """The mean of the field ``values`` interpolated bilinearly at the points ``xy`` [N >= 1, 2] moved to
    ``pose``, as laser_odometry.field_score computes it in numpy (its reference)."""
    h, w = values.shape
    n = xy.shape[0]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    out = np.empty(n)
    for i in range(n):
        u = (c * xy[i, 0] - s * xy[i, 1] + pose[0] - origin_x) / res - 0.5
        v = (s * xy[i, 0] + c * xy[i, 1] + pose[1] - origin_y) / res - 0.5
        c0 = int(min(max(np.floor(u), 0.0), w - 2.0))
        r0 = int(min(max(np.floor(v), 0.0), h - 2.0))
        fu = min(max(u - c0, 0.0), 1.0)
        fv = min(max(v - r0, 0.0), 1.0)
        top = np.float64(values[r0, c0]) * (1 - fu) + np.float64(values[r0, c0 + 1]) * fu
        bottom = np.float64(values[r0 + 1, c0]) * (1 - fu) + np.float64(values[r0 + 1, c0 + 1]) * fu
        out[i] = top * (1 - fv) + bottom * fv
    return (0.0 + _pairwise_sum64(out)) / n  # numpy's sum starts from its identity


@njit(cache=True)
def residual_moments(
    pk: np.ndarray, x: np.ndarray, r: np.ndarray, w: np.ndarray
) -> tuple[float, float, float]:
    """ICP's covariance sums over its matched points ``pk`` [N >= 1, 2], as numpy computes them: (the
    mean squared distance of the points from the pose ``x``, Σ w r², Σ w)."""
    n = r.shape[0]
    d2, wrr = np.empty(n), np.empty(n)
    for i in range(n):
        dx, dy = pk[i, 0] - x[0], pk[i, 1] - x[1]
        d2[i] = dx * dx + dy * dy
        wrr[i] = w[i] * r[i] * r[i]
    return (0.0 + _pairwise_sum64(d2)) / n, 0.0 + _pairwise_sum64(wrr), 0.0 + _pairwise_sum64(w)


@njit(cache=True)
def _mean_at(vals: np.ndarray, row: np.ndarray, col: np.ndarray, dy: int, dx: int, buf: np.ndarray) -> float:
    """``vals[clip(row + dy), clip(col + dx)].sum() / n`` in float32, as numpy computes it."""
    h, w = vals.shape
    n = row.shape[0]
    for i in range(n):
        r = min(max(row[i] + dy, 0), h - 1)
        c = min(max(col[i] + dx, 0), w - 1)
        buf[i] = vals[r, c]
    return float(np.float32(np.float32(0.0) + _pairwise_sum32(buf, 0, n)) / np.float32(n))


@njit(cache=True)
def search_bounds(
    block_max: np.ndarray,
    row: np.ndarray,
    col: np.ndarray,
    coarse: np.ndarray,
    yaw_prior: np.ndarray,
    lin_prior: np.ndarray,
) -> np.ndarray:
    """[Y, C, C] the coarse bound of every (yaw, coarse dy, coarse dx): the mean block maximum under the
    points, times the motion prior."""
    n_yaw, nc = row.shape[0], coarse.shape[0]
    out = np.empty((n_yaw, nc, nc))
    buf = np.empty(row.shape[1], np.float32)
    for y in range(n_yaw):
        for i in range(nc):
            for j in range(nc):
                m = _mean_at(block_max, row[y], col[y], coarse[i], coarse[j], buf)
                out[y, i, j] = m * yaw_prior[y] * lin_prior[i] * lin_prior[j]
    return out


@njit(cache=True)
def search_refine(
    values: np.ndarray,
    row: np.ndarray,
    col: np.ndarray,
    coarse: np.ndarray,
    yaw_prior: np.ndarray,
    fine_prior: np.ndarray,
    bound: np.ndarray,
    order: np.ndarray,
    block: int,
) -> tuple[float, int, int, int]:
    """Branch and bound over the coarse candidates in ``order`` (best bound first): (best score, yaw
    index, dy, dx in fine cells). ``fine_prior[d - coarse[0]]`` is the linear prior at offset d.

    The search stops at the first candidate whose bound does not beat the best score so far. Rounding is
    monotonic, so no fine score exceeds its candidate's bound, and ties keep the earliest candidate: the
    answer is the first maximum in ``order``, which is also what refining the candidates in batches (the
    numpy reference, 64 at a time) finds."""
    nc = coarse.shape[0]
    off = -coarse[0]
    buf = np.empty(row.shape[1], np.float32)
    best, by, bdy, bdx = -1.0, (row.shape[0] - 1) // 2, 0, 0
    for k in range(order.shape[0]):
        idx = order[k]
        yi, cy, cx = idx // (nc * nc), (idx // nc) % nc, idx % nc
        if bound[yi, cy, cx] <= best:
            break
        for fy in range(block):
            for fx in range(block):
                dy, dx = coarse[cy] + fy, coarse[cx] + fx
                m = _mean_at(values, row[yi], col[yi], dy, dx, buf)
                s = m * yaw_prior[yi] * fine_prior[dy + off] * fine_prior[dx + off]
                if s > best:
                    best, by, bdy, bdx = s, yi, dy, dx
    return best, by, bdy, bdx


# ruff's C901 (complexity 11 > 10) accepted: one compiled pass over the beams, kept whole so that numba
# compiles one loop and its sums follow numpy's order (bit-identical to submap's reference)
@njit(cache=True)
def beam_normals(xy: np.ndarray, ok: np.ndarray, ranges: np.ndarray, k: int) -> np.ndarray:
    """[N, 2] unit normals (towards the sensor) of a line fitted to the valid beams among each beam's
    2k + 1 neighbours; NaN where they are not line-like (see submap._beam_normals for the tests)."""
    n = xy.shape[0]
    out = np.full((n, 2), np.nan)
    if n < 2 * k + 1:
        return out
    for i in range(n):
        if not ok[i]:
            continue
        cnt, mx, my = 0, 0.0, 0.0
        for j in range(i - k, i + k + 1):
            if 0 <= j < n and ok[j]:
                cnt += 1
        # a sum over the window starting from its first element, as numpy reduces the window's axis
        first = True
        for j in range(i - k, i + k + 1):
            jj = min(max(j, 0), n - 1)
            w = 1.0 if (0 <= j < n and ok[jj]) else 0.0
            if first:
                mx, my, first = xy[jj, 0] * w, xy[jj, 1] * w, False
            else:
                mx, my = mx + xy[jj, 0] * w, my + xy[jj, 1] * w
        mx, my = mx / max(cnt, 1), my / max(cnt, 1)
        sxx, syy, sxy = _scatter(xy, ok, i, k, mx, my)
        tr, det = sxx + syy, sxx * syy - sxy * sxy
        disc = np.sqrt(max(tr * tr / 4 - det, 0.0))
        lmin, lmax = tr / 2 - disc, tr / 2 + disc
        nx, ny = sxy, lmin - sxx
        if np.hypot(nx, ny) < 1e-12:
            nx, ny = lmin - syy, sxy
        norm = np.hypot(nx, ny)
        spread = np.sqrt(max(lmax, 0.0) / max(cnt, 1))
        line = cnt >= k + 2 and lmin <= 0.01 * max(lmax, 1e-12) and spread < 0.1 + 0.05 * ranges[i]
        if not (line and norm > 0):
            continue
        nx, ny = nx / norm, ny / norm
        if nx * xy[i, 0] + ny * xy[i, 1] > 0:
            nx, ny = -nx, -ny
        out[i, 0], out[i, 1] = nx, ny
    return out


@njit(cache=True)
def _scatter(
    xy: np.ndarray, ok: np.ndarray, i: int, k: int, mx: float, my: float
) -> tuple[float, float, float]:
    """The scatter sums (xx, yy, xy) of beam i's window about (mx, my), invalid beams weighted 0."""
    n = xy.shape[0]
    sxx, syy, sxy = -0.0, -0.0, -0.0
    for j in range(i - k, i + k + 1):
        jj = min(max(j, 0), n - 1)
        w = 1.0 if (0 <= j < n and ok[jj]) else 0.0
        dx, dy = (xy[jj, 0] - mx) * w, (xy[jj, 1] - my) * w
        sxx += dx**2
        syy += dy**2
        sxy += dx * dy
    return sxx, syy, sxy


@njit(cache=True)
def grid_index(xy: np.ndarray, cell_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """A bucket grid over points [M, 2]: (point order by cell, each cell's first position in that order
    [cells + 1], the lower-left corner, columns, rows)."""
    lo = np.array([xy[:, 0].min(), xy[:, 1].min()]) if xy.shape[0] else np.zeros(2)
    hi = np.array([xy[:, 0].max(), xy[:, 1].max()]) if xy.shape[0] else np.zeros(2)
    nx = int((hi[0] - lo[0]) / cell_m) + 1
    ny = int((hi[1] - lo[1]) / cell_m) + 1
    cell = np.empty(xy.shape[0], np.int64)
    for i in range(xy.shape[0]):
        cx = min(int((xy[i, 0] - lo[0]) / cell_m), nx - 1)
        cy = min(int((xy[i, 1] - lo[1]) / cell_m), ny - 1)
        cell[i] = cy * nx + cx
    order = np.argsort(cell, kind="mergesort")
    start = np.zeros(nx * ny + 1, np.int64)
    for i in range(xy.shape[0]):
        start[cell[i] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    return order, start, lo, nx, ny


@njit(cache=True)
def nearest(
    xy: np.ndarray,
    order: np.ndarray,
    start: np.ndarray,
    lo: np.ndarray,
    nx: int,
    ny: int,
    cell_m: float,
    queries: np.ndarray,
    max_d: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Each query's nearest point closer than ``max_d`` (strictly): (distances, inf where none; indices,
    M where none), as scipy's ``cKDTree.query(queries, distance_upper_bound=max_d)`` answers."""
    m = xy.shape[0]
    dist = np.full(queries.shape[0], np.inf)
    idx = np.full(queries.shape[0], m, np.int64)
    bound = max_d * max_d
    for q in range(queries.shape[0]):
        px, py = queries[q, 0], queries[q, 1]
        if not (np.isfinite(px) and np.isfinite(py)):
            continue
        c0 = max(int(np.floor((px - max_d - lo[0]) / cell_m)), 0)
        c1 = min(int(np.floor((px + max_d - lo[0]) / cell_m)), nx - 1)
        r0 = max(int(np.floor((py - max_d - lo[1]) / cell_m)), 0)
        r1 = min(int(np.floor((py + max_d - lo[1]) / cell_m)), ny - 1)
        best, bi = bound, m
        for r in range(r0, r1 + 1):
            for c in range(c0, c1 + 1):
                cell = r * nx + c
                for k in range(start[cell], start[cell + 1]):
                    i = order[k]
                    dx, dy = px - xy[i, 0], py - xy[i, 1]
                    d2 = dx * dx + dy * dy
                    if d2 < best or (d2 == best and bi < m and i < bi):
                        best, bi = d2, i
        if bi < m:
            dist[q], idx[q] = np.sqrt(best), bi
    return dist, idx


@njit(cache=True)
def point_to_line(
    p: np.ndarray,
    j: np.ndarray,
    ok: np.ndarray,
    mxy: np.ndarray,
    mnor: np.ndarray,
    x: np.ndarray,
    huber_m: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Point-to-line ICP's Huber-weighted normal equations for the points ``p`` [N, 2] (at pose ``x``)
    matched (where ``ok``) to the map points ``mxy[j]`` with normals ``mnor[j]``: (residuals, weights and
    points of the matched [M], the Gauss-Newton matrix JᵀWJ [3, 3], JᵀWr [3]). Sums in point order, so
    they differ from BLAS's in the last bits."""
    m = 0
    for i in range(p.shape[0]):
        m += 1 if ok[i] else 0
    r, w, pk = np.empty(m), np.empty(m), np.empty((m, 2))
    hess, grad = np.zeros((3, 3)), np.zeros(3)
    jac = np.empty(3)
    k = 0
    for i in range(p.shape[0]):
        if not ok[i]:
            continue
        n0, n1, px, py = mnor[j[i], 0], mnor[j[i], 1], p[i, 0], p[i, 1]
        ri = n0 * (px - mxy[j[i], 0]) + n1 * (py - mxy[j[i], 1])
        wi = min(1.0, huber_m / max(abs(ri), 1e-12))
        jac[0], jac[1], jac[2] = n0, n1, n1 * (px - x[0]) - n0 * (py - x[1])
        for a in range(3):
            wa = jac[a] * wi
            grad[a] += wa * ri
            for b in range(3):
                hess[a, b] += wa * jac[b]
        r[k], w[k], pk[k, 0], pk[k, 1] = ri, wi, px, py
        k += 1
    return r, w, pk, hess, grad


@njit(cache=True)
def icp_iterations(
    scan_xy: np.ndarray,
    init: np.ndarray,
    xy: np.ndarray,
    index: tuple[np.ndarray, np.ndarray, np.ndarray, int, int, float],
    mnor: np.ndarray,
    bounds: tuple[float, float],
    iterations: int,
    converged: float,
    huber_m: float,
    min_inliers: int,
) -> tuple[bool, np.ndarray, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Point-to-line ICP's Gauss-Newton iterations from ``init``: each moves the scan's points, matches
    them to the map points ``xy`` (the bucket grid ``index``) closer than the bound, and solves the normal
    equations; ``bounds`` = (the first bound, the floor it is halved towards after the fourth). (whether
    every iteration found ``min_inliers``, the pose, the last iteration's matches and what
    :func:`point_to_line` returned of them but the gradient). laser_odometry.icp's loop, in the same
    floating-point order (its reference: tests/naive_kernels.py)."""
    order, start, lo, nx, ny, cell_m = index
    x = init.copy()
    n = scan_xy.shape[0]
    p = np.empty((n, 2))
    nil = np.empty(0)
    max_d = bounds[0]
    r, w, pk, hess = nil, nil, np.empty((0, 2)), np.zeros((3, 3))
    inl = 0
    for it in range(iterations):
        c, s = np.cos(x[2]), np.sin(x[2])
        for i in range(n):
            p[i, 0] = c * scan_xy[i, 0] - s * scan_xy[i, 1] + x[0]
            p[i, 1] = s * scan_xy[i, 0] + c * scan_xy[i, 1] + x[1]
        d, j = nearest(xy, order, start, lo, nx, ny, cell_m, p, max_d)
        ok = np.isfinite(d)
        inl = int(ok.sum())
        if inl < min_inliers:
            return False, x, inl, r, w, pk, hess
        r, w, pk, hess, grad = point_to_line(p, j, ok, xy, mnor, x, huber_m)
        step = -np.linalg.solve(hess + 1e-9 * np.eye(3), grad)
        x += step
        if np.abs(step).max() < converged:
            break
        if it == 3:
            max_d = max(0.5 * max_d, bounds[1])
    return True, x, inl, r, w, pk, hess


def _warm() -> None:
    """Load every kernel's compiled code now (from the cache; compiled on a machine's first run): the
    acquisition workers are forked from a process that imported this module, so they inherit it rather
    than each loading it on its first scan."""
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.1], [3.0, 0.0], [4.0, 0.1], [5.0, 0.0]])
    ok = np.ones(len(xy), dtype=np.bool_)
    beam_normals(xy, ok, np.ones(len(xy)), 2)
    index = grid_index(xy, 0.5)
    _, j = nearest(xy, *index, 0.5, xy, 0.3)
    point_to_line(xy, j, ok, xy, xy, np.zeros(3), 0.05)
    icp_iterations(xy, np.zeros(3), xy, (*index, 0.5), xy, (0.3, 0.1), 12, 1e-5, 0.05, 3)
    residual_moments(xy, np.zeros(3), xy[:, 0].copy(), xy[:, 1].copy())
    vals = np.ones((8, 8), np.float32)
    cells = np.zeros((1, len(xy)), np.int64)
    coarse = np.array([-4, 0], np.int64)
    field_score(vals, 0.0, 0.0, 0.5, xy, np.zeros(3))
    bound = search_bounds(vals, cells, cells, coarse, np.ones(1), np.ones(2))
    search_refine(vals, cells, cells, coarse, np.ones(1), np.ones(8), bound, np.arange(4), 4)


_warm()
