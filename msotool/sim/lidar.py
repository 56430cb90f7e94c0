"""LDS-01-like lidar: vectorised ray casting against boxes and discs (people, other robots)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LidarSpec:
    """A 2D lidar like the TurtleBot3's LDS-01."""

    beams: int = 360
    range_min_m: float = 0.12
    range_max_m: float = 3.5
    rate_hz: float = 5.0
    sigma_m: float = 0.01
    dropout_fraction: float = 0.005  # beams that return nothing usable (NaN, REP 117 "no information")
    offset_x_m: float = -0.03  # base_footprint -> base_scan
    offset_z_m: float = 0.172

    @property
    def angle_increment(self) -> float:
        return 2.0 * np.pi / self.beams

    @property
    def angles(self) -> np.ndarray:
        return np.arange(self.beams) * self.angle_increment


def cast_rays(
    origin_xy: np.ndarray,
    directions: np.ndarray,
    boxes: np.ndarray,
    discs_xy: np.ndarray,
    discs_r_m: np.ndarray,
    range_max_m: float,
) -> np.ndarray:
    """True distance (m) along each unit direction [B, 2] from ``origin_xy`` to the first box or disc; inf if
    none within ``range_max_m``. Boxes [K, 4] are axis-aligned (x0, y0, x1, y1); discs [D, 2] have radii
    [D]."""
    ox, oy = float(origin_xy[0]), float(origin_xy[1])
    out = np.full(directions.shape[0], np.inf)
    # only boxes within range can be hit: cheap culling keeps the [beams x boxes] arrays small
    dx = np.maximum(np.maximum(boxes[:, 0] - ox, ox - boxes[:, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[:, 1] - oy, oy - boxes[:, 3]), 0.0)
    near = boxes[np.hypot(dx, dy) <= range_max_m]
    ux = directions[:, 0:1]
    uy = directions[:, 1:2]
    if near.shape[0]:
        with np.errstate(divide="ignore", invalid="ignore"):
            ix = 1.0 / np.where(np.abs(ux) < 1e-12, 1e-12, ux)
            iy = 1.0 / np.where(np.abs(uy) < 1e-12, 1e-12, uy)
            tx0 = (near[None, :, 0] - ox) * ix
            tx1 = (near[None, :, 2] - ox) * ix
            ty0 = (near[None, :, 1] - oy) * iy
            ty1 = (near[None, :, 3] - oy) * iy
        t_near = np.maximum(np.minimum(tx0, tx1), np.minimum(ty0, ty1))
        t_far = np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1))
        hit = (t_near <= t_far) & (t_near > 0.0)
        out = np.minimum(out, np.min(np.where(hit, t_near, np.inf), axis=1))
    if discs_xy.shape[0]:
        cx = discs_xy[None, :, 0] - ox
        cy = discs_xy[None, :, 1] - oy
        b = ux * cx + uy * cy  # projection of the centre on the beam
        d2 = cx * cx + cy * cy - b * b
        r2 = discs_r_m[None, :] ** 2
        ok = (d2 <= r2) & (b > 0.0)
        t = b - np.sqrt(np.maximum(r2 - d2, 0.0))
        ok &= t > 0.0
        out = np.minimum(out, np.min(np.where(ok, t, np.inf), axis=1))
    out[out > range_max_m] = np.inf
    return out


def measure(true_ranges_m: np.ndarray, spec: LidarSpec, rng: np.random.Generator) -> np.ndarray:
    """Noisy float32 ranges in mm steps, per REP 117: +inf no return, -inf too close, NaN dropped beams."""
    # the LDS-01 reports whole millimetres (which also keeps recordings small: noise bits do not compress)
    r = np.round(true_ranges_m + rng.normal(0.0, spec.sigma_m, true_ranges_m.shape), 3)
    r = np.where(np.isfinite(true_ranges_m), r, np.inf)
    r[r > spec.range_max_m] = np.inf
    r[r < spec.range_min_m] = -np.inf
    r[rng.random(r.shape) < spec.dropout_fraction] = np.nan
    return r.astype(np.float32)
