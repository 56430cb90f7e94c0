"""The local map laser odometry matches against: the points of the last few scans, in the odometry frame.

Two views of the same points: a likelihood field (each cell's closeness to the nearest point) for the
correlative search, and the points with their surface normals in a k-d tree for point-to-line ICP.
Matching against many scans rather than one keyframe is what keeps a sparse 180° scan of a long corridor
matchable: the walls seen a few metres back are still in the map.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from .. import se2
from . import kernels
from .deskew import Sweep, deskew

FIELD_MARGIN_M = 2.0  # the field extends this far beyond the points (a scan seen from a little farther)
BLOCK = 4  # fine cells per coarse cell of the branch-and-bound search, along each axis
INDEX_CELLS = (
    2  # the nearest-neighbour buckets' side, in map cells (a third of ICP's first correspondence bound)
)


@dataclass(frozen=True)
class LikelihoodField:
    """exp(-d² / 2σ²) of each cell's distance d to the nearest map point, float32 [rows, cols]."""

    values: np.ndarray
    origin_xy: tuple[float, float]  # world position of the lower-left corner of cell (0, 0)
    resolution_m: float

    @cached_property
    def block_max(self) -> np.ndarray:
        """Each cell: the max of the fine cells in the BLOCK × BLOCK block starting at it (an upper bound
        of every candidate under it); computed once per field, not once per scan searched on it."""
        kernel = np.ones((BLOCK, BLOCK), np.uint8)
        # cv2.dilate's anchor puts the block at [i - anchor, i - anchor + BLOCK): anchor 0, [i, i + BLOCK)
        return cv2.dilate(self.values, kernel, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT, borderValue=0)

    def cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of world points [..., 2], clipped to the border (its cells are zero)."""
        r = self.resolution_m
        col = np.floor((xy[..., 0] - self.origin_xy[0]) / r).astype(np.int64)
        row = np.floor((xy[..., 1] - self.origin_xy[1]) / r).astype(np.int64)
        h, w = self.values.shape
        return np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)


class PointIndex:
    """The nearest-neighbour index ICP associates with: a bucket grid of ``cell_m`` cells (the local map's
    points cover a few rooms, so a query looks at a few buckets). ``query`` answers as scipy's
    ``cKDTree.query(points, distance_upper_bound=d)`` does, without a tree to build for every map."""

    def __init__(self, xy: np.ndarray, cell_m: float) -> None:
        self.xy = np.ascontiguousarray(xy, dtype=np.float64)
        self.cell_m = float(cell_m)
        self._order, self._start, self._lo, self._nx, self._ny = kernels.grid_index(self.xy, self.cell_m)

    @property
    def index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int, float]:
        """The bucket grid as the kernels take it: (order, starts, lower-left corner, columns, rows, side)."""
        return (self._order, self._start, self._lo, self._nx, self._ny, self.cell_m)

    def query(self, points: np.ndarray, distance_upper_bound: float) -> tuple[np.ndarray, np.ndarray]:
        """(distances, indices) of each point's nearest indexed point closer than the bound (inf and
        ``len(xy)`` where none is)."""
        q = np.ascontiguousarray(points, dtype=np.float64)
        return kernels.nearest(self.xy, *self.index, q, float(distance_upper_bound))


@dataclass(frozen=True)
class Beams:
    """A scan's beams as seen from its sensor: what free space it saw (for carving the local map)."""

    origin: np.ndarray  # [3] the sensor's pose in the frame of the scan's points
    angle_min: float
    angle_increment: float
    ranges: np.ndarray  # float64 [beams], NaN where the beam returned nothing usable
    beside: int = 0  # the beams either side of a bracketing pair that must see past a point too

    def moved(self, pose: np.ndarray) -> Beams:
        origin = se2.compose(pose, self.origin)
        return Beams(origin, self.angle_min, self.angle_increment, self.ranges, self.beside)


@dataclass(frozen=True)
class ScanPoints:
    """One scan's returns in the base frame, with unit surface normals (NaN where none could be fit),
    and its beams where it carves free space."""

    xy: np.ndarray  # [N, 2]
    normals: np.ndarray  # [N, 2]
    beams: Beams | None = None

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    def moved(self, pose: np.ndarray) -> ScanPoints:
        c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
        rot = np.array([[c, -s], [s, c]])
        beams = None if self.beams is None else self.beams.moved(pose)
        return ScanPoints(se2.transform_points(pose, self.xy), self.normals @ rot.T, beams)

    def kept(self, keep: np.ndarray) -> ScanPoints:
        return ScanPoints(self.xy[keep], self.normals[keep], self.beams)


class LocalMap:
    """The points of the last ``max_scans`` scans added, in the odometry frame; with ``carve_margin_m``,
    each scan added removes the points its beams passed clearly through (see :func:`carved`)."""

    def __init__(
        self, resolution_m: float, max_scans: int, field_sigma_m: float, carve_margin_m: float | None = None
    ) -> None:
        self.resolution_m = resolution_m
        self.field_sigma_m = field_sigma_m
        self.carve_margin_m = carve_margin_m
        self.carved = 0  # points removed so far
        self._scans: deque[ScanPoints] = deque(maxlen=max_scans)
        self._field: LikelihoodField | None = None
        self._tree: tuple[PointIndex, np.ndarray, np.ndarray] | None = None
        self._points: tuple[np.ndarray, np.ndarray] | None = None
        self._len = 0

    def __len__(self) -> int:
        return self._len

    def add(self, points_world: ScanPoints) -> None:
        if self.carve_margin_m is not None and points_world.beams is not None:
            self._carve(points_world.beams, self.carve_margin_m)
        if len(self._scans) == self._scans.maxlen:  # the oldest scan leaves
            self._len -= len(self._scans[0])
        self._scans.append(points_world)
        self._len += len(points_world)
        self._field = None
        self._tree = None
        self._points = None

    def _carve(self, beams: Beams, margin_m: float) -> None:
        """Remove the points the beams passed clearly through: a moving object (a person, another robot)
        leaves no trail of its past positions for the next scans to lock onto."""
        if not self._scans:
            return
        xy, normals = self.points()  # concatenated already for the last match's field and tree
        gone = carved(xy, normals, beams, margin_m)
        if not gone.any():
            return
        ends = np.cumsum([len(s) for s in self._scans])
        for i, part in enumerate(np.split(gone, ends[:-1])):
            if part.any():
                self._scans[i] = self._scans[i].kept(~part)
        n = int(gone.sum())
        self._len -= n
        self.carved += n
        self._points = None

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """The scans' points and normals, concatenated (once for the field and the tree)."""
        if self._points is None:
            xy = np.concatenate([s.xy for s in self._scans])
            normals = np.concatenate([s.normals for s in self._scans])
            self._points = (xy, normals)
        return self._points

    def field(self) -> LikelihoodField:
        if self._field is None:
            self._field = likelihood_field(self.points()[0], self.resolution_m, self.field_sigma_m)
        return self._field

    def tree(self) -> tuple[PointIndex, np.ndarray, np.ndarray]:
        """A nearest-neighbour index over the points that have a normal, with those points and normals."""
        if self._tree is None:
            xy, normals = self.points()
            ok = np.isfinite(normals[:, 0])
            self._tree = (PointIndex(xy[ok], INDEX_CELLS * self.resolution_m), xy[ok], normals[ok])
        return self._tree


def likelihood_field(xy: np.ndarray, res: float, sigma_m: float) -> LikelihoodField:
    """The likelihood field of points ``xy`` [N, 2] (non-empty) at ``res``, peaks ``sigma_m`` wide."""
    # per column: numpy's reduction along axis 0 of an [N, 2] array is 8 × slower (the same values)
    lo = np.array([xy[:, 0].min(), xy[:, 1].min()]) - FIELD_MARGIN_M
    hi = np.array([xy[:, 0].max(), xy[:, 1].max()]) + FIELD_MARGIN_M
    origin = (math.floor(lo[0] / res) * res, math.floor(lo[1] / res) * res)
    w = math.ceil((hi[0] - origin[0]) / res) + 1
    h = math.ceil((hi[1] - origin[1]) / res) + 1
    free = np.full((h, w), 255, dtype=np.uint8)
    col = ((xy[:, 0] - origin[0]) / res).astype(np.int64)
    row = ((xy[:, 1] - origin[1]) / res).astype(np.int64)
    free[row, col] = 0
    dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * np.float32(res)
    values = np.exp(-(dist * dist) / np.float32(2.0 * sigma_m * sigma_m)).astype(np.float32)
    values[0, :] = values[-1, :] = 0.0  # the border is where points off the field are clipped to
    values[:, 0] = values[:, -1] = 0.0
    return LikelihoodField(values, origin, res)


GRAZING_COS = 0.2  # a beam meeting a surface more obliquely than this (78°) carves none of it
# a point is carved only where the beams within this angle either side of its bracketing pair saw past it
# too: a scan matched a fraction of a degree off would otherwise carve the edges of door frames and
# corners, the points that hold the yaw (on the MIT CSAIL split, whose SICK beams are 0.5° apart, one
# robot's map turned 0.7° more and the merged map's StS fell 0.686 -> 0.595 with the pair alone; 0.636 with
# the beam beside each). An angle, not a beam count: an LDS-01's beams are 1° apart, and one beam beside
# each would widen the tolerance to 2°, which keeps a moving robot's trail (building7's tb3_1, 0.55 m)
CARVE_YAW_RAD = math.radians(0.5)


def carved(xy: np.ndarray, normals: np.ndarray, beams: Beams, margin_m: float) -> np.ndarray:
    """bool [N]: which points the beams passed clearly through (free-space carving).

    A point is carved where both beams bracketing its bearing (and ``beams.beside`` beside them each)
    returned farther than the point by more than a margin: ``margin_m`` (the pose's and the voxel's error)
    plus a beam spacing at the point's range, divided by the cosine of the beam's incidence on the point's
    surface (a wall seen at a grazing angle moves far along the beam for a small error of the pose; a
    point without a normal is taken as seen at the most grazing angle carved). Points outside the field of
    view, on a surface the beam runs nearly along (a wall seen edge-on), or whose beams returned nothing
    usable (glass, a black surface, out of range) are kept.
    """
    n = len(beams.ranges)
    gone = np.zeros(len(xy), dtype=bool)
    if not len(xy) or n < 2:
        return gone
    o = beams.origin
    dx, dy = xy[:, 0] - o[0], xy[:, 1] - o[1]
    rho = np.hypot(dx, dy)
    inc = abs(beams.angle_increment)
    turn = math.copysign(1.0, beams.angle_increment)  # beams ordered clockwise count the other way
    u = (turn * (np.arctan2(dy, dx) - o[2] - beams.angle_min)) % (2 * math.pi) / max(inc, 1e-12)
    k0 = np.floor(u).astype(np.int64)
    full = n * inc >= 2 * math.pi - 0.5 * inc  # a 360° scan: the last beam brackets with the first
    k1 = (k0 + 1) % n if full else k0 + 1
    inside = (k0 < n) & (k1 < n) & (rho > 1e-6)
    k0, k1 = np.where(inside, k0, 0), np.where(inside, k1, 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.abs(normals[:, 0] * dx + normals[:, 1] * dy) / rho
        # no surface fitted (an object's edge, a wall seen obliquely): the widest margin
        cos = np.where(np.isfinite(cos), cos, GRAZING_COS)
        margin = (margin_m + rho * inc) / np.maximum(cos, GRAZING_COS)
        beyond = np.minimum(beams.ranges[k0], beams.ranges[k1])  # NaN where either beam is
        for d in range(1, beams.beside + 1):  # and those beside them: the match's yaw is not exact
            a0 = (k0 - d) % n if full else np.clip(k0 - d, 0, n - 1)
            a1 = (k1 + d) % n if full else np.clip(k1 + d, 0, n - 1)
            beyond = np.minimum(beyond, np.minimum(beams.ranges[a0], beams.ranges[a1]))
        gone = inside & (cos >= GRAZING_COS) & (beyond > rho + margin)
    return gone


def scan_points(
    ranges_m: np.ndarray,
    angles_rad: np.ndarray,
    range_min_m: float,
    range_max_m: float,
    offset: np.ndarray,
    voxel_m: float,
    sweep: Sweep | None = None,
) -> ScanPoints:
    """A scan's returns (no-returns and out-of-range beams left out) in the base frame, one per voxel,
    with normals fitted over neighbouring beams (NaN where they do not lie on a line); with ``sweep``,
    moved to the base's pose at the middle of the sweep."""
    r = np.asarray(ranges_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & (r >= range_min_m) & (r <= range_max_m)
    r = np.where(ok, r, 0.0)  # no-returns and NaN beams take no part (and spread no NaN or inf)
    a = angles_rad + offset[2]
    xy = np.column_stack([offset[0] + r * np.cos(a), offset[1] + r * np.sin(a)])
    if sweep is not None:
        xy = deskew(xy, sweep.beam_times_s, sweep.velocity)
    normals = _beam_normals(xy, ok, r)
    spacing = float(angles_rad[1] - angles_rad[0]) if len(angles_rad) > 1 else 0.0
    first_angle, step = (float(angles_rad[0]) if len(angles_rad) else 0.0), spacing
    if sweep is not None and len(angles_rad) > 1:  # the beams turned with the base over the sweep
        times, w = sweep.beam_times_s, float(sweep.velocity[2])
        first_angle, step = first_angle + w * float(times[0]), step + w * float(times[1] - times[0])
    # the beams beside, from the sensor's own spacing (a deskewed sweep's varies with the turn by a few %)
    beside = int(CARVE_YAW_RAD / abs(spacing) + 1e-6) if spacing else 0
    beams = Beams(np.asarray(offset, dtype=np.float64), first_angle, step, np.where(ok, r, np.nan), beside)
    xy, normals = xy[ok], normals[ok]
    if len(xy) == 0:
        return ScanPoints(xy, normals, beams)
    # one point per voxel: near walls are sampled densely by the beams, far ones sparsely; without
    # thinning the near ones would dominate every match
    first = one_per_voxel(xy, voxel_m)
    return ScanPoints(xy[first], normals[first], beams)


def one_per_voxel(xy: np.ndarray, voxel_m: float) -> np.ndarray:
    """Indices (ascending) of the first point in each ``voxel_m`` voxel."""
    keys = np.floor(xy / voxel_m).astype(np.int64)
    _, first = np.unique(keys[:, 0] * 1_000_003 + keys[:, 1], return_index=True)
    first.sort()
    return first


NORMAL_HALF = 2  # a normal is fitted to 2 * NORMAL_HALF + 1 consecutive beams


def _beam_normals(xy: np.ndarray, ok: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """Unit normals (pointing to the sensor side) from a line fit over neighbouring valid beams: the
    smaller eigenvector of the window's scatter matrix, kept where the eigenvalues' ratio says the
    window is line-like and its spread is within a few beams' spacing at this range (not a corner or a
    gap); NaN elsewhere."""
    return kernels.beam_normals(xy, ok, ranges, NORMAL_HALF)
