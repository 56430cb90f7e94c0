"""Exploration efficiency (paper §4.1.2): TEGM and AER (eq. 13) from the master's coverage over time.

Inputs are :class:`msotool.model.TransmissionSummary`'s ``coverage_t_s`` (s from the session start) and
``coverage_cells`` (known cells of the master's global map at those times).
"""

from __future__ import annotations

import numpy as np


def _curve(t_s: np.ndarray, known_cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t_s, dtype=np.float64).ravel()
    k = np.asarray(known_cells, dtype=np.float64).ravel()
    if t.shape != k.shape:
        raise ValueError(f"coverage times ({t.size}) and cells ({k.size}) differ in length")
    order = np.argsort(t, kind="stable")
    return t[order], k[order]


def tegm_s(t_s: np.ndarray, known_cells: np.ndarray, fraction: float = 0.99) -> float | None:
    """Time to explore the global map, TEGM (paper §4.1.2), in s from the session start.

    The first time at which the global map holds ``fraction`` of its final known cells. ``None`` for an
    empty timeline or a map that never knows a cell.
    """
    t, k = _curve(t_s, known_cells)
    if t.size == 0 or k[-1] <= 0:
        return None
    hit = np.flatnonzero(k >= fraction * k[-1])
    return float(t[hit[0]])


def aer_cells_per_s(
    t_s: np.ndarray, known_cells: np.ndarray, duration_s: float | None = None
) -> float | None:
    """Average exploration rate AER (paper eq. 13), known cells gained per second.

    AER = Σ (num_ne - num_pr) / t: the sum of the gains between consecutive samples telescopes to
    (final - initial) known cells, over the duration ``t`` (default: the timeline's span). ``None`` if the
    duration is not positive.
    """
    t, k = _curve(t_s, known_cells)
    if t.size == 0:
        return None
    span = float(t[-1] - t[0]) if duration_s is None else float(duration_s)
    if span <= 0.0:
        return None
    return float(np.sum(np.diff(k))) / span
