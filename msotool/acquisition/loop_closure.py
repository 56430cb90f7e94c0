"""Loop closure on one robot's own trajectory: where it comes back to ground it mapped long before, its
scans there are matched against that older part of its map, and a pose graph spreads the mismatch over
the path between (beyond the paper, whose robots only fuse wheels and laser odometry).

Nodes are taken along the fused trajectory every ``node_spacing_m`` of travel. In time order, each node
looks for the nearest older node at least ``min_path_m`` back along the path that its current pose
estimate puts within the drift the path since could have built up; the node's points (the scans around
it) are searched on that older node's submap by correlative matching over that window, refined by ICP,
and kept as a loop edge where the match is well constrained, scores as a real overlap does and a
neighbouring node's loop agrees with it. After each such loop the graph is solved (loops it disagrees
with dropped), so later nodes look for their loops from corrected poses. Where the loops only confirm the
fused trajectory, it is left as it was.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from .. import se2
from ..config import LoopClosureSettings, ScanMatchSettings
from ..model import Scans
from ..pose_graph import (
    CHI2_3DOF_99,
    Correction,
    Edge,
    Tie,
    agree,
    drift_cov,
    in_node_frame,
    solve,
    spaced,
    travel,
)
from .correlative import SearchWindow, search
from .deskew import Deskewing
from .laser_odometry import Match, field_score, icp
from .submap import LocalMap, ScanPoints, one_per_voxel, scan_points

CONFIRM_NODES = 3  # a loop is confirmed by another found this few nodes later
CLOUD_CACHE = 2000  # scans whose points are kept for the next nodes' matches
DRIFT_SIGMAS = 3.0  # a loop is searched for this many standard deviations of the path's drift away
# a scan taken within this share of laser odometry's keyframe spacing of the last one kept was taken
# standing still (a share of it, not all: a submap denser than the local map matches better; the sample
# sessions' ATE rose by up to 12 mm at the full spacing) ...
STANDING = 0.1
# ... and of the scans a robot takes standing still in a row, a submap holds as many as laser odometry's
# local map holds scans: they average the lidar's noise (with one, office3's merged map lost 0.006 StS)


@dataclass(frozen=True)
class Nodes:
    """The pose-graph nodes: each one scan's index (into the scans given) and the travel up to it; and the
    scans that submaps are made of (:data:`STANDING`): a robot standing still for an hour adds as many
    scans as for a few seconds, so that a submap is bounded by the travel it spans, not by time."""

    scan: np.ndarray  # int [N]
    path_m: np.ndarray  # [N]
    member: np.ndarray  # int [K] ascending: the scans submaps are made of
    member_path_m: np.ndarray  # [K] the travel up to each (non-decreasing)

    def near(self, k: int, span_m: float) -> np.ndarray:
        """Indices of the submaps' scans within ``span_m`` of travel of node ``k``."""
        at = float(self.path_m[k])
        lo = int(np.searchsorted(self.member_path_m, at - span_m, side="left"))
        hi = int(np.searchsorted(self.member_path_m, at + span_m, side="right"))
        return self.member[lo:hi]


@dataclass(frozen=True)
class ScanCloud:
    """The scans' points in the base frame, computed as they are asked for; the last CLOUD_CACHE kept (a
    node's submap and its neighbours' overlap), so that memory does not grow with the recording."""

    scans: Scans
    order: np.ndarray  # indices into ``scans`` of the scans matched, in time order
    mount: np.ndarray  # [3] the lidar on the base
    settings: ScanMatchSettings
    deskewing: Deskewing | None = None  # the sweeps deskewed as laser odometry did, per scan of ``order``
    cache: OrderedDict[int, ScanPoints] = field(default_factory=OrderedDict)

    def points(self, j: int) -> ScanPoints:
        if j in self.cache:
            self.cache.move_to_end(j)
            return self.cache[j]
        s, sm = self.scans, self.settings
        rmax = min(s.range_max, sm.match_range_max_m)
        i = int(self.order[j])
        sweep = None if self.deskewing is None else self.deskewing.sweep(j)
        pts = scan_points(s.ranges[i], s.angles, s.range_min, rmax, self.mount, sm.voxel_m, sweep)
        self.cache[j] = pts
        if len(self.cache) > CLOUD_CACHE:
            self.cache.popitem(last=False)
        return pts


def select_nodes(poses: np.ndarray, settings: LoopClosureSettings, sm: ScanMatchSettings) -> Nodes:
    """A node at the first pose, then at each one ``node_spacing_m`` or ``node_spacing_rad`` past the
    last; the submaps' scans likewise, at :data:`STANDING` of laser odometry's keyframe spacing, with the
    first ``local_map_scans`` of those taken standing still."""
    path = travel(poses)
    idx = spaced(poses, settings.node_spacing_m, settings.node_spacing_rad)
    step_m, step_rad = STANDING * sm.keyframe_distance_m, STANDING * sm.keyframe_angle_rad
    member = spaced(poses, step_m, step_rad, standing=sm.local_map_scans)
    return Nodes(idx, path[idx], member, path[member])


def odometry_edges(poses: np.ndarray, nodes: Nodes, settings: LoopClosureSettings) -> list[Edge]:
    """Consecutive nodes linked by the fused motion between them, uncertain in proportion to its length."""
    edges = []
    for k in range(1, len(nodes.scan)):
        z = se2.between(poses[nodes.scan[k - 1]], poses[nodes.scan[k]])
        d = max(float(nodes.path_m[k] - nodes.path_m[k - 1]), 1e-3)
        edges.append(Edge(k - 1, k, z, drift_cov(d, settings)))
    return edges


def close_loops(
    stamps: np.ndarray,
    poses: np.ndarray,
    cloud: ScanCloud,
    settings: LoopClosureSettings,
    resolution_m: float,
) -> Correction:
    """The correction the loops found make to the scans' base poses ``poses`` (at ``stamps``)."""
    nodes = select_nodes(poses, settings, cloud.settings)
    initial = poses[nodes.scan]
    estimate = initial.copy()
    odometry = odometry_edges(poses, nodes, settings)
    loops: list[Edge] = []
    last: Edge | None = None  # the latest loop edge found, kept or not yet
    for i in range(len(nodes.scan)):
        j = _candidate(i, nodes, estimate, settings, cloud.settings)
        edge = (
            _loop_edge(i, j, poses, nodes, estimate, cloud, settings, resolution_m) if j is not None else None
        )
        if edge is None:
            continue
        # a loop is kept once a neighbouring node's loop confirms it: one match can be a look-alike, two
        # that agree around their short cycle rarely are
        confirmed = (
            last is not None
            and edge.b - last.b <= CONFIRM_NODES
            and consistent(last, edge, poses, nodes, settings)
        )
        if confirmed:
            assert last is not None
            loops += [e for e in (last, edge) if e not in loops]
            solution = solve(estimate, odometry, loops)
            estimate, loops = solution.poses, list(solution.kept)
        last = edge
    # where the loops only confirm the fused trajectory, moving it would add nothing but their noise
    moved = bool(loops) and not agree(initial, loops)
    delta = se2.compose(estimate, se2.invert(initial)) if moved else np.zeros_like(initial)
    at = stamps[nodes.scan]
    ties = tuple(Tie(float(at[e.a]), float(at[e.b]), e.cov) for e in loops)
    return Correction(at, delta, len(loops), moved, ties)


def consistent(
    first: Edge, second: Edge, poses: np.ndarray, nodes: Nodes, settings: LoopClosureSettings
) -> bool:
    """Whether two loop edges agree: the cycle first → fused motion → second⁻¹ → fused motion back is the
    identity within their covariances and the short motions' drift (χ², 3 dof, 99 %)."""
    at = poses[nodes.scan]
    ahead = se2.between(at[first.b], at[second.b])
    back = se2.between(at[second.a], at[first.a])
    cycle = se2.compose(se2.compose(se2.compose(first.z, ahead), se2.invert(second.z)), back)
    d = abs(nodes.path_m[second.b] - nodes.path_m[first.b]) + abs(
        nodes.path_m[second.a] - nodes.path_m[first.a]
    )
    cov = first.cov + second.cov + drift_cov(float(d), settings)
    return float(cycle @ np.linalg.solve(cov, cycle)) <= CHI2_3DOF_99


def drift_window(gap_m: float, settings: LoopClosureSettings, floor: SearchWindow) -> SearchWindow:
    """The search window for a match ``gap_m`` of travel apart: DRIFT_SIGMAS of the drift the graph's
    own node edges allow over that path, between ``floor`` and ``max_search_*``. A match outside it
    would be an outlier to the graph anyway: in look-alike rooms it is the next room."""
    ang = DRIFT_SIGMAS * settings.drift_yaw_rad_per_m * math.sqrt(max(gap_m, 0.0))
    return SearchWindow(
        float(drift_reach_m(np.array([gap_m]), settings, floor.linear_m)[0]),
        float(np.clip(ang, floor.angular_rad, settings.max_search_rad)),
    )


def drift_reach_m(gap_m: np.ndarray, settings: LoopClosureSettings, floor_m: float) -> np.ndarray:
    """:func:`drift_window`'s half-width for each of the gaps ``gap_m`` along the path."""
    lin = DRIFT_SIGMAS * settings.odometry_std_m_per_m * np.sqrt(np.maximum(gap_m, 0.0))
    return np.clip(lin, floor_m, settings.max_search_m)


def _candidate(
    i: int, nodes: Nodes, estimate: np.ndarray, settings: LoopClosureSettings, sm: ScanMatchSettings
) -> int | None:
    """The older node nearest node ``i``'s estimate, within the drift its path since allows."""
    gap = nodes.path_m[i] - nodes.path_m[:i]
    older = np.flatnonzero(gap >= settings.min_path_m)
    if not len(older):
        return None
    dist = np.hypot(*(estimate[older, :2] - estimate[i, :2]).T)
    near = dist <= drift_reach_m(gap[older], settings, sm.search_linear_m)
    if not near.any():
        return None
    return int(older[near][np.argmin(dist[near])])


def _loop_edge(
    i: int,
    j: int,
    poses: np.ndarray,
    nodes: Nodes,
    estimate: np.ndarray,
    cloud: ScanCloud,
    settings: LoopClosureSettings,
    resolution_m: float,
) -> Edge | None:
    """Node ``i``'s points matched on node ``j``'s submap (both placed by ``estimate``), as an edge j → i."""
    sm = cloud.settings
    query = _node_points(i, poses, nodes, cloud, settings.node_scans_m)
    submap = _submap(j, poses, nodes, estimate, cloud, settings.submap_m, resolution_m)
    if len(query) < sm.min_inliers or len(submap) < sm.min_inliers:
        return None
    own = SearchWindow(sm.search_linear_m, sm.search_angular_rad)
    widest = drift_window(float(nodes.path_m[i] - nodes.path_m[j]), settings, own)
    # the scan matcher's own window first, the drift's only where nothing fits there: a corridor's next door
    # metres away can score as well as the true place, and the smaller correction is the likelier one
    field = submap.field()
    for window in (own, widest):
        found = search(field, query.xy, estimate[i], window)
        if field_score(field, query.xy, found.pose) >= settings.min_score:
            break
    else:
        return None
    m = icp(submap, query, found.pose, estimate[i], sm)
    if not _refined(m, found.pose, sm) or field_score(field, query.xy, m.pose) < settings.min_score:
        return None
    return Edge(j, i, se2.between(estimate[j], m.pose), in_node_frame(m.cov, float(m.pose[2])))


def _refined(m: Match, searched: np.ndarray, sm: ScanMatchSettings) -> bool:
    """Whether ICP refined the search's match: converged, constrained in every direction, and not slid
    along a corridor beyond its own correspondence gate (then it is another alignment, not this one)."""
    moved = se2.between(searched, m.pose)
    return m.ok and not m.degenerate and math.hypot(moved[0], moved[1]) <= sm.max_correspondence_m


def _node_points(i: int, poses: np.ndarray, nodes: Nodes, cloud: ScanCloud, span_m: float) -> ScanPoints:
    """The points of the scans around node ``i``, in its frame (placed by the fused motion, which is
    accurate over a metre), one per voxel."""
    centre = poses[nodes.scan[i]]
    parts = [cloud.points(int(s)).moved(se2.between(centre, poses[s])) for s in nodes.near(i, span_m)]
    return _thinned(parts, cloud.settings.voxel_m)


def _submap(
    j: int,
    poses: np.ndarray,
    nodes: Nodes,
    estimate: np.ndarray,
    cloud: ScanCloud,
    span_m: float,
    resolution_m: float,
) -> LocalMap:
    """The scans around node ``j`` in the world frame, placed from node ``j``'s estimate."""
    centre = poses[nodes.scan[j]]
    near = nodes.near(j, span_m)
    submap = LocalMap(resolution_m, len(near), cloud.settings.field_sigma_m)
    for s in near:
        submap.add(cloud.points(int(s)).moved(se2.compose(estimate[j], se2.between(centre, poses[s]))))
    return submap


def _thinned(parts: list[ScanPoints], voxel_m: float) -> ScanPoints:
    xy = np.concatenate([p.xy for p in parts])
    first = one_per_voxel(xy, voxel_m)
    return ScanPoints(xy[first], np.concatenate([p.normals for p in parts])[first])
