"""Delivering a payload: the wind it falls through, and the upwind release point.

A payload released at height h falls under gravity and quadratic drag relative to the air,

    m dv/dt = m g - 1/2 rho CdA |v - w| (v - w),

with w the wind (horizontal, the same at every height) and CdA its drag area. It lands
where the wind carried it: `ballistic_drift` integrates the fall (classic RK4, its own
fixed step) and returns the horizontal displacement from the release point to the landing
point. Precision airdrop practice releases upwind by that displacement (`release_point`),
so the payload lands on the planned point. The simulated vehicles model the fall with their
own integrator (vehicles_sim.copter.payload_fall); the tests compare both with a third.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from planner.scenario import Importance

GRAVITY_MPS2 = 9.80665
AIR_DENSITY_KG_M3 = 1.225  # ISA sea level
_STEP_S = 0.01
_MAX_FALL_S = 600.0


def wind_vector(importance: Importance | None) -> tuple[float, float]:
    """The air's velocity (east, north) in m/s from a scenario's wind: `from_deg` is where
    it blows from (clockwise from north); the paper's form blows from the south (-y to +y)
    at `speed_mps`; no wind: calm."""
    if importance is None or importance.wind is None:
        return (0.0, 0.0)
    w = importance.wind
    if w.from_deg is None:
        return (0.0, w.speed_mps)
    return wind_vector_from(w.from_deg, w.speed_mps)


def wind_vector_from(from_deg: float, speed_mps: float) -> tuple[float, float]:
    """The air's velocity (east, north) of a wind blowing from `from_deg` at `speed_mps`."""
    rad = math.radians(from_deg)
    return (-speed_mps * math.sin(rad), -speed_mps * math.cos(rad))


def wind_from(vector: tuple[float, float]) -> tuple[float, float]:
    """(from_deg, speed_mps) of an air velocity (east, north): WIND's direction convention."""
    speed = math.hypot(*vector)
    if speed < 1e-9:
        return (0.0, 0.0)
    return (math.degrees(math.atan2(-vector[0], -vector[1])) % 360.0, speed)


@dataclass(frozen=True)
class Fall:
    drift: tuple[float, float]  # landing minus release point, east / north metres
    time_s: float  # from release to touch-down
    impact_mps: float  # ground speed of the payload at touch-down


def ballistic_drift(height_m: float, mass_kg: float, drag_area_m2: float,
                    wind: tuple[float, float],
                    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Fall:
    """The fall from `height_m` above the ground with the release `velocity` (east, north,
    up; a hovering drone: zero), through a uniform horizontal `wind` (east, north)."""
    if height_m <= 0:
        return Fall((0.0, 0.0), 0.0, math.hypot(*velocity))
    k = 0.5 * AIR_DENSITY_KG_M3 * drag_area_m2 / mass_kg
    we, wn = wind

    def deriv(s: tuple[float, ...]) -> tuple[float, ...]:
        _, _, _, ve, vn, vu = s
        re, rn, ru = ve - we, vn - wn, vu
        rel = math.sqrt(re * re + rn * rn + ru * ru)
        return (ve, vn, vu, -k * rel * re, -k * rel * rn, -GRAVITY_MPS2 - k * rel * ru)

    s = (0.0, 0.0, float(height_m), *map(float, velocity))
    t = 0.0
    h = _STEP_S
    while t < _MAX_FALL_S:
        k1 = deriv(s)
        k2 = deriv(tuple(a + 0.5 * h * b for a, b in zip(s, k1, strict=True)))
        k3 = deriv(tuple(a + 0.5 * h * b for a, b in zip(s, k2, strict=True)))
        k4 = deriv(tuple(a + h * b for a, b in zip(s, k3, strict=True)))
        nxt = tuple(a + h / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4)
                    for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True))
        if nxt[2] <= 0.0:
            f = s[2] / (s[2] - nxt[2])  # the touch-down inside this step, linearly
            at = tuple(a + f * (b - a) for a, b in zip(s, nxt, strict=True))
            return Fall((at[0], at[1]), t + f * h, math.sqrt(sum(v * v for v in at[3:])))
        s, t = nxt, t + h
    raise ValueError(f"a fall from {height_m:g} m did not end in {_MAX_FALL_S:g} s")


def release_point(target: tuple[float, float], fall: Fall) -> tuple[float, float]:
    """Where to release so that the payload lands on `target`: upwind by the drift."""
    return (target[0] - fall.drift[0], target[1] - fall.drift[1])
