"""gcs.mavlink.mission: builders per autopilot, and the protocol client against real vehicles over
real sockets (the PX4-like scripted vehicle here; the simulated ArduCopter below)."""

from __future__ import annotations

import time
from dataclasses import replace

import pytest

from gcs.mavlink import mission
from gcs.mavlink.autopilot import (
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_MISSION,
    Autopilot,
)
from gcs.mavlink.link import MavLink
from gcs.mavlink.mission import MissionError, MissionItem
from gcs.plan.air_plan import drop_waypoint_seq
from planner import scenario as scenario_mod
from protocol.mavlink import mavutil
from tests.support.px4_like_vehicle import Px4LikeVehicle
from vehicles_sim.drone_fleet import DroneFleet

mavlink = mavutil.mavlink
HOME = (27.3380, -82.5280, 5.0)
DROP = (27.3385, -82.5270)


def build(autopilot: Autopilot, place: mission.Place | None = None) -> list[MissionItem]:
    return mission.drop_mission(autopilot, home=HOME, takeoff_alt_m=30, drop_lat=DROP[0],
                                drop_lon=DROP[1], drop_alt_m=30, speed_mps=15, hold_s=1.0,
                                place=place)


@pytest.fixture
def px4():
    link = MavLink.open("udpin:127.0.0.1:0")
    started: list[Px4LikeVehicle] = []

    def start(cls=Px4LikeVehicle, **kw) -> Px4LikeVehicle:
        kw.setdefault("speedup", 20)
        v = cls(f"udpout:127.0.0.1:{link.local_address[1]}", home=HOME, **kw).start()
        started.append(v)
        link.wait_vehicle(v.sysid, timeout=3.0)
        return v

    yield link, start
    for v in started:
        v.close()
    link.close()


# Builders ------------------------------------------------------------------------------

def test_ardupilot_drop_mission_has_home_first_and_relative_altitudes():
    items = build(Autopilot.ARDUPILOT)
    cmds = [i.command for i in items]
    assert cmds == [16, 22, 178, 16, 211, 16, 20]  # held over the point while it opens
    assert [i.seq for i in items] == list(range(7))
    home, takeoff, speed, wp, grip, held, _rtl = items
    assert (held.x, held.y, held.z, held.param1) == (wp.x, wp.y, 30, mission.RELEASE_HOLD_S)
    assert (home.frame, home.lat, home.lon, home.z) == (MAV_FRAME_GLOBAL, *HOME)
    assert takeoff.frame == MAV_FRAME_GLOBAL_RELATIVE_ALT and takeoff.z == 30
    assert speed.param1 == 1 and speed.param2 == 15
    assert (wp.x, wp.y, wp.z, wp.param1) == (273385000, -825270000, 30, 1.0)
    assert grip.param1 == 1 and grip.param2 == 0  # instance 1, release
    assert mission.gripper_seq(items) == 4


def test_px4_drop_mission_has_no_home_mission_frames_and_amsl_takeoff():
    items = build(Autopilot.PX4)
    assert [i.command for i in items] == [22, 178, 16, 211, 16, 20]
    takeoff, speed, wp, grip, _held, rtl = items
    assert takeoff.frame == MAV_FRAME_GLOBAL and takeoff.z == pytest.approx(35.0)
    assert speed.frame == grip.frame == rtl.frame == MAV_FRAME_MISSION
    assert wp.frame == MAV_FRAME_GLOBAL_RELATIVE_ALT
    assert mission.gripper_seq(items) == 3


def test_verify_allows_ardupilot_rewrites_and_catches_real_differences():
    up = build(Autopilot.ARDUPILOT)
    # What ArduPilot reads back: actual home in item 0, MISSION frames as 0.
    down = [replace(up[0], x=273390000, z=7.5)] + [
        replace(i, frame=0) if i.frame == MAV_FRAME_MISSION else i for i in up[1:]]
    assert mission.verify(up, down, Autopilot.ARDUPILOT) == []
    moved = list(down)
    moved[3] = replace(moved[3], x=moved[3].x + 500)
    assert any("x =" in p for p in mission.verify(up, moved, Autopilot.ARDUPILOT))
    assert mission.verify(up, down[:-1], Autopilot.ARDUPILOT) == ["7 items uploaded, 6 read back"]


def test_place_is_one_payload_place_item_on_ardupilot_and_a_lowered_release_on_px4():
    place = mission.Place(max_descent_m=40.0, release_height_m=1.5)
    ap = build(Autopilot.ARDUPILOT, place)
    assert [i.command for i in ap] == [16, 22, 178, mission.MAV_CMD_NAV_PAYLOAD_PLACE, 20]
    item = ap[3]
    assert (item.frame, item.x, item.y, item.z, item.param1) == (
        MAV_FRAME_GLOBAL_RELATIVE_ALT, 273385000, -825270000, 30, 40.0)
    assert mission.gripper_seq(ap) is None and mission.delivery_seq(ap) == 3
    assert drop_waypoint_seq(ap) == 3
    px4 = build(Autopilot.PX4, place)
    assert [i.command for i in px4] == [22, 178, 16, 16, 211, 16, 20]
    cruise, low, grip, back = px4[2:6]
    assert {(i.x, i.y) for i in (cruise, low, back)} == {(273385000, -825270000)}
    assert (cruise.z, low.z, back.z) == (30, 1.5, 30)
    assert grip.param2 == 0 and grip.frame == MAV_FRAME_MISSION
    assert drop_waypoint_seq(px4) == 3  # the release waypoint, 1.5 m above home


def test_verify_takes_each_global_frame_and_its_int_twin_as_one():
    up = build(Autopilot.PX4)
    as_int = [replace(i, frame={0: 5, 3: 6}.get(i.frame, i.frame)) for i in up]
    assert mission.verify(up, as_int, Autopilot.PX4) == []
    # ...but a relative altitude read back as an absolute one is still a difference.
    swapped = [replace(i, frame={0: 6, 3: 5}.get(i.frame, i.frame)) for i in up]
    problems = mission.verify(up, swapped, Autopilot.PX4)
    assert any("MAV_CMD_NAV_TAKEOFF: frame 6, expected 0" in p for p in problems), problems


# Protocol against the PX4-like vehicle ---------------------------------------------------

def test_upload_download_clear_px4(px4):
    link, start = px4
    v = start(sysid=1)
    items = build(Autopilot.PX4)
    stats = mission.upload(link, 1, 1, items, autopilot=Autopilot.PX4)
    # PX4 asks first with MISSION_REQUEST, then with MISSION_REQUEST_INT: both answered.
    assert stats.request_types == {"MISSION_REQUEST", "MISSION_REQUEST_INT"}
    assert [(i.command, i.frame, i.x, i.y, i.z) for i in v.mission] == [
        (i.command, i.frame, i.x, i.y, i.z) for i in items]
    down = mission.download(link, 1, 1)
    # PX4 reads GLOBAL / GLOBAL_RELATIVE_ALT items back as GLOBAL_INT / GLOBAL_RELATIVE_ALT_INT.
    twins = {MAV_FRAME_GLOBAL: 5, MAV_FRAME_GLOBAL_RELATIVE_ALT: 6}
    assert [i.frame for i in down] == [twins.get(i.frame, i.frame) for i in items]
    assert {i.frame for i in down} >= {5, 6}
    assert mission.verify(items, down, Autopilot.PX4) == []
    mission.clear(link, 1, 1)
    assert v.mission == [] and mission.download(link, 1, 1) == []


def test_px4_refuses_a_do_item_in_a_global_frame(px4):
    link, start = px4
    v = start(sysid=2)
    items = build(Autopilot.PX4)
    items[3] = replace(items[3], frame=MAV_FRAME_GLOBAL_RELATIVE_ALT)  # DO_GRIPPER, wrong frame
    with pytest.raises(MissionError) as exc:
        mission.upload(link, 2, 1, items, autopilot=Autopilot.PX4)
    assert exc.value.result == "MAV_MISSION_UNSUPPORTED"
    assert "MAV_MISSION_UNSUPPORTED" in str(exc.value) and "\n" not in str(exc.value)
    assert v.rejected_uploads == 1 and v.mission == []


def test_an_ardupilot_shaped_mission_is_refused_by_px4(px4):
    link, start = px4
    start(sysid=3)
    with pytest.raises(MissionError, match="UNSUPPORTED"):
        mission.upload(link, 3, 1, build(Autopilot.ARDUPILOT), autopilot=Autopilot.PX4)


class _Unruly(Px4LikeVehicle):
    """Asks for items twice and out of order, answers downloads with a wrong item first."""

    def _request(self, now: float) -> None:
        up = self._upload
        if up is not None and up.expected == 2 and not getattr(self, "_jumped", False):
            self._jumped = True
            real = up.expected
            up.expected = 3  # out of order: the client must answer whatever is asked
            super()._request(now)
            up.expected = real
        super()._request(now)
        super()._request(now)  # and every request twice

    def _on_mission_request_int(self, msg, gcs):
        if not getattr(self, "_wrong_sent", False) and len(self.mission) > 2:
            self._wrong_sent = True
            it = self.mission[(msg.seq + 1) % len(self.mission)]
            self._send(mavlink.MAVLink_mission_item_int_message(
                *gcs, it.seq, it.frame, it.command, 0, 1, *it.params, it.x, it.y, it.z, 0))
        super()._on_mission_request_int(msg, gcs)


def test_duplicate_and_out_of_order_requests_and_items(px4):
    link, start = px4
    v = start(_Unruly, sysid=4)
    items = build(Autopilot.PX4)
    stats = mission.upload(link, 4, 1, items, autopilot=Autopilot.PX4)
    assert stats.duplicate_requests >= len(items) - 1 and stats.out_of_order >= 1
    assert [i.command for i in v.mission] == [i.command for i in items]
    down = mission.download(link, 4, 1)
    assert [i.seq for i in down] == list(range(len(items)))
    assert mission.verify(items, down, Autopilot.PX4) == []


class _Deaf(Px4LikeVehicle):
    def _on_mission_count(self, msg, gcs):
        self.counts_heard = getattr(self, "counts_heard", 0) + 1


def test_a_vehicle_that_never_answers_gives_mission_error_after_5_retries(px4):
    link, start = px4
    v = start(_Deaf, sysid=5)
    time.sleep(0.4)  # long enough for the link to measure the vehicle's 20x clock
    assert link.clock_rate(5) == pytest.approx(20, rel=0.25)
    t0 = time.monotonic()
    with pytest.raises(MissionError, match="no answer to MISSION_COUNT after 5 retries"):
        mission.upload(link, 5, 1, build(Autopilot.PX4), autopilot=Autopilot.PX4)
    assert v.counts_heard == 6  # the first COUNT and 5 retries
    assert time.monotonic() - t0 < 4.0  # 20x vehicle: the 1.5 s steps shrink to the floor


def test_upload_rejects_bad_sequence_numbers(px4):
    link, _ = px4
    items = build(Autopilot.PX4)
    with pytest.raises(MissionError, match="seq"):
        mission.upload(link, 9, 1, items[1:], autopilot=Autopilot.PX4)


class _ArduStyleSequence(Px4LikeVehicle):
    """Asks for every item twice and answers the repeated item as ArduPilot does: MISSION_ACK
    INVALID_SEQUENCE, with the transfer going on."""

    def _request(self, now: float) -> None:
        super()._request(now)
        super()._request(now)

    def _on_mission_item_int(self, msg, gcs):
        up = self._upload
        if up is not None and msg.seq < up.expected:
            self._ack(gcs, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        super()._on_mission_item_int(msg, gcs)


def test_invalid_sequence_ack_for_a_repeated_item_does_not_end_the_upload(px4):
    link, start = px4
    v = start(_ArduStyleSequence, sysid=6)
    items = build(Autopilot.PX4)
    stats = mission.upload(link, 6, 1, items, autopilot=Autopilot.PX4)
    assert stats.invalid_sequence_acks >= len(items) - 1
    assert [i.command for i in v.mission] == [i.command for i in items]


class _LosesFinalAck(Px4LikeVehicle):
    """Its final MISSION_ACK never arrives and it ignores items after the upload."""

    def _on_mission_item_int(self, msg, gcs):
        if self._upload is None:
            return
        super()._on_mission_item_int(msg, gcs)

    def _ack(self, gcs, result):
        if result == mavlink.MAV_MISSION_ACCEPTED and self.mission and not getattr(
                self, "_swallowed", False):
            self._swallowed = True
            return
        super()._ack(gcs, result)


def test_a_lost_final_ack_is_settled_by_the_stored_count(px4):
    link, start = px4
    v = start(_LosesFinalAck, sysid=7)
    time.sleep(0.3)  # let the link measure the 20x clock: short retry steps
    items = build(Autopilot.PX4)
    stats = mission.upload(link, 7, 1, items, autopilot=Autopilot.PX4)
    assert stats.ack_lost and stats.timeouts == 6
    assert len(v.mission) == len(items)


# Protocol against the simulated ArduCopter (real TCP, as SITL serves it) -----------------

@pytest.fixture
def arducopter():
    fleet = DroneFleet(scenario_mod.load("configs/sarasota.yaml"), speedup=20,
                       base_port=0).start()
    _, sysid, url = fleet.endpoints[0]
    link = MavLink.open(url, wait_heartbeat_s=3.0)
    yield link, sysid
    link.close()
    fleet.stop()


def test_upload_download_clear_arducopter(arducopter):
    link, sysid = arducopter
    assert link.vehicle(sysid).autopilot is Autopilot.ARDUPILOT
    items = build(Autopilot.ARDUPILOT)
    items[0] = replace(items[0], x=0, y=0, z=0.0)  # home's content is ignored
    stats = mission.upload(link, sysid, 1, items, autopilot=Autopilot.ARDUPILOT)
    assert stats.request_types == {"MISSION_REQUEST"}  # never _INT, even on MAVLink 2
    down = mission.download(link, sysid, 1)
    assert mission.verify(items, down, Autopilot.ARDUPILOT) == []
    # Item 0 reads back as the actual home; DO items sent in MAV_FRAME_MISSION come back as 0.
    assert down[0].frame == MAV_FRAME_GLOBAL and down[0].x != 0
    assert down[0].lat == pytest.approx(27.3380, abs=0.01)
    assert [i.frame for i in down if i.is_do] == [MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL]
    mission.clear(link, sysid, 1)
    assert [i.seq for i in mission.download(link, sysid, 1)] == [0]  # home stays


def test_arducopter_refuses_a_bad_item_with_its_result_name(arducopter):
    link, sysid = arducopter
    items = build(Autopilot.ARDUPILOT)
    items[3] = replace(items[3], x=950_000_000)  # latitude 95 degrees
    with pytest.raises(MissionError) as exc:
        mission.upload(link, sysid, 1, items, autopilot=Autopilot.ARDUPILOT)
    assert exc.value.result == "MAV_MISSION_INVALID_PARAM5_X"


def test_a_vehicle_that_cancels_an_upload_gets_it_again_but_not_forever(px4):
    """OPERATION_CANCELLED means the vehicle gave up waiting (ArduPilot after 8 s of vehicle
    time): the Vehicle handle starts the upload again, at most CANCELLED_RETRIES times."""
    from gcs.mavlink.vehicle import CANCELLED_RETRIES, Vehicle

    link, start = px4
    v = start(sysid=1, cancel_uploads=CANCELLED_RETRIES)
    items = build(Autopilot.PX4)
    with pytest.raises(MissionError, match="OPERATION_CANCELLED"):
        mission.upload(link, 1, 1, items, autopilot=Autopilot.PX4)  # the bare protocol: once
    assert v.mission == []
    v.cancel_uploads = CANCELLED_RETRIES
    Vehicle(link, 1, 1, Autopilot.PX4).mission.upload(items)
    assert len(v.mission) == len(items) and v.cancel_uploads == 0
    v.cancel_uploads = CANCELLED_RETRIES + 1
    with pytest.raises(MissionError, match="OPERATION_CANCELLED"):
        Vehicle(link, 1, 1, Autopilot.PX4).mission.upload(items)
    assert v.cancel_uploads == 0  # it tried exactly 1 + CANCELLED_RETRIES times
