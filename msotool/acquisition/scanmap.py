"""Scan-to-map refinement: each scan's pose matched against the robot's own map built so far.

Keyframe ICP drifts whenever the keyframe changes; matching against the map built so far (as Hector SLAM's
and Cartographer's real-time matchers do) ties every scan to everything the robot has seen nearby, so
the error stops growing where the robot revisits. The map is a log-odds grid (``mapping.LogOddsMap``,
so people walking by are cleared again) plus, per cell, the mean of the returns that fell in it (sub-cell
wall positions). A view around the robot is rebuilt every few scans: the occupied cells' mean points,
their line normals (PCA over the 5 x 5 neighbourhood, from box filters) and, for every cell of the view,
the nearest usable occupied cell (``cv2.distanceTransformWithLabels``). Association is then one array
lookup per point, and the match is the keyframe matcher's point-to-line Gauss-Newton, with its failure
and degeneracy tests (``scanmatch.icp``).
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..config import MappingSettings, ScanMatchSettings
from ..model import Pose2D, Scans, wrap_angle
from .mapping import LogOddsMap
from .scanmatch import (
    MOVING_MAX_SHARE,
    LaserOdometry,
    Match,
    between,
    compose,
    icp,
    line_table,
    scan_points,
    transform_points,
)

VIEW_MARGIN_M = 1.0  # the view reaches this far beyond the matched range
NORMAL_BOX = 5  # cells: neighbourhood of the normals' line fit
MIN_NORMAL_CELLS = 3
SEED_DISAGREE_M = 0.03  # chain and wheel motion this far apart: both are tried as seeds
SEED_DISAGREE_RAD = 0.02
WHEEL_SEED_WINS = 1.1  # the wheels' seed is taken if its match has this many times the inliers
SURFACE_HIT_DEPTH_CELLS = 0.0
SURFACE_FREE_SHORTFALL_CELLS = 1.5
REBUILD_MOVE_M = 0.5  # ... or sooner, once the robot is this far from the view's centre


@dataclass
class MapView:
    """Occupied cells near the robot as points with normals, and each cell's nearest one."""

    points: np.ndarray  # [K, 2] map frame
    normals: np.ndarray  # [K, 2]
    count: int
    nearest: np.ndarray  # int32: index into points of the nearest usable cell, -1 if none, too far or border
    origin_xy: tuple[float, float]  # the view's cell (0, 0) corner
    resolution_m: float
    centre_xy: tuple[float, float]
    clear: np.ndarray | None = None  # bool [h, w]: free, and so is every cell within the moving margin
    map_frame: bool = True
    nearest_corner: tuple[int, int] = (0, 0)  # the view cell (row, column) of nearest[0, 0]
    points_xy: np.ndarray = field(init=False)  # [2, K]: the points as x and y rows (fast gathers)
    lines: np.ndarray = field(init=False)  # [3, K]: ``scanmatch.line_table``

    def __post_init__(self) -> None:
        self.points_xy = np.ascontiguousarray(self.points.T)
        self.lines = line_table(self.points, self.normals)

    def in_clear(self, pts: np.ndarray) -> np.ndarray:
        """Which map-frame points [N, 2] fall where the map is clearly free: on something that was not
        there when the robot looked before (a person walking by)."""
        out = np.zeros(len(pts), dtype=bool)
        if self.clear is None:
            return out
        rows, r, c = self._cells(pts[:, 0], pts[:, 1], self.clear.shape, (0, 0))
        out[rows] = self.clear[r, c]
        return out

    def _cells(
        self, px: np.ndarray, py: np.ndarray, shape: tuple[int, ...], corner: tuple[int, int]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The points inside a grid of ``shape`` whose cell (0, 0) is the view's cell ``corner``, and
        their cells there: (point indices, rows, columns)."""
        h, w = shape
        c = np.floor((px - self.origin_xy[0]) / self.resolution_m).astype(np.int64) - corner[1]
        r = np.floor((py - self.origin_xy[1]) / self.resolution_m).astype(np.int64) - corner[0]
        rows = np.flatnonzero((c >= 0) & (c < w) & (r >= 0) & (r < h))
        return rows, r[rows], c[rows]

    def associate(self, px: np.ndarray, py: np.ndarray, max_d: float) -> tuple[np.ndarray, np.ndarray]:
        """Each point's nearest usable map point, if within max_d: (point indices, map point indices)."""
        # ``nearest`` has a border of -1: a point off the table is clipped onto it (and truncation toward
        # zero, not floor, only matters below column or row 1, which is border too)
        h, w = self.nearest.shape
        r0, c0 = self.nearest_corner
        inv = 1.0 / self.resolution_m
        c = ((px - (self.origin_xy[0] + c0 * self.resolution_m)) * inv).astype(np.int64)
        r = ((py - (self.origin_xy[1] + r0 * self.resolution_m)) * inv).astype(np.int64)
        np.clip(c, 0, w - 1, out=c)
        np.clip(r, 0, h - 1, out=r)
        k = self.nearest.take(r * w + c)
        rows = np.flatnonzero(k >= 0)
        k = k[rows]
        d2 = (self.points_xy[0].take(k) - px[rows]) ** 2 + (self.points_xy[1].take(k) - py[rows]) ** 2
        near = d2 <= max_d * max_d
        return rows[near], k[near]


class ScanMap:
    """The robot's map built so far at the refined poses: log-odds plus per-cell sums of the returns."""

    def __init__(self, resolution_m: float, settings: MappingSettings) -> None:
        # the cells the returns fall in, not the output map's cells behind the surface: each cell's mean
        # return is then on the wall's surface, and the surface band one cell thick (the matched points)
        self.lo = LogOddsMap(resolution_m, settings, SURFACE_HIT_DEPTH_CELLS, SURFACE_FREE_SHORTFALL_CELLS)
        self.sums = np.zeros((0, 0, 3))  # per cell: sum x, sum y (m, map frame), returns
        p = settings.occupied_above
        self.occupied_logodds = math.log(p / (1.0 - p))
        q = settings.free_below
        self.free_logodds = math.log(q / (1.0 - q))

    def add(
        self,
        sensor_poses: np.ndarray,
        ranges_m: np.ndarray,
        angles_rad: np.ndarray,
        range_min_m: float,
        range_max_m: float,
    ) -> None:
        """Fold scans [N, B] taken at ``sensor_poses`` [N, 3] into the map."""
        if len(sensor_poses) == 0:
            return
        old_origin, old_shape = self.lo.origin_xy, self.lo.logodds.shape
        self.lo.integrate_batch(sensor_poses, ranges_m, angles_rad, range_min_m, range_max_m)
        res = self.lo.resolution_m
        if self.lo.logodds.shape != old_shape:
            # the grid grew (on any side): move the sums to the new cells
            grown = np.zeros((*self.lo.logodds.shape, 3))
            if self.sums.size:
                dc = round((old_origin[0] - self.lo.origin_xy[0]) / res)
                dr = round((old_origin[1] - self.lo.origin_xy[1]) / res)
                grown[dr : dr + old_shape[0], dc : dc + old_shape[1]] = self.sums
            self.sums = grown
        r = np.asarray(ranges_m, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            hit = np.isfinite(r) & (r >= range_min_m) & (r <= range_max_m)
        r = np.where(hit, r, 0.0)
        a = angles_rad[None, :] + sensor_poses[:, 2:3]
        x = (sensor_poses[:, 0:1] + r * np.cos(a))[hit]
        y = (sensor_poses[:, 1:2] + r * np.sin(a))[hit]
        ox, oy = self.lo.origin_xy
        h, w = self.lo.logodds.shape
        c = np.clip(((x - ox) / res).astype(np.int64), 0, w - 1)
        rr = np.clip(((y - oy) / res).astype(np.int64), 0, h - 1)
        flat = self.sums.reshape(-1, 3)
        idx = rr * w + c
        np.add.at(flat, (idx, 0), x)
        np.add.at(flat, (idx, 1), y)
        np.add.at(flat, (idx, 2), 1.0)

    def view(
        self, x_m: float, y_m: float, radius_m: float, max_d_m: float, moving_margin_m: float | None = None
    ) -> MapView | None:
        """The occupied cells within ``radius_m`` of (x_m, y_m) as a :class:`MapView` (None: no map yet),
        with the cells free for ``moving_margin_m`` around (None: not computed)."""
        h, w = self.lo.logodds.shape
        if h == 0 or w == 0:
            return None
        res = self.lo.resolution_m
        ox, oy = self.lo.origin_xy
        c0 = max(0, math.floor((x_m - radius_m - ox) / res))
        r0 = max(0, math.floor((y_m - radius_m - oy) / res))
        c1 = min(w, math.ceil((x_m + radius_m - ox) / res))
        r1 = min(h, math.ceil((y_m + radius_m - oy) / res))
        if c1 - c0 < 2 or r1 - r0 < 2:
            return None
        occupied = cv2.findNonZero((self.lo.logodds[r0:r1, c0:c1] > self.occupied_logodds).view(np.uint8))
        if occupied is None:
            return None
        # (x, y) in raster order, as np.nonzero gives them; OpenCV 4 adds an axis of length 1
        occupied = occupied.reshape(-1, 2).astype(np.int64)
        xs, ys = occupied[:, 0], occupied[:, 1]
        cell = self.sums[ys + r0, xs + c0]  # [K, 3]
        seen = cell[:, 2] > 0
        ys, xs, cell = ys[seen], xs[seen], cell[seen]
        vx0, vy0 = ox + c0 * res, oy + r0 * res
        shape = (r1 - r0, c1 - c0)
        if len(ys) < 3:
            return None
        # the filters and the distance transform run only over the occupied cells' bounding box, padded
        # by what they can reach (the chamfer distance runs up to 5% short of the Euclidean)
        bb = (int(ys.min()), int(xs.min()), int(ys.max()) + 1, int(xs.max()) + 1)
        half = NORMAL_BOX // 2
        b0r, b0c = max(bb[0] - half, 0), max(bb[1] - half, 0)
        bshape = (min(bb[2] + half, shape[0]) - b0r, min(bb[3] + half, shape[1]) - b0c)
        by, bx = ys - b0r, xs - b0c
        # mean return per cell, relative to the view's corner (float32 box filters stay precise)
        mx = np.zeros(bshape, dtype=np.float32)
        my = np.zeros(bshape, dtype=np.float32)
        o = np.zeros(bshape, dtype=np.float32)
        mx[by, bx] = cell[:, 0] / cell[:, 2] - vx0
        my[by, bx] = cell[:, 1] / cell[:, 2] - vy0
        o[by, bx] = 1.0
        k = (NORMAL_BOX, NORMAL_BOX)

        def box(a: np.ndarray) -> np.ndarray:
            return cv2.boxFilter(a, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)

        cnt = box(o)
        sx, sy = box(mx), box(my)
        sxx, syy, sxy = box(mx * mx), box(my * my), box(mx * my)
        # (ys, xs) are in raster order, as distanceTransformWithLabels numbers its zero pixels
        m = np.maximum(cnt[by, bx], 1.0).astype(np.float64)
        ex, ey = sx[by, bx] / m, sy[by, bx] / m
        cxx = sxx[by, bx] / m - ex * ex
        cyy = syy[by, bx] / m - ey * ey
        cxy = sxy[by, bx] / m - ex * ey
        theta = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
        disc = np.sqrt(np.maximum(0.25 * (cxx - cyy) ** 2 + cxy**2, 0.0))
        lmin, lmax = 0.5 * (cxx + cyy) - disc, 0.5 * (cxx + cyy) + disc
        usable = (cnt[by, bx] >= MIN_NORMAL_CELLS) & (lmin < 0.05 * np.maximum(lmax, 1e-12))
        if int(usable.sum()) < 3:
            return None
        ys, xs = ys[usable], xs[usable]
        pts = np.column_stack([mx[by[usable], bx[usable]] + vx0, my[by[usable], bx[usable]] + vy0])
        pts = pts.astype(np.float64)
        normals = np.column_stack([-np.sin(theta[usable]), np.cos(theta[usable])])
        reach = max_d_m + 2.0 * res
        pad = math.ceil(reach / res / 0.95) + 1
        n0r, n0c = max(int(ys.min()) - pad, 0), max(int(xs.min()) - pad, 0)
        n1r, n1c = min(int(ys.max()) + 1 + pad, shape[0]), min(int(xs.max()) + 1 + pad, shape[1])
        src = np.ones((n1r - n0r, n1c - n0c), dtype=np.uint8)
        src[ys - n0r, xs - n0c] = 0
        dist, labels = cv2.distanceTransformWithLabels(
            src, cv2.DIST_L2, cv2.DIST_MASK_3, labelType=cv2.DIST_LABEL_PIXEL
        )
        labels[dist > reach / res] = 0
        nearest = np.full((n1r - n0r + 2, n1c - n0c + 2), -1, dtype=np.int32)  # a border of -1
        np.subtract(labels, 1, out=nearest[1:-1, 1:-1])
        clear = None
        if moving_margin_m is not None:
            side = 2 * math.ceil(moving_margin_m / res) + 1
            free = (self.lo.logodds[r0:r1, c0:c1] < self.free_logodds).astype(np.uint8)
            clear = cv2.erode(free, np.ones((side, side), np.uint8), borderValue=0).astype(bool)
        corner = (n0r - 1, n0c - 1)  # the border's
        return MapView(pts, normals, len(pts), nearest, (vx0, vy0), res, (x_m, y_m), clear, True, corner)


@dataclass(frozen=True)
class MapMatches:
    """Per scan: the refined base pose (map frame, first = the chain's first), its covariance, flags."""

    poses: np.ndarray  # [N, 3]
    cov: np.ndarray  # [N, 3, 3] in the map frame
    ok: np.ndarray  # bool [N]: matched against the map (else the chain's motion was taken)
    degenerate: np.ndarray  # bool [N]


def wheel_seed_wins(chain: Match, wheels: Match, chain_measured: bool) -> bool:
    """Whether the match from the wheels' seed replaces the one from the keyframe chain's: where the
    chain's failed, or where it explains clearly more of the scan (WHEEL_SEED_WINS times the inliers).
    A degenerate match keeps its seed's motion along what it cannot see; where the keyframe matches
    measured every direction of the chain's motion (``chain_measured``), the wheels' motion there is
    the slip itself, so a degenerate match from the wheels' seed does not win (building7 tb3_6 at 169 s
    took 0.09 rad of a slip in two scans so, and its map turned with it)."""
    if not wheels.ok:
        return False
    if not chain.ok:
        return True
    return wheels.inliers > WHEEL_SEED_WINS * chain.inliers and not (wheels.degenerate and chain_measured)


def refine_against_map(
    scans: Scans,
    order: np.ndarray,
    offset: Pose2D,
    settings: ScanMatchSettings,
    mapping: MappingSettings,
    resolution_m: float,
    chain: LaserOdometry,
    seed_motion: np.ndarray | None,
    warnings: Counter[str],
) -> MapMatches:
    """Match the scans ``order`` each against the map of the scans before it (at their refined poses),
    seeded by the previous refined pose and the keyframe chain's motion since. Where that match fails or
    the chain disagrees with the wheels (``seed_motion`` [N, 3], the wheel odometry at each scan, or
    None), the wheels' motion is tried as the seed too. A failed or dropped match takes the chain's
    motion (and the failure covariance)."""
    n = len(order)
    poses = np.zeros((n, 3))
    cov = np.zeros((n, 3, 3))
    ok = np.zeros(n, dtype=bool)
    degenerate = np.zeros(n, dtype=bool)
    if n == 0:
        return MapMatches(poses, cov, ok, degenerate)
    angles = scans.angles
    rmax = min(scans.range_max, settings.match_range_max_m)
    radius = rmax + VIEW_MARGIN_M
    off = np.asarray(offset, dtype=np.float64)
    fail_var = settings.failure_std_m**2
    smap = ScanMap(resolution_m, mapping)
    poses[0] = chain.poses[0]
    cov[0] = 0.0
    ok[0] = True
    pending = 0  # scans [pending, j) are not in the map yet
    view: MapView | None = None
    view_j = -(10**9)
    sd_xy, sd_th = settings.map_prior_std_m, settings.map_prior_std_rad
    # the map is built at the matched poses: a weakly measured direction random-walks through it, so it
    # keeps the seed's motion sooner than a keyframe match does
    settings = dataclasses.replace(settings, degenerate_std_m=settings.map_degenerate_std_m)
    prior = settings.match_noise_m**2 * np.diag([sd_xy**-2, sd_xy**-2, sd_th**-2])
    for j in range(1, n):
        guess = chain_guess = compose(poses[j - 1], between(chain.poses[j - 1], chain.poses[j]))
        wheel_guess = None
        if seed_motion is not None:
            wheel_guess = compose(poses[j - 1], between(seed_motion[j - 1], seed_motion[j]))
        if (
            view is None
            or j - view_j >= settings.map_rebuild_scans
            or math.hypot(guess[0] - view.centre_xy[0], guess[1] - view.centre_xy[1]) > REBUILD_MOVE_M
        ):
            idx = order[pending:j]
            smap.add(compose(poses[pending:j], off), scans.ranges[idx], angles, scans.range_min, rmax)
            pending = j
            view = smap.view(
                float(guess[0]),
                float(guess[1]),
                radius,
                settings.max_correspondence_m,
                settings.moving_margin_m,
            )
            view_j = j
        pts = scan_points(scans.ranges[order[j]], angles, scans.range_min, rmax, offset)
        if view is not None:
            # returns where the map is clearly free are on something that moved there (as in the
            # keyframe matcher); a wrong seed makes walls look so: then nothing is left out
            moving = view.in_clear(transform_points(guess, pts))
            if 0 < moving.sum() <= MOVING_MAX_SHARE * len(pts):
                pts = pts[~moving]
        m = icp(view, pts, guess, settings, prior) if view is not None else None
        if view is not None and m is not None and wheel_guess is not None:
            d = between(guess, wheel_guess)
            if not m.ok or math.hypot(d[0], d[1]) > SEED_DISAGREE_M or abs(d[2]) > SEED_DISAGREE_RAD:
                # the chain and the wheels disagree (the keyframe matcher followed a person walking past,
                # or the wheels slipped): the seed whose match explains more of the scan wins
                mw = icp(view, pts, wheel_guess, settings, prior)
                measured = bool(chain.ok[j - 1 : j + 1].all() and not chain.degenerate[j - 1 : j + 1].any())
                if wheel_seed_wins(m, mw, measured):
                    m = mw
                    guess = wheel_guess
                    warnings["scan-to-map: matched from the wheels' motion, not the keyframe chain's"] += 1
        if m is not None and m.ok:
            d = between(guess, m.pose)
            if math.hypot(d[0], d[1]) > settings.map_max_correction_m or abs(d[2]) > (
                settings.map_max_correction_rad
            ):
                # drift does not move a pose this much between two scans, a wrong match does
                warnings["scan-to-map: correction too large for one scan, dropped"] += 1
                m = None
        if m is not None and m.ok:
            poses[j] = m.pose
            cov[j] = m.cov
            ok[j] = True
            degenerate[j] = m.degenerate
        else:
            poses[j] = chain_guess
            cov[j] = np.diag([fail_var] * 3)
            warnings["scan-to-map: match failed, the keyframe chain's motion taken"] += 1
        poses[j, 2] = float(wrap_angle(poses[j, 2]))
    return MapMatches(poses, cov, ok, degenerate)
