"""Every estimated placement verified against the merged map of all the other robots, once all are placed.

A robot is placed against the robots placed before it; the ones placed after it never get to object. In a
building of identical rooms that lets a cluster of robots hold each other in the wrong rooms: each fits
the others (walls on walls, few conflicts), and nothing looked ambiguous when it was placed, because the
rooms it could be mistaken for were mapped only later (building7: two robots 6 m and 21 m off, placed
with ω 0.98, wall fit 0.94). Here each placed robot, the anchor too, is matched against the union of all
the others' maps as placed:

- refined there (hill-climb and sub-cell ICP); a refinement within ``_ADOPT_M`` / ``_ADOPT_DEG`` is
  adopted (the others together know more than those placed before it), a best pose farther than that
  means the others disagree with its placement, and it is left unplaced;
- the acceptance tests and the look-alike test (:func:`~msotool.merging.frames.ambiguity`) are run again
  against that map; an anchor that fits the others' map elsewhere as well means the others, as a group,
  may sit one room over, so the estimated robot most loosely tied to the rest (the most ambiguous) goes.

One robot is dropped per round (its map may be what the others failed on), and the rest checked again.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from scipy.spatial import cKDTree

from ..config import MergingSettings
from ..model import Frame, Grid, Pose2D
from ..se2 import between
from .baselines import max_merge
from .confidence import calibrated, features
from .frames import (
    Placement,
    TargetSpectra,
    ambiguity,
    local_search,
    occupied_points,
    polish,
    rotation_candidates,
    shortfalls,
    verify,
)
from .tolerant import UNIQUE_SHARE, coarse_fits

_ADOPT_M = 0.2  # a refinement against the others this small is adopted; a larger one is a disagreement
_ADOPT_DEG = 2.0


@dataclass(frozen=True)
class Check:
    """One robot against the others' merged map: its refined placement and what it fails (none: passes)."""

    placement: Placement
    ambiguity: float
    failures: tuple[str, ...]
    moved_m: float = 0.0  # how far the refinement against the others moved it
    moved_deg: float = 0.0
    layout_ambiguity: float = 1.0  # the look-alike ratio at the coarse scale alone (tolerant.py)


def check_robot(source: Grid, target: Grid, pose: Pose2D, settings: MergingSettings) -> Check:
    """``source`` at ``pose`` against ``target`` (the others' map): refined, re-tested, ambiguity measured."""
    start = verify(source, target, pose)
    src, tgt = occupied_points(source), occupied_points(target)
    if len(src) < 10 or len(tgt) < 10:
        return Check(start, 1.0, ("its map or the others' has too few walls to check it",), math.inf, 180.0)
    best = polish(source, target, local_search(source, target, start), src, cKDTree(tgt), tgt)
    if best.score < start.score:
        best = start
    why = list(shortfalls(best, settings, ambiguity=False))
    d = between(pose, best.pose)
    moved_m, moved_deg = math.hypot(d[0], d[1]), abs(math.degrees(d[2]))
    if moved_m > _ADOPT_M or moved_deg > _ADOPT_DEG:
        why.append(
            f"its best pose against the others lies {moved_m:.2f} m / {moved_deg:.1f}° from its placement"
        )
    yaws = rotation_candidates(src, tgt, source.resolution)
    # unique at either scale: the maps' fine detail, or their layout where walls may miss by their drift
    fine = ambiguity(source, target, TargetSpectra(target, source), best, yaws, settings)
    layout = coarse_fits(source, target, yaws, [best.pose])[0].ambiguity
    amb = min(fine, layout)
    if amb > settings.max_ambiguity:
        why.append(f"ambiguous against the others: a placement > 1 m away matches {amb:.2f} as many walls")
    return Check(best, amb, tuple(why), moved_m, moved_deg, layout)


def _confident(
    checks: Mapping[str, Check], movable: list[str], found: dict[str, tuple[float, ...]] | None
) -> dict[str, Frame]:
    """The frames of ``movable`` robots that passed the check, at their refined poses, each with its
    calibrated confidence; ``found``, if given, receives their features."""
    kept = {}
    for r in movable:
        c = checks[r]
        x = features(c.placement, c.ambiguity, c.moved_m, c.moved_deg)
        if found is not None:
            found[r] = x
        kept[r] = Frame(c.placement.pose, "estimated", round(calibrated(x), 4))
    return kept


def cross_check(
    grids: Mapping[str, Grid],
    frames: Mapping[str, Frame],
    anchor: str,
    settings: MergingSettings,
    found: dict[str, tuple[float, ...]] | None = None,
) -> dict[str, Frame]:
    """``frames`` with every estimated robot that fails against the others' merged map unplaced (with the
    reason) and the others' poses refined there; the anchor and known or refined frames never move.

    A kept robot's confidence is the calibrated probability that it lies within 0.1 m / 2°
    (:mod:`.confidence`); below ``settings.min_confidence`` the least confident robot is unplaced (the
    reason says its confidence) and the rest checked again. ``found``, if given, receives each checked
    robot's features (of its last check).
    """
    out = dict(frames)
    while True:
        placed = sorted(r for r, f in out.items() if f.placed)
        movable = [r for r in placed if r != anchor and out[r].source == "estimated"]
        if len(placed) < 2 or not movable:
            return out
        checks = {}
        for r in placed:
            target = max_merge([(grids[o], out[o].pose) for o in placed if o != r])
            checks[r] = check_robot(grids[r], target, out[r].pose, settings)
        failing = [r for r in movable if checks[r].failures]
        if not failing and not checks[anchor].failures:
            kept = _confident(checks, movable, found)
            # the confidence is that of a placement within 0.1 m / 2°: where the maps' layout makes it
            # unique it is not wrong, only maybe as imprecise as the maps are consistent (real maps' walls
            # miss by 0.2-0.3 m: the MIT CSAIL split's robots, 0.13 and 0.36 m off, have 0.01 and 0.11)
            doubtful = [
                r
                for r in movable
                if kept[r].confidence < settings.min_confidence and checks[r].layout_ambiguity > UNIQUE_SHARE
            ]
            if not doubtful:
                out.update(kept)
                return out
            # the least confident goes, with its confidence as the reason; the rest are checked again
            # without its map, which may be what made them look doubtful
            worst = min(doubtful, key=lambda r: (kept[r].confidence, r))
            c = kept[worst].confidence
            out[worst] = Frame.unplaced(c, f"confidence {c:.2f} < {settings.min_confidence}")
            continue
        # the worst failing robot goes first; if only the anchor fails, the loosest tie to it goes
        pool = failing or movable
        worst = max(pool, key=lambda r: (checks[r].ambiguity, -checks[r].placement.wall_fit, r))
        why = checks[worst].failures or tuple(
            f"the anchor {anchor} fits the others' map elsewhere as well: {w}"
            for w in checks[anchor].failures
        )
        out[worst] = Frame.unplaced(round(checks[worst].placement.acceptance, 4), "; ".join(why))
