"""A scenario's no-fly zones (its `no_fly` list) and the rules that keep drones out of them.

`zones(scenario)` gives each zone in both frames (ENU and WGS84, the file's own vertices
kept); the geometry (drops moved out of zones, routes round them) is planner.airspace,
re-exported here so users of the zones need one module.
"""

from __future__ import annotations

from planner.airspace import (  # noqa: F401 - the zones' rules, for this module's users
    DropPlacement,
    NoFlyError,
    Zone,
    admissible_drop,
    path_clearance_m,
    route,
    zone_at,
)
from planner.scenario import Scenario


def zones(scenario: Scenario) -> list[Zone]:
    """The scenario's no-fly zones, in file order."""
    return [spec.zone(scenario.origin) for spec in scenario.no_fly]
