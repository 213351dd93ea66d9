"""Re-targeting a drone in flight: a new drop point, uploaded and verified like the first.

The rule (same on ArduPilot and PX4, and in the simulator): upload the whole drop mission
again with the new drop waypoint, read it back and verify it, then, if the drone is flying
toward the drop waypoint already, make it head for the new coordinates at once (_head_for):
ArduPilot takes MAV_CMD_DO_SET_MISSION_CURRENT (and restarts the current item after an
upload in AUTO anyway; vehicles_sim.mission_store/copter.auto.mission_changed does the
same); PX4 refuses that command as UNSUPPORTED but keeps its current index over the upload
and reloads the current item, which MISSION_CURRENT confirms (else MISSION_SET_CURRENT).
A drone still before the waypoint (taking off) just reads the new item when it gets there.
With no-fly zones, a drone already flying its route gets a new route from where it is, and
is sent to that route's first leg (the turns planned from its start may lie behind it).
A GUIDED reposition was not chosen: it leaves AUTO, so the mission's gripper item would not
run, and the drop evidence (MISSION_ITEM_REACHED of the waypoint) the drop checks use would
be lost.

The planned drop of a drone lives in one place, `DroneTrack.drop`: it is replaced here, and
DropWatch's release radius and the ground-layer admission of its sensor read it from there.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from gcs.core.module import DroneTrack
from gcs.mavlink import commands, mission
from gcs.mavlink.autopilot import Autopilot
from gcs.plan.air_plan import (
    PlannedDrop,
    drop_waypoint_seq,
    first_leg_seq,
    mission_items,
    place_drop,
)
from planner.geo import enu2_to_latlon, latlon_to_enu2
from protocol.mavlink import mavlink


class RetargetError(RuntimeError):
    """The new mission could not be put on board; the drone keeps its old drop point."""


def too_late(track: DroneTrack) -> str | None:
    """Why `track` can no longer be re-targeted (None: it can)."""
    with track.lock:
        m = track.machine
        if m.has_dropped or m.lost or m.aborted:
            return "dropped, lost or aborted"
        wp = drop_waypoint_seq(track.items)
        if wp is None:
            return "no drop waypoint"
        if m.has_reached(wp):
            return "at its drop point already"
    return None


@dataclasses.dataclass(frozen=True)
class Retargeted:
    drop: PlannedDrop
    heading: str  # how the drone was made to head for the new point
    warning: str | None = None  # it may not be heading there yet (the mission is on board)


CURRENT_CONFIRM_S = 3.0  # vehicle seconds for MISSION_CURRENT to show the drop waypoint
MIN_CONFIRM_WALL_S = 1.0


def retarget(track: DroneTrack, enu: tuple[float, float], scenario: Any,
             drift: tuple[float, float] | None = None) -> Retargeted:
    """Put the drop mission with its waypoint at `enu` on board, verified; replace
    track.drop and track.items. RetargetError (the old plan stays) when the new mission
    is not on board; once it is, the plan is the new one whatever follows. `drift`: a
    release's new fall drift (its point upwind of `enu` moves with it)."""
    assert track.drop is not None
    v = track.vehicle
    # Where it was heading before the upload: an autopilot may reset its index on one.
    state = v.state()
    current = state.mission_current if state is not None else None
    here = _on_its_way(track, state, scenario)
    refused: tuple[type[Exception], ...] = ()
    if getattr(scenario, "no_fly", None):
        from planner.no_fly import NoFlyError  # shapely: only for scenarios with zones

        refused = (NoFlyError,)
    try:  # a goal in a no-fly zone moves out of it, and the route goes round them
        enu, note = place_drop(scenario, track.drop.drone_id, enu)
        lat, lon = enu2_to_latlon(enu, scenario.origin)
        new = dataclasses.replace(track.drop, enu=(float(enu[0]), float(enu[1])), lat=lat,
                                  lon=lon, no_fly_note=note,
                                  drift=track.drop.drift if drift is None else drift)
        items = mission_items(new, scenario, v.autopilot, track.home_alt_m, track.home_latlon,
                              route_from=here)
    except refused as exc:
        raise RetargetError(str(exc)) from None
    try:
        v.mission.upload(items)
        problems = v.mission.verify(items, v.mission.download())
        if problems:
            raise RetargetError(f"the new mission read back differs: {problems[0]}")
    except (mission.MissionError, commands.CommandError) as exc:
        raise RetargetError(str(exc)) from None
    wp = drop_waypoint_seq(items)
    with track.lock:
        track.drop = new
        track.items = items
    if here is not None:  # flying the route: on to the new route's first leg from here
        wp = first_leg_seq(items)
    elif wp is None or current is None or current < wp:
        return Retargeted(new, "not needed: the drone reads the new waypoint when it gets there")
    assert wp is not None
    heading, warning = _head_for(v, wp)
    return Retargeted(new, heading, warning)


def _on_its_way(track: DroneTrack, state: Any, scenario: Any) -> tuple[float, float] | None:
    """Where (ENU) a drone flying its legs to the drop is, when the scenario has no-fly
    zones: its new route round them starts there, since the turns planned from its start
    may lie behind it. None otherwise (no zones, no position, or still taking off)."""
    if not getattr(scenario, "no_fly", None) or state is None or state.position is None:
        return None
    leg = first_leg_seq(track.items)
    if leg is None or state.mission_current is None or state.mission_current < leg:
        return None
    return latlon_to_enu2(state.position.lat, state.position.lon, scenario.origin)


def _head_for(v: Any, wp: int) -> tuple[str, str | None]:
    """Make a drone already flying to its drop waypoint fly to the new one now.

    ArduPilot: MAV_CMD_DO_SET_MISSION_CURRENT (it also restarts the current item after an
    upload in AUTO). PX4 answers that command UNSUPPORTED (seen on PX4 SITL, main of
    2025-02): it keeps its current index over an upload that marks no item current and
    reloads the current item while the mission runs, so MISSION_CURRENT showing the
    waypoint is the confirmation; if it does not, the MISSION_SET_CURRENT message (which
    PX4 handles) sets it. The same fallback serves any autopilot that refuses the command.
    Returns (how, warning or None)."""
    if v.autopilot != Autopilot.PX4:
        ack = commands.command_long(v.link, v.sysid, v.compid,
                                    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, [float(wp)])
        if ack.accepted:
            return "DO_SET_MISSION_CURRENT", None
        first = f"DO_SET_MISSION_CURRENT {wp}: {ack.name}"
    else:
        first = None
    wall = max(MIN_CONFIRM_WALL_S, CURRENT_CONFIRM_S / max(v.clock_rate(), 1e-3))
    if _current_shows(v, wp, wall):
        return (f"{first}; MISSION_CURRENT shows waypoint {wp}" if first else
                f"kept over the upload (MISSION_CURRENT shows waypoint {wp})"), None
    v.link.send(mavlink.MAVLink_mission_set_current_message(v.sysid, v.compid, wp))
    if _current_shows(v, wp, wall):
        return ", ".join(x for x in (first, f"MISSION_SET_CURRENT {wp}") if x), None
    return "none", (f"{first + '; ' if first else ''}MISSION_SET_CURRENT {wp} not confirmed "
                    "by MISSION_CURRENT: the new mission is on board, the drone may still "
                    "be flying to the old point")


def _current_shows(v: Any, wp: int, wall_s: float) -> bool:
    """A MISSION_CURRENT sent after now shows `wp` (not the state from before the upload)."""
    return v.link.wait_for(v.sysid, "MISSION_CURRENT", lambda m: m.seq == wp,
                           timeout=wall_s, compid=v.compid) is not None
