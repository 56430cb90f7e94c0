"""People walking closed routes at constant speed: discs seen by the lidar, never part of the floor plan."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PERSON_RADIUS_M = 0.18  # legs and body at lidar height


@dataclass(frozen=True)
class Walker:
    route: np.ndarray  # [M, 2] closed polyline
    speed_mps: float
    phase_m: float  # start offset along the route

    def position(self, t_s: np.ndarray | float) -> np.ndarray:
        """[..., 2] positions at times t."""
        pts = np.vstack([self.route, self.route[:1]])
        seg = np.hypot(*np.diff(pts, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        s = (self.phase_m + self.speed_mps * np.asarray(t_s, dtype=np.float64)) % cum[-1]
        x = np.interp(s, cum, pts[:, 0])
        y = np.interp(s, cum, pts[:, 1])
        return np.stack([x, y], axis=-1)


def make_walkers(routes: tuple[np.ndarray, ...], rng: np.random.Generator) -> tuple[Walker, ...]:
    out = []
    for r in routes:
        length = float(np.sum(np.hypot(*np.diff(np.vstack([r, r[:1]]), axis=0).T)))
        out.append(Walker(r, float(rng.uniform(0.5, 0.9)), float(rng.uniform(0.0, length))))
    return tuple(out)
