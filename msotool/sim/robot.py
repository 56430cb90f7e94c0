"""TurtleBot3 Burger-like differential drive: limits, wheel-odometry error model, slips, stalls and yaw
glitches."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

V_MAX_MPS = 0.22
W_MAX_RPS = 2.8
RADIUS_M = 0.1


@dataclass(frozen=True)
class DriftProfile:
    """Wheel-odometry errors of one robot.

    ``scale`` multiplies the travelled distance (0.03: odometry reports 3% more), ``yaw_bias_dps`` is added to
    the yaw rate while the wheels turn (a wheel-base error), slips are events in which the wheels turn and the
    robot does not move (odometry integrates the commanded motion). Stalls are events in which the
    encoders report nothing (a serial or driver hiccup) and then the whole missed motion at once; yaw
    glitches are single steps of 30-85° in the reported yaw that the robot never turned (the MIT CSAIL raw
    log has three in 424 s)."""

    scale: float = 0.0
    yaw_bias_dps: float = 0.0
    slip_rate_per_min: float = 0.0
    noise_dist: float = 0.0  # relative std of each step's distance
    noise_yaw_rps: float = 0.0  # std of the yaw-rate noise (rad/s)
    stall_rate_per_min: float = 0.0
    glitch_rate_per_min: float = 0.0

    @property
    def drifts(self) -> bool:
        return bool(
            self.scale
            or self.yaw_bias_dps
            or self.slip_rate_per_min
            or self.noise_dist
            or self.noise_yaw_rps
            or self.stall_rate_per_min
            or self.glitch_rate_per_min
        )


NO_DRIFT = DriftProfile()
# robot i takes PROFILES[i % len]; robot 1 has none so that every session has one drift-free robot
PROFILES: tuple[DriftProfile, ...] = (
    DriftProfile(0.02, 0.5, 1.0, 0.01, 0.01),
    NO_DRIFT,
    DriftProfile(-0.04, -0.9, 2.0, 0.01, 0.01),
    DriftProfile(0.03, 0.7, 1.0, 0.01, 0.01),
    DriftProfile(-0.02, -0.5, 1.0, 0.01, 0.01),
    DriftProfile(0.05, 0.3, 1.5, 0.01, 0.01),
    DriftProfile(-0.03, 1.0, 1.0, 0.01, 0.01),
)


# realistic wheel-odometry faults (``--odometry-faults``, the campus scenario): stalls of 0.3-1.5 s once a
# minute; a yaw glitch every ~3 minutes (CSAIL: 3 in 7 minutes)
STALL_RATE_PER_MIN = 1.0
STALL_S = (0.3, 1.5)
GLITCH_RATE_PER_MIN = 0.3
GLITCH_DEG = (30.0, 85.0)


def profile_for(index: int, faults: bool = False) -> DriftProfile:
    """Robot ``index``'s profile; with ``faults``, drifting robots also stall and glitch."""
    p = PROFILES[index % len(PROFILES)]
    if not faults or p == NO_DRIFT:
        return p
    return replace(p, stall_rate_per_min=STALL_RATE_PER_MIN, glitch_rate_per_min=GLITCH_RATE_PER_MIN)


def slip_intervals(profile: DriftProfile, t0_s: float, t1_s: float, rng: np.random.Generator) -> np.ndarray:
    """[K, 2] (start, end) s of wheel-slip events: Poisson arrivals, 0.5-1.5 s each."""
    if profile.slip_rate_per_min <= 0:
        return np.zeros((0, 2))
    rate = profile.slip_rate_per_min / 60.0
    out = []
    t = t0_s + rng.exponential(1.0 / rate)
    while t < t1_s:
        d = rng.uniform(0.5, 1.5)
        out.append((t, t + d))
        t += d + rng.exponential(1.0 / rate)
    return np.array(out, dtype=np.float64).reshape(-1, 2)


def _poisson_times(rate_per_min: float, t0_s: float, t1_s: float, rng: np.random.Generator) -> list[float]:
    rate = rate_per_min / 60.0
    out, t = [], t0_s + rng.exponential(1.0 / rate)
    while t < t1_s:
        out.append(t)
        t += rng.exponential(1.0 / rate)
    return out


def fault_events(
    profile: DriftProfile, t0_s: float, t1_s: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Stalls [K, 2] (start, end) s and yaw glitches [G, 2] (time s, step rad); nothing is drawn from ``rng``
    without faults (the random stream of older scenarios stays the same)."""
    stalls = np.zeros((0, 2))
    glitches = np.zeros((0, 2))
    if profile.stall_rate_per_min > 0:
        starts = _poisson_times(profile.stall_rate_per_min, t0_s, t1_s, rng)
        stalls = np.array([(t, t + rng.uniform(*STALL_S)) for t in starts]).reshape(-1, 2)
    if profile.glitch_rate_per_min > 0:
        times = _poisson_times(profile.glitch_rate_per_min, t0_s, t1_s, rng)
        steps = [math.radians(rng.uniform(*GLITCH_DEG)) * rng.choice((-1.0, 1.0)) for _ in times]
        glitches = np.column_stack([times, steps]).reshape(-1, 2) if times else glitches
    return stalls, glitches


def integrate(x: float, y: float, yaw: float, ds: float, dyaw: float) -> tuple[float, float, float]:
    """One midpoint step of planar motion."""
    m = yaw + 0.5 * dyaw
    yaw2 = (yaw + dyaw + math.pi) % (2.0 * math.pi) - math.pi
    return x + ds * math.cos(m), y + ds * math.sin(m), yaw2


def odom_increment(
    profile: DriftProfile, ds_wheels: float, dyaw_wheels: float, dt_s: float, rng: np.random.Generator
) -> tuple[float, float]:
    """What the wheel encoders report for a commanded step (ds m, dyaw rad) of the wheels."""
    n1, n2 = rng.standard_normal(2)  # always drawn: the random stream must not depend on the motion
    if not profile.drifts:
        return ds_wheels, dyaw_wheels
    moving = abs(ds_wheels) > 1e-9 or abs(dyaw_wheels) > 1e-9
    ds = ds_wheels * (1.0 + profile.scale) + profile.noise_dist * abs(ds_wheels) * n1
    dyaw = dyaw_wheels
    if moving:
        dyaw += math.radians(profile.yaw_bias_dps) * dt_s + profile.noise_yaw_rps * dt_s * n2
    return ds, dyaw
