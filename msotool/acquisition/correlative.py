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

from .submap import BLOCK, LikelihoodField

PRIOR_WIDTH = 2.0  # the motion prior's std, in window half-widths
MAX_YAW_STEP_RAD = math.radians(1.0)
BATCH = 64  # coarse candidates refined together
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
    far = float(np.percentile(np.hypot(points_xy[:, 0], points_xy[:, 1]), 95)) if len(points_xy) else 1.0
    return min(MAX_YAW_STEP_RAD, resolution_m / max(far, resolution_m))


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
    coarse_vals = field.block_max
    h, w = field.values.shape
    # per yaw, the points' cells with the guess's translation
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    px = c * points_xy[None, :, 0] - s * points_xy[None, :, 1] + guess[0]
    py = s * points_xy[None, :, 0] + c * points_xy[None, :, 1] + guess[1]
    col = np.floor((px - field.origin_xy[0]) / res).astype(np.int64)  # [Y, N]
    row = np.floor((py - field.origin_xy[1]) / res).astype(np.int64)
    n = points_xy.shape[0]
    # coarse bounds for every (yaw, dy, dx): [Y, C, C]
    rr = np.clip(row[:, None, :] + coarse[None, :, None], 0, h - 1)  # [Y, C, N]
    cc = np.clip(col[:, None, :] + coarse[None, :, None], 0, w - 1)
    bound = coarse_vals[rr[:, :, None, :], cc[:, None, :, :]].sum(axis=-1) / n  # [Y, Cy, Cx]
    # the motion prior (Olson's p(x | u)): a Gaussian as wide as the window; in a coarse block it is at
    # most its value at the block's offset nearest the guess
    sig_lin = PRIOR_WIDTH * max(linear_m, res) / res
    sig_ang = PRIOR_WIDTH * max(angular_rad, step)
    yaw_prior = np.exp(-0.5 * ((yaws - guess[2]) / sig_ang) ** 2)
    near = np.clip(0, coarse, coarse + BLOCK - 1).astype(np.float64)
    lin_prior = np.exp(-0.5 * (near / sig_lin) ** 2)
    bound = bound * yaw_prior[:, None, None] * lin_prior[None, :, None] * lin_prior[None, None, :]
    order = np.argsort(-bound, axis=None, kind="stable")
    best_score, best = -1.0, (n_yaw, 0, 0)
    fine = np.arange(BLOCK)
    for start in range(0, len(order), BATCH):
        idx = order[start : start + BATCH]
        vals = bound.ravel()[idx]
        if vals[0] <= best_score:
            break
        yi, cy, cx = np.unravel_index(idx, bound.shape)
        # the BLOCK × BLOCK fine offsets under each coarse candidate
        dy = coarse[cy][:, None, None] + fine[None, :, None]  # [B, F, 1]
        dx = coarse[cx][:, None, None] + fine[None, None, :]  # [B, 1, F]
        r = np.clip(row[yi][:, None, None, :] + dy[..., None], 0, h - 1)
        cl = np.clip(col[yi][:, None, None, :] + dx[..., None], 0, w - 1)
        scores = field.values[r, cl].sum(axis=-1) / n  # [B, F, F]
        scores = (
            scores
            * yaw_prior[yi][:, None, None]
            * np.exp(-0.5 * (dy / sig_lin) ** 2)
            * np.exp(-0.5 * (dx / sig_lin) ** 2)
        )
        scores = np.where(vals[:, None, None] > best_score, scores, -1.0)
        k = int(np.argmax(scores))
        b, fy, fx = np.unravel_index(k, scores.shape)
        if scores[b, fy, fx] > best_score:
            best_score = float(scores[b, fy, fx])
            best = (int(yi[b]), int(dy[b, fy, 0]), int(dx[b, 0, fx]))
    by, boy, box = best
    pose = np.array([guess[0] + box * res, guess[1] + boy * res, yaws[by]])
    return Correlation(pose, max(best_score, 0.0))
