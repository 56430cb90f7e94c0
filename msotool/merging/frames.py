"""Each robot's map frame in the world: known where given, estimated from the maps otherwise.

Estimation (better than m-explore's single AKAZE + RANSAC guess that silently falls back):

1. the *anchor* fixes the world: a robot with a known pose (its frame is that pose), else the robot with
   the largest map (its frame is the identity);
2. the other robots are placed one at a time against the merged map of those already placed, best first,
   so a robot that overlaps only a later one still gets placed;
3. for each, several hypotheses: rotations from the Hough spectra of the two maps' occupied cells (Carpin's
   method: the circular cross-correlation of the spectra peaks at the relative heading, modulo 180°, and in
   a rectilinear building modulo 90°, so each peak is tried at +0/90/180/270°), each with its translations
   from an FFT correlation of walls-on-walls minus walls-on-free; plus SIFT feature + RANSAC guesses;
4. the best hypotheses are refined by ICP on occupied cells (and kept unrefined too: ICP can slide along
   a corridor-like overlap), polished by hill-climbing the verification score and then to sub-cell
   precision by a robust point-to-line ICP (kept only if it verifies at least as well), and verified by
   the acceptance index
   ω = agr / (agr + dis) (Birk & Carpin: cells both maps know, agreeing / disagreeing on free vs
   occupied). A robot is placed only if ω ≥ ``min_acceptance`` and the maps overlap by at least
   ``min_overlap_cells`` and its walls meet the placed walls (``min_wall_fit``, since free-on-free
   agreement dominates ω, a map of noise would pass on ω alone) and no clearly different placement
   matches nearly as many walls (``max_ambiguity``: identical rooms side by side); otherwise its frame is
   unplaced (``Frame.placed`` false, ``Frame.reason`` says why) and it is reported, never merged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import cv2
import numpy as np
import scipy.fft as sfft
from scipy.spatial import cKDTree

from ..acquisition.submap import PointIndex
from ..config import MergingSettings
from ..model import Frame, Grid, Pose2D
from ..se2 import between, compose, wrap1
from ..workers import usable_cores
from .baselines import max_merge
from .evidence import FREE_MAX, OCCUPIED_MIN
from .geometry import (
    WorldBox,
    apart,
    box_of,
    grid_box,
    grid_pixel_matrix,
    matrix_pose,
    place_grid,
    pose_matrix,
    thick_walls,
    warp_cells,
)
from .tolerant import UNIQUE_SHARE, coarse_fits

_HOUGH_BINS = 360  # 0.5° steps over [0, 180°)
_RIVAL_SUPPRESS_CELLS = 10  # rival placements' correlation peaks lie at least this far apart
_RIVALS_PER_HEADING = 8  # the look-alike test's translations per heading
_RIVAL_ACCEPTANCE_GAP = 0.02  # a rival must be nearly as consistent (agr / (agr + dis)) as the best
CORRELATION_CELLS = 2048 * 2048  # the translation search's FFTs on at most this many cells (TargetSpectra)


def coarsening(cells: float) -> int:
    """How many times coarser than its own cells an image of ``cells`` cells is searched (1: as it is)."""
    return max(1, math.ceil(math.sqrt(cells / CORRELATION_CELLS)))


@dataclass(frozen=True)
class Placement:
    """One verified hypothesis: the pose of a robot's map frame in the world and how well it fits."""

    pose: Pose2D
    acceptance: float  # agr / (agr + dis)
    overlap_cells: int  # agr + dis
    score: float  # what ranks hypotheses: occupied-on-occupied agreements minus disagreements
    wall_fit: float = 0.0  # share of the source's walls over known target cells that lie on target walls
    ambiguity: float = 0.0  # best clearly different placement's wall agreement over this one's (0: unique)
    agr_occ: int = 0  # cells occupied in both maps


def resolve_frames(
    grids: Mapping[str, Grid],
    known: Mapping[str, Pose2D],
    settings: MergingSettings,
    found: dict[str, tuple[float, ...]] | None = None,
) -> dict[str, Frame]:
    """Frames for every robot of ``grids``: known (confidence 1), estimated or unplaced.

    An estimated robot's confidence is the calibrated probability that it lies within 0.1 m / 2° (see
    :mod:`.confidence`; ``found`` receives its features, for the calibration bench).

    ``settings.frames``: ``known`` uses only known poses (others unplaced), ``estimated`` estimates all but
    the anchor (whose known pose, if any, ties the estimate to the world), ``auto`` estimates only where no
    pose is known (and, with ``refine_known``, nudges the known frames to fit the maps: source "refined").
    An unplaced robot's frame says why in ``reason`` where the estimation tried it (for the warnings).
    """
    # the searches are FFTs of whole maps (a minute on the MIT CSAIL split) and run after acquisition, on
    # cores nothing else uses: split over them (pocketfft's threads give the same bits)
    with sfft.set_workers(usable_cores()):
        return _resolve(grids, known, settings, found)


def _resolve(
    grids: Mapping[str, Grid],
    known: Mapping[str, Pose2D],
    settings: MergingSettings,
    found: dict[str, tuple[float, ...]] | None,
) -> dict[str, Frame]:
    names = sorted(grids)
    if not names:
        return {}
    given: dict[str, Pose2D] = {
        r: (float(known[r][0]), float(known[r][1]), float(known[r][2])) for r in names if r in known
    }
    if settings.frames == "known":
        return {r: Frame(given[r], "known", 1.0) if r in given else Frame.unplaced() for r in names}
    frames = _starting_frames(grids, names, given, settings)
    todo = [r for r in names if r not in frames]
    if not todo:
        return {r: frames[r] for r in names}
    from .crosscheck import cross_check  # here, not at the top: it builds on this module

    anchor = next(r for r in sorted(frames) if frames[r].placed)
    # a lone anchor is estimated against at the identity and the result moved onto its known pose after:
    # the maps are matched on the same lattice, known pose or not (placed onto the anchor's map turned by
    # its known heading, resampled, the robots landed up to 0.01 m / 0.2° elsewhere)
    given_anchor = frames[anchor]
    world: Pose2D = (0.0, 0.0, 0.0)
    if len(frames) == 1:
        world = given_anchor.pose
        frames[anchor] = replace(given_anchor, pose=(0.0, 0.0, 0.0))
    if settings.placement == "joint":
        out = cross_check(grids, _joint_frames(grids, frames, todo, settings), anchor, settings, found)
    else:
        frames.update(_sequential_frames(grids, frames, todo, settings))
        out = cross_check(grids, {r: frames[r] for r in names}, anchor, settings, found)
    moved = {r: replace(f, pose=compose(world, f.pose)) if f.placed else f for r, f in out.items()}
    return {**moved, anchor: given_anchor}


def _starting_frames(
    grids: Mapping[str, Grid], names: list[str], given: dict[str, Pose2D], settings: MergingSettings
) -> dict[str, Frame]:
    """The frames known before any estimation: the given poses (``auto``), else the anchor alone (the
    robot with the largest map among those with a known pose, at it; without one, the largest map, at
    the origin).

    The largest map, known pose or not, so that which robots' poses happen to be known changes only
    where the world is, not which map the others are fitted onto (the first by name had the sample
    sessions' ``msotool run --set merging.frames=estimated`` place onto another map than the bench,
    which knows no pose, and give other placements)."""
    frames: dict[str, Frame] = {}
    if settings.frames == "auto":
        for r, pose in given.items():
            frames[r] = Frame(pose, "known", 1.0)
        if settings.refine_known:
            frames.update(refine_known_frames(grids, frames, settings))
    if not frames:
        with_pose = [r for r in names if r in given and grids[r].known_cells > 0]
        anchor = max(with_pose or names, key=lambda r: (grids[r].known_cells, -names.index(r)))
        if with_pose:
            frames[anchor] = Frame(given[anchor], "known", 1.0)
        else:
            frames[anchor] = Frame((0.0, 0.0, 0.0), "estimated", 1.0)
    return frames


def _sequential_frames(
    grids: Mapping[str, Grid], placed: Mapping[str, Frame], todo: list[str], settings: MergingSettings
) -> dict[str, Frame]:
    """Place the robots of ``todo`` one at a time, the best-scoring passing one first, each against the
    merge of those placed so far; the rest unplaced with the reason of their last try."""
    frames, todo = dict(placed), list(todo)
    last: dict[str, Placement | None] = dict.fromkeys(todo)
    while todo:
        target = max_merge([(grids[r], f.pose) for r, f in frames.items() if f.placed])
        results = {r: estimate_pose(grids[r], target, settings) for r in todo}
        last.update(results)
        ok = {r: p for r, p in results.items() if p is not None and _passes(p, settings)}
        if not ok:
            break
        r = max(ok, key=lambda k: (ok[k].score, k))
        frames[r] = Frame(ok[r].pose, "estimated", round(ok[r].acceptance, 4))
        todo.remove(r)
    for r in todo:
        p = last[r]
        frames[r] = Frame.unplaced(0.0 if p is None else round(p.acceptance, 4), _why_not(p, settings))
    return frames


def _joint_frames(
    grids: Mapping[str, Grid], frames: dict[str, Frame], todo: list[str], settings: MergingSettings
) -> dict[str, Frame]:
    """Place ``todo`` jointly with the robots of ``frames`` (one of them fixes the world)."""
    from .joint import place_jointly  # here, not at the top: joint builds on this module

    # the world is fixed by one settled robot; the others settled (known) stay as they are
    anchor = next(r for r in sorted(frames) if frames[r].placed)
    sub = {r: grids[r] for r in [anchor, *todo]}
    res = place_jointly(sub, anchor, frames[anchor].pose, settings)
    out = dict(frames)
    for r in todo:
        if r in res.placed:
            out[r] = Frame(res.placed[r].pose, "estimated", round(res.placed[r].acceptance, 4))
        else:
            out[r] = Frame.unplaced(round(res.acceptance.get(r, 0.0), 4), res.reasons.get(r, ""))
    return {r: out[r] for r in sorted(grids)}


def _why_not(p: Placement | None, settings: MergingSettings) -> str:
    """Why a robot's best placement was refused, in words."""
    if p is None:
        return "its map has too few walls to match"
    return "; ".join(shortfalls(p, settings)) or "no placement passed"


def shortfalls(p: Placement, settings: MergingSettings, ambiguity: bool = True) -> list[str]:
    """The placement tests ``p`` fails, in words (none: it passes); ``ambiguity=False`` leaves out the
    look-alike test (the joint search judges ambiguity over the whole graph)."""
    why = []
    if p.acceptance < settings.min_acceptance:
        why.append(f"acceptance {p.acceptance:.2f} < {settings.min_acceptance}")
    if p.overlap_cells < settings.min_overlap_cells:
        why.append(f"overlap {p.overlap_cells} cells < {settings.min_overlap_cells}")
    if p.wall_fit < settings.min_wall_fit:
        why.append(f"walls fit {p.wall_fit:.2f} < {settings.min_wall_fit}")
    if ambiguity and p.ambiguity > settings.max_ambiguity:
        why.append(f"ambiguous: a placement > 1 m away matches {p.ambiguity:.2f} as many walls")
    return why


def refine_known_frames(
    grids: Mapping[str, Grid], frames: Mapping[str, Frame], settings: MergingSettings
) -> dict[str, Frame]:
    """Known frames nudged to fit the maps: a robot's map frame need not sit exactly at its recorded start
    (odometry drift while its map was young, a mis-measured start pose).

    With each known robot in turn as the anchor, the others are refined one by one (ICP, then
    hill-climbing the verification score) against the robots already settled; a refinement is kept, as
    ``source="refined"``, only if it verifies better, passes the acceptance tests and moved by at most
    ``refine_max_m`` and ``refine_max_deg``. Of these sets, the one that moves the known poses least in
    total is returned, so the world stays where the known poses put it (one robot's offset map cannot
    drag all the others along).
    """
    known = sorted(r for r, f in frames.items() if f.source == "known" and grids[r].known_cells > 0)
    best: tuple[float, dict[str, Frame]] | None = None
    for anchor in known:
        order = [anchor, *[r for r in known if r != anchor]]
        out = _refine_in_order(grids, frames, order, settings)
        moved = 0.0
        for r in order:
            d = between(frames[r].pose, out[r].pose)
            moved += math.hypot(d[0], d[1]) + abs(d[2]) * 1.0  # 1 rad counts as 1 m
        if best is None or moved < best[0] - 1e-9:
            best = (moved, out)
    return {} if best is None else best[1]


def _refine_in_order(
    grids: Mapping[str, Grid], frames: Mapping[str, Frame], order: list[str], settings: MergingSettings
) -> dict[str, Frame]:
    out = {r: frames[r] for r in order}
    for i, r in enumerate(order[1:], start=1):
        # against the robots already settled, like the estimation: an unrefined one would pull it off
        target = max_merge([(grids[o], out[o].pose) for o in order[:i]])
        src, tgt = occupied_points(grids[r]), occupied_points(target)
        if len(src) < 10 or len(tgt) < 10:
            continue
        start = verify(grids[r], target, out[r].pose)
        icp_pose = icp(src, cKDTree(tgt), tgt, out[r].pose)
        cands = [
            local_search(grids[r], target, start),
            local_search(grids[r], target, verify(grids[r], target, icp_pose)),
        ]
        cand = max(cands, key=lambda v: v.score)
        d = between(out[r].pose, cand.pose)
        near = math.hypot(d[0], d[1]) <= settings.refine_max_m
        near = near and abs(math.degrees(d[2])) <= settings.refine_max_deg
        if cand.score > start.score and near and _passes(cand, settings):
            out[r] = Frame(cand.pose, "refined", round(cand.acceptance, 4))
    return out


def _passes(p: Placement, settings: MergingSettings) -> bool:
    return not shortfalls(p, settings)


def frame_errors(
    frames: Mapping[str, Frame], truth: Mapping[str, Pose2D], anchor: str
) -> dict[str, tuple[float, float]]:
    """Per placed robot: (position error m, heading error deg) of its frame relative to ``anchor``'s."""
    out: dict[str, tuple[float, float]] = {}
    if anchor not in frames or anchor not in truth or not frames[anchor].placed:
        return out
    fa, ta = frames[anchor].pose, truth[anchor]
    for r, f in frames.items():
        if not f.placed or r not in truth:
            continue
        d = between(between(ta, truth[r]), between(fa, f.pose))
        out[r] = (math.hypot(d[0], d[1]), abs(math.degrees(d[2])))
    return out


# --- estimation of one robot against the placed world -----------------------------------------------
def estimate_pose(source: Grid, target: Grid, settings: MergingSettings) -> Placement | None:
    """The best verified pose of ``source``'s map frame in ``target``'s (axis-aligned world) grid."""
    src_pts = occupied_points(source)
    tgt_pts = occupied_points(target)
    if len(src_pts) < 10 or len(tgt_pts) < 10:
        return None
    hyps: list[tuple[float, Pose2D]] = []
    spectra = TargetSpectra(target, source)
    yaws = rotation_candidates(src_pts, tgt_pts, source.resolution)
    rivals: dict[float, list[tuple[float, Pose2D]]] = {}
    for yaw in yaws:
        corr = Correlation(source, spectra, yaw)
        hyps.extend(corr.peaks(settings.hypotheses_per_rotation))
        rivals[yaw] = corr.peaks(_RIVALS_PER_HEADING, _RIVAL_SUPPRESS_CELLS)
    hyps.extend((0.0, p) for p in feature_candidates(source, target))
    if not hyps:
        return None
    # rank the raw guesses by how they verify, then refine only the most promising
    tree = cKDTree(tgt_pts)
    checked = [(verify(source, target, p), p) for _, p in hyps]
    checked.sort(key=lambda v: _rank(v[0], settings, raw=True), reverse=True)
    best: Placement | None = None
    for raw, pose in checked[: settings.refine_hypotheses]:
        # ICP can slide along a corridor-like overlap: keep whichever of raw and refined verifies better
        refined = verify(source, target, icp(src_pts, tree, tgt_pts, pose))
        for v in (raw, refined):
            if best is None or _rank(v, settings) > _rank(best, settings):
                best = v
    if best is None:
        return None
    best = polish(source, target, local_search(source, target, best), src_pts, tree, tgt_pts)
    fine = ambiguity(source, target, spectra, best, yaws, settings, rivals)
    coarse = coarse_fits(source, target, yaws, [best.pose])[0]
    placed = replace(best, ambiguity=min(fine, coarse.ambiguity))
    if not apart(coarse.best, best.pose) or coarse.at > UNIQUE_SHARE * coarse.top:
        return placed
    # the maps' layout fits clearly better elsewhere, by more than any look-alike may: where walls miss by
    # the maps' drift, the fine score can prefer a wrong placement (the MIT CSAIL split's r2, 60 m off);
    # the layout's placement, refined, is taken where it is unique at the coarse scale and passes at the
    # fine one, else neither is trusted
    alt = local_search(source, target, verify(source, target, coarse.best))
    alt = polish(source, target, alt, src_pts, tree, tgt_pts)
    layout = coarse_fits(source, target, yaws, [alt.pose])[0]
    if layout.unique and not shortfalls(alt, settings, ambiguity=False):
        return replace(alt, ambiguity=layout.ambiguity)
    return replace(placed, ambiguity=max(1.0, placed.ambiguity))


def _rank(p: Placement, settings: MergingSettings, raw: bool = False) -> tuple[bool, float]:
    """What orders hypotheses: first whether it could be accepted at all, then the score.

    The score (walls on walls minus disagreements) grows with agreement but falls with every wall one cell
    beside the other map's, so over a large true overlap of two slightly different maps it can be near 0
    while a sliver of a few walls at the maps' edges scores well above (office3 seed 11's loop-closed maps:
    the true overlap, 8 928 cells, scores -1, a 151-cell sliver 8.5 m off 139), and the sliver, refused
    for its overlap, would hide the placement that passes. A raw guess is asked for the overlap and ω
    (its walls may meet the other's only after ICP); a refined one for every test but the look-alike one.
    """
    if raw:
        could = p.overlap_cells >= settings.min_overlap_cells and p.acceptance >= settings.min_acceptance
    else:
        could = not shortfalls(p, settings, ambiguity=False)
    return (could, p.score)


def polish(
    source: Grid,
    target: Grid,
    best: Placement,
    src_pts: np.ndarray,
    tree: cKDTree,
    tgt_pts: np.ndarray,
) -> Placement:
    """Sub-cell final refinement: robust point-to-line ICP from the best placement, kept if it verifies
    at least as well.

    The hypotheses sit on the cell lattice and the hill-climb moves by whole cells and 0.25° steps, so it
    stops on a lattice point next to the optimum (on the office3 sample's recorded maps 0.05 m off where a
    continuous fit lands within 0.02 m); walls sliding along themselves cost nothing point-to-line, so the
    fit is not pulled by the cell pattern of a wall, and the Huber weights and the shrinking gate keep the
    walls of a neighbouring room (or the far face of a thin wall) from pulling.
    """
    normals = line_normals(tgt_pts, tree)
    pose = icp_point_to_line(src_pts, tree, tgt_pts, normals, best.pose)
    cand = verify(source, target, pose)
    return cand if cand.score >= best.score else best


def ambiguity(
    source: Grid,
    target: Grid,
    spectra: TargetSpectra,
    best: Placement,
    yaws: list[float],
    settings: MergingSettings | None = None,
    peaks: Mapping[float, list[tuple[float, Pose2D]]] | None = None,
) -> float:
    """Wall agreement of the best clearly different placement (> 1 m or > 10° away) over the best's
    (``peaks``: the rival translations of headings already correlated, by heading).

    In a building of identical rooms (or a symmetric one) a map fits one room over, or turned half a
    turn, as well as over the right place, often better (more overlap), and the score alone cannot tell;
    a second peak nearly as high says so. Rivals are the peaks at least ``_RIVAL_SUPPRESS_CELLS`` apart
    that would pass as placements themselves (overlap, wall fit) and are about as consistent as the best
    (acceptance within ``_RIVAL_ACCEPTANCE_GAP``: a shift along a long corridor keeps its walls on walls
    but puts others on free cells), ranked by wall agreement. Ranked by the score, slivers of overlap at
    the map's edge (no disagreement, few walls) crowded out the real aliases (building7: maps fitting
    one room over with 0.8-1.9x the walls were never looked at, and were placed 16-21 m off).
    """
    if best.agr_occ <= 0:
        return 1.0
    byaw = best.pose[2]
    settings = settings or MergingSettings()
    min_acc = max(settings.min_acceptance, best.acceptance - _RIVAL_ACCEPTANCE_GAP)
    alts: list[Placement] = []
    for yaw in [byaw, *yaws]:
        found = peaks.get(yaw) if peaks is not None else None
        if found is None:
            found = translation_candidates(source, spectra, yaw, _RIVALS_PER_HEADING, _RIVAL_SUPPRESS_CELLS)
        for _, p in found:
            if apart(p, best.pose):
                v = verify(source, target, p)
                if (
                    v.acceptance >= min_acc
                    and v.overlap_cells >= settings.min_overlap_cells
                    and v.wall_fit >= settings.min_wall_fit
                ):
                    alts.append(v)
    alts.sort(key=lambda v: -v.agr_occ)
    # compare wall-on-wall agreement, not the score: with noisy maps the disagreements make the scores
    # small and their ratio unstable, while walls meeting walls is what an alias must reproduce
    walls = [local_search(source, target, v).agr_occ for v in alts[:3]]
    return max(walls, default=0) / max(best.agr_occ, 1)


def local_search(source: Grid, target: Grid, start: Placement, max_rounds: int = 6) -> Placement:
    """Hill-climb the verification score over ±1 cell and ±0.25° steps (the score is what we trust)."""
    best = start
    step_m, step_rad = target.resolution, math.radians(0.25)
    for _ in range(max_rounds):
        x, y, yaw = best.pose
        improved = False
        for dyaw in (-step_rad, 0.0, step_rad):
            # the eight whole-cell shifts of one heading resample the source as the centre does, one cell
            # over: one warp for all of them (a real map's warp is most of its verification)
            shifted = _ShiftedSource(source, (x, y, yaw + dyaw), target.resolution)
            for dx in (-step_m, 0.0, step_m):
                for dy in (-step_m, 0.0, step_m):
                    if dx == dy == dyaw == 0.0:
                        continue
                    v = verify(source, target, (x + dx, y + dy, yaw + dyaw), shifted)
                    if v.score > best.score:
                        best, improved = v, True
        if not improved:
            break
    return best


class _ShiftedSource:
    """``source`` resampled once at ``pose`` over its whole box, for poses a whole number of cells away."""

    def __init__(self, source: Grid, pose: Pose2D, resolution_m: float) -> None:
        self.pose, self.box = pose, box_of(source, pose, resolution_m)
        self.cells = warp_cells(source, pose, self.box)

    def cells_at(self, pose: Pose2D, box: WorldBox) -> np.ndarray | None:
        """The source at ``pose`` over ``box``, sliced from the resampled one (None where it cannot be)."""
        res = box.resolution
        sx, sy = (pose[0] - self.pose[0]) / res, (pose[1] - self.pose[1]) / res
        if pose[2] != self.pose[2] or abs(sx - round(sx)) > 1e-6 or abs(sy - round(sy)) > 1e-6:
            return None
        i0, j0 = box.i0 - round(sy) - self.box.i0, box.j0 - round(sx) - self.box.j0
        if i0 < 0 or j0 < 0 or i0 + box.height > self.box.height or j0 + box.width > self.box.width:
            return None
        return self.cells[i0 : i0 + box.height, j0 : j0 + box.width]


def occupied_points(grid: Grid) -> np.ndarray:
    """Occupied cell centres [N, 2] in the grid's frame (m)."""
    rows, cols = np.nonzero(grid.cells >= OCCUPIED_MIN)
    pix = np.vstack([cols, rows, np.ones_like(cols)]).astype(np.float64)
    return (grid_pixel_matrix(grid) @ pix)[:2].T


def hough_spectrum(points: np.ndarray, rho_step_m: float) -> np.ndarray:
    """Carpin's Hough spectrum: for each line direction θ in [0, 180°), Σ_ρ votes(θ, ρ)²."""
    theta = np.arange(_HOUGH_BINS) * (math.pi / _HOUGH_BINS)
    rho = points[:, :1] * np.cos(theta) + points[:, 1:2] * np.sin(theta)  # [N, bins]
    q = np.floor((rho - rho.min()) / rho_step_m).astype(np.int64)
    n_rho = int(q.max()) + 1
    flat = q + n_rho * np.arange(_HOUGH_BINS)
    votes = np.bincount(flat.ravel(), minlength=n_rho * _HOUGH_BINS).reshape(_HOUGH_BINS, n_rho)
    spec = (votes.astype(np.float64) ** 2).sum(axis=1)
    return spec / (np.linalg.norm(spec) + 1e-12)


def rotation_candidates(
    src_pts: np.ndarray, tgt_pts: np.ndarray, rho_step_m: float, peaks: int = 3
) -> list[float]:
    """Relative headings (rad) suggested by the spectra's circular cross-correlation (each +0/90/180/270°)."""
    s, t = hough_spectrum(src_pts, rho_step_m), hough_spectrum(tgt_pts, rho_step_m)
    # target = R(a)·source shifts line directions by a: c(k) = Σ t(θ) s(θ - k) peaks at k = a (mod 180°)
    c = np.real(np.fft.ifft(np.fft.fft(t) * np.conj(np.fft.fft(s))))
    is_peak = (c >= np.roll(c, 1)) & (c >= np.roll(c, -1))
    order = [int(k) for k in np.argsort(-c) if is_peak[k]][:peaks]
    out: list[float] = []
    for k in order:
        base = k * math.pi / _HOUGH_BINS
        for extra in (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi):
            a = wrap1(base + extra)
            if all(abs(wrap1(a - b)) > math.radians(3) for b in out):
                out.append(a)
    return out


def _states(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    occ = cells >= OCCUPIED_MIN
    free = (cells >= 0) & (cells <= FREE_MAX)
    return occ, free


class TargetSpectra:
    """The target's FFTs for the translation search, computed once per target and source size.

    The correlation runs on the maps' own cells up to ``CORRELATION_CELLS``; larger maps (a real
    building's: the Radish acapulco split's, 3000 cells across, correlate over 6500², 0.7 s per FFT and
    dozens of them per robot) on whole multiples of them, walls thickened so that none falls between the
    coarse cells. Its peaks are then only guesses a coarse cell apart: each is moved to the best fine
    offset within a coarse cell or so (:class:`FineTarget`), where the correlation on the maps' own cells
    would have put it.
    """

    def __init__(self, target: Grid, source: Grid) -> None:
        # any rotation of the source fits in a square of its diagonal
        diag = math.hypot(*source.cells.shape) * source.resolution / target.resolution
        cells = (target.cells.shape[0] + diag) * (target.cells.shape[1] + diag)
        self.factor = coarsening(cells)
        self.resolution = target.resolution * self.factor
        self.fine: FineTarget | None = None
        if self.factor > 1:
            self.fine = FineTarget(target)
            target = self.coarse(target)
        t_occ, t_free = (a.astype(np.float32) for a in _states(target.cells))
        t_soft = cv2.GaussianBlur(t_occ, (0, 0), 1.0)  # a one-cell miss still counts for most of a hit
        size = math.ceil(math.hypot(*source.cells.shape) * source.resolution / self.resolution) + 2
        self.shape = (
            sfft.next_fast_len(t_occ.shape[0] + size, real=True),
            sfft.next_fast_len(t_occ.shape[1] + size, real=True),
        )
        self.target_shape = t_occ.shape
        self.box = grid_box(target)
        # score = Σ (soft walls − ½ free)·source walls − ½ Σ walls·source free
        self.f_walls = sfft.rfft2(t_soft - 0.5 * t_free, self.shape)
        self.f_occ = sfft.rfft2(t_occ, self.shape)

    def coarse(self, grid: Grid, pose: Pose2D = (0.0, 0.0, 0.0)) -> Grid:
        """``grid`` placed at ``pose`` on the correlation's cells."""
        thick = grid if self.factor == 1 else thick_walls(grid, self.resolution)
        return place_grid(thick, pose, self.resolution)

    def cells(self, fine_cells: int) -> int:
        """A distance of ``fine_cells`` of the maps' cells in the correlation's (at least one)."""
        return max(1, round(fine_cells / self.factor))


def translation_candidates(
    source: Grid, spectra: TargetSpectra, yaw: float, k: int, suppress_cells: int = 5
) -> list[tuple[float, Pose2D]]:
    """The ``k`` best translations for heading ``yaw`` by FFT correlation (walls on walls − walls on free)."""
    return Correlation(source, spectra, yaw).peaks(k, suppress_cells)


class Correlation:
    """The translation search's correlation of the source turned by ``yaw`` over the target, computed once
    for the hypotheses and the look-alike test's rivals (the same array: two FFTs of the map each)."""

    def __init__(self, source: Grid, spectra: TargetSpectra, yaw: float) -> None:
        rot = spectra.coarse(source, (0.0, 0.0, yaw))
        self.yaw, self.spectra, self.box = yaw, spectra, grid_box(rot)
        s_occ, s_free = (a.astype(np.float32) for a in _states(rot.cells))
        shape = spectra.shape
        spec = spectra.f_walls * np.conj(sfft.rfft2(s_occ, shape)) - 0.5 * spectra.f_occ * np.conj(
            sfft.rfft2(s_free, shape)
        )
        self.work = sfft.irfft2(spec, shape)
        self.fine = None
        if spectra.fine is not None:
            turned = place_grid(source, (0.0, 0.0, yaw), spectra.fine.box.resolution)
            self.fine = FineSource(turned, spectra.factor)

    def peaks(self, k: int, suppress_cells: int = 5) -> list[tuple[float, Pose2D]]:
        """The ``k`` best translations, each ``suppress_cells`` from the others (the array is left as is)."""
        work, spectra, sb = self.work.copy(), self.spectra, self.box
        tb, shape = spectra.box, spectra.shape
        out: list[tuple[float, Pose2D]] = []
        th, tw = spectra.target_shape
        for _ in range(k):
            oi, oj = np.unravel_index(int(np.argmax(work)), work.shape)
            val = float(work[oi, oj])
            if val <= 0:
                break
            # suppress this peak's neighbourhood so the next one is a different alignment
            r = spectra.cells(suppress_cells)
            rr = np.arange(oi - r, oi + r + 1) % shape[0]
            cc = np.arange(oj - r, oj + r + 1) % shape[1]
            work[np.ix_(rr, cc)] = -np.inf
            di = int(oi) if oi < th else int(oi) - shape[0]  # negative offsets wrap around
            dj = int(oj) if oj < tw else int(oj) - shape[1]
            res = spectra.resolution
            pose = ((tb.j0 - sb.j0 + dj) * res, (tb.i0 - sb.i0 + di) * res, self.yaw)
            if spectra.fine is not None and self.fine is not None:
                val, pose = spectra.fine.refine(self.fine, pose)
            out.append((val, pose))
        return out


class FineSource:
    """The source turned by a heading on the target's own cells, for :meth:`FineTarget.refine` to move
    peaks up to ``reach`` cells: its walls, and its free cells padded by twice that (once per heading,
    not once per peak)."""

    def __init__(self, rot: Grid, reach: int) -> None:
        occ, free = _states(rot.cells)
        self.walls, self.box, self.reach = np.nonzero(occ), grid_box(rot), reach
        self.free = np.zeros((free.shape[0] + 4 * reach, free.shape[1] + 4 * reach), bool)
        self.free[2 * reach : 2 * reach + free.shape[0], 2 * reach : 2 * reach + free.shape[1]] = free


class FineTarget:
    """The target on its own cells, to move a coarse correlation peak to the best offset near it: the
    correlation of :class:`TargetSpectra` (walls on soft walls minus half of walls on free and of free on
    walls), summed directly over the walls for each offset of a small window instead of by FFT."""

    def __init__(self, target: Grid) -> None:
        occ, free = _states(target.cells)
        soft = cv2.GaussianBlur(occ.astype(np.float32), (0, 0), 1.0)
        self.field = soft - 0.5 * free.astype(np.float32)
        self.walls = np.nonzero(occ)
        self.box = grid_box(target)

    def refine(self, source: FineSource, pose: Pose2D) -> tuple[float, Pose2D]:
        """The best offset within ``source.reach`` cells of ``pose`` for ``source`` (placed at ``pose``'s
        translation), and its correlation."""
        res, tb, sb, reach = self.box.resolution, self.box, source.box, source.reach
        si, sj = source.walls
        # source cell (i, j) lands on target cell (i + di, j + dj)
        di0 = round(pose[1] / res) + sb.i0 - tb.i0
        dj0 = round(pose[0] / res) + sb.j0 - tb.j0
        # the target's field over every cell the source can land on, zero beyond the target
        h, w = sb.height + 2 * reach, sb.width + 2 * reach
        field = np.zeros((h, w), np.float32)
        i0, j0 = di0 - reach, dj0 - reach
        rows = slice(max(i0, 0), min(i0 + h, self.field.shape[0]))
        cols = slice(max(j0, 0), min(j0 + w, self.field.shape[1]))
        if rows.start < rows.stop and cols.start < cols.stop:
            field[rows.start - i0 : rows.stop - i0, cols.start - j0 : cols.stop - j0] = self.field[rows, cols]
        # and the target's walls there, in the same window
        ti, tj = self.walls[0] - i0, self.walls[1] - j0
        near = (ti >= 0) & (ti < h) & (tj >= 0) & (tj < w)
        ti, tj = ti[near], tj[near]
        free = source.free
        best = (-math.inf, 0, 0)
        for a in range(2 * reach + 1):
            for b in range(2 * reach + 1):
                # offset (di0 - reach + a, dj0 - reach + b): source cell (i, j) on window cell (i + a, j + b)
                val = float(field[si + a, sj + b].sum())
                val -= 0.5 * float(np.count_nonzero(free[ti + 2 * reach - a, tj + 2 * reach - b]))
                if val > best[0]:
                    best = (val, a, b)
        val, a, b = best
        di, dj = di0 - reach + a, dj0 - reach + b
        return val, ((tb.j0 - sb.j0 + dj) * res, (tb.i0 - sb.i0 + di) * res, pose[2])


def _feature_image(grid: Grid, factor: int) -> np.ndarray:
    """The map as an image for SIFT (walls black, free white, unknown grey), ``factor`` times smaller."""
    img = np.full(grid.cells.shape, 128, np.uint8)
    occ, free = _states(grid.cells)
    img[free] = 255
    img[occ] = 0
    if factor == 1:
        return img
    # whole blocks of factor² pixels, so the small image's pixel centres are _pixel_scale's
    rows, cols = (max(factor, n - n % factor) for n in grid.cells.shape)
    return cv2.resize(img[:rows, :cols], None, fx=1 / factor, fy=1 / factor, interpolation=cv2.INTER_AREA)


def _pixel_scale(factor: int) -> np.ndarray:
    """3x3 matrix from a map's pixels to those of its image ``factor`` times smaller (centres at integers)."""
    f = float(factor)
    return np.array([[1 / f, 0.0, 0.5 / f - 0.5], [0.0, 1 / f, 0.5 / f - 0.5], [0.0, 0.0, 1.0]])


def feature_candidates(source: Grid, target: Grid) -> list[Pose2D]:
    """SIFT + ratio test + RANSAC similarity guesses (the scale is dropped; ICP refines).

    SIFT's time grows with the images: maps beyond ``CORRELATION_CELLS`` are looked at that many times
    smaller, as the translation search is (a real campus's two 6000² maps took 60 s of detection)."""
    if not math.isclose(source.resolution, target.resolution, rel_tol=0.01):
        return []
    factor = coarsening(max(source.cells.size, target.cells.size))
    sift = cv2.SIFT.create()
    out: list[Pose2D] = []
    ks, ds = sift.detectAndCompute(_feature_image(source, factor), None)
    kt, dt = sift.detectAndCompute(_feature_image(target, factor), None)
    if ds is None or dt is None or len(ks) < 3 or len(kt) < 3:
        return out
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    good = [
        m[0] for m in matcher.knnMatch(ds, dt, k=2) if len(m) == 2 and m[0].distance < 0.8 * m[1].distance
    ]
    if len(good) < 3:
        return out
    p_s = np.array([ks[m.queryIdx].pt for m in good], dtype=np.float32)
    p_t = np.array([kt[m.trainIdx].pt for m in good], dtype=np.float32)
    cv2.setRNGSeed(0)
    h, _ = cv2.estimateAffinePartial2D(p_s, p_t, method=cv2.RANSAC, ransacReprojThreshold=3.0)
    if h is None:
        return out
    h = np.linalg.inv(_pixel_scale(factor)) @ np.vstack([h, [0, 0, 1]]) @ _pixel_scale(factor)
    m = grid_pixel_matrix(target) @ h @ np.linalg.inv(grid_pixel_matrix(source))
    out.append(matrix_pose(m))
    return out


def icp(
    src_pts: np.ndarray,
    tree: cKDTree | PointIndex,
    tgt_pts: np.ndarray,
    pose: Pose2D,
    iterations: int = 25,
    max_dist_m: tuple[float, float] = (0.3, 0.08),
) -> Pose2D:
    """Point-to-point ICP with a shrinking correspondence gate (partial overlap: far points are ignored)."""
    m = pose_matrix(pose)
    gates = np.geomspace(max_dist_m[0], max_dist_m[1], iterations)
    for gate in gates:
        p = src_pts @ m[:2, :2].T + m[:2, 2]
        d, j = tree.query(p, distance_upper_bound=gate)
        ok = np.isfinite(d)
        if np.count_nonzero(ok) < 10:
            break
        a, b = p[ok], tgt_pts[j[ok]]
        ca, cb = a.mean(axis=0), b.mean(axis=0)
        h = (a - ca).T @ (b - cb)
        ang = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
        c, s = math.cos(ang), math.sin(ang)
        rot = np.array([[c, -s], [s, c]])
        step = np.eye(3)
        step[:2, :2] = rot
        step[:2, 2] = cb - rot @ ca
        m = step @ m
        if abs(ang) < 1e-6 and np.hypot(*step[:2, 2]) < 1e-5 and gate <= max_dist_m[1] * 1.01:
            break
    return matrix_pose(m)


def line_normals(pts: np.ndarray, tree: cKDTree, radius_m: float = 0.2, k: int = 12) -> np.ndarray:
    """Unit normals [N, 2] of wall points from their neighbours' spread (NaN where not line-like)."""
    d, j = tree.query(pts, k=min(k, len(pts)), distance_upper_bound=radius_m)
    ok = np.isfinite(d)
    j = np.where(ok, j, 0)
    nb = pts[j]  # [N, k, 2]
    w = ok[..., None].astype(np.float64)
    n = w.sum(axis=1)  # [N, 1]
    mean = (nb * w).sum(axis=1) / np.maximum(n, 1.0)
    q = (nb - mean[:, None, :]) * w
    sxx, syy, sxy = (q[..., 0] ** 2).sum(1), (q[..., 1] ** 2).sum(1), (q[..., 0] * q[..., 1]).sum(1)
    # the smaller eigenvalue's eigenvector of [[sxx, sxy], [sxy, syy]] is the line's normal
    half_tr, det = 0.5 * (sxx + syy), sxx * syy - sxy**2
    disc = np.sqrt(np.maximum(half_tr**2 - det, 0.0))
    lo, hi = half_tr - disc, half_tr + disc
    # the direction (of the larger eigenvalue) is the angle θ with tan 2θ = 2 sxy / (sxx − syy)
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    out = np.column_stack([-np.sin(theta), np.cos(theta)])
    line_like = (n[:, 0] >= 4) & (lo < 0.25 * hi) & (hi > 0)
    out[~line_like] = np.nan
    return out


def icp_point_to_line(
    src_pts: np.ndarray,
    tree: cKDTree,
    tgt_pts: np.ndarray,
    normals: np.ndarray,
    pose: Pose2D,
    iterations: int = 20,
    max_dist_m: tuple[float, float] = (0.15, 0.05),
    huber_m: float = 0.03,
) -> Pose2D:
    """Robust (Huber) point-to-line ICP, Gauss-Newton in (yaw, x, y), with a shrinking correspondence gate."""
    m = pose_matrix(pose)
    has_normal = np.isfinite(normals[:, 0])
    for gate in np.geomspace(max_dist_m[0], max_dist_m[1], iterations):
        p = src_pts @ m[:2, :2].T + m[:2, 2]
        d, j = tree.query(p, distance_upper_bound=gate)
        ok = np.isfinite(d)
        ok[ok] &= has_normal[j[ok]]
        if np.count_nonzero(ok) < 10:
            break
        a, n = p[ok], normals[j[ok]]
        r = ((a - tgt_pts[j[ok]]) * n).sum(axis=1)
        w = huber_m / np.maximum(np.abs(r), huber_m)  # 1 inside the Huber band, huber/|r| outside
        jac = np.column_stack([n[:, 1] * a[:, 0] - n[:, 0] * a[:, 1], n[:, 0], n[:, 1]])
        h = (jac * w[:, None]).T @ jac + 1e-9 * np.eye(3)
        if np.linalg.cond(h) > 1e8:  # a single straight wall: the slide along it is free, stop
            break
        dyaw, tx, ty = np.linalg.solve(h, -(jac * w[:, None]).T @ r)
        m = pose_matrix((float(tx), float(ty), float(dyaw))) @ m
    return matrix_pose(m)


def verify(source: Grid, target: Grid, pose: Pose2D, shifted: _ShiftedSource | None = None) -> Placement:
    """Birk & Carpin's acceptance index of ``source`` placed at ``pose`` over ``target`` (``shifted``: the
    source already resampled at a pose whole cells away, sliced instead of resampled again)."""
    tb = grid_box(target)
    sb = box_of(source, pose, target.resolution)
    # only the part of the target under the placed source matters
    i0, j0 = max(sb.i0, tb.i0), max(sb.j0, tb.j0)
    i1, j1 = min(sb.i0 + sb.height, tb.i0 + tb.height), min(sb.j0 + sb.width, tb.j0 + tb.width)
    if i1 <= i0 or j1 <= j0:
        return Placement(pose, 0.0, 0, 0.0, 0.0)
    box = WorldBox(i0, j0, i1 - i0, j1 - j0, target.resolution)
    warped = None if shifted is None else shifted.cells_at(pose, box)
    if warped is None:
        warped = warp_cells(source, pose, box)
    rs, cs = box.slices_in(tb)
    s_occ, s_free = _states(warped)
    t_occ, t_free = _states(target.cells[rs, cs])
    agr_occ = int(np.count_nonzero(s_occ & t_occ))
    agr = agr_occ + int(np.count_nonzero(s_free & t_free))
    dis = int(np.count_nonzero(s_occ & t_free) + np.count_nonzero(s_free & t_occ))
    total = agr + dis
    acc = agr / total if total else 0.0
    # free-on-free dominates ω, so also ask that the walls meet walls (within a cell) where both maps know
    near = cv2.dilate(t_occ.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    s_seen = s_occ & (t_occ | t_free | near)
    walls = int(np.count_nonzero(s_seen))
    fit = int(np.count_nonzero(s_seen & near)) / walls if walls else 0.0
    return Placement(pose, acc, total, float(agr_occ - dis), fit, agr_occ=agr_occ)
