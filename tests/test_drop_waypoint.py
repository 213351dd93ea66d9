"""One drop-waypoint rule (gcs.plan.air_plan.drop_waypoint_seq) on both autopilots' shapes.

Drop checks, ground-layer admission and re-targeting all ask it where the drone releases;
pure logic on item lists, no link.
"""

from __future__ import annotations

from dataclasses import replace

from gcs.mavlink.autopilot import Autopilot
from gcs.mavlink.mission import MissionItem, drop_mission
from gcs.plan.air_plan import drop_waypoint_seq
from protocol.mavlink import mavlink

HOME = (27.33, -82.54, 5.0)
GLOBAL = mavlink.MAV_FRAME_GLOBAL
RELATIVE = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
MISSION = mavlink.MAV_FRAME_MISSION


def _built(autopilot: Autopilot) -> list[MissionItem]:
    return drop_mission(autopilot, home=HOME, takeoff_alt_m=30.0, drop_lat=27.331,
                        drop_lon=-82.541, drop_alt_m=30.0, speed_mps=8.0)


def _items(*specs: tuple[int, int] | tuple[int, int, float]) -> list[MissionItem]:
    """Items numbered in order from (frame, command[, param2]) specs."""
    return [MissionItem(seq=i, frame=s[0], command=s[1],
                        param2=s[2] if len(s) > 2 else 0.0)  # type: ignore[misc]
            for i, s in enumerate(specs)]


WAYPOINT = (RELATIVE, mavlink.MAV_CMD_NAV_WAYPOINT)
HOME_ITEM = (GLOBAL, mavlink.MAV_CMD_NAV_WAYPOINT)
TAKEOFF = (RELATIVE, mavlink.MAV_CMD_NAV_TAKEOFF)
PX4_TAKEOFF = (GLOBAL, mavlink.MAV_CMD_NAV_TAKEOFF)
SPEED = (MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED)
RELEASE = (MISSION, mavlink.MAV_CMD_DO_GRIPPER, 0.0)
GRAB = (MISSION, mavlink.MAV_CMD_DO_GRIPPER, 1.0)
LOITER = (RELATIVE, mavlink.MAV_CMD_NAV_LOITER_TIME)
RTL = (MISSION, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)


def test_the_built_ardupilot_mission_drops_at_its_waypoint_after_home_and_speed():
    items = _built(Autopilot.ARDUPILOT)  # home, take-off, speed, waypoint, gripper, RTL
    assert [it.command for it in items[:4]] == [mavlink.MAV_CMD_NAV_WAYPOINT,
                                                 mavlink.MAV_CMD_NAV_TAKEOFF,
                                                 mavlink.MAV_CMD_DO_CHANGE_SPEED,
                                                 mavlink.MAV_CMD_NAV_WAYPOINT]
    assert drop_waypoint_seq(items) == 3


def test_the_built_px4_mission_without_home_drops_at_its_waypoint_not_the_takeoff():
    items = _built(Autopilot.PX4)  # take-off (AMSL), speed, waypoint, gripper, RTL
    assert items[0].command == mavlink.MAV_CMD_NAV_TAKEOFF
    assert drop_waypoint_seq(items) == 2


def test_a_speed_change_between_waypoint_and_gripper_does_not_move_the_drop():
    assert drop_waypoint_seq(_items(HOME_ITEM, TAKEOFF, WAYPOINT, SPEED, RELEASE, RTL)) == 2
    assert drop_waypoint_seq(_items(PX4_TAKEOFF, WAYPOINT, WAYPOINT, SPEED, RELEASE, RTL)) == 2


def test_any_navigation_item_is_the_drop_point_not_only_a_waypoint():
    assert drop_waypoint_seq(_items(TAKEOFF, SPEED, WAYPOINT, LOITER, RELEASE, RTL)) == 3


def test_a_release_straight_after_take_off_is_at_the_take_off_on_either_autopilot():
    assert drop_waypoint_seq(_items(PX4_TAKEOFF, SPEED, RELEASE, RTL)) == 0
    assert drop_waypoint_seq(_items(HOME_ITEM, TAKEOFF, SPEED, RELEASE, RTL)) == 1


def test_a_grab_is_not_the_release_and_navigation_after_it_counts():
    assert drop_waypoint_seq(_items(TAKEOFF, GRAB, WAYPOINT, RELEASE, RTL)) == 2


def test_no_release_or_nothing_to_fly_before_it_is_no_drop_waypoint():
    assert drop_waypoint_seq(_items(TAKEOFF, WAYPOINT, RTL)) is None
    assert drop_waypoint_seq(_items(SPEED, RELEASE, RTL)) is None
    assert drop_waypoint_seq([]) is None


def test_the_rule_reads_seq_not_list_position():
    """A downloaded mission arrives in any order; the seq numbers decide."""
    items = _built(Autopilot.ARDUPILOT)
    assert drop_waypoint_seq(list(reversed(items))) == 3
    shifted = [replace(it, seq=it.seq + 10) for it in items]
    assert drop_waypoint_seq(shifted) == 13


def test_route_turns_round_no_fly_zones_leave_the_drop_at_its_waypoint():
    # Two turns on the way out and two on the way back (planner.no_fly's route): the drop is
    # still the waypoint right before the release, on either autopilot.
    out = [(27.3305, -82.5405), (27.3308, -82.5408)]
    for autopilot in (Autopilot.ARDUPILOT, Autopilot.PX4):
        items = drop_mission(autopilot, home=HOME, takeoff_alt_m=30.0, drop_lat=27.331,
                             drop_lon=-82.541, drop_alt_m=30.0, speed_mps=8.0,
                             via_out=out, via_back=out[::-1])
        wp = drop_waypoint_seq(items)
        assert wp is not None
        assert (items[wp].lat, items[wp].lon) == (27.331, -82.541)
        assert items[wp + 1].command == mavlink.MAV_CMD_DO_GRIPPER
        # (the release's hold over the drop point after the gripper is no turn)
        turns = [it for it in items if it.command == mavlink.MAV_CMD_NAV_WAYPOINT
                 and it.frame == RELATIVE and (it.lat, it.lon) != (27.331, -82.541)]
        assert [(t.lat, t.lon) for t in turns] == [*out, *out[::-1]]
        assert all(t.seq < wp for t in turns[:2]) and all(t.seq > wp + 1 for t in turns[2:])
        assert items[-1].command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH
