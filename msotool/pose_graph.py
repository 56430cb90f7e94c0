"""Pose graphs: nodes' poses from odometry edges between neighbours and loop edges, solved with GTSAM
(Levenberg–Marquardt); one robot's own (acquisition's loop closure) or all robots' together (merging's
drift correction). A loop the solution disagrees with is dropped, the worst first, and
the graph solved again: not a robust kernel, which would also discount the first true loop after a long
drift, the one that corrects the most."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import se2
from .config import LoopClosureSettings

if TYPE_CHECKING:
    import gtsam
# gtsam (0.2 s to import) is imported where a graph is built: a run's main process, whose acquisition runs
# in worker processes, needs it only once the maps are merged

CHI2_3DOF_99 = 11.34  # a loop edge left with a larger whitened residual disagrees with the rest
Z_99 = 2.3263  # the standard normal's 99 % quantile
LEVER_M = 1.0  # a turn counts as this much travel in a node edge's drift


@dataclass(frozen=True, eq=False)  # an edge is itself (compared and hashed by identity), not its arrays
class Edge:
    """A measured motion ``z`` from node ``a`` to node ``b`` (in ``a``'s frame), with its covariance."""

    a: int
    b: int
    z: np.ndarray  # [3]
    cov: np.ndarray  # [3, 3]


@dataclass(frozen=True)
class Solution:
    poses: np.ndarray  # [N, 3]
    kept: tuple[Edge, ...]  # the loop edges the solution agrees with
    rejected: tuple[Edge, ...]


def _pose(p: np.ndarray) -> gtsam.Pose2:
    import gtsam

    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def _graph(
    initial: np.ndarray, odometry: list[Edge], loops: list[Edge], anchors: tuple[int, ...]
) -> gtsam.NonlinearFactorGraph:
    import gtsam

    graph = gtsam.NonlinearFactorGraph()
    fixed = gtsam.noiseModel.Diagonal.Sigmas(np.full(3, 1e-6))  # where a map frame's origin is
    for a in anchors:
        graph.add(gtsam.PriorFactorPose2(a, _pose(initial[a]), fixed))
    for e in [*odometry, *loops]:
        graph.add(gtsam.BetweenFactorPose2(e.a, e.b, _pose(e.z), gtsam.noiseModel.Gaussian.Covariance(e.cov)))
    return graph


def _optimize(
    initial: np.ndarray, odometry: list[Edge], loops: list[Edge], anchors: tuple[int, ...]
) -> np.ndarray:
    import gtsam

    values = gtsam.Values()
    for i, p in enumerate(initial):
        values.insert(i, _pose(p))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(50)
    graph = _graph(initial, odometry, loops, anchors)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    out = np.empty_like(initial)
    for i in range(len(initial)):
        p = result.atPose2(i)
        out[i] = (p.x(), p.y(), p.theta())
    return out


def mahalanobis2(poses: np.ndarray, e: Edge) -> float:
    """The squared whitened residual of edge ``e`` at ``poses``."""
    rel = _pose(poses[e.a]).between(_pose(poses[e.b]))
    err = _pose(e.z).between(rel)
    r = np.array([err.x(), err.y(), err.theta()])
    return float(r @ np.linalg.solve(e.cov, r))


def chi2_bound(dof: int, z: float = Z_99) -> float:
    """The χ² quantile at the normal quantile ``z`` (Wilson–Hilferty: within 1 % from 3 dof)."""
    k = float(dof)
    return k * (1.0 - 2.0 / (9.0 * k) + z * math.sqrt(2.0 / (9.0 * k))) ** 3


def agree(poses: np.ndarray, loops: list[Edge] | tuple[Edge, ...]) -> bool:
    """Whether ``poses`` already meet the loops within their covariances, all together (χ², 99 %): then
    the loops show no drift to correct."""
    total = sum(mahalanobis2(poses, e) for e in loops)
    return total <= chi2_bound(3 * len(loops))


def solve(
    initial: np.ndarray, odometry: list[Edge], loops: list[Edge], anchors: tuple[int, ...] = (0,)
) -> Solution:
    """The nodes' poses from ``initial``, with the loop edges the solution agrees with (each within the
    99 % χ² bound); the worst of those it does not is dropped and the graph solved again, until none is.
    The ``anchors`` stay where ``initial`` puts them (each robot's first node, in a graph of several)."""
    kept, rejected = list(loops), []
    while True:
        poses = _optimize(initial, odometry, kept, anchors)
        if not kept:
            break
        chi2 = [mahalanobis2(poses, e) for e in kept]
        worst = int(np.argmax(chi2))
        if chi2[worst] <= CHI2_3DOF_99:
            break
        rejected.append(kept.pop(worst))
    return Solution(poses, tuple(kept), tuple(rejected))


def travel(poses: np.ndarray) -> np.ndarray:
    """[M] the path length from the first pose to each (a turn counting as LEVER_M per radian)."""
    step = se2.between(poses[:-1], poses[1:])
    d = np.hypot(step[:, 0], step[:, 1]) + LEVER_M * np.abs(step[:, 2])
    return np.concatenate([[0.0], np.cumsum(d)])


def spaced(poses: np.ndarray, distance_m: float, angle_rad: float, standing: int = 1) -> np.ndarray:
    """int [K]: the first pose, then each one ``distance_m`` or ``angle_rad`` past the last one taken; of
    the poses in a row that are not, the first ``standing - 1`` too."""
    chosen, still = [0], 1
    for j in range(1, len(poses)):
        d = se2.between(poses[chosen[-1]], poses[j])
        if math.hypot(d[0], d[1]) >= distance_m or abs(d[2]) >= angle_rad:
            chosen.append(j)
            still = 1
        elif still < standing:
            chosen.append(j)
            still += 1
    return np.array(chosen, dtype=np.int64)


def in_node_frame(cov_world: np.ndarray, yaw: float) -> np.ndarray:
    """[3, 3] a covariance of a node's world-frame motion (x, y, yaw) in the node's own frame, where its
    edges' noise is expressed."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world → node frame
    return rot @ cov_world @ rot.T


def drift_cov(path_m: float, settings: LoopClosureSettings) -> np.ndarray:
    """[3, 3] the fused odometry's drift over ``path_m`` of travel, as the graph models it."""
    s, y = settings.odometry_std_m_per_m, settings.drift_yaw_rad_per_m
    return np.diag([s * s * path_m, s * s * path_m, y * y * path_m])


@dataclass(frozen=True, eq=False)
class Tie:
    """A loop a robot closed on its own path: the motion between two of its times was measured (as the
    corrected path has it, within ``cov``, in the first time's frame)."""

    stamp_a: float
    stamp_b: float
    cov: np.ndarray  # [3, 3]


@dataclass(frozen=True)
class Correction:
    """What the loops moved each node by: ``estimate ⊖ initial``, at the nodes' stamps."""

    stamps: np.ndarray  # [N]
    delta: np.ndarray  # [N, 3] world-frame motion of each node
    loops: int
    moved: bool  # False where the loops only confirm the fused trajectory (then ``delta`` is zero)
    ties: tuple[Tie, ...] = ()  # the loops kept, by their nodes' stamps

    def apply(self, stamps: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """``poses`` at ``stamps`` moved by the correction interpolated between the nodes (held before the
        first and after the last)."""
        return se2.compose(se2.interpolate(stamps, self.stamps, self.delta), poses)
