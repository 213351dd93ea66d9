"""The cruise speed as flown beside the plan's, from plain messages and a plain run report."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from gcs.core.drone_machine import DroneMachine
from gcs.mavlink.autopilot import Autopilot
from gcs.mavlink.mission import drop_mission
from gcs.modules.cruise_watch import CruiseWatch
from gcs.modules.operator import is_held
from gcs.output.report import RunReport
from protocol.mavlink import mavlink as M

ENC = M.MAVLink(None)
ITEMS = drop_mission(Autopilot.ARDUPILOT, home=(27.338, -82.528, 5.0), takeoff_alt_m=10.0,
                     drop_lat=27.339, drop_lon=-82.527, drop_alt_m=10.0, speed_mps=15.0)
# home 0, take-off 1, speed 2, drop waypoint 3, release 4, hold over the point 5, RTL 6


def _run(planned: float):
    events: list[tuple] = []
    report = RunReport("test", "connect")
    report.add_vehicle("drone-1", "drone", 3, None)
    track = SimpleNamespace(name="drone-1", items=ITEMS, machine=DroneMachine(),
                            drop=SimpleNamespace(cruise_speed_mps=planned),
                            agent=SimpleNamespace(speed_mps=planned),
                            vehicle=SimpleNamespace(autopilot=None))
    ctx = SimpleNamespace(report=report, drones=[track],
                          emit=lambda type_, vehicle=None, **f: events.append((type_, f)))
    return CruiseWatch(ctx), track, report, events


def _fly(watch, track, speeds: list[float]) -> None:
    for v in speeds:
        watch.on_message(track, ENC.global_position_int_encode(0, 1, 1, 0, 0, round(v * 100),
                                                                0, 0, 0))


def test_the_median_between_take_off_and_drop_waypoint_not_while_held_is_the_cruise():
    watch, track, report, events = _run(15.0)
    _fly(watch, track, [0.0] * 10)  # climbing: the take-off item not reached yet
    track.machine.waypoint_reached(1)
    _fly(watch, track, [15.0] * 8)
    track.machine.held = True
    _fly(watch, track, [0.0] * 20)  # held: not cruising
    track.machine.held = False
    _fly(watch, track, [14.8] * 8)
    track.machine.waypoint_reached(3)
    _fly(watch, track, [2.0] * 30)  # after the drop waypoint: the way home
    watch.on_finish()
    assert report.vehicle("drone-1")["cruise_mps"] == {"planned": 15.0, "flown": 14.9}
    assert not events


def test_more_than_15_percent_short_of_the_plan_is_a_warning():
    watch, track, report, events = _run(15.0)
    track.machine.waypoint_reached(1)
    _fly(watch, track, [10.0] * 12)  # WPNAV_SPEED after an AUTO re-entry
    watch.on_finish()
    assert report.vehicle("drone-1")["cruise_mps"]["flown"] == pytest.approx(10.0)
    ((kind, fields),) = events
    assert kind == "warning" and "33 % short of the plan's 15 m/s" in fields["message"]


def test_held_is_the_hold_mode_after_an_acked_hold_only():
    track = SimpleNamespace(machine=DroneMachine(),
                            vehicle=SimpleNamespace(autopilot=Autopilot.ARDUPILOT))
    assert not is_held(track, "BRAKE")  # braking of its own accord is not an operator hold
    track.machine.held = True
    assert is_held(track, "BRAKE") and not is_held(track, "RTL")  # a failsafe moved it on


def test_with_turns_round_no_fly_zones_the_longest_leg_is_the_cruise():
    # home 0, take-off 1, speed 2, turns 3 and 4, drop 5: the leg 4 -> 5 is the longest.
    items = drop_mission(Autopilot.ARDUPILOT, home=(27.338, -82.528, 5.0), takeoff_alt_m=10.0,
                         drop_lat=27.341, drop_lon=-82.525, drop_alt_m=10.0, speed_mps=15.0,
                         via_out=[(27.3382, -82.5282), (27.3384, -82.5282)])
    watch, track, report, events = _run(15.0)
    track.items = items
    track.machine.waypoint_reached(1)
    _fly(watch, track, [6.0] * 10)  # the short legs: a stop at each turn
    track.machine.waypoint_reached(3)
    _fly(watch, track, [6.0] * 10)
    track.machine.waypoint_reached(4)
    _fly(watch, track, [15.0] * 8)
    track.machine.waypoint_reached(5)
    watch.on_finish()
    assert report.vehicle("drone-1")["cruise_mps"]["flown"] == pytest.approx(15.0)
    assert not events
