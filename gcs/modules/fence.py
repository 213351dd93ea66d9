"""A geofence on every drone: the incident region plus a margin, and a maximum altitude.

The inclusion polygon is the scenario region grown by `flight.fence_margin_m` on every side,
as WGS84 vertices; it goes up with the mission protocol as MAV_MISSION_TYPE_FENCE (one
MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION item per vertex, param1 = the vertex count, as
ArduPilot 4.0+ and PX4 both take it). The scenario's no-fly zones follow in the same list
as exclusion fences: a polygon as MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION items (param1 =
its vertex count), a circle as one MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION item (param1 = the
radius in metres). The whole list is read back and compared, and the fence is then switched
on with parameters, each set and read back (on ArduPilot FENCE_TYPE's polygon bit covers
the inclusion polygon and every exclusion zone alike: AC_PolyFence_loader::breached):

- ArduPilot (AC_Fence): FENCE_TYPE = 5 (bit 0 max altitude, bit 2 polygons; no circle round
  home, whose 300 m default would cut a large region), FENCE_ALT_MAX (m), FENCE_ACTION = 1
  (RTL or land), FENCE_ENABLE = 1;
- PX4 (geofence): GF_MAX_VER_DIST (m above home), GF_ACTION = 3 (return).

`GeoFence` is the run module that does it for each drone once its mission is verified; a
drone whose fence cannot be installed does not fly unless `--force fence`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from gcs.core.module import DroneTrack, RunModule
from gcs.errors import RunFailed
from gcs.mavlink import parameters as params
from gcs.mavlink.autopilot import Autopilot
from gcs.mavlink.link import LinkError
from gcs.mavlink.mission import MissionError, MissionItem
from gcs.plan.fence_plan import fence_polygon
from planner.scenario import Scenario
from protocol.mission_item import (
    MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
    MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_INT,
    MISSION_TYPE_FENCE,
)

if TYPE_CHECKING:
    from planner.no_fly import Zone

FENCE_TYPE_ALT_MAX = 1
FENCE_TYPE_POLYGON = 4
FENCE_ACTION_RTL = 1
PX4_GF_ACTION_RETURN = 3
VERTEX_TOLERANCE_DEG = 2e-7  # degE7 rounding on the way there and back
# ArduPilot before 4.5 stored a circle's radius in whole metres (CIRCLE_EXCLUSION_INT).
RADIUS_TOLERANCE_M = 1.0


def _fence_item(command: int, lat: float, lon: float, param1: float) -> MissionItem:
    return replace(MissionItem.at(0, MAV_FRAME_GLOBAL, command, lat, lon, 0.0, param1=param1),
                   mission_type=MISSION_TYPE_FENCE)


def fence_items(polygon: list[tuple[float, float]],
                zones: list[Zone] | tuple[Zone, ...] = ()) -> list[MissionItem]:
    """The inclusion polygon, then one exclusion fence per no-fly zone, numbered from 0."""
    n = len(polygon)
    items = [_fence_item(MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, lat, lon, float(n))
             for lat, lon in polygon]
    for zone in zones:
        if zone.center_latlon is not None:
            lat, lon = zone.center_latlon
            items.append(_fence_item(MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, lat, lon,
                                     float(zone.radius_m)))
            continue
        k = len(zone.vertices_latlon)
        items.extend(_fence_item(MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, lat, lon,
                                 float(k)) for lat, lon in zone.vertices_latlon)
    return [replace(item, seq=i) for i, item in enumerate(items)]


def verify(uploaded: list[MissionItem], downloaded: list[MissionItem]) -> list[str]:
    """Differences between the fence sent and the fence stored; [] when they match.
    A global frame may come back as its _INT twin (PX4 does that for missions)."""
    if len(uploaded) != len(downloaded):
        return [f"{len(uploaded)} fence items uploaded, {len(downloaded)} read back"]
    out: list[str] = []
    for up, down in zip(uploaded, downloaded, strict=True):
        problem = _item_difference(up, down)
        if problem:
            out.append(f"fence item {up.seq}: {problem}")
    return out


def _item_difference(up: MissionItem, down: MissionItem) -> str | None:
    if down.command != up.command:
        return f"command {down.command}, expected {up.command}"
    if down.frame not in (MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT):
        return f"frame {down.frame}"
    if up.command == MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION:
        if abs(down.param1 - up.param1) > RADIUS_TOLERANCE_M:
            return f"radius {down.param1:g} m, uploaded {up.param1:g} m"
    elif round(down.param1) != round(up.param1):
        return f"vertex count {down.param1:g}, uploaded {up.param1:g}"
    if (abs(down.lat - up.lat) > VERTEX_TOLERANCE_DEG
            or abs(down.lon - up.lon) > VERTEX_TOLERANCE_DEG):
        return (f"vertex {down.lat:.7f}, {down.lon:.7f}, "
                f"uploaded {up.lat:.7f}, {up.lon:.7f}")
    return None


def enable_params(autopilot: Autopilot, max_altitude_m: float) -> list[tuple[str, float]]:
    """The parameters that switch the fence on, in the order they are set."""
    if autopilot is Autopilot.ARDUPILOT:
        return [("FENCE_TYPE", float(FENCE_TYPE_ALT_MAX | FENCE_TYPE_POLYGON)),
                ("FENCE_ALT_MAX", float(max_altitude_m)),
                ("FENCE_ACTION", float(FENCE_ACTION_RTL)),
                ("FENCE_ENABLE", 1.0)]
    if autopilot is Autopilot.PX4:
        return [("GF_MAX_VER_DIST", float(max_altitude_m)),
                ("GF_ACTION", float(PX4_GF_ACTION_RETURN))]
    return []


@dataclass
class FenceOutcome:
    vertices: list[tuple[float, float]]
    max_altitude_m: float
    params: dict[str, float] = field(default_factory=dict)
    error: str | None = None
    exclusions: list[Zone] = field(default_factory=list)  # the no-fly zones, in upload order
    items: int = 0  # fence items uploaded and read back

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "polygon": [[round(a, 7), round(b, 7)] for a, b in self.vertices],
            "max_altitude_m": self.max_altitude_m, "params": dict(self.params),
            "installed": self.error is None, **({"error": self.error} if self.error else {})}
        if self.exclusions:
            out["exclusions"] = [z.as_dict() for z in self.exclusions]
            out["items"] = self.items
        return out


def install(vehicle: Any, scenario: Scenario) -> FenceOutcome:
    """Upload, read back, compare and enable the fence on one vehicle."""
    polygon = fence_polygon(scenario)
    ceiling = scenario.flight.max_altitude_m
    zones: list[Zone] = []
    if scenario.no_fly:
        from planner.no_fly import zones as no_fly_zones  # shapely: only with zones

        zones = no_fly_zones(scenario)
    items = fence_items(polygon, zones)
    outcome = FenceOutcome(polygon, ceiling, exclusions=zones, items=len(items))
    try:
        vehicle.mission.upload(items, mission_type=MISSION_TYPE_FENCE)
        back = vehicle.mission.download(mission_type=MISSION_TYPE_FENCE)
        problems = verify(items, back)
        if problems:
            outcome.error = f"the fence read back differs: {problems[0]}"
            return outcome
        for name, value in enable_params(vehicle.autopilot, ceiling):
            outcome.params[name] = params.set_param(
                vehicle.link, vehicle.sysid, vehicle.compid, name, value,
                autopilot=vehicle.autopilot)
    except (MissionError, params.ParamError, LinkError) as exc:
        outcome.error = str(exc)
    return outcome


class GeoFence(RunModule):
    """Puts the fence on each drone once its mission is verified (before pre-flight)."""

    def __init__(self, ctx: Any) -> None:
        super().__init__(ctx)
        self.outcomes: dict[str, FenceOutcome] = {}

    def on_prepared(self, track: DroneTrack) -> None:
        if track.resumed:
            return  # flying already (gcs plan --resume): nothing is sent to it
        ctx = self.ctx
        outcome = install(track.vehicle, ctx.scenario)
        self.outcomes[track.name] = outcome
        entry = ctx.report.vehicle(track.name)
        if entry is not None:
            entry["fence"] = outcome.as_dict()
        if outcome.error is None:
            ctx.emit("fence_installed", track.name, vertices=len(outcome.vertices),
                     max_altitude_m=outcome.max_altitude_m, params=outcome.params,
                     exclusions=len(outcome.exclusions))
            return
        forced = "fence" in ctx.options.force
        ctx.emit("fence_failed", track.name, message=outcome.error, forced=forced)
        if not forced:
            raise RunFailed(f"{track.name}: geofence not installed: {outcome.error} "
                            "(--force fence flies without it)")
