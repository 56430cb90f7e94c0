"""A robot's pose graph: its nodes' poses from odometry edges between neighbours and loop edges, solved
with GTSAM (Levenberg–Marquardt). A loop the solution disagrees with is dropped, the worst first, and
the graph solved again: not a robust kernel, which would also discount the first true loop after a long
drift, the one that corrects the most."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import gtsam
# gtsam (0.2 s to import) is imported where a graph is built: a run's main process, whose acquisition runs
# in worker processes, never needs it

CHI2_3DOF_99 = 11.34  # a loop edge left with a larger whitened residual disagrees with the rest
Z_99 = 2.3263  # the standard normal's 99 % quantile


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


def _graph(initial: np.ndarray, odometry: list[Edge], loops: list[Edge]) -> gtsam.NonlinearFactorGraph:
    import gtsam

    graph = gtsam.NonlinearFactorGraph()
    anchor = gtsam.noiseModel.Diagonal.Sigmas(np.full(3, 1e-6))  # the first node is the map frame's origin
    graph.add(gtsam.PriorFactorPose2(0, _pose(initial[0]), anchor))
    for e in [*odometry, *loops]:
        graph.add(gtsam.BetweenFactorPose2(e.a, e.b, _pose(e.z), gtsam.noiseModel.Gaussian.Covariance(e.cov)))
    return graph


def _optimize(initial: np.ndarray, odometry: list[Edge], loops: list[Edge]) -> np.ndarray:
    import gtsam

    values = gtsam.Values()
    for i, p in enumerate(initial):
        values.insert(i, _pose(p))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(50)
    result = gtsam.LevenbergMarquardtOptimizer(_graph(initial, odometry, loops), values, params).optimize()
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


def solve(initial: np.ndarray, odometry: list[Edge], loops: list[Edge]) -> Solution:
    """The nodes' poses from ``initial``, with the loop edges the solution agrees with (each within the
    99 % χ² bound); the worst of those it does not is dropped and the graph solved again, until none is."""
    kept, rejected = list(loops), []
    while True:
        poses = _optimize(initial, odometry, kept)
        if not kept:
            break
        chi2 = [mahalanobis2(poses, e) for e in kept]
        worst = int(np.argmax(chi2))
        if chi2[worst] <= CHI2_3DOF_99:
            break
        rejected.append(kept.pop(worst))
    return Solution(poses, tuple(kept), tuple(rejected))
