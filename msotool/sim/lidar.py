"""2D lidar models and vectorised ray casting against boxes, glass panes and discs (people, robots, legs).

Three models (``LIDARS``): the TurtleBot3's LDS-01 (360°, 3.5 m, 5 Hz), a SICK LMS 291 as on classic
indoor robots (180° at 0.5°, 80 m declared, 30 m on dark targets, no-return sentinel written as +inf, 1 cm
steps, logged at ~5 Hz over a serial line) and a Hokuyo UTM-30LX (270° at 0.25°, 30 m, 40 Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

GLASS_RETURN_DEG = 10.0  # glass returns only within this angle of normal incidence (specular reflection)


@dataclass(frozen=True)
class LidarSpec:
    """A 2D lidar: its beams, ranges and rate, its noise, and where it sits on the robot."""

    beams: int = 360
    range_min_m: float = 0.12
    range_max_m: float = 3.5
    rate_hz: float = 5.0
    sigma_m: float = 0.01
    dropout_fraction: float = 0.005  # beams that return nothing usable (NaN, REP 117 "no information")
    offset_x_m: float = -0.03  # base_footprint -> base_scan
    offset_z_m: float = 0.172
    name: str = "lds01"
    angle_min: float = 0.0
    fov_rad: float = 2.0 * math.pi  # 2π: beams cover the circle, the last one short of the first
    step_m: float = 0.001  # range quantisation (mm for LDS-01 and Hokuyo, cm for the SICK's 80 m mode)
    reliable_m: float = math.inf  # beyond it dark targets fade: the return probability falls to 0 at max
    map_range_m: float = 3.5  # how far the simulator's own maps (exploration, /map) use a beam
    spin_hz: float | None = None  # the head's (or mirror's) turns per second; None: one turn per scan
    sweep_s: float = 0.0  # how long a scan's beams take, first to last (0: all at once, see ``sweeping``)

    @property
    def angle_increment(self) -> float:
        full = self.fov_rad >= 2.0 * math.pi - 1e-9
        return self.fov_rad / (self.beams if full else self.beams - 1)

    @property
    def time_increment_s(self) -> float:
        return self.sweep_s / self.beams

    @property
    def angles(self) -> np.ndarray:
        """Beam angles in the scan frame (``angle_min`` + i · increment)."""
        if self.angle_min == 0.0:
            return np.arange(self.beams) * self.angle_increment
        return self.angle_min + np.arange(self.beams) * self.angle_increment


LDS01 = LidarSpec()
SICK_LMS = LidarSpec(
    beams=361,
    range_min_m=0.1,
    range_max_m=80.0,
    rate_hz=5.0,
    sigma_m=0.01,
    dropout_fraction=0.0,
    offset_x_m=0.1,
    offset_z_m=0.3,
    name="sick",
    spin_hz=75.0,
    angle_min=-math.pi / 2,
    fov_rad=math.pi,
    step_m=0.01,
    reliable_m=30.0,
    map_range_m=10.0,
)
HOKUYO_UTM = LidarSpec(
    beams=1081,
    range_min_m=0.1,
    range_max_m=30.0,
    rate_hz=40.0,
    sigma_m=0.01,
    dropout_fraction=0.002,
    offset_x_m=0.05,
    offset_z_m=0.25,
    name="hokuyo",
    spin_hz=40.0,
    angle_min=-math.radians(135.0),
    fov_rad=math.radians(270.0),
    step_m=0.001,
    map_range_m=10.0,
)
LIDARS: dict[str, LidarSpec] = {"lds01": LDS01, "sick": SICK_LMS, "hokuyo": HOKUYO_UTM}
RATE_RANGE_HZ = (1.0, 40.0)


def lidar_spec(name: str, rate_hz: float | None = None, sweep: bool = False) -> LidarSpec:
    """The named model, at ``rate_hz`` if given (the caller checks names and rates); with ``sweep``, its beams
    taken one after another as its head turns (see :func:`sweeping`)."""
    spec = LIDARS[name]
    if rate_hz is not None and rate_hz != spec.rate_hz:
        spec = replace(spec, rate_hz=float(rate_hz))
    return sweeping(spec) if sweep else spec


def sweeping(spec: LidarSpec) -> LidarSpec:
    """The model taking its beams over the part of a turn of its head that its field of view spans: an
    LDS-01 at 5 Hz takes 0.2 s for a scan, a SICK LMS 7 ms, a Hokuyo UTM 19 ms."""
    spin = spec.spin_hz if spec.spin_hz is not None else spec.rate_hz
    return replace(spec, sweep_s=min(spec.fov_rad / (2.0 * math.pi), 1.0) / spin)


def _slabs(
    ox: float | np.ndarray, oy: float | np.ndarray, ux: np.ndarray, uy: np.ndarray, boxes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Entry distance [B, K] of each beam into each box (inf: missed) and whether it enters by an x face."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ix = 1.0 / np.where(np.abs(ux) < 1e-12, 1e-12, ux)
        iy = 1.0 / np.where(np.abs(uy) < 1e-12, 1e-12, uy)
        tx0 = (boxes[None, :, 0] - ox) * ix
        tx1 = (boxes[None, :, 2] - ox) * ix
        ty0 = (boxes[None, :, 1] - oy) * iy
        ty1 = (boxes[None, :, 3] - oy) * iy
    tx, ty = np.minimum(tx0, tx1), np.minimum(ty0, ty1)
    t_near = np.maximum(tx, ty)
    t_far = np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1))
    hit = (t_near <= t_far) & (t_near > 0.0)
    return np.where(hit, t_near, np.inf), tx >= ty


def _near(boxes: np.ndarray, ox: float, oy: float, range_m: float) -> np.ndarray:
    dx = np.maximum(np.maximum(boxes[:, 0] - ox, ox - boxes[:, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[:, 1] - oy, oy - boxes[:, 3]), 0.0)
    return boxes[np.hypot(dx, dy) <= range_m]


def cast_rays(
    origin_xy: np.ndarray,
    directions: np.ndarray,
    boxes: np.ndarray,
    discs_xy: np.ndarray,
    discs_r_m: np.ndarray,
    range_max_m: float,
) -> np.ndarray:
    """True distance (m) along each unit direction [B, 2] from ``origin_xy`` (one [2], or each beam's own
    [B, 2]: a sweep taken while moving) to the first box or disc; inf if none within ``range_max_m``.
    Boxes [K, 4] are axis-aligned (x0, y0, x1, y1); discs [D, 2] have radii [D]."""
    ox, oy, centre, reach = _origins(origin_xy, range_max_m)
    out = np.full(directions.shape[0], np.inf)
    # only boxes within range can be hit: cheap culling keeps the [beams x boxes] arrays small
    near = _near(boxes, *centre, reach)
    ux = directions[:, 0:1]
    uy = directions[:, 1:2]
    if near.shape[0]:
        t, _ = _slabs(ox, oy, ux, uy, near)
        out = np.minimum(out, np.min(t, axis=1))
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


def _origins(
    origin_xy: np.ndarray, range_m: float
) -> tuple[float | np.ndarray, float | np.ndarray, tuple[float, float], float]:
    """(x, y) of one origin as floats, or of each beam's as columns [B, 1]; their centre, and the reach from
    it that holds every beam's range (for culling)."""
    o = np.asarray(origin_xy, dtype=np.float64)
    if o.ndim == 1:
        return float(o[0]), float(o[1]), (float(o[0]), float(o[1])), range_m
    mid = o.mean(axis=0) if len(o) else np.zeros(2)
    spread = float(np.hypot(*(o - mid).T).max()) if len(o) else 0.0
    return o[:, 0:1], o[:, 1:2], (float(mid[0]), float(mid[1])), range_m + spread


def cast_glass(
    origin_xy: np.ndarray, directions: np.ndarray, glass: np.ndarray, range_max_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(distance to the first glass pane along each beam, whether the pane returns the beam): a pane
    reflects a lidar beam back only near normal incidence; otherwise the beam passes (or goes nowhere).
    ``origin_xy`` as :func:`cast_rays`'s."""
    ox, oy, centre, reach = _origins(origin_xy, range_max_m)
    b = directions.shape[0]
    near = _near(glass, *centre, reach)
    if near.shape[0] == 0:
        return np.full(b, np.inf), np.zeros(b, dtype=bool)
    ux, uy = directions[:, 0:1], directions[:, 1:2]
    t, by_x = _slabs(ox, oy, ux, uy, near)
    k = np.argmin(t, axis=1)
    rows = np.arange(b)
    dist = t[rows, k]
    cos_inc = np.where(by_x[rows, k], np.abs(ux[:, 0]), np.abs(uy[:, 0]))  # face normal along x or y
    returns = np.isfinite(dist) & (cos_inc >= math.cos(math.radians(GLASS_RETURN_DEG)))
    return dist, returns


def measure(true_ranges_m: np.ndarray, spec: LidarSpec, rng: np.random.Generator) -> np.ndarray:
    """Noisy float32 ranges in ``step_m`` steps, per REP 117: +inf no return, -inf too close, NaN dropped
    beams. Beyond ``reliable_m`` a return fades linearly to none at range_max (dark targets); a SICK's
    no-return sentinel (its range_max + 1.9 m in CARMEN logs) is written as +inf here."""
    noise = rng.normal(0.0, spec.sigma_m, true_ranges_m.shape)
    # the LDS-01 reports whole millimetres (which also keeps recordings small: noise bits do not compress)
    if spec.step_m == 0.001:
        r = np.round(true_ranges_m + noise, 3)
    else:
        r = np.round((true_ranges_m + noise) / spec.step_m) * spec.step_m
    r = np.where(np.isfinite(true_ranges_m), r, np.inf)
    if math.isfinite(spec.reliable_m):
        span = spec.range_max_m - spec.reliable_m
        fade = np.clip((true_ranges_m - spec.reliable_m) / span, 0.0, 1.0)
        r[rng.random(r.shape) < fade] = np.inf
    r[r > spec.range_max_m] = np.inf
    r[r < spec.range_min_m] = -np.inf
    if spec.dropout_fraction > 0:
        r[rng.random(r.shape) < spec.dropout_fraction] = np.nan
    return r.astype(np.float32)
