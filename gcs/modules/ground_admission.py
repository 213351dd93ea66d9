"""Who may be in the ground layer: the scenario's robots, and a planned sensor once dropped.

Zenoh input is not believed on its word: a robot that is neither a scenario ground agent nor
a planned sensor is reported (`unknown_robot`) and given no goals unless the run accepts
unknown robots; a planned sensor robot is in the layer only once its drone's drop is
recorded, or, as the fallback evidence of a release whose STATUSTEXT lines were lost, once
its drone is airborne, has reached (or passed) its drop waypoint, and the sensor reports
itself within DROP_APPEAR_RADIUS_M of the planned drop point. Anything else is a
`rejected_release`.
"""

from __future__ import annotations

import math

from gcs.core.module import DroneTrack
from gcs.plan.air_plan import drop_waypoint_seq
from protocol.mission_item import MAV_CMD_NAV_PAYLOAD_PLACE

# How far from its planned drop point a sensor may first report itself and still count as
# released there: the drop error of a GPS-guided release plus the sensor's drive since.
DROP_APPEAR_RADIUS_M = 50.0


def release_refusal(track: DroneTrack, enu: tuple[float, float]) -> str | None:
    """Why a sensor robot at `enu` is not (yet) its drone's release, or None if it is."""
    with track.lock:
        machine = track.machine
        if machine.has_dropped:
            return None
        if not machine.airborne:
            return "drone_not_airborne"
        wp = drop_waypoint_seq(track.items)
        if wp is not None and track.items[wp].command == MAV_CMD_NAV_PAYLOAD_PLACE:
            # A place releases inside its item and reports it reached only after the climb
            # back: the item before it done is the drone on its way to the point.
            wp = max((it.seq for it in track.items if it.seq < wp and not it.is_do),
                     default=None)
        if wp is None or not machine.has_reached(wp):
            return "drop_waypoint_not_reached"
    assert track.drop is not None
    if math.dist(enu, track.drop.enu) > DROP_APPEAR_RADIUS_M:
        return "far_from_planned_drop"
    return None
