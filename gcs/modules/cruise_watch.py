"""Each drone's cruise speed as flown, beside the plan's: `vehicles[].cruise_mps` in the report.

Flown is the median ground speed (GLOBAL_POSITION_INT vx, vy, as the gate let them through)
on the longest leg from the take-off item to the drop waypoint (the whole way without turns;
a route round no-fly zones stops at each turn, which is not cruise), while not held by the
operator. A place ends the leg where the drone arrives over the point: the first item at
the drop waypoint's position (PX4's cruise waypoint before its descent), and for ArduPilot's
NAV_PAYLOAD_PLACE (reached only after its descent and climb) the drone within ARRIVED_M of
the point. The planned drop times assume the planned speed: a drone more than SHORT_FRACTION
short of it gets a warning (an airframe slower than the scenario says, or a speed an
autopilot reset, as ArduCopter does on re-entering AUTO).
"""

from __future__ import annotations

import math
import statistics
from typing import Any

from gcs.core.module import DroneTrack, RunModule
from gcs.modules.operator import planned_cruise_mps
from gcs.plan.air_plan import drop_waypoint_seq
from protocol.mission_item import MAV_CMD_NAV_PAYLOAD_PLACE, MAV_CMD_NAV_TAKEOFF

SHORT_FRACTION = 0.15
MIN_SAMPLES = 4  # fewer (a leg of a second) say nothing about the cruise
ARRIVED_M = 3.0
_M_PER_DEG = 111_320.0


def _longest_leg(items: Any, takeoff: int, drop: int) -> tuple[int, int]:
    """The seqs of the longest leg between consecutive navigation items from the take-off to
    the drop waypoint (the first of equals)."""
    navs = [it for it in items if takeoff <= it.seq <= drop and not it.is_do]

    def length(a: Any, b: Any) -> float:
        north = (b.x - a.x) * 0.011131884502145034  # metres per degE7 of latitude
        east = (b.y - a.y) * 0.011131884502145034 * math.cos(math.radians(a.x / 1e7))
        return math.hypot(north, east)

    legs = list(zip(navs, navs[1:], strict=False))
    if not legs:
        return (takeoff, drop)
    a, b = max(legs, key=lambda leg: length(*leg))
    return (a.seq, b.seq)


class CruiseWatch(RunModule):
    def __init__(self, ctx: Any) -> None:
        super().__init__(ctx)
        self._legs: dict[str, tuple[int, int] | None] = {}  # seqs of the longest leg's ends
        self._speeds: dict[str, list[float]] = {}
        self._arrived: set[str] = set()  # over a place point: the cruise is over

    def _leg(self, track: DroneTrack) -> tuple[int, int] | None:
        if track.name not in self._legs and track.items:
            takeoff = next((it.seq for it in track.items
                            if it.command == MAV_CMD_NAV_TAKEOFF), None)
            drop = drop_waypoint_seq(track.items)
            if drop is not None:  # the first item over the drop point ends the cruise
                at = track.items[drop]
                drop = next(it.seq for it in track.items
                            if it.is_nav and (it.x, it.y) == (at.x, at.y) and it.seq <= drop
                            and (takeoff is None or it.seq > takeoff))
            self._legs[track.name] = (None if takeoff is None or drop is None
                                      else _longest_leg(track.items, takeoff, drop))
        return self._legs.get(track.name)

    def on_message(self, track: DroneTrack, msg: Any) -> None:
        if msg.get_type() != "GLOBAL_POSITION_INT":
            return
        leg = self._leg(track)
        if leg is None:
            return
        m = track.machine
        if track.name in self._arrived or self._over_place(track, leg[1], msg):
            return
        if m.has_reached(leg[0]) and not m.has_reached(leg[1]) and not m.held:
            speed = (msg.vx ** 2 + msg.vy ** 2) ** 0.5 / 100.0
            self._speeds.setdefault(track.name, []).append(speed)

    def _over_place(self, track: DroneTrack, seq: int, msg: Any) -> bool:
        item = track.items[seq]
        if item.command != MAV_CMD_NAV_PAYLOAD_PLACE:
            return False
        north = (msg.lat / 1e7 - item.lat) * _M_PER_DEG
        east = (msg.lon / 1e7 - item.lon) * _M_PER_DEG * math.cos(math.radians(item.lat))
        if math.hypot(east, north) > ARRIVED_M:
            return False
        self._arrived.add(track.name)
        return True

    def flown_mps(self, name: str) -> float | None:
        speeds = self._speeds.get(name, [])
        return statistics.median(speeds) if len(speeds) >= MIN_SAMPLES else None

    def on_finish(self) -> None:
        for track in self.ctx.drones:
            entry = self.ctx.report.vehicle(track.name)
            if entry is None or self._leg(track) is None:
                continue
            planned = planned_cruise_mps(track)
            flown = self.flown_mps(track.name)
            entry["cruise_mps"] = {"planned": planned,
                                   "flown": None if flown is None else round(flown, 2)}
            if flown is not None and flown < (1.0 - SHORT_FRACTION) * planned:
                short = 100.0 * (1.0 - flown / planned)
                self.ctx.emit("warning", track.name, flown_mps=round(flown, 2),
                              planned_mps=planned,
                              message=f"{track.name} cruised at {flown:.1f} m/s, {short:.0f} % "
                                      f"short of the plan's {planned:g} m/s: its drop came "
                                      "later than planned (check the airframe's speed or "
                                      "the autopilot's WPNAV_SPEED)")
