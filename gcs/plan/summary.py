"""What `gcs plan --dry-run` prints per drone: its drop point, how far, and when.

The ETA is vehicle time from the launch to the release: the drone's staggered start
(i * flight.start_stagger_s), the climb to its altitude band at flight.climb_mps, the leg
at its cruise speed (round the no-fly zones where a route has turns) and the hold before the
release; a place adds its descent to the release height at flight.descent_mps. Acceleration
(and ArduPilot's hover calibration before a place) is ignored, so a real drone releases a
few seconds later.
"""

from __future__ import annotations

import math

from gcs.plan.air_plan import AirPlan, drop_route
from planner.scenario import Scenario


def drop_eta_s(scenario: Scenario, plan: AirPlan, drone_id: str) -> tuple[float, float]:
    """(distance m from the take-off, ETA s from the launch) of one drone's release."""
    drones = [d.id for d in scenario.drones]
    drop = plan.drop_of(drone_id)
    home = plan.homes[drone_id]
    path = [home.enu, *drop_route(drop, scenario).out, drop.enu]
    distance = sum(math.dist(a, b) for a, b in zip(path, path[1:], strict=False))
    flight = scenario.flight
    eta = (drones.index(drone_id) * flight.start_stagger_s + drop.altitude_m / flight.climb_mps
           + distance / drop.cruise_speed_mps + flight.hold_s)
    if drop.method == "place":
        eta += max(0.0, drop.altitude_m - drop.release_height_m) / flight.descent_mps
    return distance, eta


def drop_lines(scenario: Scenario, plan: AirPlan) -> list[str]:
    lines = []
    for drop in plan.drops:
        if drop.no_fly_note:
            lines.append(f"gcs plan: {drop.no_fly_note}")
        distance, eta = drop_eta_s(scenario, plan, drop.drone_id)
        turns = len(drop_route(drop, scenario).out)
        via = f" via {turns} turn{'s' if turns > 1 else ''} round no-fly zones" if turns else ""
        e, n = drop.enu
        how = ("placed" if drop.method == "place"
               else f"released {math.hypot(*drop.drift):.1f} m upwind of it")
        lines.append(f"gcs plan: {drop.drone_id}: drop {drop.sensor_id} at {drop.lat:.7f}, "
                     f"{drop.lon:.7f} (ENU {e:.1f}, {n:.1f} m), {distance:.0f} m from its "
                     f"take-off{via} at {drop.altitude_m:g} m, {how}, "
                     f"ETA {eta:.0f} s after launch")
    return lines
