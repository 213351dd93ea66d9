"""AUTO missions and the gripper of the simulated drone, observed as a GCS sees them.

The vehicle's behaviour runs on a manual clock with no sockets (SimBench); one sortie
(the GCS leaving and coming back) runs end to end over TCP in real time."""

from __future__ import annotations

import math
import threading
import time

import pytest

from planner.geo import enu2_to_latlon
from tests.support.sim_drone_kit import DirectGcs, Gcs, M, SimBench, small_scenario
from vehicles_sim.direct_link import MAX_STEP_S
from vehicles_sim.drone_fleet import DroneFleet, DropReport

SPEEDUP = 20.0
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
GRIPPER_LINES = ("Gripper load releasing", "Gripper Released", "Gripper load released",
                 "Gripper: no load to release")


def _point(scenario, east: float, north: float) -> tuple[int, int]:
    lat, lon = enu2_to_latlon((east, north), scenario.origin)
    return int(lat * 1e7), int(lon * 1e7)


def _mission(scenario) -> list[tuple]:
    ax, ay = _point(scenario, 0.0, -40.0)
    bx, by = _point(scenario, 0.0, 0.0)
    return [
        (REL, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, 0),
        (REL, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10),
        (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 1, 8, -1, 0, 0, 0, 0),
        (REL, M.MAV_CMD_NAV_WAYPOINT, 1, 0, 0, 0, ax, ay, 10),
        (M.MAV_FRAME_MISSION, M.MAV_CMD_DO_GRIPPER, 1, M.GRIPPER_ACTION_RELEASE, 0, 0, 0, 0, 0),
        (REL, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, bx, by, 10),
        (M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0),
    ]


class Drops:
    def __init__(self) -> None:
        self.reports: list[DropReport] = []
        self.lock = threading.Lock()

    def __call__(self, report: DropReport) -> None:
        with self.lock:
            self.reports.append(report)


def _fly(gcs: Gcs | DirectGcs, mission: list[tuple], timeout: float = 15.0) -> list:
    """Upload, arm in GUIDED, MISSION_START; returns every message until the mission ends."""
    assert gcs.upload(mission).type == M.MAV_MISSION_ACCEPTED
    gcs.arm_when_ready()  # in STABILIZE, once the EKF uses GPS
    assert gcs.set_mode(4).result == M.MAV_RESULT_ACCEPTED
    assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0).result == M.MAV_RESULT_ACCEPTED
    start = len(gcs.seen)
    gcs.recv("MISSION_CURRENT", timeout,
             lambda m: m.seq == 0 and m.mission_state == M.MISSION_STATE_COMPLETE)
    return gcs.seen[start:]


def test_auto_mission_reports_like_arducopter():
    scenario = small_scenario()
    drops = Drops()
    with SimBench(scenario, speedup=SPEEDUP, gps_fix_delay_s=1.0, on_drop=drops) as bench:
        gcs = bench.gcs()
        try:
            gcs.recv("HEARTBEAT")
            gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, 200_000)
            seen = _fly(gcs, _mission(scenario))
        finally:
            gcs.close()
    reached = [m.seq for m in seen if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [1, 3, 5, 6]  # NAV items only, RTL after landing
    currents = [m.seq for m in seen if m.get_type() == "MISSION_CURRENT"]
    assert 2 not in currents and 4 not in currents  # DO items are skipped
    assert currents[-1] == 0
    order = [(m.get_type(), getattr(m, "seq", None), getattr(m, "text", None)) for m in seen
             if m.get_type() in ("MISSION_ITEM_REACHED", "STATUSTEXT")]
    i_rtl = order.index(("MISSION_ITEM_REACHED", 6, None))
    assert order[i_rtl + 1] == ("STATUSTEXT", None, "Disarming motors")
    texts = [m.text for m in seen if m.get_type() == "STATUSTEXT" and m.text in GRIPPER_LINES]
    assert texts == ["Gripper load releasing", "Gripper Released", "Gripper load released"]
    speeds = [m.groundspeed for m in seen if m.get_type() == "VFR_HUD"]
    assert max(speeds) == pytest.approx(8.0, abs=0.05)  # DO_CHANGE_SPEED, not WPNAV_SPEED
    assert len(drops.reports) == 1
    drop = drops.reports[0]
    assert (drop.drone_id, drop.sysid, drop.sensor_id) == ("drone-1", 1, "sensor-1")
    # Released at waypoint A (0, -40) after its 1 s hold; it moves on during the 0.5 s, so
    # the load lands ahead of where it left the drone (thrown along the track).
    assert drop.release_enu[0] == pytest.approx(0.0, abs=2.5)
    assert drop.release_enu[1] == pytest.approx(-40.0, abs=2.5)
    assert math.dist(drop.enu, drop.release_enu) > 0.5
    assert drop.alt_m == pytest.approx(10.0, abs=0.3)
    lat, lon = enu2_to_latlon(drop.enu, scenario.origin)
    assert (drop.lat, drop.lon) == pytest.approx((lat, lon), abs=1e-9)


def test_empty_gripper_is_reported_and_drops_nothing():
    scenario = small_scenario(payload=False)
    drops = Drops()
    with SimBench(scenario, speedup=SPEEDUP, gps_fix_delay_s=1.0, on_drop=drops) as bench:
        gcs = bench.gcs()
        try:
            gcs.recv("HEARTBEAT")
            ack = gcs.command(M.MAV_CMD_DO_GRIPPER, 1, M.GRIPPER_ACTION_RELEASE)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            empty = gcs.recv("STATUSTEXT",
                             condition=lambda m: m.text == "Gripper: no load to release")
            assert empty.severity == M.MAV_SEVERITY_WARNING  # stands out on a console
            seen = _fly(gcs, _mission(scenario))
        finally:
            gcs.close()
    texts = [m.text for m in seen if m.get_type() == "STATUSTEXT" and m.text in GRIPPER_LINES]
    # ArduCopter's mission line is printed anyway; the gripper's own lines are not.
    assert "Gripper Released" in texts
    assert "Gripper load released" not in texts
    assert drops.reports == []


def test_direct_release_drops_once_and_a_second_release_is_empty():
    scenario = small_scenario()
    drops = Drops()
    with SimBench(scenario, speedup=SPEEDUP, gps_fix_delay_s=1.0, on_drop=drops) as bench:
        gcs = bench.gcs()
        try:
            gcs.recv("HEARTBEAT")
            assert gcs.command(M.MAV_CMD_DO_GRIPPER, 1, 0).result == M.MAV_RESULT_ACCEPTED
            t0 = bench.clock.now()
            gcs.recv("STATUSTEXT", condition=lambda m: m.text == "Gripper load releasing")
            gcs.recv("STATUSTEXT", condition=lambda m: m.text == "Gripper load released")
            # 0.5 s of vehicle time, seen at the first update after it (steps <= 0.1 s)
            assert 0.5 <= bench.clock.now() - t0 <= 0.5 + MAX_STEP_S
            gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW)
            assert gcs.recv("SERVO_OUTPUT_RAW").servo9_raw == 1100  # GRIP_RELEASE
            assert gcs.command(M.MAV_CMD_DO_GRIPPER, 1, 0).result == M.MAV_RESULT_ACCEPTED
            gcs.recv("STATUSTEXT", condition=lambda m: m.text == "Gripper: no load to release")
            gcs.collect(0.2)
        finally:
            gcs.close()
    assert len(drops.reports) == 1
    assert drops.reports[0].enu == pytest.approx((-40.0, -40.0))
    assert drops.reports[0].alt_m == 0.0


def test_loiter_time_and_land_items_and_the_climb_rate():
    scenario = small_scenario()
    px, py = _point(scenario, -20.0, -40.0)
    mission = [
        (REL, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0, 0, 0),
        (REL, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 15),
        (REL, M.MAV_CMD_NAV_LOITER_TIME, 3, 0, 0, 0, px, py, 15),
        (REL, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0),
    ]
    with SimBench(scenario, speedup=SPEEDUP, gps_fix_delay_s=1.0) as bench:
        gcs = bench.gcs()
        try:
            gcs.recv("HEARTBEAT")
            gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, 100_000)
            gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                        100_000)
            seen = _fly(gcs, mission)
            gcs.collect(0.1)
            landed = gcs.recv("GLOBAL_POSITION_INT")
        finally:
            gcs.close()
    assert [m.seq for m in seen if m.get_type() == "MISSION_ITEM_REACHED"] == [1, 2, 3]
    climbs = [m.climb for m in seen if m.get_type() == "VFR_HUD"]
    assert max(climbs) == pytest.approx(scenario.flight.climb_mps, abs=0.05)
    assert min(climbs) == pytest.approx(-scenario.flight.descent_mps, abs=0.05)
    # The loiter: from arriving over the point until item 2 is reached takes 3 s.
    positions = [m for m in seen if m.get_type() == "GLOBAL_POSITION_INT"]
    arrived = next(m.time_boot_ms for m in positions
                   if abs(m.lat - px) < 5 and abs(m.lon - py) < 5)
    reached_at = next(m for m in positions if m.time_boot_ms >= arrived + 2900)
    assert abs(reached_at.lat - px) < 5 and abs(reached_at.lon - py) < 5
    assert landed.relative_alt == 0
    assert abs(landed.lat - px) < 5 and abs(landed.lon - py) < 5  # landed where it loitered
    texts = [m.text for m in seen if m.get_type() == "STATUSTEXT"]
    assert texts.index("Reached command #3") < texts.index("Disarming motors")


def test_the_mission_goes_on_while_the_gcs_is_away():
    scenario = small_scenario()
    drops = Drops()
    with DroneFleet(scenario, speedup=SPEEDUP, base_port=0, gps_fix_delay_s=1.0,
                    on_drop=drops) as fleet:
        url = fleet.endpoints[0][2]
        gcs = Gcs(url)
        try:
            gcs.recv("HEARTBEAT")
            assert gcs.upload(_mission(scenario)).type == M.MAV_MISSION_ACCEPTED
            gcs.arm_when_ready()
            gcs.set_mode(4)
            assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0).result == 0
        finally:
            gcs.close()  # the link is lost right after take-off
        time.sleep(1.5)  # 30 vehicle seconds without a GCS
        again = Gcs(url)
        try:
            again.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_MISSION_CURRENT,
                          200_000)
            done = again.recv("MISSION_CURRENT", 10.0,
                              lambda m: m.mission_state == M.MISSION_STATE_COMPLETE)
            assert done.seq == 0
            again.collect(0.1)  # heartbeats queued before the mission ended
            assert not again.recv("HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        finally:
            again.close()
    assert len(drops.reports) == 1  # released while nobody was listening
