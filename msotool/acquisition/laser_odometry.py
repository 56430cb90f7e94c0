"""Laser odometry: each scan registered against a local map of the last scans (scan-to-submap).

``register_scan`` is the whole step: predict the pose from the last matched scan (the anchor) by the
wheels' motion since then, and by the laser's own steady motion where the two disagree; search the windows
the predictions' uncertainty spans by correlative matching; refine by point-to-line ICP where it does not
slide off the correlative match; along a direction ICP cannot measure, keep the prediction where the
likelihood field is flat; where ICP finds too few correspondences (a big step into new ground), take the
search's pose if it scores as the robot's matches usually do; keep a robot whose wheels counted no motion
where it stood; and add the scan to the local map once the robot has moved. Where the wheels
report a turn or a speed no robot makes in the interval (a yaw step of 85° in 0.2 s in the MIT CSAIL log),
their motion is replaced by the laser's own and the window spans every turn the robot could have made.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import maximum_filter1d

from .. import se2
from ..config import ScanMatchSettings
from ..model import Pose2D, Scans
from . import deskew, kernels
from .correlative import BLOCK, Correlation, SearchWindow, search, yaw_step
from .submap import LikelihoodField, LocalMap, ScanPoints, scan_points

HUBER_M = 0.05
RECOVERY_SHARE = 0.75  # of the recent matches' median score, that a match found past a glitch must reach
GLITCH_EVIDENCE = 1.5  # ... and how many times the best score around the prediction it must reach,
GLITCH_SCALE_RAD = math.pi  # ... e times more for every this much it departs from the wheels' turn
UNREFINED_SHARE = 0.3  # ... and that the search's pose must reach to be taken where ICP finds too few points
STEADY_HORIZON = 2.0  # the laser's steady motion predicts this many times the interval it was measured over
MAX_PROBE_CELLS = 20  # how far the likelihood field is probed along an unmeasured direction
ICP_ITERATIONS = 12
CONVERGED = 1e-5
STILL = 1e-6  # m, rad: a wheel motion below this is no encoder tick
STILL_CHI2 = 11.34  # chi² (3 dof, 99 %) within which a match agrees with standing still


@dataclass(frozen=True)
class Match:
    pose: np.ndarray  # [3]
    cov: np.ndarray  # [3, 3]
    ok: bool
    inliers: int
    degenerate: bool
    lever_m: float = 1.0  # rotation counts as motion at this distance (the points' RMS range) in ``cov``


@dataclass(frozen=True)
class LaserOdometry:
    """Per scan: the pose in the odometry frame (first = (0, 0, 0)), its match's covariance, and the
    same as a motion since the previous scan (``keyframe`` is that scan's index)."""

    stamps: np.ndarray  # [N]
    keyframe: np.ndarray  # int [N]
    relative: np.ndarray  # [N, 3]
    cov: np.ndarray  # [N, 3, 3]
    ok: np.ndarray  # bool [N]
    poses: np.ndarray  # [N, 3]
    degenerate: np.ndarray  # bool [N]
    # the first ``keep_points`` scans' points as matched (by index into the scans registered), for loop
    # closure's matches, which would otherwise compute the same points again
    points: dict[int, ScanPoints] = field(default_factory=dict, compare=False, repr=False)


@dataclass(frozen=True)
class Anchor:
    """The last scan the laser placed: what the next scan is predicted from and measured against."""

    pose: np.ndarray  # [3] its registered pose
    wheels: np.ndarray | None  # [3] the wheel odometry's pose at it (any frame), or None
    stamp: float


@dataclass
class Tracker:
    """What carries from one scan to the next."""

    local_map: LocalMap
    anchor: Anchor
    velocity: np.ndarray  # per second, base frame: the laser's own steady motion
    pose: np.ndarray  # the last scan's pose (its guess, where its match failed)
    last_added: np.ndarray | None = None  # pose of the last scan added to the local map
    unmatched: int = 0  # scans since the anchor whose match failed
    velocity_s: float = 0.0  # the interval the steady motion was measured over
    scores: deque[float] = field(default_factory=lambda: deque(maxlen=20))  # the last matches' scores


def plausible_increments(stamps: np.ndarray, poses: np.ndarray, settings: ScanMatchSettings) -> np.ndarray:
    """bool [N-1]: which odometry increments a robot can make (see :func:`plausible`)."""
    return _plausible(se2.between(poses[:-1], poses[1:]), np.diff(stamps), settings)


def plausible(motion: np.ndarray, dt: float, settings: ScanMatchSettings) -> bool:
    """Whether a wheel increment is one a robot can make in ``dt`` (a glitch or a slip is not)."""
    return bool(_plausible(np.asarray(motion)[None, :], np.array([dt]), settings)[0])


def _plausible(motion: np.ndarray, dt: np.ndarray, settings: ScanMatchSettings) -> np.ndarray:
    dt = np.maximum(dt, 1e-3)
    return (np.hypot(motion[:, 0], motion[:, 1]) <= settings.max_speed_m_s * dt + 0.05) & (
        np.abs(motion[:, 2]) <= settings.max_turn_rate_rad_s * dt + 0.05
    )


@dataclass(frozen=True)
class Hypothesis:
    """A predicted pose and the window to search around it."""

    guess: np.ndarray  # [3]
    window: SearchWindow


def hypotheses(
    tracker: Tracker, wheel_motion: np.ndarray | None, dt: float, settings: ScanMatchSettings
) -> tuple[list[Hypothesis], bool]:
    """Where to search for the scan (motions since the anchor), and whether the wheels' was usable.

    The wheels predict first. Odometry that lags and then catches up (the MIT CSAIL log reports no turn
    for a second, then 86° at once) predicts a stop in mid-turn, so where the laser's own steady motion
    predicts a pose outside the wheels' window, that pose is searched too: the prior is a mixture of the two
    motion models, and the better match wins. Where the wheels report a motion no robot makes in ``dt``,
    the window spans every move the robot could have made.
    """
    start = tracker.anchor.pose
    steady = tracker.velocity * dt
    if wheel_motion is None or not plausible(wheel_motion, dt, settings):
        lin, ang = _window(steady, settings)
        lin, ang = (
            max(lin, settings.max_speed_m_s * dt),
            min(max(ang, settings.max_turn_rate_rad_s * dt), math.pi),
        )
        return [Hypothesis(se2.compose(start, steady), SearchWindow(lin, ang))], False
    wheels = Hypothesis(se2.compose(start, wheel_motion), SearchWindow(*_window(wheel_motion, settings)))
    gap = se2.between(wheel_motion, steady)
    inside = math.hypot(gap[0], gap[1]) <= wheels.window.linear_m and abs(gap[2]) <= wheels.window.angular_rad
    # steady motion extrapolated past a failed match, or far beyond the interval it was measured over (a
    # recording paused for half a minute), predicts nothing
    if inside or tracker.unmatched or dt > STEADY_HORIZON * tracker.velocity_s:
        return [wheels], True
    return [wheels, Hypothesis(se2.compose(start, steady), SearchWindow(*_window(steady, settings)))], True


def _window(motion: np.ndarray, settings: ScanMatchSettings) -> tuple[float, float]:
    """Half-widths of the search around a predicted motion: a floor plus a share of the motion."""
    lin = settings.search_linear_m + settings.search_motion_fraction * math.hypot(motion[0], motion[1])
    ang = settings.search_angular_rad + settings.search_motion_fraction * abs(motion[2])
    return lin, min(ang, math.pi)


def icp(
    local_map: LocalMap, scan: ScanPoints, init: np.ndarray, guess: np.ndarray, settings: ScanMatchSettings
) -> Match:
    """Point-to-line ICP of the scan's points against the local map's, from ``init``; covariance
    σ² H⁻¹ scaled, and the motion along directions the scene does not constrain taken from ``init``
    (``guess``, the prediction, is kept for the caller's record)."""
    tree, mxy, mnor = local_map.tree()
    x = np.array(init, dtype=np.float64)
    fail = Match(x, np.eye(3) * settings.failure_std_m**2, False, 0, False)
    if len(scan) < settings.min_inliers or len(mxy) < settings.min_inliers:
        return fail
    # the iterations compiled: from the fifth on, the correspondence bound halves towards two cells
    bounds = (settings.max_correspondence_m, 2 * local_map.resolution_m)
    found, x, inl, r, w, pk, hess = kernels.icp_iterations(
        scan.xy, x, mxy, tree.index, mnor, bounds, ICP_ITERATIONS, CONVERGED, HUBER_M, settings.min_inliers
    )
    if not found:
        return Match(x, fail.cov, False, 0, False)
    if inl < settings.min_inlier_ratio * len(scan):
        return Match(x, fail.cov, False, inl, False)
    return _covariance(x, init, hess, r, w, pk, settings)


def _covariance(
    x: np.ndarray,
    init: np.ndarray,
    hess: np.ndarray,
    r: np.ndarray,
    w: np.ndarray,
    pts: np.ndarray,
    settings: ScanMatchSettings,
) -> Match:
    # the points' mean squared range, Σ w r² and Σ w, compiled (numpy's sums, the same bits)
    range2, wrr, sw = kernels.residual_moments(pts, x, r, w)
    # rotation in metres at the points' RMS distance, so eigenvalues compare across directions
    lever = max(float(np.sqrt(range2)), 0.1)
    scale = np.array([1.0, 1.0, 1.0 / lever])
    ev, vec = np.linalg.eigh(hess * np.outer(scale, scale))
    ev = np.maximum(ev, 1e-12)
    sigma2 = max(wrr / max(sw, 1e-12), settings.match_noise_m**2)
    var = settings.covariance_scale * sigma2 / ev
    keep = (ev / max(sw, 1e-12) >= settings.degenerate_ratio) & (np.sqrt(var) <= settings.degenerate_std_m)
    degenerate = bool((~keep).any())
    if degenerate:  # solution remapping: what the scene cannot tell comes from the guess
        dlt = (x - init) / scale
        dlt[2] = float(se2.wrap(x[2] - init[2])) / scale[2]
        good = vec[:, keep]
        x = init + scale * (good @ (good.T @ dlt))
    # the unconstrained directions keep the correlative search's answer (remapped to the ICP start), which
    # the search resolves to about its window: not the failure variance, which would hand them to the wheels
    var = np.where(keep, var, np.maximum(var, settings.degenerate_std_m**2))
    cov = (vec * var) @ vec.T * np.outer(scale, scale)
    cov += np.diag([settings.std_xy_m**2, settings.std_xy_m**2, settings.std_yaw_rad**2])
    x[2] = float(se2.wrap(x[2]))
    return Match(x, cov, True, len(r), degenerate, lever)


def register_scan(
    tracker: Tracker,
    scan: ScanPoints,
    wheels: np.ndarray | None,
    stamp: float,
    settings: ScanMatchSettings,
    warnings: Counter[str],
) -> Match:
    """Register one scan: predict from the anchor, correlative search, ICP, update the local map.

    ``wheels``: the wheel odometry's pose at the scan (any frame), or None.
    """
    anchor = tracker.anchor
    dt = stamp - anchor.stamp
    motion = se2.between(anchor.wheels, wheels) if wheels is not None and anchor.wheels is not None else None
    hyps, used_wheels = hypotheses(tracker, motion, dt, settings)
    if motion is not None and not used_wheels:
        warnings["laser odometry: implausible wheel motion, searched around the laser's own"] += 1
    m = Match(hyps[0].guess, np.eye(3) * settings.failure_std_m**2, False, 0, False)
    if len(tracker.local_map) and len(scan) >= settings.min_inliers:
        m = _matched(tracker, scan, hyps, dt, settings, warnings)
        m = _standing_still(m, hyps[0].guess, motion)
    _advance(tracker, scan, m, hyps[0].guess, wheels, stamp, settings)
    return m


def _matched(
    tracker: Tracker,
    scan: ScanPoints,
    hyps: list[Hypothesis],
    dt: float,
    settings: ScanMatchSettings,
    warnings: Counter[str],
) -> Match:
    """The scan's match around the predictions, or past a glitch over every turn the robot could make."""
    m, found = _match(tracker.local_map, scan, hyps, settings, warnings)
    score = found.score
    turn = min(settings.max_turn_rate_rad_s * dt, math.pi)  # the most the robot could have turned
    if settings.glitch_search and _window_missed(m, score, tracker, hyps[0].window, turn):
        m, score = _past_glitch(tracker, scan, hyps[0], m, score, turn, settings, warnings)
    unrefinable = not m.ok and _unrefinable(tracker.local_map, settings)
    if unrefinable or (not m.ok and _searched_well(score, tracker)):
        # a big step into new ground leaves ICP too few correspondences, but the search scores the pose as
        # well as the robot's matches usually score (or ICP had nothing to refine against): taken at the
        # search's resolution, so that the scan joins the local map (else every next scan is matched
        # against an ever staler one)
        m = _unrefined(found, scan, tracker.local_map.field(), settings, climb=unrefinable)
        warnings["laser odometry: ICP found too few correspondences, the search's match taken"] += 1
    if m.ok:
        tracker.scores.append(score)
        if m.degenerate:
            warnings["laser odometry: degenerate geometry (the wheels' motion kept along it)"] += 1
    else:
        warnings["laser odometry: match failed"] += 1
    return m


def _window_missed(m: Match, score: float, tracker: Tracker, window: SearchWindow, turn: float) -> bool:
    """Whether nothing fits around the prediction: a yaw glitch the plausibility test let through (over a
    long interval every glitch is plausible). The evidence is the search's score, under half the robot's
    usual, or ICP failing where the search scored under ``RECOVERY_SHARE`` of it; ICP failing after a
    search that scored as usual is a step into new ground, not a missed window (on the MIT CSAIL log
    kept at every 5th scan, the wide search then found a turn 62° off the right one). Before the robot
    has five matches nothing is usual yet: its first scans score low around the right pose too, and a
    turn that departs from the wheels' plausible one needs more evidence than that. ``turn``: the most the
    robot could have turned since the anchor."""
    if turn <= window.angular_rad or len(tracker.scores) < 5 or _credible(m, score, tracker):
        return False  # without five recent matches there is no usual score to fall short of
    return score < RECOVERY_SHARE * float(np.median(tracker.scores))


def _past_glitch(
    tracker: Tracker,
    scan: ScanPoints,
    first: Hypothesis,
    m: Match,
    score: float,
    turn: float,
    settings: ScanMatchSettings,
    warnings: Counter[str],
) -> tuple[Match, float]:
    """Every turn the robot could have made, searched; taken where it scores as the robot's matches
    usually do and clearly better than the best pose around the prediction: ``GLITCH_EVIDENCE`` times
    its score, times e for every ``GLITCH_SCALE_RAD`` the turn departs from the wheels' (a corridor
    turned round fits too, but a wrong turn explains the scan about as well as the window's best, a
    glitch's right turn several times better).

    The evidence grows with the departure because a wheel yaw error is the less likely the larger it
    is (a Laplace prior on it: the log of the score ratio needed grows linearly). On the Radish logs
    (made-up wheels) and the MIT CSAIL split kept at every 3rd and 5th scan, the right turns taken were
    8-34° off the wheels' at 2.0-4.5 ×, and 41-107° off at 2.6-8.5 ×; the wrong ones 76° off at 2.1 ×
    (Radish fhw) and 179° at 1.6 × (the Radish infinite corridor turned round: 100 m of EKF ATE)."""
    wide = Hypothesis(first.guess, SearchWindow(first.window.linear_m, turn))
    m_wide, found_wide = _match(tracker.local_map, scan, [wide], settings, warnings)
    warnings["laser odometry: no match around the prediction, searched every turn"] += 1
    departure = abs(float(se2.wrap(found_wide.pose[2] - first.guess[2])))
    clearly = found_wide.score >= GLITCH_EVIDENCE * math.exp(departure / GLITCH_SCALE_RAD) * score
    if clearly and _credible(m_wide, found_wide.score, tracker, RECOVERY_SHARE):
        return m_wide, found_wide.score
    return m, score


def _standing_still(m: Match, guess: np.ndarray, motion: np.ndarray | None) -> Match:
    """Where the wheels counted no motion since the anchor and the match agrees to within its noise, the
    robot stood still: it is kept at the prediction, not moved by the match's jitter (a real scan's noise
    moves the match by millimetres from scan to scan, which would add up to a path where there is none)."""
    if not m.ok or motion is None or np.abs(motion).max() > STILL:
        return m
    d = m.pose - guess
    d[2] = float(se2.wrap(d[2]))
    if float(d @ np.linalg.solve(m.cov, d)) > STILL_CHI2:
        return m  # the laser sees it move: pushed, or the wheels are blocked
    return Match(np.array(guess, dtype=np.float64), m.cov, True, m.inliers, m.degenerate, m.lever_m)


def _advance(
    tracker: Tracker,
    scan: ScanPoints,
    m: Match,
    guess: np.ndarray,
    wheels: np.ndarray | None,
    stamp: float,
    settings: ScanMatchSettings,
) -> None:
    """Move the tracker to the scan; a matched scan becomes the anchor and joins the local map.

    A failed match tells nothing: the next scans are predicted from the anchor still, for a few scans,
    after which the robot is taken where the prediction puts it (the local map would fall behind)."""
    anchor = tracker.anchor
    tracker.pose = m.pose if m.ok else guess
    tracker.unmatched = 0 if m.ok else tracker.unmatched + 1
    if not (m.ok or not len(tracker.local_map) or tracker.unmatched > settings.max_unmatched_scans):
        return
    dt = stamp - anchor.stamp
    if m.ok and dt > 0:
        tracker.velocity = se2.between(anchor.pose, tracker.pose) / dt
        tracker.velocity_s = dt
    tracker.anchor = Anchor(tracker.pose, wheels, stamp)
    tracker.unmatched = 0
    if _moved(tracker.last_added, tracker.pose, settings) and len(scan) >= settings.min_inliers:
        tracker.local_map.add(scan.moved(tracker.pose))
        tracker.last_added = tracker.pose


def _match(
    local_map: LocalMap,
    scan: ScanPoints,
    hyps: list[Hypothesis],
    settings: ScanMatchSettings,
    warnings: Counter[str],
) -> tuple[Match, Correlation]:
    """The best correlative match over the hypotheses' windows, refined by ICP, and the search's best."""
    field = local_map.field()
    found = [search(field, scan.xy, h.guess, h.window) for h in hyps]
    k = max(range(len(found)), key=lambda i: found[i].score)  # the wheels' on a tie
    m = icp(local_map, scan, found[k].pose, hyps[0].guess, settings)
    m = _kept_refinement(m, found[k].pose, field, scan, settings, warnings)
    return _along_the_unmeasured(m, hyps[k], field, scan, settings), found[k]


def _searched_well(score: float, tracker: Tracker) -> bool:
    """Whether the search's best scores at least ``UNREFINED_SHARE`` of the robot's recent matches' median
    (a scan stepping into new ground overlaps the local map less, and scores less, than most); from the
    first match on, its score is what is usual. (Waiting for five let a robot of the MIT CSAIL log kept
    at every 4th scan, turning 50° a scan in place at its start, fail six matches in a row.)"""
    recent = tracker.scores
    return len(recent) >= 1 and score >= UNREFINED_SHARE * float(np.median(recent))


def _unrefinable(local_map: LocalMap, settings: ScanMatchSettings) -> bool:
    """Whether ICP cannot run against the local map at all: fewer of its points have a normal than a match
    needs. It happens at the start, where the local map is one scan: the MIT CSAIL split's r0 starts
    turning beside clutter, and 20 of its first scan's 177 points lie on a line. The search's pose is
    then all the laser can tell; failing the match put the robot at the wheels' guess after three
    scans, and the wheels' yaw error over that first turn (5.8°) stayed in its whole map."""
    return len(local_map.tree()[1]) < settings.min_inliers


def _unrefined(
    found: Correlation, scan: ScanPoints, field: LikelihoodField, settings: ScanMatchSettings, climb: bool
) -> Match:
    """The search's pose as a match as uncertain as a block of the search's grid (cells and yaw steps);
    with ``climb``, climbed to the field's peak between the grid's steps first. Only where ICP had nothing
    to refine against: the scan then overlaps a map it was taken beside (the first scans). A scan 1-3 m
    into new ground overlaps its map in a strip, along which the field is flat: climbed there, the Radish
    infinite corridor's EKF went 0.50 -> 1.20 m."""
    res = field.resolution_m
    step = yaw_step(scan.xy, res)
    std = np.array([BLOCK * res, BLOCK * res, BLOCK * step])
    floor = np.array([settings.std_xy_m, settings.std_xy_m, settings.std_yaw_rad])
    pose = np.array(found.pose, dtype=np.float64)
    if climb:
        pose = _climbed(field, scan.xy, pose, np.array([res, res, step]))
    return Match(pose, np.diag(std**2 + floor**2), True, 0, False)


CLIMB_HALVINGS = 4  # the climb's steps: half the search's, halved down to a 16th of a cell and yaw step


def _climbed(field: LikelihoodField, xy: np.ndarray, pose: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """``pose`` moved uphill on the interpolated field, one coordinate at a time, from half the search's
    ``grid`` steps (x, y, yaw) down. Without normals to fit lines to, ICP cannot refine the search's
    pose; the field can (Hector SLAM matches scans on such a field alone): the search's pose is up to
    half a cell and half a yaw step off, and on the MIT CSAIL split's r0, whose first scans are placed
    this way, the unclimbed poses cost the EKF 1.4 cm of ATE, and 9 mm on a simulated robot whose wheels
    are exact. The climb stays within a step of the search's pose either way (the search looks the
    points' cells up, the climb interpolates between them, and their peaks can lie a cell apart; bound
    to half a step, that robot's EKF ended at 2.1 cm): it refines, it does not search (unbounded, it
    slid 8 m down the Radish infinite corridor)."""
    best, score = pose.copy(), field_score(field, xy, pose)
    step = 0.5 * grid
    for _ in range(CLIMB_HALVINGS):
        moved = True
        while moved:
            moved = False
            for axis in range(3):
                for sign in (-1.0, 1.0):
                    cand = best.copy()
                    cand[axis] += sign * step[axis]
                    if abs(cand[axis] - pose[axis]) > grid[axis] + 1e-12:
                        continue  # beyond the search's neighbours: along a corridor the field is flat
                    cand_score = field_score(field, xy, cand)
                    if cand_score > score:
                        best, score, moved = cand, cand_score, True
        step = 0.5 * step
    return best


def _credible(m: Match, score: float, tracker: Tracker, share: float = 0.5) -> bool:
    """Whether a match is one: ICP converged, and it scores at least ``share`` of the median of the
    robot's recent matches (a window that did not hold the pose still has a best pose in it)."""
    recent = tracker.scores
    return m.ok and (len(recent) < 5 or score >= share * float(np.median(recent)))


def _kept_refinement(
    m: Match,
    searched: np.ndarray,
    field: LikelihoodField,
    scan: ScanPoints,
    settings: ScanMatchSettings,
    warnings: Counter[str],
) -> Match:
    """ICP refines the correlative match; where it leaves it for a pose the likelihood field scores lower
    (it slid along a corridor after a door frame or a walking person), the correlative pose is kept."""
    floor = (1 - settings.refine_tolerance) * field_score(field, scan.xy, searched)
    if not m.ok or field_score(field, scan.xy, m.pose) >= floor:
        return m
    warnings["laser odometry: ICP left the correlative match for a worse one, not taken"] += 1
    return Match(np.array(searched, dtype=np.float64), m.cov, True, m.inliers, m.degenerate, m.lever_m)


def _along_the_unmeasured(
    m: Match, hyp: Hypothesis, field: LikelihoodField, scan: ScanPoints, settings: ScanMatchSettings
) -> Match:
    """Along the direction ICP cannot measure, ask the likelihood field how far the match could slide.

    Along a corridor's axis: over the stretch where the field stays within ``refine_tolerance`` of the
    match's score, the prediction is as good as any pose, so it is kept there and the variance spans the
    stretch; where the field peaks (a door frame the ICP's share test thought too few points), the match
    stands, as precise as the peak. Along a turn about a few far walls (rotation mixed with translation)
    only the variance is measured: keeping the prediction there would hand the wheels' yaw the match."""
    if not m.ok or not m.degenerate:
        return m
    ev, vec = np.linalg.eigh(m.cov[:2, :2])
    if ev[1] >= 0.99 * settings.degenerate_std_m**2:
        along, var0 = np.array([vec[0, 1], vec[1, 1], 0.0]), float(ev[1])
        toward = float(np.dot(hyp.guess[:2] - m.pose[:2], along[:2]))
    else:
        scale = np.array([1.0, 1.0, 1.0 / m.lever_m])  # rotation in metres at the points' range, as ICP's
        ev, vec = np.linalg.eigh(m.cov / np.outer(scale, scale))
        if ev[2] < 0.99 * settings.degenerate_std_m**2:
            return m
        along, var0, toward = scale * vec[:, 2], float(ev[2]), 0.0
    lo, hi, unbounded = _flat_stretch(m.pose, along, hyp, field, scan, settings)
    var = max((hi - lo + field.resolution_m) ** 2 / 12.0, settings.std_xy_m**2)
    if unbounded:  # flat to the end of the probe: no bound on the match from the field
        var = max(var, var0)
    t = float(np.clip(toward, lo, hi))
    pose = m.pose + t * along
    pose[2] = float(se2.wrap(pose[2]))
    return Match(pose, m.cov + (var - var0) * np.outer(along, along), True, m.inliers, True, m.lever_m)


def _flat_stretch(
    pose: np.ndarray,
    along: np.ndarray,
    hyp: Hypothesis,
    field: LikelihoodField,
    scan: ScanPoints,
    settings: ScanMatchSettings,
) -> tuple[float, float, bool]:
    """The stretch (m, from ``pose`` along the unit step ``along``) over which the field's score stays
    within ``refine_tolerance`` of the pose's, and whether it reaches an end of the probe."""
    res = field.resolution_m
    k = max(1, min(MAX_PROBE_CELLS, math.ceil(hyp.window.linear_m / res)))
    offsets = res * np.arange(-k, k + 1)
    scores = np.array([field_score(field, scan.xy, pose + t * along) for t in offsets])
    # the field ripples with the spacing of the voxelised points; its upper envelope does not
    envelope = maximum_filter1d(scores, size=math.ceil(settings.voxel_m / res) + 1, mode="nearest")
    flat = envelope >= (1 - settings.refine_tolerance) * envelope[k]
    lo = k - int(np.argmin(flat[k::-1])) + 1 if not flat[: k + 1].all() else 0
    hi = k + int(np.argmin(flat[k:])) - 1 if not flat[k:].all() else 2 * k
    return float(offsets[lo]), float(offsets[hi]), lo == 0 or hi == 2 * k


def field_score(field: LikelihoodField, points_xy: np.ndarray, pose: np.ndarray) -> float:
    """Mean likelihood of the points at ``pose`` on the field, interpolated bilinearly between the cells'
    centres (the search's cell lookup changes by a tenth where a point crosses a cell border: too coarse
    to judge a refinement of millimetres)."""
    if not len(points_xy):
        return 0.0
    ox, oy = field.origin_xy
    pts = np.ascontiguousarray(points_xy, dtype=np.float64)
    return float(
        kernels.field_score(field.values, ox, oy, field.resolution_m, pts, np.asarray(pose, np.float64))
    )


def _moved(last: np.ndarray | None, pose: np.ndarray, settings: ScanMatchSettings) -> bool:
    if last is None:
        return True
    d = se2.between(last, pose)
    return bool(
        math.hypot(d[0], d[1]) >= settings.keyframe_distance_m or abs(d[2]) >= settings.keyframe_angle_rad
    )


def laser_odometry(
    scans: Scans,
    order: np.ndarray,
    offset: Pose2D,
    settings: ScanMatchSettings,
    resolution_m: float,
    seed_motion: np.ndarray | None,
    warnings: Counter[str],
    deskewing: deskew.Deskewing | None = None,
    keep_points: int = 0,
) -> LaserOdometry:
    """Register the scans ``order`` (indices, time order); ``seed_motion`` [len(order), 3]: the wheel
    odometry's base pose at each scan (any frame), or None (the laser's own steady motion); the scans
    deskewed as ``deskewing`` says (per scan of ``order``), or taken at once. The first ``keep_points``
    scans' points come back with the result (their memory is bounded by it)."""
    n = len(order)
    stamps = scans.stamps[order].astype(np.float64)
    rmax = min(scans.range_max, settings.match_range_max_m)
    start = Anchor(
        np.zeros(3), None if seed_motion is None else seed_motion[0], float(stamps[0]) if n else 0.0
    )
    local_map = LocalMap(
        resolution_m, settings.local_map_scans, settings.field_sigma_m, settings.carve_margin_m
    )
    tracker = Tracker(local_map, start, np.zeros(3), np.zeros(3))
    poses, cov = np.zeros((n, 3)), np.zeros((n, 3, 3))
    ok, degenerate = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    keyframe, anchor_index = np.zeros(n, dtype=np.int64), 0
    off = np.asarray(offset, dtype=np.float64)
    kept: dict[int, ScanPoints] = {}
    for j, si in enumerate(order):
        sweep = None if deskewing is None else deskewing.sweep(j)
        pts = scan_points(scans.ranges[si], scans.angles, scans.range_min, rmax, off, settings.voxel_m, sweep)
        if j < keep_points:
            kept[j] = pts  # nothing changes a scan's points once made (moving them makes new ones)
        wheels = seed_motion[j] if seed_motion is not None else None
        keyframe[j], anchor = anchor_index, tracker.anchor
        m = register_scan(tracker, pts, wheels, float(stamps[j]), settings, warnings)
        if tracker.anchor is not anchor:
            anchor_index = j
        poses[j], cov[j], ok[j], degenerate[j] = tracker.pose, m.cov, m.ok or j == 0, m.degenerate
    relative = se2.between(poses[keyframe], poses)
    return LaserOdometry(stamps, keyframe, relative, cov, ok, poses, degenerate, kept)


def sweep_direction(
    scans: Scans,
    order: np.ndarray,
    offset: Pose2D,
    settings: ScanMatchSettings,
    resolution_m: float,
    seed_motion: np.ndarray,
    velocity: np.ndarray,
) -> int:
    """The order in time of the scans' beams, relative to ``time_increment``'s sign (+1 as recorded, -1
    reversed), from the pairs of consecutive scans whose turn rate changes most (``velocity``
    [len(order), 3]: over each sweep; see :func:`deskew.warp_changes`): each pair is matched deskewed
    both ways, and the way that fits better wins where the pairs agree beyond chance; 0 where they do
    not."""
    change = deskew.warp_changes(velocity, abs(scans.time_increment_s) * scans.ranges.shape[1])
    telling = np.flatnonzero(change >= deskew.MIN_WARP_CHANGE_RAD) + 1  # the second scan of each pair
    pairs = np.sort(telling[np.argsort(-change[telling - 1], kind="stable")[: deskew.DIRECTION_PAIRS]])
    scores = np.zeros((len(pairs), 2))
    both = [deskew.beam_times(scans.ranges.shape[1], scans.time_increment_s, d) for d in (1, -1)]
    for k, j in enumerate(pairs):
        for d, times in enumerate(both):
            scores[k, d] = _pair_score(
                scans,
                order[j - 1 : j + 1],
                velocity[j - 1 : j + 1],
                times,
                offset,
                seed_motion[j - 1 : j + 1],
                settings,
                resolution_m,
            )
    return deskew.direction_vote(scores[:, 0], scores[:, 1])


def _pair_score(
    scans: Scans,
    pair: np.ndarray,
    velocity: np.ndarray,
    times: np.ndarray,
    offset: Pose2D,
    wheels: np.ndarray,
    settings: ScanMatchSettings,
    resolution_m: float,
) -> float:
    """How well the second scan of a pair fits the first (the likelihood field's score at its match),
    both deskewed with the beams' ``times``."""
    rmax = min(scans.range_max, settings.match_range_max_m)
    off = np.asarray(offset, dtype=np.float64)
    a, b = (
        scan_points(
            scans.ranges[i],
            scans.angles,
            scans.range_min,
            rmax,
            off,
            settings.voxel_m,
            deskew.Sweep(times, v),
        )
        for i, v in zip(pair, velocity, strict=True)
    )
    local_map = LocalMap(resolution_m, 1, settings.field_sigma_m)
    local_map.add(a)
    motion = se2.between(wheels[0], wheels[1])
    hyp = Hypothesis(motion, SearchWindow(*_window(motion, settings)))
    m, _ = _match(local_map, b, [hyp], settings, Counter())
    return field_score(local_map.field(), b.xy, m.pose)
