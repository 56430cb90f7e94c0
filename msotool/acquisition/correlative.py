"""Correlative scan matching (Olson 2009): the best pose in a search window, by exhaustive search.

Every candidate pose on a grid of translations (the field's cells) and yaws (steps that move the farthest
point by about a cell) is scored by the mean likelihood of the scan's points. It finds the match from a
guess that is off by a metre or tens of degrees, where ICP alone would fall into a local minimum; ICP then
refines it. The search is two-level branch and bound: a coarse field whose cells hold the maximum of
BLOCK × BLOCK fine cells bounds every fine candidate under it, so only coarse cells whose bound beats the
best fine score so far are searched finely.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernels
from .submap import BLOCK, LikelihoodField

PRIOR_WIDTH = 2.0  # the motion prior's std, in window half-widths
MAX_YAW_STEP_RAD = math.radians(1.0)
MAX_YAWS = 121  # a wider search is first done at a coarser yaw step, then finely around its best


@dataclass(frozen=True)
class SearchWindow:
    """Half-widths of the search around the guess."""

    linear_m: float
    angular_rad: float


@dataclass(frozen=True)
class Correlation:
    pose: np.ndarray  # [3] best pose
    score: float  # mean likelihood of the points there, 0..1


def yaw_step(points_xy: np.ndarray, resolution_m: float) -> float:
    """The yaw step that moves the far points (95th percentile of range) by one cell."""
    far = percentile95(np.hypot(points_xy[:, 0], points_xy[:, 1])) if len(points_xy) else 1.0
    return min(MAX_YAW_STEP_RAD, resolution_m / max(far, resolution_m))


def percentile95(values: np.ndarray) -> float:
    """``np.percentile(values, 95)`` (its linear method, to the bit) without its general machinery, which
    took as long as the search itself."""
    s = np.sort(values)
    at = (len(s) - 1) * 0.95
    if at >= len(s) - 1:
        return float(s[-1])
    i = math.floor(at)
    a, b, g = s[i], s[i + 1], at - i
    return float(b - (b - a) * (1 - g) if g >= 0.5 else a + (b - a) * g)


def search(
    field: LikelihoodField, points_xy: np.ndarray, guess: np.ndarray, window: SearchWindow
) -> Correlation:
    """The pose in ``window`` around ``guess`` whose transformed ``points_xy`` score best on ``field``."""
    res = field.resolution_m
    step = yaw_step(points_xy, res)
    if 2 * window.angular_rad / step + 1 > MAX_YAWS:
        coarse_step = 2 * window.angular_rad / (MAX_YAWS - 1)
        first = _search(field, points_xy, guess, window.linear_m, window.angular_rad, coarse_step)
        return _search(field, points_xy, first.pose, 2 * res * BLOCK, 2 * coarse_step, step)
    return _search(field, points_xy, guess, window.linear_m, window.angular_rad, step)


def _search(
    field: LikelihoodField,
    points_xy: np.ndarray,
    guess: np.ndarray,
    linear_m: float,
    angular_rad: float,
    step: float,
) -> Correlation:
    res = field.resolution_m
    n_yaw = max(0, math.ceil(angular_rad / step))
    yaws = guess[2] + step * np.arange(-n_yaw, n_yaw + 1)
    n_lin = max(1, math.ceil(linear_m / (res * BLOCK)))
    coarse = np.arange(-n_lin, n_lin) * BLOCK  # fine-cell offsets of the coarse blocks' corners
    row, col = _cells(field, points_xy, guess, yaws)
    # the motion prior (Olson's p(x | u)): a Gaussian as wide as the window; in a coarse block it is at
    # most its value at the block's offset nearest the guess
    sig_lin = PRIOR_WIDTH * max(linear_m, res) / res
    sig_ang = PRIOR_WIDTH * max(angular_rad, step)
    yaw_prior = np.exp(-0.5 * ((yaws - guess[2]) / sig_ang) ** 2)
    near = np.clip(0, coarse, coarse + BLOCK - 1).astype(np.float64)
    lin_prior = np.exp(-0.5 * (near / sig_lin) ** 2)
    bound = kernels.search_bounds(field.block_max, row, col, coarse, yaw_prior, lin_prior)  # [Y, Cy, Cx]
    order = np.argsort(-bound, axis=None, kind="stable")
    offsets = np.arange(coarse[0], coarse[-1] + BLOCK)  # every fine offset a candidate can take
    fine_prior = np.exp(-0.5 * (offsets / sig_lin) ** 2)
    best_score, by, boy, box = kernels.search_refine(
        field.values, row, col, coarse, yaw_prior, fine_prior, bound, order, BLOCK
    )
    pose = np.array([guess[0] + box * res, guess[1] + boy * res, yaws[by]])
    return Correlation(pose, max(best_score, 0.0))


def _cells(
    field: LikelihoodField, points_xy: np.ndarray, guess: np.ndarray, yaws: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """int64 [Y, N] (row, col) of the points' cells, per yaw, at the guess's translation (not clipped)."""
    res = field.resolution_m
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    px = c * points_xy[None, :, 0] - s * points_xy[None, :, 1] + guess[0]
    py = s * points_xy[None, :, 0] + c * points_xy[None, :, 1] + guess[1]
    col = np.floor((px - field.origin_xy[0]) / res).astype(np.int64)
    row = np.floor((py - field.origin_xy[1]) / res).astype(np.int64)
    return row, col
