"""Drift correction across robots (beyond the paper): one pose graph over every placed robot's path.

Each robot draws its map at its fused poses, which drift away from its start: on the MIT CSAIL split, by
0.1-0.6 m over 150-200 m paths, loop closure included. Where two robots mapped the same walls, they draw
them that far apart, and the merged map holds both. The misfit is measured where the robots' maps meet,
and spread over all the robots' paths at once:

- **nodes** every ``NODE_SPACING_M`` of travel (or ``NODE_SPACING_RAD`` of turn) along each robot's fused
  path in the world;
- **links**: at each node, the robot's walls within half its window (what it sends from there) are
  matched by ICP onto another robot's walls (each pair of robots once, the first's nodes onto the
  second's walls; the other way round measures the same offset). A match that fits (``MIN_FIT`` of
  the walls within ``FIT_CELLS``) links the node to the other robot's nearest node, as certain as the
  walls' directions make it (a corridor fixes nothing along itself), no more than ``LINK_FLOOR_CELLS``;
- **the graph**: each robot's nodes chained by its fused motion, uncertain as loop closure's drift model
  says (``acquisition.loop_closure.odometry_std_m_per_m``, ``drift_yaw_rad_per_m``); the loops it closed
  on its own path; each robot's first node fixed where its frame puts it; the links. Solved; links it
  disagrees with are dropped (χ² 99 %).

A robot far along its path, whose drift the model lets grow, moves onto robots whose walls there were
drawn closer to their starts, unless its own loops hold its shape. Where the links already agree with
the placement, nothing moves. The correction is interpolated over each robot's windows and path by time.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree
from skimage.morphology import skeletonize

from .. import se2
from ..acquisition.correlative import SearchWindow, search
from ..acquisition.loop_closure import drift_window
from ..acquisition.submap import LikelihoodField, PointIndex, likelihood_field
from ..config import LoopClosureSettings
from ..model import Grid, PackedGrid, Pose2D, Window
from ..pose_graph import Correction, Edge, Tie, agree, drift_cov, in_node_frame, solve, spaced, travel
from .evidence import OCCUPIED_MIN, EvidenceMap, disagreements
from .frames import icp, line_normals
from .geometry import grid_pixel_matrix, pose_matrix

NODE_SPACING_M = 3.0
NODE_SPACING_RAD = 0.5
GATE_M = 0.3  # ICP's first correspondence gate
MIN_OVERLAP = 0.3  # share of a node's walls within GATE_M of the other robot's, for a match to be tried
MIN_FIT = 0.5  # share of them within FIT_CELLS of the other's after ICP, for a link
FIT_CELLS = 1.5
INDEX_CELLS = 3  # the bucket side of ICP's nearest-neighbour index, in map cells (half its first gate)
MIN_WALLS = 100  # wall cells a node needs to be matched
LINK_REACH_M = 3.0  # the other robot's node a link ties to lies this close to the node
CHECKED_WINDOWS = 100  # per robot, to tell whether the correction makes the maps disagree less
# that search runs at twice the map's cells, on every fourth point of the walls' centre lines (ICP then
# refines it at the map's): on the Radish acapulco split, 55 s at the map's cells and every other point
SEARCH_CELLS = 2
FIELD_SIGMA_CELLS = 2.0  # the walls' likelihood field's peaks, in the search's cells
WALL_STD_M = 0.05  # a wall cell's position
WALL_LINES = 10.0  # a window's walls count as about this many independent measurements, not one per cell
# a link is no more precise than this: the other robot's walls there are a blend of its passes, and a
# window is moved as one piece (at one cell, office5's simulated robots, 0.01-0.05 m off, were pulled
# 0.07-0.15 m toward a slipped robot's map; at four, the MIT CSAIL split's 0.2-0.5 m went uncorrected)
LINK_FLOOR_CELLS = 2.0


@dataclass(frozen=True)
class RobotPath:
    """What the correction needs of one placed robot."""

    stamps: np.ndarray  # [N] s
    poses: np.ndarray  # [N, 3] fused, in the world
    grid: Grid  # its map, in its own frame
    frame: Pose2D  # where its map frame sits in the world
    half_m: float  # half its window's side
    loops: tuple[Tie, ...] = ()  # the loops it closed on its own path


@dataclass(frozen=True)
class _Walls:
    xy: np.ndarray  # [M, 2] in the world
    tree: cKDTree
    normals: np.ndarray  # [M, 2], NaN where not on a line
    cell_m: float

    @cached_property
    def index(self) -> PointIndex:
        """The walls in a bucket grid for the queries within ICP's gate (the overlap test, ICP, the fit):
        the compiled search answers as the tree does, in a fraction of its time over short bounds; the
        tree stays for the search's reach (metres) and the normals' k nearest."""
        return PointIndex(self.xy, INDEX_CELLS * self.cell_m)

    @cached_property
    def field(self) -> LikelihoodField:
        """The walls' likelihood field, for the correlative search (made where one is needed)."""
        res = SEARCH_CELLS * self.cell_m
        return likelihood_field(self.xy, res, FIELD_SIGMA_CELLS * res)


def correct_drift(
    robots: Mapping[str, RobotPath], settings: LoopClosureSettings
) -> tuple[dict[str, Correction], int]:
    """Per robot, what the graph moves its path by (a world-frame correction at its nodes' stamps), and
    the links the solution kept."""
    names = sorted(robots)
    idx = {r: spaced(robots[r].poses, NODE_SPACING_M, NODE_SPACING_RAD) for r in names}
    base = dict(zip(names, np.cumsum([0] + [len(idx[r]) for r in names[:-1]]), strict=True))
    initial = np.vstack([robots[r].poses[idx[r]] for r in names])
    chain = [e for r in names for e in _chain(robots[r].poses[idx[r]], int(base[r]), settings)]
    path = {r: travel(robots[r].poses) for r in names}
    chain += [e for r in names for e in _own_loops(robots[r], path[r], idx[r], int(base[r]), settings)]
    along = {r: path[r][idx[r]] for r in names}
    g = _Nodes(robots, idx, base, initial, along, {r: _walls(robots[r]) for r in names}, settings)
    links = [
        link
        for r in names
        for k in range(len(idx[r]))
        for o in names
        if o > r  # a pair once: its links either way measure the same offset
        for link in _link(r, k, o, g)
    ]
    anchors = tuple(int(base[r]) for r in names)
    solution = solve(initial, chain, links, anchors) if links else None
    kept = list(solution.kept) if solution is not None else []
    moved = solution is not None and bool(kept) and not agree(initial, kept)
    delta = np.zeros_like(initial)
    if solution is not None and moved:
        delta = se2.compose(solution.poses, se2.invert(initial))
    out = {}
    for r in names:
        rows = slice(int(base[r]), int(base[r]) + len(idx[r]))
        out[r] = Correction(robots[r].stamps[idx[r]], delta[rows], len(kept), moved)
    return out, len(kept)


def _chain(poses: np.ndarray, first: int, settings: LoopClosureSettings) -> list[Edge]:
    """One robot's nodes linked by its fused motion, as uncertain as the drift model allows."""
    path = travel(poses)
    return [
        Edge(
            first + k - 1,
            first + k,
            se2.between(poses[k - 1], poses[k]),
            drift_cov(max(float(path[k] - path[k - 1]), 1e-3), settings),
        )
        for k in range(1, len(poses))
    ]


def _own_loops(
    robot: RobotPath, path: np.ndarray, idx: np.ndarray, first: int, settings: LoopClosureSettings
) -> list[Edge]:
    """The loops the robot closed on its own path, between the nodes nearest their ends: its path meets
    them already, and without them the graph would bend a loop-closed robot as freely as one that drifted
    (a robot's own loops measure its map's shape better than other robots' walls do). ``path``: its
    travel up to each of its poses."""
    stamps = robot.stamps
    at = stamps[idx]
    edges = []
    for tie in robot.loops:
        ends = np.searchsorted(stamps, [tie.stamp_a, tie.stamp_b]).clip(0, len(stamps) - 1)
        nodes = np.abs(at[:, None] - stamps[ends][None, :]).argmin(axis=0)
        if nodes[0] == nodes[1]:
            continue
        gap = float(np.abs(path[idx[nodes]] - path[ends]).sum())  # from each end to its node
        z = se2.between(robot.poses[idx[nodes[0]]], robot.poses[idx[nodes[1]]])
        edges.append(
            Edge(first + int(nodes[0]), first + int(nodes[1]), z, tie.cov + drift_cov(gap, settings))
        )
    return edges


def _walls(robot: RobotPath) -> _Walls:
    """The robot's walls as their centre lines, in the world: a map draws a wall two to four cells thick
    (the beams' spread, passes a little apart), and ICP between thick walls stops where their bands first
    overlap (half of a 0.2 m offset, between walls 3 cells thick)."""
    rows, cols = np.nonzero(skeletonize(robot.grid.cells >= OCCUPIED_MIN))
    pix = np.vstack([cols, rows, np.ones_like(cols)]).astype(np.float64)
    xy = ((pose_matrix(robot.frame) @ grid_pixel_matrix(robot.grid)) @ pix)[:2].T
    tree = cKDTree(xy)
    normals = line_normals(xy, tree) if len(xy) else np.zeros((0, 2))
    return _Walls(xy, tree, normals, robot.grid.resolution)


@dataclass(frozen=True)
class _Nodes:
    """The graph's nodes and what the links are found from."""

    robots: Mapping[str, RobotPath]
    idx: Mapping[str, np.ndarray]  # each robot's nodes, by index into its poses
    base: Mapping[str, int]  # each robot's first node's number in the graph
    initial: np.ndarray  # [N, 3] every node's pose, in the world
    along: Mapping[str, np.ndarray]  # each robot's travel up to each of its nodes
    walls: Mapping[str, _Walls]
    settings: LoopClosureSettings

    def of(self, r: str) -> np.ndarray:
        return self.initial[self.base[r] : self.base[r] + len(self.idx[r])]


def _link(r: str, k: int, o: str, g: _Nodes) -> list[Edge]:
    """Node ``k`` of robot ``r`` tied to robot ``o``'s nearest node by matching ``r``'s walls around it
    onto ``o``'s (none, or one edge)."""
    node = g.initial[g.base[r] + k]
    own, other = g.walls[r], g.walls[o]
    tile = own.xy[np.max(np.abs(own.xy - node[:2]), axis=1) <= g.robots[r].half_m]
    if len(tile) < MIN_WALLS or len(other.xy) < MIN_WALLS:
        return []
    others = g.of(o)
    nearest = int(np.argmin(np.hypot(*(others[:, :2] - node[:2]).T)))
    if float(np.hypot(*(others[nearest, :2] - node[:2]))) > LINK_REACH_M:
        return []
    # how far apart the two robots' maps can have drifted here: both paths' drift since their starts,
    # as loop closure bounds its search
    apart_m = float(g.along[r][k] + g.along[o][nearest])
    window = drift_window(apart_m, g.settings, SearchWindow(GATE_M, 0.0))
    fit = _fit(tile, node, other, window, g.robots[r].grid.resolution)
    if fit is None:
        return []
    shift, pts, match = fit
    corrected = se2.compose(shift, node)
    cov = _covariance(pts, other.normals[match], corrected, g.robots[r].grid.resolution)
    z = se2.between(others[nearest], corrected)
    return [Edge(g.base[o] + nearest, g.base[r] + k, z, cov)]


def _fit(
    tile: np.ndarray, node: np.ndarray, other: _Walls, window: SearchWindow, cell_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(the world-frame shift that fits the walls ``tile`` onto ``other``'s, the points that fit there,
    their matches), or None. ICP from where the maps put them; where that finds no fit and the robots
    may have drifted further apart, from the best pose of a correlative search over ``window`` (ICP's
    gate is 0.3 m: on the Radish acapulco split the robots' maps lie 0.3-1.6 m apart)."""
    near, _ = other.index.query(tile, distance_upper_bound=GATE_M)
    if np.isfinite(near).mean() >= MIN_OVERLAP:
        fit = _icp_fit(tile, other, np.asarray(se2.IDENTITY, dtype=np.float64), cell_m)
        if fit is not None:
            return fit
    if window.linear_m <= GATE_M:
        return None
    reach, _ = other.tree.query(tile, distance_upper_bound=window.linear_m)
    if np.isfinite(reach).mean() < MIN_OVERLAP:
        return None
    local = se2.transform_points(se2.invert(node), tile[:: 2 * SEARCH_CELLS])
    found = search(other.field, local, node, window)
    return _icp_fit(tile, other, se2.compose(found.pose, se2.invert(node)), cell_m)


def _icp_fit(
    tile: np.ndarray, other: _Walls, start: np.ndarray, cell_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """ICP of ``tile`` onto ``other`` from the shift ``start``, kept where MIN_FIT of it fits."""
    # every other point of the centre lines (0.1 m apart along a wall): half of ICP's queries, same links
    shift = np.asarray(icp(tile[::2], other.index, other.xy, _pose(start)), dtype=np.float64)
    moved = se2.transform_points(shift, tile)
    dist, match = other.index.query(moved, distance_upper_bound=FIT_CELLS * cell_m)
    ok = np.isfinite(dist)
    return (shift, moved[ok], match[ok]) if ok.mean() >= MIN_FIT else None


def _covariance(pts: np.ndarray, normals: np.ndarray, node: np.ndarray, cell_m: float) -> np.ndarray:
    """[3, 3] a link's covariance in its node's frame: point-to-line information of the matched walls
    about the node, as WALL_LINES measurements of WALL_STD_M, wide along what no wall constrains; plus
    LINK_FLOOR_CELLS in position and a tenth of that, in radians, in turn."""
    ok = np.isfinite(normals[:, 0])
    p, n = pts[ok] - node[:2], normals[ok]
    jac = np.column_stack([n[:, 0], n[:, 1], n[:, 1] * p[:, 0] - n[:, 0] * p[:, 1]])
    info = WALL_LINES * (jac.T @ jac) / max(len(p), 1) / WALL_STD_M**2
    cov_world = np.linalg.inv(info + np.diag([1.0, 1.0, 1.0]) * 1e-3)  # 30 m / 30 rad where unconstrained
    floor = LINK_FLOOR_CELLS * cell_m
    return in_node_frame(cov_world, float(node[2])) + np.diag([floor**2, floor**2, (floor / 10.0) ** 2])


def disagreeing_cells(
    windows: Mapping[str, tuple[Window, ...]], frames: Mapping[str, Pose2D], resolution_m: float
) -> int:
    """Cells of the world that one robot's windows hold occupied and another's free (each robot by the
    majority of its own windows' judgments): what the correction is for making fewer."""
    evidence = EvidenceMap(resolution_m, frames)
    for robot in sorted(windows):
        # a robot's windows one tick apart hold nearly the same cells: CHECKED_WINDOWS of them, evenly
        # spread, judge as all do (merging all of a 30-minute log's took a minute)
        ws = windows[robot]
        for k in np.unique(np.linspace(0, len(ws) - 1, min(len(ws), CHECKED_WINDOWS)).round().astype(int)):
            evidence.merge(ws[int(k)])
    return disagreements(evidence.judgments()[1])


def corrected_windows(
    windows: tuple[Window, ...], frame: Pose2D, correction: Correction, start_s: float
) -> tuple[Window, ...]:
    """The robot's windows, each placed by the correction at its time (its grid's origin and the robot's
    pose moved in the robot's map frame, so that the frame places them where the correction says)."""
    if not correction.moved or not windows:
        return windows
    f = np.asarray(frame, dtype=np.float64)
    stamps = np.array([w.t_s + start_s for w in windows])
    moved_frames = correction.apply(stamps, np.tile(f, (len(windows), 1)))  # c ∘ F at each window's time
    out = []
    for w, moved_frame in zip(windows, moved_frames, strict=True):
        to_map = se2.compose(se2.invert(f), moved_frame)  # F⁻¹ ∘ c ∘ F
        grid = w.grid
        origin = _pose(se2.compose(to_map, np.asarray(grid.origin, dtype=np.float64)))
        moved_grid = (
            PackedGrid(grid.data, grid.shape, grid.resolution, origin)
            if isinstance(grid, PackedGrid)
            else dataclasses.replace(grid, origin=origin)
        )
        pose = _pose(se2.compose(to_map, np.asarray(w.pose, dtype=np.float64)))
        out.append(dataclasses.replace(w, grid=moved_grid, pose=pose))
    return tuple(out)


def _pose(p: np.ndarray) -> Pose2D:
    return (float(p[0]), float(p[1]), float(p[2]))
