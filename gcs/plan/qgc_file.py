"""QGroundControl `.plan` files: a drone's mission as QGC saves and loads it.

Format (QGroundControl's "Plan" JSON, file version 1, mission version 2): `mission.items`
are `SimpleItem`s with the MAVLink `command`, `frame`, seven `params` (lat/lon in degrees,
altitude in metres; NaN written as null), `autoContinue` and `doJumpId`;
`plannedHomePosition` is [lat, lon, alt AMSL] and is not one of the items (QGC adds home
itself when it uploads to an ArduPilot).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from protocol.mission_item import (  # noqa: F401 - MAV_FRAME_MISSION re-exported (tests)
    MAV_CMD_NAV_LAST,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_MISSION,
)

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2

# QGC's AltitudeMode for items that carry an altitude in GLOBAL_RELATIVE_ALT.
_QGC_ALTITUDE_MODE_RELATIVE = 1
_QGC_ALTITUDE_MODE_ABSOLUTE = 2


@dataclass(frozen=True)
class PlanItem:
    """One mission item as QGC sees it: params are p1..p4, lat, lon, alt (None = unused)."""

    command: int
    frame: int
    params: tuple[float | None, ...]
    autocontinue: bool = True

    def __post_init__(self) -> None:
        if len(self.params) != 7:
            raise ValueError(f"a mission item has 7 params, got {len(self.params)}")


def _param(value: float | None) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def qgc_item(item: PlanItem, jump_id: int) -> dict[str, Any]:
    out: dict[str, Any] = {
        "autoContinue": bool(item.autocontinue),
        "command": int(item.command),
        "doJumpId": jump_id,
        "frame": int(item.frame),
        "params": [_param(p) for p in item.params],
        "type": "SimpleItem",
    }
    alt = _param(item.params[6])
    global_frame = item.frame in (MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL)
    if item.command < MAV_CMD_NAV_LAST and global_frame and alt is not None:
        relative = item.frame == MAV_FRAME_GLOBAL_RELATIVE_ALT
        out["Altitude"] = alt
        out["AltitudeMode"] = (
            _QGC_ALTITUDE_MODE_RELATIVE if relative else _QGC_ALTITUDE_MODE_ABSOLUTE
        )
        out["AMSLAltAboveTerrain"] = None
    return out


def plan_document(
    items: Sequence[PlanItem],
    home: tuple[float, float, float],
    *,
    firmware_type: int = MAV_AUTOPILOT_ARDUPILOTMEGA,
    vehicle_type: int = MAV_TYPE_QUADROTOR,
    cruise_speed: float = 15.0,
    hover_speed: float = 5.0,
    geofence: Sequence[tuple[float, float]] = (),
    no_fly: Sequence[Any] = (),
) -> dict[str, Any]:
    """The whole `.plan` object for one vehicle's mission; `geofence` is the inclusion
    polygon's (lat, lon) vertices (gcs.plan.fence_plan), as QGC's geoFence holds one;
    `no_fly` the scenario's zones (planner.no_fly.Zone), as QGC's exclusion polygons
    ("inclusion": false) and circles (center [lat, lon], radius in metres)."""
    polygons: list[dict[str, Any]] = []
    circles: list[dict[str, Any]] = []
    if geofence:
        polygons.append({"inclusion": True, "version": 1,
                         "polygon": [[float(a), float(b)] for a, b in geofence]})
    for zone in no_fly:
        if zone.center_latlon is not None:
            lat, lon = zone.center_latlon
            circles.append({"circle": {"center": [float(lat), float(lon)],
                                       "radius": float(zone.radius_m)},
                            "inclusion": False, "version": 1})
        else:
            polygons.append({"inclusion": False, "version": 1,
                             "polygon": [[float(a), float(b)] for a, b in zone.vertices_latlon]})
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "geoFence": {"circles": circles, "polygons": polygons, "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "version": 2,
            "firmwareType": int(firmware_type),
            "vehicleType": int(vehicle_type),
            "cruiseSpeed": float(cruise_speed),
            "hoverSpeed": float(hover_speed),
            "globalPlanAltitudeMode": _QGC_ALTITUDE_MODE_RELATIVE,
            "plannedHomePosition": [float(home[0]), float(home[1]), float(home[2])],
            "items": [qgc_item(it, jump_id=i + 1) for i, it in enumerate(items)],
        },
    }


def write_plan(path: Path, document: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(document, indent=4) + "\n", encoding="utf-8")


def plan_paths(path: Path, vehicle_ids: Sequence[str]) -> dict[str, Path]:
    """Where each vehicle's `.plan` goes: PATH itself for one drone, PATH-stem.<id>.plan else.

    A QGC plan holds one vehicle's mission, so a fleet gets one file per drone.
    """
    if len(vehicle_ids) == 1:
        return {vehicle_ids[0]: path}
    suffix = path.suffix or ".plan"
    return {vid: path.with_name(f"{path.stem}.{vid}{suffix}") for vid in vehicle_ids}


def from_mission_items(items: Sequence[Any], home_item: bool) -> list[PlanItem]:
    """gcs.mavlink.mission items as QGC holds them: without ArduPilot's home item 0 (QGC adds
    it)."""
    body = items[1:] if home_item else items
    return [
        PlanItem(
            it.command,
            it.frame,
            (it.param1, it.param2, it.param3, it.param4, it.lat, it.lon, it.z),
            bool(it.autocontinue),
        )
        for it in body
    ]


def delivery_note(drop: Any, scenario: Any) -> dict[str, Any]:
    """How the drone delivers, beside the items (QGC ignores keys it does not know): the
    method, the planned landing point and, for a release, the point upwind of it where the
    drone lets go and the fall drift it makes up for."""
    from planner.geo import enu2_to_latlon

    note: dict[str, Any] = {"method": drop.method, "planned": [drop.lat, drop.lon]}
    if drop.method == "place":
        note["max_descent_m"] = drop.max_descent_m
        note["release_height_m"] = drop.release_height_m
    else:
        lat, lon = enu2_to_latlon(drop.release_enu, scenario.origin)
        note["release"] = [lat, lon]
        note["upwind_offset_m"] = [round(-drop.drift[0], 3), round(-drop.drift[1], 3)]
    return note


def write_mission_plans(
    path: Path, scenario: Any, plan: Any, autopilots: dict[str, Any],
    home_alts: dict[str, float] | None = None,
) -> dict[str, Path]:
    """Each planned drone's drop mission as a `.plan` (see plan_paths), for the autopilot it
    flies with (ArduPilot when not known yet, as in a dry run), built on the vehicle's own
    home altitude where the mission was (`home_alts`, PX4's AMSL take-off)."""
    from gcs.mavlink.autopilot import Autopilot, rules
    from gcs.plan.air_plan import mission_items
    from gcs.plan.fence_plan import fence_polygon

    no_fly: list[Any] = []
    if getattr(scenario, "no_fly", None):
        from planner.no_fly import zones  # shapely: only for scenarios with zones

        no_fly = zones(scenario)
    firmware = {Autopilot.ARDUPILOT: MAV_AUTOPILOT_ARDUPILOTMEGA, Autopilot.PX4: MAV_AUTOPILOT_PX4}
    paths = plan_paths(path, [d.drone_id for d in plan.drops])
    for drop in plan.drops:
        autopilot = autopilots.get(drop.drone_id, Autopilot.ARDUPILOT)
        home_alt = (home_alts or {}).get(drop.drone_id)
        items = mission_items(drop, scenario, autopilot, home_alt)
        home = plan.homes[drop.drone_id]
        doc = plan_document(
            from_mission_items(items, rules(autopilot).home_item),
            (home.lat, home.lon, home.alt_m if home_alt is None else home_alt),
            firmware_type=firmware.get(autopilot, MAV_AUTOPILOT_ARDUPILOTMEGA),
            cruise_speed=drop.cruise_speed_mps,
            hover_speed=drop.cruise_speed_mps,  # a multicopter's mission speed in QGC
            geofence=fence_polygon(scenario),
            no_fly=no_fly,
        )
        doc["delivery"] = delivery_note(drop, scenario)
        write_plan(paths[drop.drone_id], doc)
    return paths
