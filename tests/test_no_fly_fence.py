"""No-fly zones as exclusion fences: the GCS uploads them with the mission protocol
(MISSION_TYPE_FENCE) and reads them back, and the simulated ArduCopter enforces them with
AC_Fence's words and action.

The upload runs over real MAVLink bytes on loopback TCP to the simulator's fence store; the
breaches run on a manual clock through the direct link (real bytes, no socket); one
embedded `gcs plan` run flies the route round the zones with the fence on.
"""

from __future__ import annotations

import time
from dataclasses import replace

import pytest
from shapely.geometry import Point

from gcs.mavlink.autopilot import Autopilot
from gcs.mavlink.link import MavLink
from gcs.mavlink.vehicle import Vehicle
from gcs.modules import fence
from gcs.plan.fence_plan import fence_polygon
from planner import no_fly
from planner.geo import enu2_to_latlon, latlon_to_enu2
from planner.scenario import NoFlyZone
from tests.support.events import read_events
from tests.support.gcs_runs import check_complete_run, run_gcs
from tests.support.incidents import small_incident, write_yaml
from tests.support.sim_drone_kit import M, SimBench, small_scenario
from vehicles_sim.drone_fleet import DroneFleet

SPEEDUP = 20.0
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
FENCE = M.MAV_MISSION_TYPE_FENCE
# small_scenario: region +-50 m, the drone starts at [-40, -40]; a fence margin of 20 m.
BLOCK = NoFlyZone(name="block", polygon_enu=[(-10, -10), (10, -10), (10, 10), (-10, 10)])
POND = NoFlyZone(name="pond", center_enu=(30, -30), radius_m=8)


def _scenario():
    return small_scenario().model_copy(update={"no_fly": [BLOCK, POND]})


def _tuples(items):
    return [(it.frame, it.command, it.param1, it.param2, it.param3, it.param4, it.x, it.y,
             it.z) for it in items]


def test_the_fence_items_are_the_inclusion_polygon_then_each_zone():
    scenario = _scenario()
    items = fence.fence_items(fence_polygon(scenario), no_fly.zones(scenario))
    assert [it.command for it in items] == [
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 4 + [
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION] * 4 + [
        M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION]
    assert [it.seq for it in items] == list(range(9))
    assert [it.param1 for it in items] == [4.0] * 8 + [8.0]  # vertex counts, the radius
    assert all(it.mission_type == FENCE for it in items)
    lat, lon = enu2_to_latlon((30, -30), scenario.origin)
    assert (items[-1].x, items[-1].y) == (round(lat * 1e7), round(lon * 1e7))
    # The read-back check sees a changed radius or vertex, and allows degE7 rounding.
    assert fence.verify(items, items) == []
    assert fence.verify(items, [*items[:-1], replace(items[-1], param1=12.0)]) == [
        "fence item 8: radius 12 m, uploaded 8 m"]
    moved = replace(items[5], x=items[5].x + 50)
    assert fence.verify(items, [*items[:5], moved, *items[6:]])[0].startswith(
        "fence item 5: vertex")


def test_the_gcs_uploads_the_exclusion_fence_and_reads_it_back_over_tcp():
    scenario = _scenario()
    with DroneFleet(scenario, speedup=SPEEDUP, base_port=0, gps_fix_delay_s=1.0) as fleet:
        _, sysid, url = fleet.endpoints[0]
        link = MavLink.open(url)
        try:
            deadline = time.monotonic() + 10
            while not link.vehicles():
                assert time.monotonic() < deadline, "no HEARTBEAT"
                time.sleep(0.05)
            outcome = fence.install(Vehicle(link, sysid, 1, Autopilot.ARDUPILOT), scenario)
            assert outcome.error is None
            assert outcome.params["FENCE_ENABLE"] == 1.0 and outcome.params["FENCE_TYPE"] == 5
            stored = fleet.drones[0].missions.fence
            expected = fence.fence_items(fence_polygon(scenario), no_fly.zones(scenario))
            assert _tuples(stored) == _tuples(expected)  # the simulator's own store
            report = outcome.as_dict()
            assert [z["name"] for z in report["exclusions"]] == ["block", "pond"]
            assert report["items"] == 9
        finally:
            link.close()


def _point(scenario, east: float, north: float) -> tuple[int, int]:
    lat, lon = enu2_to_latlon((east, north), scenario.origin)
    return round(lat * 1e7), round(lon * 1e7)


@pytest.mark.parametrize(("target", "zone"), [((30.0, 30.0), "block"),
                                              ((40.0, -20.0), "pond")])
def test_flying_through_a_zone_breaches_the_polygon_fence_and_returns(target, zone):
    # Straight from the start [-40, -40] through the zone, as a mission that ignored the
    # route would fly: AC_Fence counts exclusion zones as the polygon fence.
    scenario = _scenario()
    items = fence.fence_items(fence_polygon(scenario), no_fly.zones(scenario))
    mission = [
        (REL, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, 0),
        (REL, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10),
        (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1, 8, -1, 0, 0, 0, 0),
        (REL, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, *_point(scenario, *target), 10),
        (M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0),
    ]
    with SimBench(scenario, speedup=SPEEDUP, gps_fix_delay_s=1.0) as bench:
        gcs = bench.gcs()
        try:
            gcs.recv("HEARTBEAT")
            assert gcs.upload(_tuples(items), mission_type=FENCE).type == (
                M.MAV_MISSION_ACCEPTED)
            back = gcs.download(mission_type=FENCE)
            assert [(m.command, m.param1, m.x, m.y) for m in back] == [
                (it.command, it.param1, it.x, it.y) for it in items]
            for name, value in (("FENCE_TYPE", 5), ("FENCE_ACTION", 1), ("FENCE_ENABLE", 1)):
                gcs.mav.param_set_send(gcs.target, 1, name.encode(), value,
                                       M.MAV_PARAM_TYPE_REAL32)
                gcs.recv("PARAM_VALUE", 3.0, lambda m, n=name: m.param_id == n)
            assert gcs.upload(mission).type == M.MAV_MISSION_ACCEPTED
            gcs.arm_when_ready()
            assert gcs.set_mode(4).result == M.MAV_RESULT_ACCEPTED
            assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0).result == M.MAV_RESULT_ACCEPTED
            breach = gcs.recv("STATUSTEXT", 20.0, lambda m: "breached" in m.text)
            assert breach.text == "Polygon fence breached"
            assert breach.severity == M.MAV_SEVERITY_NOTICE
            # The manual clock stands still between receives: where the drone is now is
            # where it breached, at the zone's edge (8 m/s, a 0.1 s step at most).
            lat, lon, _ = bench.drones[0].position.position_geodetic()
            zone_shape = next(z for z in no_fly.zones(scenario) if z.name == zone)
            here = Point(latlon_to_enu2(lat, lon, scenario.origin))
            assert zone_shape.grown(1.0).contains(here)
            assert not zone_shape.grown(-1.0).contains(here)
            gcs.recv("HEARTBEAT", 3.0, lambda m: m.custom_mode == 6)  # RTL
            gcs.recv("STATUSTEXT", 30.0, lambda m: m.text == "Polygon fence breach cleared")
            gcs.recv("STATUSTEXT", 30.0, lambda m: m.text == "Disarming motors")
        finally:
            gcs.close()



# slow: a whole mission at 40x in subprocesses, ~10 s
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_an_embedded_run_flies_round_the_school_with_the_exclusion_fence_on(tmp_path):
    # The school lies across the straight line from the staging point to the drop
    # (tests/test_gcs_geo_export.py's dry run: 2 turns each way).
    school = {"name": "school", "polygon_enu": [[-30, -70], [0, -70], [0, -20], [-30, -20]]}
    tank = {"name": "tank farm", "center_enu": [40, 60], "radius_m": 20}
    # At 8 m/s the legs between the turns (the drone stops at each) are long enough to
    # cruise, so the cruise check has nothing to say: no warning at all.
    data = small_incident(incident="gcs-no-fly-e2e", no_fly=[school, tank])
    data["agents"][0]["speed_mps"] = 8
    scenario = write_yaml(tmp_path / "zones.yaml", data)
    proc = run_gcs(tmp_path, scenario, "--plan-out", str(tmp_path / "drop.plan"))
    report = check_complete_run(tmp_path, proc)
    events = read_events(tmp_path / "events.jsonl")
    (installed,) = [e for e in events if e["type"] == "fence_installed"]
    assert installed["exclusions"] == 2
    (vehicle,) = [v for v in report["vehicles"] if v["id"] == "drone-1"]
    assert [z["name"] for z in vehicle["fence"]["exclusions"]] == ["school", "tank farm"]
    assert vehicle["fence"]["items"] == 4 + 4 + 1
    # ArduPilot's shape: home 0, take-off 1, speed 2, turns 3-4, drop 5, release 6,
    # turns 7-8, RTL 9: every turn reached, and never a breach on the way.
    reached = {e["seq"] for e in events if e["type"] == "waypoint_reached"}
    assert {3, 4, 5, 7, 8} <= reached
    texts = [e["text"] for e in events if e["type"] == "statustext"]
    assert not [t for t in texts if "fence" in t.lower()], texts
    (drop,) = report["drops"]
    assert len(drop["planned"]["route_enu"]) == 2
    assert not [e for e in events if e["type"] == "warning"]
