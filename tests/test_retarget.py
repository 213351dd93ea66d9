"""Re-targeting a drone already flying to its drop waypoint, on a PX4-like vehicle over real
MAVLink (UDP loopback).

PX4 (SITL, main of 2025-02) answers MAV_CMD_DO_SET_MISSION_CURRENT with UNSUPPORTED; it keeps
its current index over an upload and reloads the current item, so the re-target needs no
set-current there (MISSION_CURRENT confirms it). A vehicle that resets its index on an
upload gets the MISSION_SET_CURRENT message. Either way the new point is flown to, and the
track's plan is the new one from the verified upload on.
"""

from __future__ import annotations

import dataclasses
import math
import time

import pytest
from shapely.geometry import LineString

from gcs.core.module import DroneTrack
from gcs.mavlink.autopilot import Autopilot
from gcs.mavlink.link import MavLink
from gcs.mavlink.vehicle import Vehicle
from gcs.modules.retarget import retarget
from gcs.plan.air_plan import (
    PlannedDrop,
    drop_route,
    drop_waypoint_seq,
    first_leg_seq,
    mission_items,
)
from planner import no_fly
from planner.geo import enu2_to_latlon, latlon_to_enu2
from planner.scenario import NoFlyZone, from_dict
from tests.support.px4_like_vehicle import Px4LikeVehicle, mavlink

SCENARIO = from_dict({
    "name": "re-target", "incident": "retarget-unit",
    "origin": {"lat": 27.3380, "lon": -82.5280, "alt_m": 5.0},
    "region": {"xmin": -300, "xmax": 300, "ymin": -300, "ymax": 300},
    "importance": {"kind": "plume", "spill": [150.0, 0.0], "sigma_x": 20, "sigma_y": 90,
                   "wind": {"k": 0.1, "y0": 0}},
    "staging": [0, 0],
    "agents": [{"id": "drone-1", "type": "drone", "speed_mps": 4, "sysid": 1,
                "altitude_m": 10, "payload": {"id": "sensor-1", "speed_mps": 2}},
               {"id": "ugv-1", "type": "ground_robot", "speed_mps": 2}],
})
OLD, NEW = (200.0, 0.0), (0.0, 200.0)


class _ResetsOnUpload(Px4LikeVehicle):
    """An autopilot that stops a changed mission at its first item until it is told where to
    go on (a set-current)."""

    def _on_mission_item_int(self, msg, gcs):  # type: ignore[no-untyped-def]
        running = self._running
        super()._on_mission_item_int(msg, gcs)
        if self._upload is None and self._upload_type == 0 and running:
            self._current, self._running = 0, False

    def _on_mission_set_current(self, msg, gcs):  # type: ignore[no-untyped-def]
        self._running = True
        super()._on_mission_set_current(msg, gcs)


def _drop(enu: tuple[float, float]) -> PlannedDrop:
    lat, lon = enu2_to_latlon(enu, SCENARIO.origin)
    return PlannedDrop("drone-1", 1, "sensor-1", 2.0, 1.0, enu, lat, lon, 10.0, 4.0)


def _fly_to_drop(cls: type[Px4LikeVehicle]):  # noqa: ANN202
    link = MavLink.open("udpin:127.0.0.1:0")
    v = cls(f"udpout:127.0.0.1:{link.local_address[1]}", home=(27.3380, -82.5280, 5.0),
            speedup=20, cruise_mps=4.0).start()
    link.wait_vehicle(1, timeout=3.0)
    vehicle = Vehicle(link, 1, 1, Autopilot.PX4)
    vehicle.commands.request_streams()
    track = DroneTrack(SCENARIO.drones[0], _drop(OLD), vehicle)
    lat, lon, alt = vehicle.commands.home_position()
    track.home_alt_m, track.home_latlon = alt, (lat, lon)
    track.items = mission_items(track.drop, SCENARIO, Autopilot.PX4, alt, (lat, lon))
    vehicle.mission.upload(track.items)
    vehicle.commands.start_mission()
    wp = drop_waypoint_seq(track.items)
    assert link.wait_for(1, "MISSION_CURRENT", lambda m: m.seq == wp, timeout=10.0)
    time.sleep(0.3)  # some way along the leg to the old point
    return link, v, vehicle, track, wp


def _flies_to(v: Px4LikeVehicle, enu: tuple[float, float], timeout: float) -> float:
    """The least distance (m) to `enu` the vehicle reaches within `timeout` (wall)."""
    best = math.inf
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and best > 1.0:
        lat, lon, _ = v.position()
        best = min(best, math.dist(latlon_to_enu2(lat, lon, SCENARIO.origin), enu))
        time.sleep(0.02)
    return best


@pytest.mark.parametrize(("cls", "heading"), [
    (Px4LikeVehicle, "kept over the upload"),
    (_ResetsOnUpload, "MISSION_SET_CURRENT"),
])
def test_a_drone_on_its_drop_leg_turns_to_the_new_point(cls, heading):
    link, v, vehicle, track, wp = _fly_to_drop(cls)
    try:
        done = retarget(track, NEW, SCENARIO)
        assert heading in done.heading and done.warning is None
        assert track.drop.enu == NEW and track.items[wp].x == round(done.drop.lat * 1e7)
        # Never the command PX4 refuses.
        sent = [m for m in list(v.received) if m.get_type() == "COMMAND_LONG"]
        assert all(m.command != mavlink.MAV_CMD_DO_SET_MISSION_CURRENT for m in sent)
        assert (v.set_current_messages == 1) == (cls is _ResetsOnUpload)
        assert _flies_to(v, NEW, timeout=10.0) < 1.0
        # The take-off item was built on the vehicle's home (here the origin).
        takeoff = vehicle.mission.download()[0]
        assert takeoff.command == mavlink.MAV_CMD_NAV_TAKEOFF
        assert (takeoff.x, takeoff.y) == (round(27.3380 * 1e7), round(-82.5280 * 1e7))
    finally:
        v.close()
        link.close()


def test_a_drone_re_targeted_across_a_no_fly_zone_flies_round_it_from_where_it_is():
    # The school lies across the way north to the new point. From the drone's start the
    # short way round is west of it; from where the drone is (60 m east, flying to the old
    # point) it is east: the new route starts there, not behind the drone.
    zone = NoFlyZone(name="school", polygon_enu=[(-10, 80), (30, 80), (30, 120), (-10, 120)])
    scenario = SCENARIO.model_copy(update={"no_fly": [zone]})
    school = no_fly.zones(scenario)[0].shape()
    link, v, vehicle, track, wp = _fly_to_drop(Px4LikeVehicle)
    try:
        deadline = time.monotonic() + 10.0
        while latlon_to_enu2(*v.position()[:2], scenario.origin)[0] < 60.0:
            assert time.monotonic() < deadline, "the drone never got 60 m east"
            time.sleep(0.02)
        from_start = drop_route(dataclasses.replace(track.drop, enu=NEW), scenario).out
        assert from_start[0][0] < -10.0  # west of the school
        done = retarget(track, NEW, scenario)
        assert done.warning is None
        new_wp = drop_waypoint_seq(track.items)
        assert new_wp is not None and new_wp > wp  # turns before the new drop waypoint
        first = track.items[first_leg_seq(track.items)]
        assert latlon_to_enu2(first.lat, first.lon, scenario.origin)[0] > 30.0  # east of it
        flown: list[tuple[float, float]] = []
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            lat, lon, _ = v.position()
            flown.append(latlon_to_enu2(lat, lon, scenario.origin))
            if math.dist(flown[-1], NEW) < 1.0:
                break
            time.sleep(0.02)
        assert math.dist(flown[-1], NEW) < 1.0, flown[-1]
        clearance = LineString(flown).distance(school)
        assert clearance >= 0.9 * scenario.flight.no_fly_margin_m, clearance
    finally:
        v.close()
        link.close()
