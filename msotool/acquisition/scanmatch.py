"""Laser odometry: point-to-line ICP of each scan against a keyframe, seeded by the wheel odometry.

Scans are turned into points in the robot's base frame (the sensor's mounting offset from /tf_static is
applied), thinned to at most ~400 beams, and matched with a vectorised Gauss-Newton point-to-line ICP
with Huber weights. Correspondences are found by projective association (each point's bearing from the
keyframe's sensor gives the keyframe beams to search, +-2) instead of a ``scipy.spatial.cKDTree``: with
ordered scans it finds the neighbours without building a tree per keyframe, and it is what lets the
matcher reach the scan rate target (a tree query per iteration cost more than the whole match budget
here). A match with too few
inliers fails (its covariance becomes ``failure_std_m``); directions the scene does not constrain (a
corridor's axis, from the eigenvalues of the unit-normalised Hessian) keep the seed's motion and get the
failure variance. Returns of things that moved between the keyframe and the scan (a person walking
beside the robot) are left out first: those inside the other scan's free space at the seed pose.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.ndimage import minimum_filter1d

from ..config import ScanMatchSettings
from ..model import Pose2D, Scans, Transform2D, wrap_angle

NORMAL_RADIUS_M = 0.3  # a line fitted to neighbouring returns spread wider than this is no line
HUBER_M = 0.05
DEGENERATE_RATIO = 0.01  # Hessian eigenvalue / largest eigenvalue below this: unconstrained direction
CONVERGED_STEP = 1e-4
BASE_FRAMES = ("base_link", "base_footprint")


# -- SE(2) helpers -------------------------------------------------------------------------------------
_TWO_PI = 2.0 * math.pi


def _wrap(a: float) -> float:
    return (a + math.pi) % _TWO_PI - math.pi


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊕ b for poses [..., 3]."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim == 1 and b.ndim == 1:  # one pose each, as the matchers call it per scan: plain floats
        ax, ay, at = float(a[0]), float(a[1]), float(a[2])
        bx, by = float(b[0]), float(b[1])
        co, si = math.cos(at), math.sin(at)
        return np.array([ax + co * bx - si * by, ay + si * bx + co * by, _wrap(at + float(b[2]))])
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [
            a[..., 0] + c * b[..., 0] - s * b[..., 1],
            a[..., 1] + s * b[..., 0] + c * b[..., 1],
            wrap_angle(a[..., 2] + b[..., 2]),
        ],
        axis=-1,
    )


def inverse(a: np.ndarray) -> np.ndarray:
    """⊖a for poses [..., 3]."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 1:
        ax, ay, at = float(a[0]), float(a[1]), float(a[2])
        co, si = math.cos(at), math.sin(at)
        return np.array([-co * ax - si * ay, si * ax - co * ay, _wrap(-at)])
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1], wrap_angle(-a[..., 2])], axis=-1
    )


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """⊖a ⊕ b: b expressed in a's frame."""
    return compose(inverse(a), b)


def transform_points(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
    out = np.empty_like(pts)
    out[:, 0] = c * pts[:, 0] - s * pts[:, 1] + pose[0]
    out[:, 1] = s * pts[:, 0] + c * pts[:, 1] + pose[1]
    return out


# -- mounting offset ----------------------------------------------------------------------------------
def _norm_frame(name: str) -> str:
    return name.strip().lstrip("/")


def sensor_offset(
    static_tf: Sequence[Transform2D], sensor_frame: str, base_frame: str | None = None
) -> Pose2D | None:
    """The sensor's pose in the base frame from static transforms (planar), or None if not connected.

    The base frame is ``base_frame`` if given and present, else base_link or base_footprint, matched also
    with a robot namespace prefix (``tb3_0/base_link``).
    """
    sensor = _norm_frame(sensor_frame)
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}
    for t in static_tf:
        p, c = _norm_frame(t.parent), _norm_frame(t.child)
        pose = np.array([t.x, t.y, t.yaw])
        edges.setdefault(p, []).append((c, pose))
        edges.setdefault(c, []).append((p, inverse(pose)))
    if sensor not in edges:
        return None
    # search outward from the sensor: the first base frame reached gives sensor-in-base by inversion
    wanted = [_norm_frame(base_frame)] if base_frame else []
    wanted += [f for f in edges if f.split("/")[-1] in BASE_FRAMES]
    seen = {sensor: np.zeros(3)}
    queue = [sensor]
    while queue:
        f = queue.pop(0)
        for g, pose in edges.get(f, []):
            if g not in seen:
                seen[g] = compose(seen[f], pose)  # pose of g in the sensor frame
                queue.append(g)
    for f in wanted:
        if f in seen:
            off = inverse(seen[f])
            return (float(off[0]), float(off[1]), float(off[2]))
    return None


# -- points -------------------------------------------------------------------------------------------
MAX_MATCH_BEAMS = 400  # denser scans are thinned by a beam stride for matching
SEARCH_BEAMS = 2  # projective association looks this many beams either side
NORMAL_HALF_WINDOW = 2  # normals from a line fitted to 2 * this + 1 neighbouring beams
FREE_SPACE_RAD = 0.035  # a point is in a scan's free space only if every beam this close saw past it
MOVING_MAX_SHARE = 0.3  # more of a scan than this "moving": the seed is wrong, not the scene


def beam_points(
    ranges_m: np.ndarray, angles_rad: np.ndarray, range_min_m: float, range_max_m: float, offset: Pose2D
) -> np.ndarray:
    """Every beam's return as a point [B, 2] in the base frame (NaN where there is none)."""
    r = np.asarray(ranges_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & (r >= range_min_m) & (r <= range_max_m)
    rr = np.where(ok, r, np.nan)
    a = angles_rad + offset[2]
    return np.column_stack([offset[0] + rr * np.cos(a), offset[1] + rr * np.sin(a)])


def scan_points(
    ranges_m: np.ndarray, angles_rad: np.ndarray, range_min_m: float, range_max_m: float, offset: Pose2D
) -> np.ndarray:
    """Valid returns of one scan as points [N, 2] in the base frame, thinned to ~MAX_MATCH_BEAMS."""
    pts = beam_points(ranges_m, angles_rad, range_min_m, range_max_m, offset)
    stride = max(1, math.ceil(len(pts) / MAX_MATCH_BEAMS))
    pts = pts[::stride]
    return pts[np.isfinite(pts[:, 0])]


@dataclass(frozen=True)
class FreeSpace:
    """What one scan saw as free: per beam, the range up to which its sensor saw nothing (0: unknown), as
    the minimum over the beams within FREE_SPACE_RAD either side (a little bearing error
    never turns the edge of a doorway into free space)."""

    free_m: np.ndarray  # [B]
    offset: Pose2D  # the sensor in the base frame
    angle_min: float
    angle_increment: float
    wraps: bool

    def violated_by(self, pts: np.ndarray, margin_m: float) -> np.ndarray:
        """Which points [N, 2] (this scan's base frame) lie more than ``margin_m`` inside that free space:
        something that was not there when the scan was taken (a person or robot that moved)."""
        ox, oy, oyaw = self.offset
        dx, dy = pts[:, 0] - ox, pts[:, 1] - oy
        with np.errstate(invalid="ignore"):
            b = np.rint(((np.arctan2(dy, dx) - oyaw - self.angle_min) % (2.0 * np.pi)) / self.angle_increment)
            n = len(self.free_m)
            inside = np.isfinite(b) & (b < n)
            idx = np.where(inside, b, 0).astype(np.int64)
            return inside & (np.hypot(dx, dy) < self.free_m[idx] - margin_m)


def free_space(
    ranges_m: np.ndarray, angles_rad: np.ndarray, range_min_m: float, range_max_m: float, offset: Pose2D
) -> FreeSpace:
    """A scan's :class:`FreeSpace`. Only returns count: REP 117 makes +inf free up to range_max, but real
    lidars also give it for dark, glass and glancing surfaces (a quarter of the TurtleBot4 bag's beams),
    and walls behind those would look like something that moved."""
    r = np.asarray(ranges_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        free = np.where(np.isfinite(r) & (r >= range_min_m) & (r <= range_max_m), r, 0.0)
    n = len(free)
    inc = float(angles_rad[1] - angles_rad[0]) if n > 1 else 1.0
    wraps = bool(n * abs(inc) >= 2 * np.pi - 1.5 * abs(inc))
    h = max(1, math.ceil(FREE_SPACE_RAD / abs(inc)))
    low = minimum_filter1d(free, 2 * h + 1, mode="wrap" if wraps else "nearest")
    return FreeSpace(low, offset, float(angles_rad[0]), inc, wraps)


@dataclass
class Keyframe:
    """A reference scan in polar order: points and line normals per beam (NaN where unusable)."""

    points: np.ndarray  # [B, 2] base frame
    normals: np.ndarray  # [B, 2]
    offset: Pose2D  # the sensor in the base frame (for the projective association)
    angle_min: float
    angle_increment: float
    wraps: bool  # the scan covers the full circle
    count: int  # usable beams
    usable_xy: np.ndarray  # [2, B] x row, y row: the points, unusable beams at infinity (association)
    lines: np.ndarray  # [3, B]: each point's line as rows normal x, normal y, offset (normal · point)
    map_frame: bool = False

    def associate(self, px: np.ndarray, py: np.ndarray, max_d: float) -> tuple[np.ndarray, np.ndarray]:
        return _associate(self, px, py, max_d)

    def without(self, beams: np.ndarray) -> Keyframe:
        """This keyframe with the beams of the mask ``beams`` [B] left out of the association."""
        gone = beams & np.isfinite(self.normals[:, 0])
        far = self.usable_xy.copy()
        far[:, gone] = np.inf
        return dataclasses.replace(self, usable_xy=far, count=self.count - int(gone.sum()))


def make_keyframe(
    ranges_m: np.ndarray, angles_rad: np.ndarray, range_min_m: float, range_max_m: float, offset: Pose2D
) -> Keyframe:
    """A keyframe with PCA normals over neighbouring beams (vectorised)."""
    pts = beam_points(ranges_m, angles_rad, range_min_m, range_max_m, offset)
    n = len(pts)
    inc = float(angles_rad[1] - angles_rad[0]) if n > 1 else 1.0
    wraps = n * abs(inc) >= 2 * np.pi - 1.5 * abs(inc)
    h = NORMAL_HALF_WINDOW
    shifts = np.arange(-h, h + 1)
    idx = np.arange(n)[:, None] + shifts[None, :]
    idx = idx % n if wraps else np.clip(idx, 0, n - 1)
    nb = pts[idx]  # [B, 2h+1, 2]
    mean = nb.mean(axis=1, keepdims=True)
    q = nb - mean
    cxx = (q[..., 0] ** 2).mean(axis=1)
    cyy = (q[..., 1] ** 2).mean(axis=1)
    cxy = (q[..., 0] * q[..., 1]).mean(axis=1)
    theta = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)  # direction of the largest spread
    tr = cxx + cyy
    disc = np.sqrt(np.maximum(0.25 * (cxx - cyy) ** 2 + cxy**2, 0.0))
    lmin, lmax = 0.5 * tr - disc, 0.5 * tr + disc
    with np.errstate(invalid="ignore"):
        spread = np.sqrt(lmax)
        usable = (lmin < 0.05 * lmax) & (spread < NORMAL_RADIUS_M) & np.isfinite(lmin)
    normals = np.column_stack([-np.sin(theta), np.cos(theta)])
    normals[~usable] = np.nan
    far = np.ascontiguousarray(np.where(usable[:, None], pts, np.inf).T)
    lines = line_table(pts, normals)
    return Keyframe(
        pts, normals, offset, float(angles_rad[0]), inc, bool(wraps), int(usable.sum()), far, lines
    )


def line_table(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Reference lines [3, K] (normal x, normal y, normal · point) from points and normals [K, 2]: one
    gather per ICP iteration then gives a correspondence's residual as n · p - offset."""
    return np.ascontiguousarray(
        np.vstack([normals[:, 0], normals[:, 1], np.einsum("ij,ij->i", normals, points)])
    )


@dataclass(frozen=True)
class Match:
    pose: np.ndarray  # [3] pose of the scan in the keyframe's base frame
    cov: np.ndarray  # [3, 3]
    ok: bool
    inliers: int
    degenerate: bool


def _associate(kf: Keyframe, px: np.ndarray, py: np.ndarray, max_d: float) -> tuple[np.ndarray, np.ndarray]:
    """Projective association: each point's nearest keyframe return among the beams around its bearing
    from the keyframe's sensor. Returns (point indices, keyframe beam indices) of pairs within max_d."""
    ox, oy, oyaw = kf.offset
    bearing = np.arctan2(py - oy, px - ox) - (oyaw + kf.angle_min)
    n = len(kf.points)
    if kf.wraps:  # the integer modulo below wraps the beam index
        cand = np.rint(bearing / kf.angle_increment).astype(np.int64)[:, None] + _OFFSETS
        cand %= n
    else:
        bearing %= 2.0 * np.pi
        cand = np.rint(bearing / kf.angle_increment).astype(np.int64)[:, None] + _OFFSETS
        np.clip(cand, 0, n - 1, out=cand)
    d2 = (kf.usable_xy[0].take(cand) - px[:, None]) ** 2 + (kf.usable_xy[1].take(cand) - py[:, None]) ** 2
    flat = np.arange(0, d2.size, d2.shape[1]) + d2.argmin(axis=1)
    ok = np.flatnonzero(d2.take(flat) <= max_d * max_d)
    return ok, cand.take(flat[ok])


_OFFSETS = np.arange(-SEARCH_BEAMS, SEARCH_BEAMS + 1)
_EYE3 = np.eye(3)


class Reference(Protocol):
    """What ICP matches against: a keyframe, or a view of the robot's own map (``scanmap.MapView``)."""

    points: np.ndarray  # [K, 2] reference points
    normals: np.ndarray  # [K, 2]
    lines: np.ndarray  # [3, K]: normal x, normal y, normal · point (``line_table``)
    count: int  # usable points
    map_frame: bool  # points are in the map frame (lever arms measured from the pose, not the origin)

    def associate(self, px: np.ndarray, py: np.ndarray, max_d: float) -> tuple[np.ndarray, np.ndarray]: ...


def _solve3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with a x = b for a symmetric positive definite 3x3 ``a`` (Cramer's rule on floats: an ICP
    iteration is ~100 µs of numpy calls, and LAPACK's solve alone took 30 of them)."""
    a00, a01, a02 = float(a[0, 0]), float(a[0, 1]), float(a[0, 2])
    a11, a12, a22 = float(a[1, 1]), float(a[1, 2]), float(a[2, 2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not det > 0.0:
        return np.linalg.solve(a, b)  # not positive definite (should not happen): LAPACK decides
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    return np.array(
        [
            (c00 * b0 + c01 * b1 + c02 * b2) / det,
            (c01 * b0 + c11 * b1 + c12 * b2) / det,
            (c02 * b0 + c12 * b1 + c22 * b2) / det,
        ]
    )


def icp(
    kf: Reference,
    src: np.ndarray,
    init: np.ndarray,
    settings: ScanMatchSettings,
    prior_info: np.ndarray | None = None,
) -> Match:
    """Point-to-line ICP of ``src`` (base frame points) against ``kf``, from the pose guess ``init``.

    Gauss-Newton with Huber weights; after convergence, the part of the motion along directions the
    scene does not constrain (small Hessian eigenvalues) is taken back to the guess's (solution
    remapping), and those directions get the failure variance. ``prior_info`` (3x3, in units of squared
    residual metres) pulls the solution toward ``init``, the wheels' motion: a MAP match that keeps the
    matcher out of far local minima (a corridor's repeated doors)."""
    x = np.array(init, dtype=np.float64)
    x0 = x.copy()
    n_src = len(src)
    fail_var = settings.failure_std_m**2
    fail_cov = np.diag([fail_var, fail_var, fail_var])
    if n_src < settings.min_inliers or kf.count < settings.min_inliers:
        return Match(x, fail_cov, False, 0, False)
    max_d = settings.max_correspondence_m
    H = np.zeros((3, 3))
    inl = 0
    sx, sy = src[:, 0], src[:, 1]
    w = r = np.zeros(0)
    for it in range(settings.max_iterations):
        tx, ty, th = float(x[0]), float(x[1]), float(x[2])
        c, s = math.cos(th), math.sin(th)
        px = c * sx - s * sy + tx
        py = s * sx + c * sy + ty
        i_src, i_kf = kf.associate(px, py, max_d)
        inl = len(i_src)
        if inl < settings.min_inliers:
            return Match(x, fail_cov, False, inl, False)
        line = kf.lines[:, i_kf]
        nx, ny = line[0], line[1]
        pxm, pym = px[i_src], py[i_src]
        r = nx * pxm + ny * pym - line[2]
        # the Jacobian's rows: nx, ny and, as d(R p)/dtheta = [-(py - ty), (px - tx)], the rotation's
        jac = np.empty((3, inl))
        jac[0], jac[1] = nx, ny
        jac[2] = ny * (pxm - tx) - nx * (pym - ty)
        # Huber weights keep the few wrong correspondences from pulling
        w = np.minimum(1.0, HUBER_M / np.maximum(np.abs(r), 1e-12))
        jw = jac * w
        H = jw @ jac.T
        g = jw @ r
        Ht = H + (1e-9 * (H[0, 0] + H[1, 1] + H[2, 2]) + 1e-12) * _EYE3
        gt = g
        if prior_info is not None:
            dx = x - x0
            dx[2] = _wrap(float(dx[2]))
            Ht = Ht + prior_info
            gt = g + prior_info @ dx
        step = -_solve3(Ht, gt)
        x += step
        if abs(step[0]) + abs(step[1]) < CONVERGED_STEP and abs(step[2]) < CONVERGED_STEP:
            break
        if it == 3:
            max_d = max(0.5 * settings.max_correspondence_m, 0.1)
    x[2] = float(wrap_angle(x[2]))
    if inl < settings.min_inliers or inl / n_src < settings.min_inlier_ratio:
        return Match(x, fail_cov, False, inl, False)
    # how well the scene constrains each direction, independent of units and noise: the eigen-directions
    # of the Hessian with rotation in metres at the points' RMS range (D), per unit weight (1 = every
    # point measures it fully). A direction few points measure (a corridor's axis, a single wall with
    # some clutter) is unconstrained; so is one whose predicted std exceeds degenerate_std_m.
    sum_w = max(float(np.sum(w)), 1e-12)
    sigma2 = float(np.sum(w * r * r)) / sum_w
    lx, ly = (pxm - x[0], pym - x[1]) if kf.map_frame else (pxm, pym)
    lever = max(math.sqrt(float(np.mean(lx * lx + ly * ly))), 0.1)
    dscale = np.array([1.0, 1.0, 1.0 / lever])
    evals_n, evecs_n = np.linalg.eigh(H * np.outer(dscale, dscale))
    evals_n = np.maximum(evals_n, 1e-300)
    var_n = settings.covariance_scale * sigma2 / evals_n  # in m² (rotation: m² at the lever)
    keep = (evals_n / sum_w >= settings.degenerate_ratio) & (np.sqrt(var_n) <= settings.degenerate_std_m)
    degenerate = bool((~keep).any())
    if degenerate:
        # solution remapping: the motion along unconstrained directions is the guess's
        d = x - x0
        d[2] = float(wrap_angle(d[2]))
        good = evecs_n[:, keep]
        x = x0 + dscale * (good @ (good.T @ (d / dscale)))
        x[2] = float(wrap_angle(x[2]))
    # the classic ICP covariance (residual variance times the inverse Hessian), scaled up because
    # neighbouring residuals are correlated, plus the settings' floor; unconstrained directions get the
    # failure variance
    var_n = np.where(keep, var_n, fail_var)
    cov_n = (evecs_n * var_n) @ evecs_n.T
    cov = cov_n * np.outer(dscale, dscale) + np.diag(
        [settings.std_xy_m**2, settings.std_xy_m**2, settings.std_yaw_rad**2]
    )
    return Match(x, cov, True, inl, degenerate)


def without_moving(
    kf: Keyframe,
    kf_free: FreeSpace,
    pts: np.ndarray,
    free_now: FreeSpace,
    seeds: Sequence[np.ndarray],
    margin_m: float,
) -> tuple[Keyframe, np.ndarray]:
    """The keyframe and scan points without the returns of things that moved between the two scans.

    At a seed pose (the scan in the keyframe's base frame), a scan point inside the space the keyframe
    saw as free, or a keyframe point inside the space the scan sees as free, is on something that moved:
    a person walking beside the robot along a corridor is otherwise the only feature along its axis, and
    the match follows them. The judging is done at whichever of the ``seeds`` (the wheels' motion, the
    steady motion of the last matches) sees the fewest such points, since a wheel slip makes static
    walls look moved. Where more than MOVING_MAX_SHARE of either would go, that seed is off too and
    everything is kept."""
    best: tuple[int, np.ndarray, np.ndarray] | None = None
    for seed in seeds:
        moving = kf_free.violated_by(transform_points(seed, pts), margin_m)
        gone = free_now.violated_by(transform_points(inverse(seed), kf.points), margin_m)
        k = int(moving.sum()) + int(gone.sum())
        if best is None or k < best[0]:
            best = (k, moving, gone)
        if k == 0:
            break
    if best is None or best[0] == 0:
        return kf, pts
    _, moving, gone = best
    if moving.sum() > MOVING_MAX_SHARE * len(pts) or gone.sum() > MOVING_MAX_SHARE * max(kf.count, 1):
        return kf, pts
    return (kf.without(gone) if gone.any() else kf), pts[~moving]


def _far(pose: np.ndarray, guess: np.ndarray, xy_m: float, yaw_rad: float) -> bool:
    d = pose - guess
    return math.hypot(d[0], d[1]) > xy_m or abs(float(wrap_angle(d[2]))) > yaw_rad


# -- laser odometry over a whole scan topic -----------------------------------------------------------
@dataclass(frozen=True)
class LaserOdometry:
    """Per scan: its keyframe index, pose relative to the keyframe, covariance, and the chained poses."""

    stamps: np.ndarray  # [N]
    keyframe: np.ndarray  # int [N] index of the scan this one was matched against (itself for the first)
    relative: np.ndarray  # [N, 3] pose in the keyframe's base frame
    cov: np.ndarray  # [N, 3, 3]
    ok: np.ndarray  # bool [N]
    poses: np.ndarray  # [N, 3] chained base poses, first = (0, 0, 0)
    degenerate: np.ndarray  # bool [N]: some direction was unconstrained (it took the seed's motion)


def laser_odometry(
    scans: Scans,
    order: np.ndarray,
    offset: Pose2D,
    settings: ScanMatchSettings,
    seed_motion: np.ndarray | None,
    warnings: Counter[str],
) -> LaserOdometry:
    """Match the scans ``order`` (indices, time order) each against the current keyframe.

    ``seed_motion`` [len(order), 3]: the wheel-odometry base pose at each scan (any frame) to seed the
    match with its motion; None: constant velocity from the previous matches.
    """
    n = len(order)
    angles = scans.angles
    poses = np.zeros((n, 3))
    rel = np.zeros((n, 3))
    cov = np.zeros((n, 3, 3))
    ok = np.zeros(n, dtype=bool)
    kf_index = np.zeros(n, dtype=np.int64)
    degenerate = np.zeros(n, dtype=bool)
    stamps = scans.stamps[order]
    kf: Keyframe | None = None
    kf_i = 0
    velocity = np.zeros(3)  # per second, in the base frame, for the constant-velocity seed
    fail_var = settings.failure_std_m**2
    # far returns are noisy (range noise grows with range, normals from sparse beams): not matched
    rmax = min(scans.range_max, settings.match_range_max_m)
    margin = settings.moving_margin_m
    kf_free = None
    for j, si in enumerate(order):
        pts = scan_points(scans.ranges[si], angles, scans.range_min, rmax, offset)
        free_now = free_space(scans.ranges[si], angles, scans.range_min, scans.range_max, offset)
        if kf is None:
            if len(pts) >= settings.min_inliers:
                kf = make_keyframe(scans.ranges[si], angles, scans.range_min, rmax, offset)
                kf_i, kf_free = j, free_now
            else:
                warnings["scanmatch: too few returns for a first keyframe"] += 1
            kf_index[j] = j
            ok[j] = kf is not None
            cov[j] = np.diag([fail_var] * 3) if kf is None else np.zeros((3, 3))
            continue
        # the guess of this scan's pose: previous pose plus the seed motion
        if seed_motion is not None:
            motion = between(seed_motion[j - 1], seed_motion[j])
        else:
            motion = velocity * float(stamps[j] - stamps[j - 1])
        guess = compose(poses[j - 1], motion)
        init = between(poses[kf_i], guess)
        prior = None
        sd_xy = sd_th = 0.0
        if seed_motion is not None:
            sd_xy = settings.seed_std_m + settings.seed_std_fraction * math.hypot(motion[0], motion[1])
            sd_th = settings.seed_std_rad + settings.seed_std_fraction * abs(motion[2])
            prior = settings.match_noise_m**2 * np.diag([sd_xy**-2, sd_xy**-2, sd_th**-2])
        ref, src = kf, pts
        dt = float(stamps[j] - stamps[j - 1])
        steady = between(poses[kf_i], compose(poses[j - 1], velocity * dt))  # the last matches' motion
        if margin is not None and kf_free is not None:
            ref, src = without_moving(kf, kf_free, pts, free_now, [init, steady], margin)
        m = icp(ref, src, init, settings, prior)
        if seed_motion is not None and (
            not m.ok or (m.degenerate and _far(m.pose, init, 3 * sd_xy, 3 * sd_th))
        ):
            # a wheel slip (turning in place on a smooth floor) puts the wheels' guess out of the
            # matcher's reach, or far enough off that what a degenerate match takes from it is wrong
            # too: standing still (what a slipping robot does), or the laser's own steady motion, is
            # the better guess
            for other in (between(poses[kf_i], poses[j - 1]), steady):
                retry = icp(ref, src, other, settings)
                if retry.ok:
                    warnings["scanmatch: the wheels' guess was off, matched from the laser's own motion"] += 1
                    m = retry
                    break
        kf_index[j] = kf_i
        dropped = False
        if m.ok and seed_motion is not None and settings.seed_gate_sigma is not None:
            # wheels do not err by this much in one scan interval, a confident wrong match does (a moving
            # robot as the only feature along a corridor): take the wheels' motion instead
            k = settings.seed_gate_sigma
            if _far(m.pose, init, k * sd_xy, k * sd_th):
                warnings["scanmatch: match far from the wheel odometry, dropped"] += 1
                m = Match(init, np.diag([fail_var] * 3), False, m.inliers, m.degenerate)
                dropped = True
        if m.ok:
            rel[j] = m.pose
            poses[j] = compose(poses[kf_i], m.pose)
            ok[j] = True
            if m.degenerate:
                degenerate[j] = True
                warnings["scanmatch: degenerate geometry"] += 1
        else:
            rel[j] = init
            poses[j] = guess
            if not dropped:
                warnings["scanmatch: match failed"] += 1
        cov[j] = m.cov
        if dt > 0:
            velocity = between(poses[j - 1], poses[j]) / dt
        # a new keyframe once far enough from the old one (a failed scan only if nothing else is left)
        far = np.hypot(rel[j, 0], rel[j, 1]) > settings.keyframe_distance_m or abs(rel[j, 2]) > (
            settings.keyframe_angle_rad
        )
        if far and len(pts) >= settings.min_inliers and (m.ok or not ok[j]):
            kf = make_keyframe(scans.ranges[si], angles, scans.range_min, rmax, offset)
            kf_i, kf_free = j, free_now
    return LaserOdometry(stamps, kf_index, rel, cov, ok, poses, degenerate)
