"""Geofence of the simulated copter, the ArduCopter way (AC_Fence, reduced).

The fence is the FENCE mission list (`MissionStore.fence`), stored apart from the mission
and uploaded and downloaded with mission_type FENCE. Inclusion polygons are runs of
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION items whose param1 is the run's vertex count;
exclusion polygons and circles are stored and read back but not enforced. Parameters:
FENCE_ENABLE (0 / 1), FENCE_TYPE (bitmask: 1 max altitude, 4 polygon; 7 by default),
FENCE_ALT_MAX (metres above home, 100 by default).

While armed in the air with FENCE_ENABLE = 1, leaving every inclusion polygon or climbing
above FENCE_ALT_MAX is a breach: the copter switches to RTL (unless it is already returning
or landing) and says "Fence Breached" (STATUSTEXT, severity CRITICAL), once per breach.
SYS_STATUS reports MAV_SYS_STATUS_GEOFENCE as present, enabled while FENCE_ENABLE = 1, and
healthy unless breached; the breach ends when the copter is back inside.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from protocol.mavlink import mavlink

if TYPE_CHECKING:
    from vehicles_sim.drone import SimDrone

M = mavlink
INCLUSION = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
TYPE_ALT_MAX, TYPE_POLYGON = 1, 4
RTL_MODE, LAND_MODE = 6, 9

Polygon = list[tuple[float, float]]


def inside(polygon: Polygon, e: float, n: float) -> bool:
    """Even-odd ray casting in the ENU plane."""
    hit = False
    j = len(polygon) - 1
    for i, (xi, yi) in enumerate(polygon):
        xj, yj = polygon[j]
        if (yi > n) != (yj > n) and e < (xj - xi) * (n - yi) / (yj - yi) + xi:
            hit = not hit
        j = i
    return hit


class Fence:
    def __init__(self, drone: SimDrone) -> None:
        self.d = drone
        self.breached = False
        self._source: object | None = None
        self._polygons: list[Polygon] = []

    @property
    def enabled(self) -> bool:
        return self.d.params.get("FENCE_ENABLE") == 1

    def polygons(self) -> list[Polygon]:
        """Inclusion polygons in ENU, rebuilt when a new fence list was uploaded."""
        items = self.d.missions.fence
        if items is not self._source:
            self._source = items
            self._polygons = []
            run: Polygon = []
            for item in items:
                if item.command != INCLUSION:
                    run = []
                    continue
                run.append(self.d.location_enu(item.x / 1e7, item.y / 1e7, 0.0, True)[:2])
                if len(run) == int(item.param1):
                    self._polygons.append(run)
                    run = []
        return self._polygons

    def step(self) -> None:
        """Check for a breach now (called every tick)."""
        d = self.d
        if not (self.enabled and d.armed and not d.landed):
            self.breached = False
            return
        kinds = int(d.params.get("FENCE_TYPE"))
        k = d.kin
        out = bool(kinds & TYPE_ALT_MAX) and k.up > d.params.get("FENCE_ALT_MAX")
        polygons = self.polygons() if kinds & TYPE_POLYGON else []
        if polygons and not any(inside(p, k.east, k.north) for p in polygons):
            out = True
        if out and not self.breached:
            d.statustext("Fence Breached", M.MAV_SEVERITY_CRITICAL)
            if d.mode not in (RTL_MODE, LAND_MODE) and not d.set_mode(RTL_MODE):
                d.set_mode(LAND_MODE)
        self.breached = out

    def sys_status_bits(self) -> tuple[int, int, int]:
        """(present, enabled, health) bits of MAV_SYS_STATUS_GEOFENCE."""
        bit = M.MAV_SYS_STATUS_GEOFENCE
        return bit, bit if self.enabled else 0, 0 if self.breached else bit
