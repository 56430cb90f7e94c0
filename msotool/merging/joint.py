"""Joint placement of robots without known start poses: every pair's map matches, chosen together.

Placing robots one at a time against the merged map of those already placed lets an early look-alike
match (one room over, or onto one robot's distorted map) decide the rest; no later robot can object. Here:

1. every pair of robots is matched (:func:`pair_hypotheses`): several distinct, verified hypotheses each
   (the same generator as the sequential search: Hough headings, FFT translations, SIFT, ICP, polish);
2. an assignment of one pose per robot is searched (:func:`search`), maximising the sum over **all**
   pairs of the pair score: walls on walls minus disagreements (cells one robot saw free where the other
   saw a wall, and the reverse) under the relative pose the assignment implies — so a pair that does
   not overlap contributes nothing, a hypothesis a third robot contradicts costs, one it confirms pays.
   Candidate poses of a robot come from the hypotheses linking it to robots already posed (a pose
   graph, solved by iterated conditional modes from spanning trees grown greedily from each hypothesis
   of the anchor's edges: a RANSAC over spanning trees, with every tree scored on the whole graph);
3. ambiguity is judged jointly: for each robot, each clearly different candidate pose (> 1 m or > 10°)
   is forced and the rest re-solved; if that costs less than ``1 - max_ambiguity`` of what the robot
   contributes, its placement is ambiguous.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..config import MergingSettings
from ..model import Grid, Pose2D
from ..se2 import between, compose
from .baselines import max_merge
from .evidence import FREE_MAX, OCCUPIED_MIN
from .frames import (
    _RIVAL_ACCEPTANCE_GAP,
    Placement,
    TargetSpectra,
    feature_candidates,
    icp,
    local_search,
    occupied_points,
    polish,
    rotation_candidates,
    shortfalls,
    translation_candidates,
    verify,
)
from .geometry import WorldBox, apart, box_of, grid_box, warp_cells

_SAME_M = 0.3  # candidate poses this close (and _SAME_DEG) are the same one
_SAME_DEG = 3.0
_NEAR_M = 0.5  # an implied relative pose this close (and _NEAR_DEG) to a hypothesis is supported by it
_NEAR_DEG = 5.0
_CONFLICT_MARGIN_M = 0.25  # free cells this far from any wall or unknown cell make a wall on them a conflict
CONFLICT_WEIGHT = 2.0


def pair_hypotheses(source: Grid, target: Grid, settings: MergingSettings, k: int) -> list[Placement]:
    """Up to ``k`` distinct verified poses of ``source``'s frame in ``target``'s, best score first."""
    src_pts, tgt_pts = occupied_points(source), occupied_points(target)
    if len(src_pts) < 10 or len(tgt_pts) < 10:
        return []
    spectra = TargetSpectra(target, source)
    raw: list[Pose2D] = []
    for yaw in rotation_candidates(src_pts, tgt_pts, source.resolution):
        raw += [p for _, p in translation_candidates(source, spectra, yaw, settings.hypotheses_per_rotation)]
    raw += feature_candidates(source, target)
    checked = sorted((verify(source, target, p) for p in raw), key=lambda v: -v.score)
    tree = cKDTree(tgt_pts)
    refined: list[Placement] = []
    for v in checked[: 2 * settings.refine_hypotheses]:
        # ICP can slide along a corridor-like overlap: keep whichever of raw and refined verifies better
        r = verify(source, target, icp(src_pts, tree, tgt_pts, v.pose))
        refined.append(max((v, r), key=lambda p: p.score))
    refined.sort(key=lambda v: -v.score)
    out: list[Placement] = []
    for v in refined:
        if v.score <= 0 or not all(apart(v.pose, o.pose) for o in out):
            continue
        v = polish(source, target, local_search(source, target, v), src_pts, tree, tgt_pts)
        # a sliver of overlap at the maps' edges fits anything: only placements that would pass count
        if _passes_joint(v, settings) and all(apart(v.pose, o.pose) for o in out):
            out.append(v)
        if len(out) >= k:
            break
    # as in the sequential search, a rival must be about as consistent as the best: a shift along a
    # corridor keeps its walls on walls but puts others on free cells
    return [v for v in out if v.acceptance >= out[0].acceptance - _RIVAL_ACCEPTANCE_GAP] if out else out


@dataclass
class PairScores:
    """Pair scores under the relative poses an assignment implies (cached: asked for many times).

    A max-mixture over the pair's hypotheses: the implied relative pose is supported by the best
    hypothesis within ``_NEAR_M`` / ``_NEAR_DEG`` of it (its score), else by none (0), and it is charged
    its *conflicts*: walls of one map on cells the other saw free well away from its walls (and unknown),
    both ways. The raw verification score at a composed pose is useless for this: two hypotheses each
    0.1 m off compose to a pose whose walls miss by two cells, and walls-on-walls drops below zero
    where the maps truly match; conflicts with a margin do not (a wall through a room is a conflict at
    any offset, a wall one cell beside the other is none).
    """

    grids: Mapping[str, Grid]
    edges: Edges
    cache: dict[tuple[str, str, int, int, int], float]

    def score(self, a: str, b: str, pa: Pose2D, pb: Pose2D) -> float:
        """Support minus conflicts of ``b``'s map over ``a``'s at the relative pose ``pa``, ``pb`` imply."""
        if b < a:
            a, b, pa, pb = b, a, pb, pa
        rel = between(pa, pb)
        res = self.grids[a].resolution
        key = (a, b, round(rel[0] / res), round(rel[1] / res), round(math.degrees(rel[2]) * 4))
        v = self.cache.get(key)
        if v is None:
            near = [h.score for h in self.edges.get((a, b), []) if not apart(h.pose, rel, _NEAR_M, _NEAR_DEG)]
            v = max(near, default=0.0) - CONFLICT_WEIGHT * conflicts(self.grids[b], self.grids[a], rel)
            self.cache[key] = v
        return v

    def robot(self, r: str, poses: Mapping[str, Pose2D]) -> float:
        """What robot ``r`` contributes: its pair scores with every other posed robot."""
        return sum(self.score(r, o, poses[r], p) for o, p in poses.items() if o != r)

    def total(self, poses: Mapping[str, Pose2D]) -> float:
        names = sorted(poses)
        return sum(self.score(a, b, poses[a], poses[b]) for i, a in enumerate(names) for b in names[i + 1 :])


def conflicts(source: Grid, target: Grid, pose: Pose2D, margin_m: float = _CONFLICT_MARGIN_M) -> int:
    """Cells where one map has a wall and the other saw free at least ``margin_m`` from anything else."""
    tb = grid_box(target)
    sb = box_of(source, pose, target.resolution)
    i0, j0 = max(sb.i0, tb.i0), max(sb.j0, tb.j0)
    i1, j1 = min(sb.i0 + sb.height, tb.i0 + tb.height), min(sb.j0 + sb.width, tb.j0 + tb.width)
    if i1 <= i0 or j1 <= j0:
        return 0
    box = WorldBox(i0, j0, i1 - i0, j1 - j0, target.resolution)
    rs, cs = box.slices_in(tb)
    s_cells, t_cells = warp_cells(source, pose, box), target.cells[rs, cs]
    k = 2 * max(1, round(margin_m / target.resolution)) + 1
    kernel = np.ones((k, k), np.uint8)

    def deep_free(cells: np.ndarray) -> np.ndarray:
        free = ((cells >= 0) & (cells <= FREE_MAX)).astype(np.uint8)
        return cv2.erode(free, kernel, borderValue=0).astype(bool)

    s_occ, t_occ = s_cells >= OCCUPIED_MIN, t_cells >= OCCUPIED_MIN
    return int(np.count_nonzero(s_occ & deep_free(t_cells)) + np.count_nonzero(t_occ & deep_free(s_cells)))


Edges = dict[tuple[str, str], list[Placement]]  # (a, b): b's frame in a's (both directions stored)


def candidates(r: str, poses: Mapping[str, Pose2D], edges: Edges) -> list[Pose2D]:
    """World poses for ``r`` that the hypotheses linking it to the posed robots suggest (deduplicated)."""
    out: list[Pose2D] = []
    for o, po in sorted(poses.items()):
        if o == r:
            continue
        for h in edges.get((o, r), []):
            p = compose(po, h.pose)
            if all(apart(p, q, _SAME_M, _SAME_DEG) for q in out):
                out.append(p)
    return out


def grow(
    poses: dict[str, Pose2D], names: list[str], edges: Edges, scores: PairScores, fixed: set[str]
) -> dict[str, Pose2D]:
    """Pose the unposed robots greedily (best-scoring candidate first), then improve by ICM sweeps."""
    return _improve(_greedy(dict(poses), names, edges, scores), edges, scores, fixed)


def _greedy(
    poses: dict[str, Pose2D], names: list[str], edges: Edges, scores: PairScores
) -> dict[str, Pose2D]:
    """Add the unposed robots one at a time, the best-scoring candidate pose of any first."""
    while True:
        best: tuple[float, str, Pose2D] | None = None
        for r in names:
            if r in poses:
                continue
            for p in candidates(r, poses, edges):
                s = scores.robot(r, {**poses, r: p})
                if s > 0 and (best is None or s > best[0]):
                    best = (s, r, p)
        if best is None:
            return poses
        poses[best[1]] = best[2]


def _improve(
    poses: dict[str, Pose2D], edges: Edges, scores: PairScores, fixed: set[str]
) -> dict[str, Pose2D]:
    """Iterated conditional modes: each robot moved to its best candidate given the others."""
    for _ in range(4):
        changed = False
        for r in sorted(poses):
            if r in fixed:
                continue
            cur = scores.robot(r, poses)
            for p in candidates(r, poses, edges):
                s = scores.robot(r, {**poses, r: p})
                if s > cur + 1e-9:
                    poses[r], cur, changed = p, s, True
        if not changed:
            break
    return poses


def search(
    names: list[str], anchor: Pose2D, anchor_name: str, edges: Edges, scores: PairScores
) -> dict[str, Pose2D]:
    """The assignment with the best total pair score, from spanning trees seeded by each anchor edge."""
    start = {anchor_name: anchor}
    best = grow(start, names, edges, scores, {anchor_name})
    seeds = [(r, p) for r in names if r != anchor_name for p in candidates(r, start, edges)]
    for r, p in seeds:
        cand = grow({**start, r: p}, names, edges, scores, {anchor_name})
        if (len(cand), scores.total(cand)) > (len(best), scores.total(best) + 1e-9):
            best = cand
    return best


def rival(
    r: str,
    poses: Mapping[str, Pose2D],
    names: list[str],
    anchor_name: str,
    edges: Edges,
    scores: PairScores,
) -> tuple[float, dict[str, Pose2D]]:
    """The best joint total with ``r`` forced to a clearly different pose (the rest re-solved), and it."""
    best: tuple[float, dict[str, Pose2D]] = (-math.inf, {})
    others = {o: p for o, p in poses.items() if o != r}
    for p in candidates(r, others, edges):
        if not apart(p, poses[r]):
            continue
        forced = {anchor_name: poses[anchor_name], r: p}
        cand = grow(forced, names, edges, scores, {anchor_name, r})
        t = scores.total(cand)
        if t > best[0]:
            best = (t, cand)
    return best


def cut(poses: Mapping[str, Pose2D], moved: set[str], scores: PairScores) -> float:
    """What ties the ``moved`` robots to the others under ``poses``: the pair scores across the cut.

    A rival that moves a whole group (in a grid of identical rooms, all but the anchor one room over)
    costs only the pairs across; measured against one robot's contribution (its pairs with the group
    too, which the move keeps) every robot of the group looked ambiguous.
    """
    return sum(
        scores.score(a, b, poses[a], poses[b]) for a in sorted(moved) for b in sorted(poses) if b not in moved
    )


def moved_by(best: Mapping[str, Pose2D], other: Mapping[str, Pose2D]) -> set[str]:
    """The robots ``other`` puts clearly elsewhere than ``best`` (or leaves out)."""
    return {r for r in best if r not in other or apart(best[r], other[r])}


def pair_edges(grids: Mapping[str, Grid], settings: MergingSettings, k: int = 4) -> Edges:
    """Every pair's hypotheses, stored both ways (b in a's frame, and a in b's)."""
    names = sorted(grids)
    edges: Edges = {}
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            hyps = pair_hypotheses(grids[b], grids[a], settings, k)
            edges[(a, b)] = hyps
            edges[(b, a)] = [replace(h, pose=_inverse(h.pose)) for h in hyps]
    return edges


def _inverse(p: Pose2D) -> Pose2D:
    return between(p, (0.0, 0.0, 0.0))


def ambiguity_margin(total: float, rival_total: float, contribution: float) -> float:
    """A rival's standing as a share of the robot's contribution (1: as good, 0: costs all of it)."""
    if contribution <= 0:
        return 1.0
    return float(np.clip(1.0 - (total - rival_total) / contribution, 0.0, 1.0))


@dataclass(frozen=True)
class JointResult:
    """Per robot: its world pose and verification (placed), or why not (unplaced)."""

    placed: dict[str, Placement]
    reasons: dict[str, str]  # unplaced robot → why
    acceptance: dict[str, float]  # unplaced robot → its best acceptance, where it had a pose


def place_jointly(
    grids: Mapping[str, Grid], anchor_name: str, anchor: Pose2D, settings: MergingSettings
) -> JointResult:
    """Pose every robot of ``grids`` in the world that ``anchor_name`` at ``anchor`` fixes, jointly."""
    names = sorted(grids)
    edges = pair_edges(grids, settings)
    scores = PairScores(grids, edges, {})
    reasons: dict[str, str] = {}
    while True:
        # robots found ambiguous leave the graph, and the rest are solved again without them: a robot
        # tied to the world only through an ambiguous one must not keep the place that one gave it
        live = [r for r in names if r not in reasons]
        poses = search(live, anchor, anchor_name, edges, scores)
        for r in live:
            if r not in poses:
                reasons[r] = "its map matches no placed robot's well enough"
        total = scores.total(poses)
        found = False
        for r in sorted(poses):
            if r == anchor_name:
                continue
            rival_total, alt = rival(r, poses, live, anchor_name, edges, scores)
            if not alt:  # no clearly different pose to force it to
                continue
            amb = ambiguity_margin(total, rival_total, cut(poses, moved_by(poses, alt), scores))
            if amb > settings.max_ambiguity:
                reasons[r] = f"ambiguous: a placement > 1 m away keeps {amb:.2f} of its joint score"
                found = True
        if not found:
            break
    kept = {r: p for r, p in poses.items() if r not in reasons}
    placed, acc = verify_each(grids, kept, anchor_name, settings, reasons)
    return JointResult(placed, reasons, acc)


def verify_each(
    grids: Mapping[str, Grid],
    poses: dict[str, Pose2D],
    anchor_name: str,
    settings: MergingSettings,
    reasons: dict[str, str],
) -> tuple[dict[str, Placement], dict[str, float]]:
    """Each robot against the merged map of all the others: refined there, or dropped with the reason.

    A pair score can be high against one robot's distorted map; against everyone else's map together
    the placement must still pass the acceptance tests. The worst failing robot is dropped first (its
    map may be what the others failed on), and the rest verified again.
    """
    poses = dict(poses)
    acc: dict[str, float] = {}
    while True:
        results: dict[str, Placement] = {}
        for r, p in sorted(poses.items()):
            others = [(grids[o], q) for o, q in sorted(poses.items()) if o != r]
            if not others:
                results[r] = Placement(p, 1.0, 0, 0.0, 1.0)
                continue
            target = max_merge(others)
            start = verify(grids[r], target, p)
            v = _refine(grids[r], target, start) if r != anchor_name else start
            results[r] = v
        failing = {r: v for r, v in results.items() if r != anchor_name and not _passes_joint(v, settings)}
        if not failing:
            return {r: v for r, v in results.items()}, acc
        worst = min(failing, key=lambda r: (failing[r].wall_fit, failing[r].acceptance, r))
        reasons[worst] = "against the other robots' merged map: " + _fails(failing[worst], settings)
        acc[worst] = failing[worst].acceptance
        del poses[worst]
        for r, v in results.items():
            if r in poses:
                poses[r] = v.pose


def _refine(source: Grid, target: Grid, start: Placement) -> Placement:
    """Hill-climb and polish against the merged map; the move is kept only if it verifies better."""
    pts, tgt = occupied_points(source), occupied_points(target)
    if len(pts) < 10 or len(tgt) < 10:
        return start
    v = polish(source, target, local_search(source, target, start), pts, cKDTree(tgt), tgt)
    return v if v.score >= start.score and not apart(v.pose, start.pose, 0.5, 5.0) else start


def _passes_joint(p: Placement, settings: MergingSettings) -> bool:
    return not shortfalls(p, settings, ambiguity=False)


def _fails(p: Placement, settings: MergingSettings) -> str:
    return "; ".join(shortfalls(p, settings, ambiguity=False))
