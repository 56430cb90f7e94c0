"""Trajectory accuracy as evo computes it (evo_ape / evo_rpe with translation errors, no scale).

- association: ``evo.core.sync.associate_trajectories`` (nearest stamp within ``max_diff_s``, searched from
  the shorter trajectory into the longer one); an estimate it pairs with fewer than a tenth of the poses it
  could (stamped apart, e.g. by a clock offset) is interpolated at the reference's stamps;
- ATE: RMSE of position errors after the Umeyama rigid alignment of the estimate onto the reference (for
  planar trajectories SE(3) Umeyama is the SE(2) one computed here);
- RPE: consecutive pairs ``delta_m`` of path apart along the *estimate* (evo's default), error
  ``(ref_i⁻¹ ref_j)⁻¹ (est_i⁻¹ est_j)``, RMSE of its translation.
"""

from __future__ import annotations

import numpy as np

from ..model import Trajectory

MAX_DIFF_S = 0.01


def matching_time_indices(
    stamps_1: np.ndarray, stamps_2: np.ndarray, max_diff_s: float = MAX_DIFF_S
) -> tuple[np.ndarray, np.ndarray]:
    """Indices of best-matching stamps (``evo.core.sync.matching_time_indices`` for sorted stamps_2)."""
    s1 = np.asarray(stamps_1, dtype=np.float64)
    s2 = np.asarray(stamps_2, dtype=np.float64)
    if len(s1) == 0 or len(s2) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if np.any(np.diff(s2) < 0):
        d = np.abs(s2[None, :] - s1[:, None])
        j = np.argmin(d, axis=1)
        ok = d[np.arange(len(s1)), j] <= max_diff_s
        return np.flatnonzero(ok), j[ok]
    inside = (s1 >= s2[0] - max_diff_s) & (s1 <= s2[-1] + max_diff_s)
    j = np.minimum(np.searchsorted(s2, s1, side="right"), len(s2) - 1)
    ub = s2[j] - s1
    lb = np.where(j > 0, s1 - s2[np.maximum(j - 1, 0)], np.inf)
    take_ub = (ub <= max_diff_s) & (ub < lb)
    take_lb = ~take_ub & (lb <= max_diff_s) & (lb <= ub)
    ok = inside & (take_ub | take_lb)
    best = np.where(take_ub, j, j - 1)
    return np.flatnonzero(ok), best[ok]


def associate(
    ref: Trajectory, est: Trajectory, max_diff_s: float = MAX_DIFF_S
) -> tuple[np.ndarray, np.ndarray]:
    """(ref indices, est indices) as ``evo.core.sync.associate_trajectories(ref, est)`` pairs them."""
    if len(est) > len(ref):
        i_ref, i_est = matching_time_indices(ref.stamps, est.stamps, max_diff_s)
    else:
        i_est, i_ref = matching_time_indices(est.stamps, ref.stamps, max_diff_s)
    return i_ref, i_est


def umeyama_se2(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation [2, 2] and translation [2] minimising ||dst - (R src + t)|| (no scale)."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    cov = (dst - mu_d).T @ (src - mu_s) / len(src)
    u, _, vt = np.linalg.svd(cov)
    s = np.eye(2)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s[1, 1] = -1.0
    rot = u @ s @ vt
    return rot, mu_d - rot @ mu_s


def ate_errors(est: Trajectory, ref: Trajectory, max_diff_s: float = MAX_DIFF_S) -> np.ndarray:
    """Per-pose position errors (m) after association and alignment."""
    p_ref, p_est = _paired_positions(est, ref, max_diff_s)
    rot, t = umeyama_se2(p_est, p_ref)
    aligned = p_est @ rot.T + t
    return np.asarray(np.linalg.norm(p_ref - aligned, axis=1))


def _paired_positions(est: Trajectory, ref: Trajectory, max_diff_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Reference and estimate positions at the same times: evo's association, unless it pairs fewer than
    a tenth of the poses it could (the shorter trajectory's, within the other's span), which means the two
    are stamped apart (a clock offset): then the estimate is interpolated at the reference's stamps."""
    if len(est) < 2 or len(ref) < 2:
        raise ValueError("fewer than 2 matching stamps between the trajectories")
    i_ref, i_est = associate(ref, est, max_diff_s)
    inside = np.flatnonzero((ref.stamps >= est.stamps[0]) & (ref.stamps <= est.stamps[-1]))
    shorter = min(len(inside), int(np.sum((est.stamps >= ref.stamps[0]) & (est.stamps <= ref.stamps[-1]))))
    if len(i_ref) >= max(2.0, 0.1 * shorter):
        return ref.xy[i_ref], est.xy[i_est]
    if len(inside) < 2:
        raise ValueError("fewer than 2 matching stamps between the trajectories")
    s = ref.stamps[inside]
    xy = np.column_stack([np.interp(s, est.stamps, est.xy[:, k]) for k in (0, 1)])
    return ref.xy[inside], xy


def ate_m(est: Trajectory, ref: Trajectory) -> float:
    """Absolute trajectory error: RMSE (m) of positions after rigid alignment (evo_ape, translation)."""
    e = ate_errors(est, ref)
    return float(np.sqrt(np.mean(e**2)))


def _se2(traj: Trajectory, idx: np.ndarray) -> np.ndarray:
    return np.column_stack([traj.x[idx], traj.y[idx], traj.yaw[idx]]).astype(np.float64)


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a⁻¹ b as evo's relative poses (yaw not wrapped). Not se2.between: its other rounding moves the
    reports' RPE in the last digits, and the cos of an unwrapped yaw feeds the next relative pose."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, b[:, 2] - a[:, 2]])


def rpe_m(est: Trajectory, ref: Trajectory, delta_m: float = 1.0) -> float:
    """Relative pose error: RMSE (m) of the translation of relative-motion errors over ``delta_m``
    of path (evo_rpe --delta 1 --delta_unit m, translation part, consecutive pairs)."""
    i_ref, i_est = associate(ref, est)
    if len(i_ref) < 2:
        raise ValueError("fewer than 2 matching stamps between the trajectories")
    pe, pr = _se2(est, i_est), _se2(ref, i_ref)
    step = np.hypot(np.diff(pe[:, 0]), np.diff(pe[:, 1]))
    ids = [0]
    acc = 0.0
    for i, d in enumerate(step, start=1):  # evo's running sum resets at each kept pose
        acc += float(d)
        if acc >= delta_m:
            ids.append(i)
            acc = 0.0
    if len(ids) < 2:
        raise ValueError(f"the estimate is shorter than one delta of {delta_m} m")
    a, b = np.array(ids[:-1]), np.array(ids[1:])
    rel_ref = _between(pr[a], pr[b])
    rel_est = _between(pe[a], pe[b])
    err = _between(rel_ref, rel_est)
    return float(np.sqrt(np.mean(err[:, 0] ** 2 + err[:, 1] ** 2)))
