"""Re-targeting a drone in flight: a new drop point, uploaded and verified like the first.

The rule (same on ArduPilot and PX4, and in the simulator): upload the whole drop mission
again with the new drop waypoint, read it back and verify it, then, if the drone is flying
toward the drop waypoint already, MAV_CMD_DO_SET_MISSION_CURRENT to that waypoint's seq so
it heads for the new coordinates at once. ArduPilot restarts the current item after an
upload in AUTO anyway (vehicles_sim.mission_store/_drone_auto.mission_changed does the
same); the explicit set-current covers PX4, which restarts a changed mission at its current
index only on request. A drone still before the waypoint (taking off) just reads the new item
when it gets there. A GUIDED reposition was not chosen: it leaves AUTO, so the mission's
gripper item would not run, and the drop evidence (MISSION_ITEM_REACHED of the waypoint) the
drop checks use would be lost.

The planned drop of a drone lives in one place, `DroneTrack.drop`: it is replaced here, and
DropWatch's release radius and the ground-layer admission of its sensor read it from there.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from gcs import commands, mission
from gcs.ground_admission import drop_waypoint_seq
from gcs.plan_drops import PlannedDrop, mission_items
from gcs.run_module import DroneTrack
from planner.geo import enu2_to_latlon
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


def retarget(track: DroneTrack, enu: tuple[float, float], scenario: Any) -> PlannedDrop:
    """Put the drop mission with its waypoint at `enu` on board, verified; replace
    track.drop and track.items. RetargetError (the old plan stays) otherwise."""
    assert track.drop is not None
    lat, lon = enu2_to_latlon(enu, scenario.origin)
    new = dataclasses.replace(track.drop, enu=(float(enu[0]), float(enu[1])), lat=lat, lon=lon)
    v = track.vehicle
    items = mission_items(new, scenario, v.autopilot, track.home_alt_m)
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
    state = v.state()
    current = state.mission_current if state is not None else None
    if wp is not None and current is not None and current >= wp:
        ack = commands.command_long(v.link, v.sysid, v.compid,
                                    mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, [float(wp)])
        if not ack.accepted:
            raise RetargetError(f"DO_SET_MISSION_CURRENT {wp}: {ack.name}")
    return new
