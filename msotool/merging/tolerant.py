"""Placement evidence at the scale of the maps' own drift: is a placement unique where walls may miss by
a few decimetres?

At the maps' resolution (0.05 m) a placement is judged by walls landing on walls. Real robots' maps are
not that consistent with each other: on the MIT CSAIL split the robots' walls disagree by 0.2-0.3 m where
they truly overlap, and each map is turned up to 1° from its start. There the fine score of the true
placement is eaten by walls one or two cells apart, and a placement one corridor over (or 60 m off)
can match more walls, so the fine look-alike test calls every robot ambiguous. Here the maps are
compared at ``COARSE_M`` cells: walls thickened to a coarse cell and blurred, against free cells at
least ``DEEP_FREE_M`` from anything else. A placement whose coarse fit no clearly different placement
approaches is unique at that scale, whatever its fine score. In a building of identical rooms the room
next door fits as well at both scales, so this never makes a look-alike unique; it only lets the
building's large-scale layout speak where the maps' fine detail cannot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.fft as sfft

from ..model import Grid, Pose2D
from ..se2 import wrap1
from .evidence import FREE_MAX, OCCUPIED_MIN
from .geometry import RIVAL_DEG, RIVAL_M, grid_box, place_grid, thick_walls

COARSE_M = 0.2  # the coarse cells: the CSAIL split's walls disagree by 0.2-0.3 m at 0.05 m
DEEP_FREE_M = 0.4  # walls on free count against a fit only this far from any wall or unknown cell
YAW_SPAN_DEG = 2  # each candidate heading is searched this many whole degrees either side
# a placement is unique at the coarse scale where no clearly different one fits more than this share of
# its fit (the default look-alike tolerance, fixed: this is evidence the matching weighs, not a user's
# tolerance); on the CSAIL split the robots' true placements have rivals at 0-0.42 of them, while the
# simulated offices' LDS-01 maps, whose detail a coarse cell blurs, have 0.55 or more
UNIQUE_SHARE = 0.45
_AT_CELLS = 1.5  # the fit at the placement: the best within this many coarse cells of it


@dataclass(frozen=True)
class CoarseFit:
    """A placement's coarse fit, and the best fit of any clearly different placement."""

    best: Pose2D  # the best coarse placement over every heading searched
    top: float  # its fit
    at: float  # the coarse fit at the placement asked about
    rival: float  # the best coarse fit > 1 m or > 10° away from it

    @property
    def unique(self) -> bool:
        """Whether no clearly different placement fits more than ``UNIQUE_SHARE`` of this one's fit."""
        return self.ambiguity <= UNIQUE_SHARE

    @property
    def ambiguity(self) -> float:
        """The rival's fit over the placement's (0: unique; 1 or more: something else fits as well)."""
        return self.rival / self.at if self.at > 0 else 1.0


def _field(target: Grid) -> tuple[np.ndarray, Grid]:
    """The target at coarse cells as a fit field (blurred walls minus deep free), and its coarse grid."""
    coarse = place_grid(thick_walls(target, COARSE_M), (0.0, 0.0, 0.0), COARSE_M)
    walls = (coarse.cells >= OCCUPIED_MIN).astype(np.float32)
    free = ((coarse.cells >= 0) & (coarse.cells <= FREE_MAX)).astype(np.uint8)
    blur = cv2.GaussianBlur(walls, (0, 0), 1.0)
    k = 2 * max(1, round(DEEP_FREE_M / COARSE_M)) + 1
    deep = cv2.erode(free, np.ones((k, k), np.uint8)).astype(np.float32)
    return blur / max(float(blur.max()), 1e-9) - deep, coarse


def _headings(yaws: Sequence[float]) -> list[int]:
    """Whole degrees around each candidate heading (the Hough spectra's: every fit aligns the walls)."""
    out = {(round(math.degrees(y)) + d) % 360 for y in yaws for d in range(-YAW_SPAN_DEG, YAW_SPAN_DEG + 1)}
    return sorted(out)


def coarse_fits(
    source: Grid, target: Grid, yaws: Sequence[float], poses: Sequence[Pose2D]
) -> list[CoarseFit]:
    """For each of ``poses`` (``source``'s frame in ``target``'s), its coarse fit and its best rival's,
    over the headings around ``yaws``; FFT correlation of the source's thickened walls on the field."""
    field, coarse = _field(target)
    diag = math.ceil(math.hypot(*source.cells.shape) * source.resolution / COARSE_M) + 2
    shape = tuple(sfft.next_fast_len(n + diag, real=True) for n in field.shape)
    f_field = sfft.rfft2(field, shape)
    tb = grid_box(coarse)
    # the offset (rows, cols) of each correlation cell: negative offsets wrap around
    rows = np.arange(shape[0])
    rows = np.where(rows < field.shape[0], rows, rows - shape[0])
    cols = np.arange(shape[1])
    cols = np.where(cols < field.shape[1], cols, cols - shape[1])
    thick = thick_walls(source, COARSE_M)
    at = [0.0] * len(poses)
    rival = [0.0] * len(poses)
    best, best_val = (0.0, 0.0, 0.0), -math.inf
    for deg in _headings([*yaws, *(p[2] for p in poses)]):
        yaw = math.radians(deg)
        rot = place_grid(thick, (0.0, 0.0, yaw), COARSE_M)
        walls = (rot.cells >= OCCUPIED_MIN).astype(np.float32)
        work = sfft.irfft2(f_field * np.conj(sfft.rfft2(walls, shape)), shape)
        sb = grid_box(rot)
        xs, ys = (tb.j0 - sb.j0 + cols) * COARSE_M, (tb.i0 - sb.i0 + rows) * COARSE_M
        k = int(np.argmax(work))
        if work.flat[k] > best_val:
            i, j = np.unravel_index(k, work.shape)
            best, best_val = (float(xs[j]), float(ys[i]), yaw), float(work.flat[k])
        for n, pose in enumerate(poses):
            turn = abs(math.degrees(wrap1(yaw - pose[2])))
            if turn > RIVAL_DEG:
                rival[n] = max(rival[n], float(work.flat[k]))
                continue
            dist = np.hypot(ys[:, None] - pose[1], xs[None, :] - pose[0])
            far = dist > RIVAL_M
            if far.any():
                rival[n] = max(rival[n], float(work[far].max()))
            if turn <= 0.5 + 1e-9:
                near = dist <= _AT_CELLS * COARSE_M
                if near.any():
                    at[n] = max(at[n], float(work[near].max()))
    return [CoarseFit(best, best_val, a, r) for a, r in zip(at, rival, strict=True)]
