"""The geofence of a simulated ArduCopter, as AC_Fence keeps it.

Parameters (ArduCopter names and defaults): FENCE_ENABLE 0, FENCE_TYPE 7 (bit 0 max
altitude, bit 1 circle round home, bit 2 polygons, bit 3 min altitude), FENCE_ACTION 1 (RTL
or land), FENCE_ALT_MAX 100 m. The polygon is the inclusion polygon uploaded as
MAV_MISSION_TYPE_FENCE (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION items). Modelled: the
max-altitude and polygon fences (the circle and the floor are not checked).

While armed and in the air with FENCE_ENABLE = 1, a new breach prints AC_Fence's
STATUSTEXT at NOTICE ("Polygon fence breached", "Max Alt fence breached", "Max Alt and
Polygon fences breached") and, unless FENCE_ACTION is 0 (report only), switches to RTL (LAND
if RTL is refused). SYS_STATUS's MAV_SYS_STATUS_GEOFENCE bit follows AC_Fence's
sys_status_present / _enabled / _failed: present when a configured fence type exists (the
polygon only once one is loaded), enabled when present, not report-only and FENCE_ENABLE is
set, and healthy unless present and breached, so a GCS such as MAVProxy sees "fence OK"
when all is well.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from protocol import mission_item as mi
from protocol.mavlink import mavlink
from protocol.mission_item import MissionItem
from vehicles_sim.copter.flight import Kinematics
from vehicles_sim.copter.position import Positioning
from vehicles_sim.param_table import ParamTable

M = mavlink
TYPE_ALT_MAX, TYPE_CIRCLE, TYPE_POLYGON, TYPE_ALT_MIN = 1, 2, 4, 8
VERTEX_INCLUSION = mi.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
VERTEX_EXCLUSION = mi.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_INCLUSION = mi.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
CIRCLE_EXCLUSION = mi.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
# AP's LOCATION_SCALING_FACTOR: metres per 1e-7 degree of latitude (Location::get_distance).
METRES_PER_DEGE7 = 0.011131884502145034
_NAMES = ((TYPE_ALT_MAX, "Max Alt"), (TYPE_CIRCLE, "Circle"), (TYPE_POLYGON, "Polygon"),
          (TYPE_ALT_MIN, "Min Alt"))


def fence_names(fences: int) -> str:
    """AC_Fence::get_fence_names: "Polygon fence", "Max Alt and Polygon fences"."""
    names = [name for bit, name in _NAMES if fences & bit]
    if not names:
        return ""
    text = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
    return text + (" fences" if len(names) > 1 else " fence")


def inside(polygon: list[tuple[float, float]], lat: float, lon: float) -> bool:
    hit = False
    n = len(polygon)
    for i in range(n):
        (a_lat, a_lon), (b_lat, b_lon) = polygon[i], polygon[(i + 1) % n]
        crosses = (a_lat > lat) != (b_lat > lat)
        if crosses and lon < a_lon + (lat - a_lat) * (b_lon - a_lon) / (b_lat - a_lat):
            hit = not hit
    return hit


@dataclass(frozen=True)
class FenceShapes:
    """The fence list as AC_PolyFence_loader loads it: polygons as (lat, lon) vertices,
    circles as (lat, lon, radius m), each kept or excluded."""

    inclusion_polygons: tuple[tuple[tuple[float, float], ...], ...] = ()
    exclusion_polygons: tuple[tuple[tuple[float, float], ...], ...] = ()
    inclusion_circles: tuple[tuple[float, float, float], ...] = ()
    exclusion_circles: tuple[tuple[float, float, float], ...] = ()

    @property
    def any(self) -> bool:
        return bool(self.inclusion_polygons or self.exclusion_polygons
                    or self.inclusion_circles or self.exclusion_circles)

    def breached(self, lat: float, lon: float) -> bool:
        """Outside an inclusion shape or inside an exclusion one."""
        if any(not inside(p, lat, lon) for p in self.inclusion_polygons):
            return True
        if any(_distance_m(lat, lon, c[0], c[1]) > c[2] for c in self.inclusion_circles):
            return True
        if any(inside(p, lat, lon) for p in self.exclusion_polygons):
            return True
        return any(_distance_m(lat, lon, c[0], c[1]) < c[2] for c in self.exclusion_circles)


def _distance_m(lat: float, lon: float, lat2: float, lon2: float) -> float:
    """Location::get_distance: flat earth, longitude scaled by the cosine of the latitude."""
    d_lat = (lat2 - lat) * 1e7
    d_lon = (lon2 - lon) * 1e7 * math.cos(math.radians((lat + lat2) / 2))
    return math.hypot(d_lat, d_lon) * METRES_PER_DEGE7


def shapes_of(items: list[MissionItem]) -> FenceShapes:
    """Group the fence list into shapes: a polygon is the run of param1 vertex items of one
    command (a run cut short is ignored, as a loader refusing it would)."""
    inc_p: list[tuple[tuple[float, float], ...]] = []
    exc_p: list[tuple[tuple[float, float], ...]] = []
    inc_c: list[tuple[float, float, float]] = []
    exc_c: list[tuple[float, float, float]] = []
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in (VERTEX_INCLUSION, VERTEX_EXCLUSION):
            n = max(1, int(round(it.param1)))
            run = items[i:i + n]
            if len(run) == n >= 3 and all(r.command == it.command for r in run):
                poly = tuple((r.x / 1e7, r.y / 1e7) for r in run)
                (inc_p if it.command == VERTEX_INCLUSION else exc_p).append(poly)
            i += n
            continue
        if it.command in (CIRCLE_INCLUSION, CIRCLE_EXCLUSION):
            circle = (it.x / 1e7, it.y / 1e7, float(it.param1))
            (inc_c if it.command == CIRCLE_INCLUSION else exc_c).append(circle)
        i += 1
    return FenceShapes(tuple(inc_p), tuple(exc_p), tuple(inc_c), tuple(exc_c))


class Fence:
    """AC_Fence over the parameters, the uploaded fence list and the copter's position.

    `check(airborne)` is called every step; it says what changed and returns True when a
    new breach must be acted on (FENCE_ACTION set): the vehicle then switches mode.
    """

    def __init__(self, params: ParamTable, fence_items: Callable[[], list[MissionItem]],
                 kin: Kinematics, position: Positioning,
                 say: Callable[[str, int], None]) -> None:
        self._params = params
        self._fence_items = fence_items
        self._kin = kin
        self._position = position
        self._say = say
        self.breaches = 0
        self._shapes_key: tuple[MissionItem, ...] | None = None
        self._shapes = FenceShapes()

    def _param(self, name: str) -> float:
        return self._params.get(name)

    def shapes(self) -> FenceShapes:
        items = self._fence_items()
        key = tuple(items)
        if key != self._shapes_key:  # regrouped only when the fence list changes
            self._shapes_key, self._shapes = key, shapes_of(items)
        return self._shapes

    def polygon(self) -> list[tuple[float, float]]:
        """The first inclusion polygon ([] without one)."""
        polygons = self.shapes().inclusion_polygons
        return list(polygons[0]) if polygons else []

    def present(self) -> int:
        mask = TYPE_CIRCLE | TYPE_ALT_MIN | TYPE_ALT_MAX
        if self.shapes().any:
            mask |= TYPE_POLYGON
        return int(self._param("FENCE_TYPE")) & mask

    def enabled(self) -> bool:
        return int(self._param("FENCE_ENABLE")) == 1

    def sys_status_bits(self) -> tuple[int, int, int]:
        """(present, enabled, health) of MAV_SYS_STATUS_GEOFENCE for SYS_STATUS."""
        bit = M.MAV_SYS_STATUS_GEOFENCE
        present = bool(self.present())
        enabled = present and int(self._param("FENCE_ACTION")) != 0 and self.enabled()
        failed = present and self.breaches != 0
        return (bit if present else 0, bit if enabled else 0, 0 if failed else bit)

    def _breaches_now(self) -> int:
        fences = self.present() if self.enabled() else 0
        found = 0
        if fences & TYPE_ALT_MAX and self._kin.up > self._param("FENCE_ALT_MAX"):
            found |= TYPE_ALT_MAX
        if fences & TYPE_POLYGON:
            lat, lon, _ = self._position.position_geodetic()
            if self.shapes().breached(lat, lon):
                found |= TYPE_POLYGON
        return found

    def check(self, airborne: bool) -> bool:
        """A new breach is reported once (and True returned if it must be acted on); a
        cleared one is said. `airborne`: armed and not on the ground."""
        now = self._breaches_now()
        new, cleared = now & ~self.breaches, self.breaches & ~now
        self.breaches = now
        if cleared:
            self._say(f"{fence_names(cleared)} breach cleared", M.MAV_SEVERITY_NOTICE)
        if not new or not airborne:
            return False
        self._say(f"{fence_names(new)} breached", M.MAV_SEVERITY_NOTICE)
        return int(self._param("FENCE_ACTION")) != 0
