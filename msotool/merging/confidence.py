"""Confidence of an estimated placement: the probability that it lies within 0.1 m / 2° of the truth.

The acceptance index ω alone says little about that: office5's robots were placed 0.3 m off with ω 0.97,
and a robot one room over in identical rooms fits with ω 0.98. The placement already measures more, in
the check against the other robots' merged map (:mod:`.crosscheck`): ω, the share of its walls on their
walls, the look-alike ratio, how far the refinement against them moved it, and the overlap. A logistic
regression maps these to the probability of a good placement; :data:`COEFFICIENTS` were fitted on
simulated sessions with known truth (``bench/placement_accuracy.py --fit-confidence`` refits and prints
them, and checks them on sessions left out of the fit). :func:`.crosscheck.cross_check` reports a
placement below ``merging.min_confidence`` unplaced.
"""

from __future__ import annotations

import math

import numpy as np

from .frames import Placement

FEATURES = ("acceptance", "wall_fit", "ambiguity", "moved_m", "moved_deg", "log10_overlap")
# intercept, then one per feature: fitted by `fit` (ridge 1.0 on the standardised features) on the 25
# robots the sequential search places on loop-closed maps in the office3, office5 and building7 samples
# and office3 seeds 11-13 and office5 seeds 21-23 (19 of them within 0.1 m / 2° of their start relative
# to the anchor's): `python3 bench/placement_accuracy.py sample_logs/office3 sample_logs/office5
# sample_logs/building7 --office3 11 12 13 --office5 21 22 23 --methods sequential --fit-confidence`.
# The look-alike ratio was non-zero for one of them only, so its weight is 0 (see `fit`). On the 22
# robots of office3 seeds 14-18 and office5 seeds 24-26, left out of the fit (`--office3 14 15 16 17 18
# --office5 24 25 26 --methods sequential --compare-confidence FIT/confidence-samples.json`), its Brier
# score is 0.173, against 0.199 for the fit's base rate as a constant and 0.242 for the coefficients
# fitted on the maps from before loop closure. Few robots, few of them off: the weights are not
# meaningful one by one (ω and the wall fit move together, and how far the check moved a placement gets
# a positive weight), only the probability they give together is checked.
COEFFICIENTS = (-8.628, 2.084, 22.85, 0.0, 47.72, -5.475, -3.326)


def features(p: Placement, ambiguity: float, moved_m: float, moved_deg: float) -> tuple[float, ...]:
    """The features of one placement checked against the others' map, in :data:`FEATURES`' order."""
    return (
        p.acceptance,
        p.wall_fit,
        ambiguity,
        moved_m,
        moved_deg,
        math.log10(max(p.overlap_cells, 1)),
    )


def calibrated(x: tuple[float, ...], coefficients: tuple[float, ...] = COEFFICIENTS) -> float:
    """The probability, by the logistic model, that a placement with features ``x`` is good."""
    z = coefficients[0] + sum(c * v for c, v in zip(coefficients[1:], x, strict=True))
    return 1.0 / (1.0 + math.exp(-max(min(z, 50.0), -50.0)))


_MIN_VARIED = 3


def _varied(column: np.ndarray) -> int:
    """How many values of ``column`` differ from its commonest one."""
    _, counts = np.unique(np.round(column, 9), return_counts=True)
    return int(len(column) - counts.max())


def fit(x: np.ndarray, y: np.ndarray, ridge: float = 1.0, iterations: int = 50) -> tuple[float, ...]:
    """Logistic-regression coefficients (intercept first) by Newton's method, ridge on standardised x.

    Few samples (tens of robots) and nearly separable classes: without the ridge the weights run off to
    infinity and every confidence becomes 0 or 1.
    """
    # a feature that departs from its commonest value on fewer than _MIN_VARIED robots gets weight 0: a
    # weight fitted on one robot is that robot (the look-alike ratio was non-zero for one robot kept by
    # the check, building7's tb3_0 one room over, and its weight, -12, then took a perfect placement
    # with a look-alike ratio of 0.42 to a confidence of 0.09)
    used = np.array([_varied(x[:, i]) >= _MIN_VARIED for i in range(x.shape[1])])
    if not used.all():
        sub = fit(x[:, used], y, ridge, iterations)
        weights = iter(sub[1:])
        return (sub[0], *(next(weights) if u else 0.0 for u in used))
    mu, sd = x.mean(axis=0), x.std(axis=0) + 1e-9
    z = np.column_stack([np.ones(len(x)), (x - mu) / sd])
    w = np.zeros(z.shape[1])
    penalty = ridge * np.diag([0.0, *([1.0] * x.shape[1])])
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-z @ w))
        grad = z.T @ (p - y) + penalty @ w
        hess = (z * (p * (1 - p))[:, None]).T @ z + penalty + 1e-9 * np.eye(len(w))
        step = np.linalg.solve(hess, grad)
        w -= step
        if np.abs(step).max() < 1e-10:
            break
    # back to the raw features: w0 + Σ wi (xi - mu_i) / sd_i
    slopes = w[1:] / sd
    return (float(w[0] - (slopes * mu).sum()), *(float(v) for v in slopes))
