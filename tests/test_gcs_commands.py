"""gcs.commands over real sockets: ACK matching, retries, IN_PROGRESS, streams, modes, arming,
mission start, gripper; against the PX4-like vehicle and the simulated ArduCopter."""

from __future__ import annotations

import os
import time

os.environ["MAVLINK20"] = "1"

import pytest
from px4_like_vehicle import Px4LikeVehicle
from pymavlink import mavutil

from gcs import commands, mission
from gcs.autopilot import Autopilot, ModeError, px4_custom_mode
from gcs.commands import CommandError, CommandTimeout
from gcs.link import MavLink
from planner import scenario as scenario_mod
from vehicles_sim.drone_fleet import DroneFleet

mavlink = mavutil.mavlink
SCENARIO = "configs/sarasota.yaml"


@pytest.fixture
def px4():
    link = MavLink.open("udpin:127.0.0.1:0")
    started: list[Px4LikeVehicle] = []

    def start(cls=Px4LikeVehicle, **kw) -> Px4LikeVehicle:
        kw.setdefault("speedup", 20)
        v = cls(f"udpout:127.0.0.1:{link.local_address[1]}", **kw).start()
        started.append(v)
        link.wait_vehicle(v.sysid, timeout=3.0)
        return v

    yield link, start
    for v in started:
        v.close()
    link.close()


class _SlowToAnswer(Px4LikeVehicle):
    """Ignores the first two SET_MESSAGE_INTERVAL commands; records confirmations."""

    def _on_command_long(self, msg, gcs):
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.confirmations = [*getattr(self, "confirmations", []), msg.confirmation]
            if len(self.confirmations) <= 2:
                return
        super()._on_command_long(msg, gcs)


def test_retries_increment_confirmation(px4):
    link, start = px4
    v = start(_SlowToAnswer, sysid=1)
    ack = commands.command_long(link, 1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                [mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1e6], timeout=0.2,
                                retries=3)
    assert ack.accepted and ack.attempts == 3
    assert v.confirmations == [0, 1, 2]


class _Deaf(Px4LikeVehicle):
    def _on_command_long(self, msg, gcs):
        self.heard = getattr(self, "heard", 0) + 1


class _Meddler(Px4LikeVehicle):
    """A neighbour on the same link that 'accepts' every command meant for someone else."""

    def _handle(self, msg):
        if msg.get_type() == "COMMAND_LONG" and msg.target_system != self.sysid:
            self._cmd_ack((msg.get_srcSystem(), msg.get_srcComponent()), msg.command,
                          mavlink.MAV_RESULT_ACCEPTED)
        super()._handle(msg)


def test_ack_is_taken_only_from_the_commanded_vehicle(px4):
    link, start = px4
    deaf = start(_Deaf, sysid=21)
    start(_Meddler, sysid=22)
    with pytest.raises(CommandTimeout, match="vehicle 21: no COMMAND_ACK"):
        commands.command_long(link, 21, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1],
                              timeout=0.2, retries=2)
    assert deaf.heard == 3
    # The neighbour itself still answers its own commands normally.
    assert commands.command_long(link, 22, 1, mavlink.MAV_CMD_DO_SET_MODE,
                                 [1, 4, 4], timeout=0.5).accepted


def test_px4_direct_gripper_in_progress_then_accepted(px4):
    link, start = px4
    v = start(sysid=3)
    t0 = time.monotonic()
    ack = commands.gripper(link, 3, 1, release=True, timeout=0.5)
    waited = time.monotonic() - t0
    assert ack.accepted and ack.in_progress_seen and ack.progress == 255 and ack.attempts == 1
    assert waited >= 3.0 / 20 * 0.8  # ACCEPTED comes 3 s of vehicle time later
    assert [e for e, _ in v.gripper_events] == ["release"]  # not restarted by a resend


def test_px4_without_gripper_gives_no_ack_and_a_timeout(px4):
    link, start = px4
    start(sysid=4, gripper_fitted=False)
    t0 = time.monotonic()
    with pytest.raises(CommandTimeout, match="MAV_CMD_DO_GRIPPER"):
        commands.gripper(link, 4, 1, timeout=0.2, retries=1)
    assert time.monotonic() - t0 < 1.0


class _NoIntervals(Px4LikeVehicle):
    def _on_command_long(self, msg, gcs):
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._cmd_ack(gcs, msg.command, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        super()._on_command_long(msg, gcs)


def test_streams_fall_back_to_request_data_stream(px4):
    link, start = px4
    v = start(_NoIntervals, sysid=5)
    outcome = commands.request_streams(link, 5, 1, timeout=0.3)
    assert outcome["GLOBAL_POSITION_INT"] == "fallback (MAV_RESULT_UNSUPPORTED)"
    assert outcome["HOME_POSITION"] == "accepted"
    time.sleep(0.1)
    streams = {m.req_stream_id: m.req_message_rate for m in v.received
               if m.get_type() == "REQUEST_DATA_STREAM"}
    assert streams[mavlink.MAV_DATA_STREAM_POSITION] >= 4
    assert mavlink.MAV_DATA_STREAM_EXTENDED_STATUS in streams


def test_px4_modes_and_mission_start(px4):
    link, start = px4
    v = start(sysid=6)
    commands.set_mode(link, link.vehicle(6), "POSCTL")
    assert link.vehicle(6).mode == "POSCTL" and v.custom_mode == px4_custom_mode(3, 0)
    with pytest.raises(ModeError):
        commands.set_mode(link, link.vehicle(6), "GUIDED")  # an ArduPilot mode
    with pytest.raises(CommandError, match="MAV_RESULT_DENIED"):
        commands.start_mission(link, link.vehicle(6))  # no mission yet
    items = mission.drop_mission(Autopilot.PX4, home=v.home, takeoff_alt_m=10,
                                 drop_lat=v.home[0] + 1e-4, drop_lon=v.home[1],
                                 drop_alt_m=10, speed_mps=5)
    mission.upload(link, 6, 1, items, autopilot=Autopilot.PX4)
    commands.start_mission(link, link.vehicle(6))  # MISSION_START alone arms and starts
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and not link.vehicle(6).armed:
        time.sleep(0.02)
    state = link.vehicle(6)
    assert state.armed and state.mode == "AUTO.MISSION"
    commanded = [m.command for m in v.received if m.get_type() == "COMMAND_LONG"]
    assert mavlink.MAV_CMD_COMPONENT_ARM_DISARM not in commanded, commanded


# Against the simulated ArduCopter ---------------------------------------------------------

@pytest.fixture
def arducopter():
    scen = scenario_mod.load(SCENARIO)
    fleet = DroneFleet(scen, speedup=20, base_port=0, gps_fix_delay_s=20.0).start()
    _, sysid, url = fleet.endpoints[0]
    link = MavLink.open(url, wait_heartbeat_s=3.0)
    yield link, sysid
    link.close()
    fleet.stop()


def test_arducopter_streams_only_when_asked_and_arms_after_retries(arducopter):
    link, sysid = arducopter
    texts: list[tuple[float, str]] = []
    link.subscribe(lambda m, _s: m.get_type() == "STATUSTEXT"
                   and texts.append((time.monotonic(), m.text)))
    time.sleep(0.3)
    state = link.vehicle(sysid)
    assert state.autopilot is Autopilot.ARDUPILOT and state.mode == "STABILIZE"
    assert state.position is None  # ArduPilot streams nothing until asked
    outcome = commands.request_streams(link, sysid, state.compid)
    assert all(v == "accepted" for v in outcome.values()), outcome
    n0 = link.vehicle(sysid).counts.get("GLOBAL_POSITION_INT", 0)
    t0 = link.vehicle_time_s(sysid)
    time.sleep(0.3)
    n1 = link.vehicle(sysid).counts.get("GLOBAL_POSITION_INT", 0)
    rate_hz = (n1 - n0) / (link.vehicle_time_s(sysid) - t0)
    assert rate_hz >= 4.0, rate_hz  # position at 4 Hz or more, in vehicle time
    state = link.vehicle(sysid)
    # Before its EKF uses GPS the vehicle refuses GUIDED/arming: the helpers keep trying.
    first = commands.command_long(link, sysid, state.compid,
                                  commands.MAV_CMD_COMPONENT_ARM_DISARM, [1])
    assert not first.accepted
    commands.set_mode(link, state, "GUIDED", retry_until_s=5.0)
    ack = commands.arm(link, state, retry_until_s=5.0)
    armed_at = time.monotonic()
    assert ack.accepted and link.wait_for(
        sysid, "HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 1.0)
    ekf = [t for t, text in texts if text.startswith("EKF3 IMU0 is using GPS")]
    assert ekf and ekf[0] <= armed_at


def test_arm_gives_up_with_a_one_line_error(arducopter):
    link, sysid = arducopter
    state = link.vehicle(sysid)
    t0 = time.monotonic()
    with pytest.raises(CommandError) as exc:  # in STABILIZE before GPS: refused every time
        commands.arm(link, state, retry_until_s=0.3)
    assert time.monotonic() - t0 < 1.5
    assert "refused arming" in str(exc.value) and "\n" not in str(exc.value)


class _NoHomePosition(Px4LikeVehicle):
    """Never answers MAV_CMD_REQUEST_MESSAGE (as over a link that eats the reply)."""

    def _on_command_long(self, msg, gcs):
        if msg.command != mavlink.MAV_CMD_REQUEST_MESSAGE:
            super()._on_command_long(msg, gcs)


def test_home_altitude_from_home_position(px4):
    link, start = px4
    start(sysid=11, home=(27.3, -82.5, 60.0), default_position_hz=0.0)
    assert commands.home_altitude(link, link.vehicle(11), wait_s=3.0) == pytest.approx(60.0)


def test_home_altitude_from_global_position_without_home_position(px4):
    link, start = px4
    v = start(_NoHomePosition, sysid=12, home=(27.3, -82.5, 60.0))
    v.up = 2.0  # alt - relative_alt is home, wherever the vehicle is
    alt = commands.home_altitude(link, link.vehicle(12), wait_s=3.0, position_after_s=0.3)
    assert alt == pytest.approx(60.0, abs=0.01)


def test_home_altitude_unknown_is_a_one_line_error(px4):
    link, start = px4
    start(_NoHomePosition, sysid=13, default_position_hz=0.0)
    t0 = time.monotonic()
    with pytest.raises(CommandError, match="vehicle 13: no HOME_POSITION or GLOBAL_POSITION_INT"):
        commands.home_altitude(link, link.vehicle(13), wait_s=0.5)
    assert time.monotonic() - t0 < 2.0
