"""gcs.mavlink.drop_detector: exactly one Drop per release, from what each autopilot really sends.

Unit cases run on messages packed to MAVLink 2 bytes and parsed back; the end-to-end cases fly
the PX4-like vehicle and the simulated ArduCopter over real sockets."""

from __future__ import annotations

import math
import time
from dataclasses import replace

import pytest

from gcs.mavlink import commands, mission
from gcs.mavlink.autopilot import Autopilot
from gcs.mavlink.drop_detector import DropDetector
from gcs.mavlink.link import MavLink, statustext
from planner import scenario as scenario_mod
from planner.geo import enu2_to_latlon
from protocol.mavlink import mavutil
from tests.support.px4_like_vehicle import Px4LikeVehicle
from vehicles_sim.drone_fleet import DroneFleet

mavlink = mavutil.mavlink
SCENARIO = "configs/sarasota.yaml"


def wire(msg, sysid: int = 1):
    """The message as a vehicle would send it: packed to bytes, parsed back."""
    buf = msg.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1))
    assert buf[0] == 0xFD
    return mavlink.MAVLink(None).parse_char(buf)


def text(s: str, sysid: int = 1):
    return wire(mavlink.MAVLink_statustext_message(6, s.encode(), 0, 0), sysid)


def position(boot_ms: int, lat: float, lon: float, alt: float, sysid: int = 1):
    return wire(mavlink.MAVLink_global_position_int_message(
        boot_ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 30000, 0, 0, 0, 0),
        sysid)


def feed_all(det: DropDetector, msgs) -> list:
    return [d for d in (det.feed(m) for m in msgs) if d is not None]


def test_ardupilot_releasing_then_released_is_one_drop_at_the_release_position():
    det = DropDetector(Autopilot.ARDUPILOT, gripper_seq=4)
    drops = feed_all(det, [
        position(60000, 27.3384, -82.5270, 35.0),
        text("Reached command #3"),
        text("Gripper load releasing"),
        text("Gripper Released"),
        position(60500, 27.3385, -82.5270, 35.0),
        text("Gripper load released"),
        wire(mavlink.MAVLink_mission_item_reached_message(5)),
    ])
    assert len(drops) == 1
    d = drops[0]
    assert (d.sysid, d.source, d.t_boot_s) == (1, "statustext", 60.0)
    assert (d.lat, d.lon, d.alt, d.relative_alt) == (27.3384, -82.527, 35.0, 30.0)


def test_gripper_released_alone_is_no_drop():
    det = DropDetector(Autopilot.ARDUPILOT, gripper_seq=4)
    assert feed_all(det, [text("Gripper Released"), text("Gripper: no load to release"),
                          text("Gripper Released")]) == []


def test_ardupilot_released_alone_counts_when_releasing_was_lost_and_repeats_do_not():
    det = DropDetector(Autopilot.ARDUPILOT)
    msgs = [position(1000, 1, 2, 3), text("Gripper load released"),
            position(1200, 1, 2, 3), text("Gripper load released"), text("Gripper load releasing")]
    assert len(feed_all(det, msgs)) == 1


def test_ardupilot_grab_then_a_second_release_is_a_second_drop():
    det = DropDetector(Autopilot.ARDUPILOT)
    msgs = [position(1000, 1, 2, 3), text("Gripper load releasing"), text("Gripper load released"),
            text("Gripper load grabbing"), text("Gripper load grabbed"),
            position(2000, 1, 2, 3), text("Gripper load releasing"), text("Gripper load released")]
    assert [d.t_boot_s for d in feed_all(det, msgs)] == [1.0, 2.0]


def test_px4_repeated_item_reached_is_one_drop():
    det = DropDetector(Autopilot.PX4, gripper_seq=3)
    reached = [wire(mavlink.MAVLink_mission_item_reached_message(s)) for s in (0, 1, 2)]
    repeats = [wire(mavlink.MAVLink_mission_item_reached_message(3)) for _ in range(10)]
    drops = feed_all(det, [position(5000, 1, 2, 3), *reached, *repeats, text("Landing detected\t"),
                           wire(mavlink.MAVLink_mission_item_reached_message(4))])
    assert len(drops) == 1 and drops[0].source == "mission_item_reached"


def test_trailing_tab_is_stripped_from_statustext():
    # PX4 ends its lines with a tab: a gripper line so ended still reads as the release
    assert statustext(text("Landing detected\t")) == "Landing detected"
    det = DropDetector(Autopilot.ARDUPILOT)
    drops = feed_all(det, [position(1000, 1, 2, 3), text("Gripper load releasing\t"),
                           text("Gripper load released\t")])
    assert len(drops) == 1 and drops[0].source.startswith("statustext")


def test_px4_reached_past_the_gripper_item_counts_once_when_its_own_was_skipped():
    det = DropDetector(Autopilot.PX4, gripper_seq=3)
    drops = feed_all(det, [wire(mavlink.MAVLink_mission_item_reached_message(s))
                           for s in (0, 2, 4, 4, 4)])
    assert len(drops) == 1 and "reached 4" in drops[0].detail


def current(seq: int):
    return wire(mavlink.MAVLink_mission_current_message(seq, 5, 0, 0))


def test_px4_mission_current_past_the_gripper_item_is_the_drop_when_no_report_came():
    det = DropDetector(Autopilot.PX4, gripper_seq=3)
    reached_2 = wire(mavlink.MAVLink_mission_item_reached_message(2))
    msgs = [current(2), position(7000, 1, 2, 3), reached_2, position(8000, 1, 2.1, 3),
            current(4), current(4), current(0)]
    drops = feed_all(det, msgs)
    assert len(drops) == 1 and drops[0].source == "mission_current"
    assert (drops[0].t_boot_s, drops[0].lon) == (7.0, 2)  # as the item before it completed
    both = DropDetector(Autopilot.PX4, gripper_seq=3)
    msgs = [current(3), wire(mavlink.MAVLink_mission_item_reached_message(3)), current(4)]
    assert [d.source for d in feed_all(both, msgs)] == ["mission_item_reached"]
    ardu = DropDetector(Autopilot.ARDUPILOT, gripper_seq=4)
    assert feed_all(ardu, [current(5), current(5)]) == []  # ArduPilot skips DO items anyway


def test_px4_direct_command_needs_in_progress_then_accepted_for_a_sent_release():
    det = DropDetector(Autopilot.PX4, sysid=1)

    def ack(result):
        return wire(mavlink.MAVLink_command_ack_message(211, result, 255, 0, 255, 190))

    grab = mavlink.MAVLink_command_long_message(1, 1, 211, 0, 1, 1, 0, 0, 0, 0, 0)
    det.feed_sent(grab)
    assert feed_all(det, [ack(mavlink.MAV_RESULT_IN_PROGRESS),
                          ack(mavlink.MAV_RESULT_ACCEPTED)]) == []  # a grab is no drop
    release = mavlink.MAVLink_command_long_message(1, 1, 211, 0, 1, 0, 0, 0, 0, 0, 0)
    det.feed_sent(release)
    drops = feed_all(det, [ack(mavlink.MAV_RESULT_IN_PROGRESS), ack(mavlink.MAV_RESULT_IN_PROGRESS),
                           ack(mavlink.MAV_RESULT_ACCEPTED), ack(mavlink.MAV_RESULT_ACCEPTED)])
    assert len(drops) == 1 and drops[0].source == "command_ack"


def servo(boot_ms: int, pwm: int, channel: int = 9):
    pwms = [1500] * 16
    pwms[channel - 1] = pwm
    return wire(mavlink.MAVLink_servo_output_raw_message(boot_ms * 1000, 0, *pwms))


def test_ardupilot_servo_output_stands_in_when_both_lines_were_lost():
    det = DropDetector(Autopilot.ARDUPILOT, servo_channel=9)
    msgs = [servo(1000, 1900), position(1100, 1, 2, 3), servo(1500, 1100),
            position(2000, 1, 2, 4), servo(2500, 1100), position(3100, 1, 2, 5),
            servo(3500, 1100), text("Gripper load released"), servo(4000, 1100)]
    drops = feed_all(det, msgs)
    assert len(drops) == 1  # the late line is the same release
    assert drops[0].source == "servo_output" and drops[0].alt == 3  # where the servo moved


def test_ardupilot_servo_waits_for_the_lines_and_an_empty_gripper_is_no_drop():
    det = DropDetector(Autopilot.ARDUPILOT, servo_channel=9)
    msgs = [servo(1000, 1900), servo(1500, 1100), text("Gripper load releasing"),
            position(2000, 1, 2, 4), text("Gripper load released"), position(4000, 1, 2, 4)]
    assert [d.source for d in feed_all(det, msgs)] == ["statustext"]
    empty = DropDetector(Autopilot.ARDUPILOT, servo_channel=9)
    msgs = [servo(1000, 1500), servo(1500, 1100), text("Gripper: no load to release"),
            text("Gripper Released"), position(4000, 1, 2, 4), servo(4500, 1100)]
    assert feed_all(empty, msgs) == []
    idle = DropDetector(Autopilot.ARDUPILOT, servo_channel=9)  # first seen at release PWM
    msgs = [position(1000, 1, 2, 3), servo(1000, 1100), position(4000, 1, 2, 3), servo(4500, 1100)]
    assert feed_all(idle, msgs) == []


def test_messages_of_another_vehicle_are_ignored():
    det = DropDetector(Autopilot.ARDUPILOT, sysid=1)
    assert feed_all(det, [text("Gripper load releasing", sysid=2)]) == []


# End to end ----------------------------------------------------------------------------

def _collect(link: MavLink, sysid: int, det: DropDetector) -> list:
    drops: list = []

    def on_message(msg, sender):
        if sender[0] == sysid and (d := det.feed(msg)) is not None:
            drops.append((time.monotonic(), d))

    link.subscribe(on_message)
    link.subscribe_sent(det.feed_sent)
    return drops


def _wait(predicate, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        time.sleep(0.02)


def test_px4_mission_drop_reported_once_even_with_the_gripper_report_skipped():
    link = MavLink.open("udpin:127.0.0.1:0")
    v = Px4LikeVehicle(f"udpout:127.0.0.1:{link.local_address[1]}", sysid=8, speedup=25,
                       skip_reached=frozenset({3})).start()
    try:
        link.wait_vehicle(8, timeout=3.0)
        commands.request_streams(link, 8, 1)
        lat, lon = v.home[0] + 3e-4, v.home[1] + 3e-4
        items = mission.drop_mission(Autopilot.PX4, home=v.home, takeoff_alt_m=15, drop_lat=lat,
                                     drop_lon=lon, drop_alt_m=15, speed_mps=10, hold_s=2.0)
        # A waypoint after the gripper item: its "reached 4" is the only evidence left.
        leave = replace(items[2], seq=4, x=items[2].x + 500, param1=0.0)
        items = [*items[:4], leave, replace(items[-1], seq=5)]
        mission.upload(link, 8, 1, items, autopilot=Autopilot.PX4)
        det = DropDetector(Autopilot.PX4, mission.gripper_seq(items), sysid=8)
        drops = _collect(link, 8, det)
        commands.start_mission(link, link.vehicle(8))
        _wait(lambda: v.reached_sent.count(4) >= 3, 8.0)
        assert v.reached_sent.count(2) >= 3  # the autopilot repeats its reports
        assert 3 not in v.reached_sent and v.gripper_released_at is not None
        assert len(drops) == 1
        d = drops[0][1]
        assert d.lat == pytest.approx(lat, abs=2e-6) and d.lon == pytest.approx(lon, abs=2e-6)
    finally:
        v.close()
        link.close()


class _HeightAtRelease(Px4LikeVehicle):
    """Remembers how high it was when its gripper opened."""

    release_up: float | None = None

    def _gripper_action(self, release: bool, *, direct: bool) -> None:
        if release:
            self.release_up = self.up
        super()._gripper_action(release, direct=direct)


def test_px4_place_descends_to_the_release_height_releases_and_climbs_back():
    link = MavLink.open("udpin:127.0.0.1:0")
    v = _HeightAtRelease(f"udpout:127.0.0.1:{link.local_address[1]}", sysid=10,
                         speedup=25).start()
    try:
        link.wait_vehicle(10, timeout=3.0)
        commands.request_streams(link, 10, 1)
        lat, lon = v.home[0] + 2e-4, v.home[1]
        items = mission.drop_mission(Autopilot.PX4, home=v.home, takeoff_alt_m=10, drop_lat=lat,
                                     drop_lon=lon, drop_alt_m=10, speed_mps=10, hold_s=1.0,
                                     place=mission.Place(max_descent_m=40, release_height_m=1.5))
        mission.upload(link, 10, 1, items, autopilot=Autopilot.PX4)
        det = DropDetector(Autopilot.PX4, mission.gripper_seq(items), sysid=10)
        drops = _collect(link, 10, det)
        commands.start_mission(link, link.vehicle(10))
        # Item 5, reached only at its altitude: back at cruise altitude over the point.
        _wait(lambda: 5 in v.reached_sent, 15.0)
        assert 5 in v.reached_sent
        assert v.release_up == pytest.approx(1.5, abs=0.1)
        assert len(drops) == 1 and drops[0][1].lat == pytest.approx(lat, abs=2e-6)
    finally:
        v.close()
        link.close()


def test_px4_gripper_reports_all_skipped_before_rtl_still_one_drop():
    link = MavLink.open("udpin:127.0.0.1:0")
    v = Px4LikeVehicle(f"udpout:127.0.0.1:{link.local_address[1]}", sysid=9, speedup=25,
                       skip_reached=frozenset({3, 4})).start()
    try:
        link.wait_vehicle(9, timeout=3.0)
        commands.request_streams(link, 9, 1)  # MISSION_CURRENT among them
        lat, lon = v.home[0] + 2e-4, v.home[1]
        items = mission.drop_mission(Autopilot.PX4, home=v.home, takeoff_alt_m=10, drop_lat=lat,
                                     drop_lon=lon, drop_alt_m=10, speed_mps=10, hold_s=1.0)
        mission.upload(link, 9, 1, items, autopilot=Autopilot.PX4)
        det = DropDetector(Autopilot.PX4, mission.gripper_seq(items), sysid=9)
        drops = _collect(link, 9, det)
        commands.start_mission(link, link.vehicle(9))
        _wait(lambda: not v._running and v.gripper_released_at is not None, 8.0)
        time.sleep(0.2)
        # The gripper item and the hold after it skipped, RTL (5) never reached.
        assert not {3, 4, 5} & set(v.reached_sent)
        assert [d.source for _, d in drops] == ["mission_current"]
        assert drops[0][1].lat == pytest.approx(lat, abs=2e-6)
    finally:
        v.close()
        link.close()


@pytest.mark.parametrize("with_payload", [True, False])
def test_arducopter_drop_once_at_the_planned_point(with_payload):
    scen = scenario_mod.load(SCENARIO)
    if not with_payload:  # the mission still prints "Gripper Released": no drop may result
        data = scen.model_dump()
        data["agents"][0]["payload"] = None
        scen = scenario_mod.from_dict(data)
    fleet_drops: list = []
    fleet = DroneFleet(scen, speedup=40, base_port=0, gps_fix_delay_s=10.0,
                       on_drop=fleet_drops.append).start()
    _, sysid, url = fleet.endpoints[0]
    link = MavLink.open(url, wait_heartbeat_s=3.0)
    texts: list[str] = []
    link.subscribe(lambda m, _s: m.get_type() == "STATUSTEXT" and texts.append(m.text))
    try:
        drone = scen.drones[0]
        state = link.vehicle(sysid)
        commands.request_streams(link, sysid, state.compid)
        _wait(lambda: link.vehicle(sysid).position is not None, 2.0)
        pos = link.vehicle(sysid).position
        drop_lat, drop_lon = enu2_to_latlon((-150.0, -100.0), scen.origin)
        items = mission.drop_mission(
            Autopilot.ARDUPILOT, home=(pos.lat, pos.lon, pos.alt_amsl_m),
            takeoff_alt_m=drone.altitude_m, drop_lat=drop_lat, drop_lon=drop_lon,
            drop_alt_m=drone.altitude_m, speed_mps=drone.speed_mps, hold_s=scen.flight.hold_s)
        mission.upload(link, sysid, state.compid, items, autopilot=Autopilot.ARDUPILOT)
        det = DropDetector(Autopilot.ARDUPILOT, mission.gripper_seq(items), sysid=sysid)
        drops = _collect(link, sysid, det)
        commands.start_mission(link, link.vehicle(sysid), arm_retry_until_s=5.0)
        # Past the gripper item, plus 2 s of vehicle time for any late line.
        _wait(lambda: any("Gripper Released" in t for t in texts), 15.0)
        assert any("Gripper Released" in t for t in texts)
        time.sleep(2.0 / 40 + 0.2)
        if not with_payload:
            assert drops == [] and fleet_drops == []
            return
        assert len(drops) == 1 and len(fleet_drops) == 1
        d = drops[0][1]
        assert d.source == "statustext"
        north = (d.lat - drop_lat) * 111_320.0
        east = (d.lon - drop_lon) * 111_320.0 * math.cos(math.radians(drop_lat))
        assert math.hypot(east, north) < 2.0
        assert d.relative_alt == pytest.approx(drone.altitude_m, abs=1.0)
    finally:
        link.close()
        fleet.stop()


def test_px4_direct_gripper_release_is_one_drop_end_to_end():
    link = MavLink.open("udpin:127.0.0.1:0")
    v = Px4LikeVehicle(f"udpout:127.0.0.1:{link.local_address[1]}", sysid=10,
                       speedup=20).start()
    try:
        link.wait_vehicle(10, timeout=3.0)
        det = DropDetector(Autopilot.PX4, sysid=10)
        drops = _collect(link, 10, det)
        _wait(lambda: link.vehicle(10).position is not None, 2.0)
        commands.gripper(link, 10, 1, release=False)  # a grab: IN_PROGRESS, ACCEPTED, no drop
        assert drops == []
        ack = commands.gripper(link, 10, 1, release=True)
        assert ack.in_progress_seen and ack.accepted
        time.sleep(0.1)
        assert [d.source for _, d in drops] == ["command_ack"]
        assert drops[0][1].lat == pytest.approx(v.home[0], abs=1e-6)
    finally:
        v.close()
        link.close()
