"""The paper's baselines, as m-explore's ``multirobot_map_merge`` does them (paper ref. [8]).

- KIPM (known initial poses): each robot's final map placed by its known frame, then the cell-wise
  maximum of the int8 values (unknown -1 < free 0 < occupied 100): what m-explore's ``GridCompositor``
  does. Unlike m-explore (whose known-pose mode applies the translation in *cells*), maps are placed in
  metres, so robots whose maps differ in resolution or origin still land where they are.
- UIPM (unknown initial poses): m-explore's ``MergingPipeline::estimateTransforms`` with AKAZE features:
  the raw int8 grid bytes viewed as an 8-bit image (unknown -1 → 255), ``cv2.AKAZE_create`` features,
  2-NN matching both ways with OpenCV stitching's ratio test (``match_conf`` 0.3: best < 0.7 · second),
  ``cv2.estimateAffinePartial2D`` RANSAC, confidence = inliers / (8 + 0.3 · matches) (Brown & Lowe), kept
  if ≥ ``estimation_confidence``; then ``leaveBiggestComponent`` and transforms chained along a maximum
  spanning tree of confidences (OpenCV's ``AffineBasedEstimator``). Its fall-back, replicated: robots
  outside the biggest component get no transform and are dropped from the merge; if that component has
  a single image, only the first non-empty grid is kept, at identity. m-explore then runs an affine bundle
  adjustment, which only polishes a tree-connected estimate; it is left out here.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

from ..config import MergingSettings
from ..model import UNKNOWN, Frame, Grid, Pose2D
from ..se2 import compose
from .geometry import box_of, grid_pixel_matrix, matrix_pose, union_box, warp_cells

MATCH_CONF = 0.3  # OpenCV stitching's BestOf2NearestMatcher default (m-explore keeps it)
NUM_MATCHES_THRESH1 = 6  # fewer matches than this: no transform for the pair (OpenCV's default)


def max_merge(placed: list[tuple[Grid, Pose2D]], resolution_m: float | None = None) -> Grid:
    """Cell-wise maximum of int8 cells of robot-frame grids placed at world poses (-1 < 0 < 100)."""
    if not placed:
        return Grid(np.full((1, 1), UNKNOWN, dtype=np.int8), resolution_m or 0.05, (0.0, 0.0, 0.0))
    res = resolution_m if resolution_m is not None else min(g.resolution for g, _ in placed)
    box = union_box(box_of(g, p, res) for g, p in placed)
    assert box is not None
    out = np.full((box.height, box.width), UNKNOWN, dtype=np.int8)
    for g, p in placed:
        b = box_of(g, p, res)
        rs, cs = b.slices_in(box)
        np.maximum(out[rs, cs], warp_cells(g, p, b), out=out[rs, cs])
    return Grid(out, res, box.origin)


def kipm(grids: Mapping[str, Grid], frames: Mapping[str, Frame]) -> Grid:
    """m-explore's known-initial-poses merge of final maps (robots without a placed frame are left out)."""
    placed = [(g, frames[r].pose) for r, g in grids.items() if r in frames and frames[r].placed]
    return max_merge(placed)


# --- UIPM -----------------------------------------------------------------------------------------------
def grid_image(grid: Grid) -> np.ndarray:
    """The grid as m-explore hands it to OpenCV: the int8 bytes read as uint8 (unknown → 255)."""
    return np.ascontiguousarray(grid.cells).view(np.uint8)


def feature_detector() -> tuple[str, cv2.Feature2D]:
    """m-explore's default AKAZE where this OpenCV has it (4.x: ``cv2``; 5.x: only the contrib build's
    ``cv2.xfeatures2d``); else its ORB option, with m-explore's ``OrbFeaturesFinder`` parameters."""
    akaze = getattr(cv2, "AKAZE_create", None) or getattr(
        getattr(cv2, "xfeatures2d", None), "AKAZE_create", None
    )
    if akaze is not None:
        return "akaze", akaze()
    return "orb", cv2.ORB.create(nfeatures=1500, scaleFactor=1.3, nlevels=5)


def _features(img: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    _, detector = feature_detector()
    kps, desc = detector.detectAndCompute(img, None)
    pts = np.array([kp.pt for kp in kps], dtype=np.float32).reshape(-1, 2)
    return pts, desc


def _ratio_matches(d1: np.ndarray, d2: np.ndarray) -> list[tuple[int, int]]:
    """OpenCV stitching's CpuMatcher: 2-NN both ways, ratio test, union without duplicates."""
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    out: dict[tuple[int, int], None] = {}
    for knn in matcher.knnMatch(d1, d2, k=2):
        if len(knn) == 2 and knn[0].distance < (1.0 - MATCH_CONF) * knn[1].distance:
            out[(knn[0].queryIdx, knn[0].trainIdx)] = None
    for knn in matcher.knnMatch(d2, d1, k=2):
        if len(knn) == 2 and knn[0].distance < (1.0 - MATCH_CONF) * knn[1].distance:
            out.setdefault((knn[0].trainIdx, knn[0].queryIdx), None)
    return list(out)


def pairwise_affine(
    f1: tuple[np.ndarray, np.ndarray | None], f2: tuple[np.ndarray, np.ndarray | None], seed: int = 0
) -> tuple[np.ndarray | None, float]:
    """AffineBestOf2NearestMatcher on one pair: 3x3 pixel transform (image 1 → image 2), confidence."""
    (p1, d1), (p2, d2) = f1, f2
    if d1 is None or d2 is None or len(d1) < 2 or len(d2) < 2:
        return None, 0.0
    matches = _ratio_matches(d1, d2)
    if len(matches) < NUM_MATCHES_THRESH1:
        return None, 0.0
    src = p1[[m[0] for m in matches]]
    dst = p2[[m[1] for m in matches]]
    cv2.setRNGSeed(seed)
    h, inliers = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC)
    if h is None or abs(float(np.linalg.det(h[:, :2]))) < 1e-9:
        return None, 0.0  # no transform, or a degenerate (zero-scale) one that has no inverse
    n_in = int(np.count_nonzero(inliers))
    m = np.vstack([h, [0.0, 0.0, 1.0]])
    return m, n_in / (8.0 + 0.3 * len(matches))


def uipm(
    grids: Mapping[str, Grid],
    settings: MergingSettings,
    known: Mapping[str, Pose2D] | None = None,
    seed: int = 0,
) -> tuple[Grid, dict[str, Frame]]:
    """m-explore's unknown-initial-poses merge; returns the merged grid and the frames it used.

    Frames are in the map frame of the reference robot (the first non-empty robot, by sorted name, of the
    biggest matched component), as m-explore's merged map is. If ``known`` holds that robot's pose, the
    whole result is moved by it into the world, so it can be scored against a world-frame reference (the
    estimate itself never uses it). A dropped robot's frame is ``Frame.unplaced(c)``, with
    the best pairwise confidence c it reached.
    """
    names = sorted(grids)
    if not names:
        return max_merge([]), {}
    feats = {r: _features(grid_image(grids[r])) for r in names}
    n = len(names)
    conf = np.zeros((n, n))
    pix: dict[tuple[int, int], np.ndarray] = {}  # (i, j) -> pixel transform image i -> image j
    for i in range(n):
        for j in range(i + 1, n):
            m, c = pairwise_affine(feats[names[i]], feats[names[j]], seed=seed)
            if m is not None:
                pix[(i, j)] = m
                pix[(j, i)] = np.linalg.inv(m)
                conf[i, j] = conf[j, i] = c
    comp = _biggest_component(
        conf, float(settings.estimation_confidence), [grids[r].known_cells > 0 for r in names]
    )
    frames: dict[str, Frame] = {}
    best = conf.max(axis=1) if n > 1 else np.zeros(1)
    if len(comp) <= 1:
        # m-explore: "no match found. try set first non-empty grid as reference frame"
        first = next((i for i, r in enumerate(names) if grids[r].known_cells > 0), 0)
        for i, r in enumerate(names):
            frames[r] = (
                Frame((0.0, 0.0, 0.0), "estimated", 1.0) if i == first else Frame.unplaced(float(best[i]))
            )
    else:
        root = comp[0]
        to_root = _spanning_tree(conf, comp, pix, root)
        g_root = grid_pixel_matrix(grids[names[root]])
        for i, r in enumerate(names):
            if i not in to_root:
                frames[r] = Frame.unplaced(float(best[i]))
                continue
            # map_i -> pixels_i -> pixels_root -> map_root (= world); drop any scale RANSAC found
            m = g_root @ to_root[i] @ np.linalg.inv(grid_pixel_matrix(grids[r]))
            frames[r] = Frame(
                matrix_pose(m), "estimated", 1.0 if i == root else float(conf[i, root] or best[i])
            )
    ref = next((r for r, f in frames.items() if f.placed and f.pose == (0.0, 0.0, 0.0)), None)
    if known is not None and ref is not None and ref in known:
        tie = (float(known[ref][0]), float(known[ref][1]), float(known[ref][2]))
        frames = {
            r: Frame(compose(tie, f.pose), f.source, f.confidence) if f.placed else f
            for r, f in frames.items()
        }
    placed = [(grids[r], f.pose) for r, f in frames.items() if f.placed]
    return max_merge(placed, grids[names[0]].resolution), frames


def _biggest_component(conf: np.ndarray, threshold: float, nonempty: list[bool]) -> list[int]:
    """cv::detail::leaveBiggestComponent: images connected by pairs with confidence ≥ threshold."""
    n = conf.shape[0]
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i in range(n):
        for j in range(i + 1, n):
            if conf[i, j] >= threshold and conf[i, j] > 0:
                parent[find(i)] = find(j)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        if nonempty[i]:
            groups.setdefault(find(i), []).append(i)
    if not groups:
        return []
    return max(groups.values(), key=lambda g: (len(g), -g[0]))


def _spanning_tree(
    conf: np.ndarray, comp: list[int], pix: dict[tuple[int, int], np.ndarray], root: int
) -> dict[int, np.ndarray]:
    """Pixel transforms image i → root image along a maximum spanning tree (Prim) of the confidences."""
    to_root = {root: np.eye(3)}
    left = set(comp) - {root}
    while left:
        best: tuple[float, int, int] | None = None
        for a in to_root:
            for b in left:
                if (b, a) in pix and (best is None or conf[a, b] > best[0]):
                    best = (float(conf[a, b]), a, b)
        if best is None:
            break
        _, a, b = best
        to_root[b] = to_root[a] @ pix[(b, a)]
        left.discard(b)
    return to_root
