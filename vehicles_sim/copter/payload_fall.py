"""A released payload falling to the ground: gravity and quadratic drag in the wind.

The simulated world's physics, kept apart from the planner's estimate of it (the GCS
offsets a release upwind with planner.delivery; if both were one code, a wrong model would
agree with itself): semi-implicit Euler in small fixed steps, the touch-down found inside
the last step. The wind is uniform and horizontal, from the scenario's truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from planner.scenario import Importance

G = 9.80665
RHO = 1.225  # kg/m3, sea level
DT_S = 0.002
MAX_S = 600.0


def truth_wind(importance: Importance | None) -> tuple[float, float]:
    """The air's velocity (east, north) m/s: from `from_deg` at `speed_mps`; the paper's
    south wind (no from_deg) blows toward +north; no wind is calm."""
    wind = importance.wind if importance is not None else None
    if wind is None:
        return (0.0, 0.0)
    toward = 0.0 if wind.from_deg is None else math.radians(wind.from_deg + 180.0)
    return (wind.speed_mps * math.sin(toward), wind.speed_mps * math.cos(toward))


@dataclass(frozen=True)
class Landing:
    east: float
    north: float
    fall_s: float


def fall(east: float, north: float, height_m: float, velocity: tuple[float, float, float],
         mass_kg: float, drag_area_m2: float, wind: tuple[float, float]) -> Landing:
    """Where a payload released at (east, north), `height_m` above flat ground, lands."""
    x, y, z = east, north, max(0.0, height_m)
    vx, vy, vz = velocity
    c = RHO * drag_area_m2 / (2.0 * mass_kg)
    t = 0.0
    while z > 0.0 and t < MAX_S:
        ax_air, ay_air = vx - wind[0], vy - wind[1]
        speed = math.sqrt(ax_air * ax_air + ay_air * ay_air + vz * vz)
        vx -= c * speed * ax_air * DT_S
        vy -= c * speed * ay_air * DT_S
        vz -= (G + c * speed * vz) * DT_S
        nz = z + vz * DT_S
        if nz <= 0.0:
            frac = z / (z - nz)
            return Landing(x + vx * DT_S * frac, y + vy * DT_S * frac, t + DT_S * frac)
        x, y, z = x + vx * DT_S, y + vy * DT_S, nz
        t += DT_S
    return Landing(x, y, t)
