"""No-fly zones: the scenario field, drops kept out of them and routes round them.

Pure logic (planner.no_fly, gcs.plan.air_plan), no sockets: the fence upload and the
simulator's breach are in tests/test_sim_drone_fence.py.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from shapely.geometry import LineString

from gcs.errors import UserError
from gcs.mavlink.autopilot import Autopilot
from gcs.plan.air_plan import drop_route, drop_waypoint_seq, mission_items, plan_from_drop_points
from planner import no_fly
from planner.drop_points import DropPoints
from planner.geo import enu2_to_latlon, latlon_to_enu2
from planner.scenario import ScenarioError, from_dict, load
from protocol.mavlink import mavlink
from tests.support.incidents import small_incident

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "sarasota_no_fly.yaml"
# Across the straight line from the staging point [-80, -80] to a drop at [50, 0].
SCHOOL = {"name": "school", "polygon_enu": [[-30, -70], [0, -70], [0, -20], [-30, -20]]}
TANK = {"name": "tank farm", "center_enu": [40, 60], "radius_m": 20}


def _scenario(*zones, margin: float = 10.0, **changes):
    flight = {"climb_mps": 5, "descent_mps": 3, "no_fly_margin_m": margin}
    return from_dict(small_incident(no_fly=list(zones), flight=flight, **changes))


def _error(*zones, **changes) -> str:
    with pytest.raises(ScenarioError) as err:
        _scenario(*zones, **changes)
    return str(err.value)


def test_zones_load_in_enu_and_in_wgs84_alike():
    enu = _scenario(SCHOOL, TANK)
    o = enu.origin
    as_latlon = [list(enu2_to_latlon(p, o)) for p in SCHOOL["polygon_enu"]]
    wgs = _scenario({"name": "school", "polygon": as_latlon},
                    {"name": "tank farm", "center": list(enu2_to_latlon((40, 60), o)),
                     "radius_m": 20})
    for a, b in zip(no_fly.zones(enu), no_fly.zones(wgs), strict=True):
        assert a.name == b.name and a.radius_m == b.radius_m
        assert a.shape().symmetric_difference(b.shape()).area < 1e-3  # m^2
    school = no_fly.zones(wgs)[0]
    assert school.vertices_latlon == tuple(tuple(p) for p in as_latlon)  # as the file gave


@pytest.mark.parametrize(("zone", "words"), [
    ({"name": "z"}, "no_fly[0] = {...}: zone 'z': give exactly one of polygon_enu, polygon"),
    ({"name": "z", "center_enu": [0, 0]}, "a circle needs radius_m"),
    ({"name": "z", "polygon_enu": [[0, 0], [1, 0], [0, 1]], "radius_m": 3},
     "radius_m is only for a circle"),
    ({"name": "z", "polygon_enu": [[0, 0], [10, 10], [10, 0], [0, 10]]},
     "is not a simple polygon (Self-intersection"),
    ({"name": "z", "polygon_enu": [[0, 0], [1, 1], [2, 2]]}, "polygon_enu encloses no area"),
    ({"name": "z", "polygon_enu": [[0, 0], [1, 0]]}, "no_fly[0].polygon_enu = [[0, 0], [1, 0]]"),
    ({"name": "z", "polygon": [[95, 0], [0, 1], [1, 1]]}, "no_fly[0].polygon[0][0] = 95"),
    ({"name": "z", "center_enu": [0, 0], "radius_m": -1}, "no_fly[0].radius_m = -1"),
    ({"name": "z", "circle": [0, 0]}, "no_fly[0].circle: unknown field"),
])
def test_a_bad_zone_is_one_line_naming_the_field(zone, words):
    message = _error(zone)
    assert words in message and "\n" not in message


def test_the_staging_point_or_a_drone_start_in_a_zone_or_its_margin_is_refused():
    message = _error({"name": "yard", "center_enu": [-80, -70], "radius_m": 5})
    assert "staging [-80.0, -80.0] lies within flight.no_fly_margin_m (10 m) of no-fly " \
           "zone 'yard'" in message
    assert "duplicate" not in _error(SCHOOL, SCHOOL) and "is used twice" in _error(SCHOOL,
                                                                                  SCHOOL)


def test_a_closed_ring_loses_its_repeated_vertex():
    ring = [*SCHOOL["polygon_enu"], SCHOOL["polygon_enu"][0]]
    zone = no_fly.zones(_scenario({"name": "school", "polygon_enu": ring}))[0]
    assert len(zone.vertices_enu) == 4


def test_the_route_goes_round_the_zone_with_the_margin_and_is_deterministic():
    scenario = _scenario(SCHOOL, TANK, margin=10.0)
    zones = no_fly.zones(scenario)
    start, goal, box = (-80.0, -80.0), (50.0, 0.0), (-120.0, 120.0, -120.0, 120.0)
    assert LineString([start, goal]).intersects(zones[0].shape())  # the straight line is not
    turns = no_fly.route(start, goal, zones, 10.0, box)
    assert turns  # it turns
    clearance = no_fly.path_clearance_m([start, *turns, goal], zones)
    assert clearance >= 10.0 * 0.99  # the 64-gon of a circle, the 16-gon corners
    straight = math.dist(start, goal)
    length = sum(math.dist(a, b) for a, b in zip([start, *turns], [*turns, goal],
                                                 strict=True))
    assert straight < length < 1.3 * straight  # round the zone, not the long way
    assert no_fly.route(start, goal, zones, 10.0, box) == turns  # the same every time
    assert no_fly.route(start, (-80.0, 80.0), zones, 10.0, box) == []  # clear: straight


def test_no_way_round_inside_the_fence_refuses_the_route():
    wall = {"name": "wall", "polygon_enu": [[-100, -40], [100, -40], [100, -30], [-100, -30]]}
    zones = no_fly.zones(_scenario(wall))
    with pytest.raises(no_fly.NoFlyError, match="no path from .* stays 10 m clear"):
        no_fly.route((-80, -80), (50, 0), zones, 10.0, (-105, 105, -105, 105))


def test_a_drop_goal_in_a_zone_moves_to_the_nearest_admissible_point():
    zones = no_fly.zones(_scenario(SCHOOL))
    placed = no_fly.admissible_drop((-5, -45), zones, 10.0, (-100, 100, -100, 100), "drone-1")
    # The nearest way out of the school is east, across its edge at x = 0, plus the margin.
    assert placed.zone == "school"
    assert placed.enu[0] == pytest.approx(10.5, abs=0.01) and placed.enu[1] == pytest.approx(-45)
    assert placed.moved_m == pytest.approx(15.5, abs=0.01)
    assert no_fly.zone_at(placed.enu, zones, 10.0) is None
    assert placed.note("drone-1", (-5, -45)) == (
        "drone-1: drop goal [-5.0, -45.0] lies in no-fly zone 'school': moved 15.5 m to "
        "[10.5, -45.0], the nearest admissible point")
    kept = no_fly.admissible_drop((50, 0), zones, 10.0, (-100, 100, -100, 100))
    assert kept.enu == (50.0, 0.0) and kept.zone is None


def test_a_region_the_zones_fill_refuses_the_drop_with_the_reason():
    # A scenario would refuse its staging point inside: the zone list is built directly.
    zones = [no_fly.Zone("all", center_enu=(0.0, 0.0), center_latlon=(0.0, 0.0),
                         radius_m=500.0)]
    with pytest.raises(no_fly.NoFlyError, match="leave no admissible point .* drop refused"):
        no_fly.admissible_drop((10, 10), zones, 10.0, (-100, 100, -100, 100), "drone-1")


def _plan(scenario, goal):
    return plan_from_drop_points(scenario, DropPoints({"drone-1": goal}, True, None))


def test_the_plan_moves_a_drop_out_of_a_zone_and_the_mission_flies_round_it():
    scenario = _scenario(SCHOOL, TANK)
    plan = _plan(scenario, (-5.0, -45.0))  # inside the school
    drop = plan.drops[0]
    assert drop.no_fly_note and "moved 15.5 m" in drop.no_fly_note
    assert latlon_to_enu2(drop.lat, drop.lon, scenario.origin) == pytest.approx(drop.enu,
                                                                                abs=1e-3)
    plan = _plan(scenario, (50.0, 0.0))
    drop = plan.drops[0]
    assert drop.no_fly_note is None
    route = drop_route(drop, scenario)
    assert route.out and route.back == route.out[::-1]
    for autopilot in (Autopilot.ARDUPILOT, Autopilot.PX4):
        items = mission_items(drop, scenario, autopilot)
        wp = drop_waypoint_seq(items)
        assert wp is not None and (items[wp].command == mavlink.MAV_CMD_NAV_PAYLOAD_PLACE
                                   or items[wp + 1].command == mavlink.MAV_CMD_DO_GRIPPER)
        assert (items[wp].lat, items[wp].lon) == pytest.approx((drop.lat, drop.lon), abs=1e-7)
        # The flown polyline: take-off at home, every NAV item with a position in order (a
        # place's descent and climb over one point count once), RTL home.
        flown = [it for it in items if it.command == mavlink.MAV_CMD_NAV_TAKEOFF
                 or (it.command in (mavlink.MAV_CMD_NAV_WAYPOINT,
                                    mavlink.MAV_CMD_NAV_PAYLOAD_PLACE)
                     and it.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT)]
        path = []
        for it in flown:
            point = latlon_to_enu2(it.lat, it.lon, scenario.origin)
            if not path or point != path[-1]:
                path.append(point)
        path.append(path[0])  # RTL
        assert len(path) == 2 + 2 * len(route.out) + 1
        assert no_fly.path_clearance_m(path, no_fly.zones(scenario)) >= 9.9


def test_a_drop_the_zones_cannot_reach_is_refused_as_a_user_error():
    wall = {"name": "wall", "polygon_enu": [[-100, -40], [100, -40], [100, -30], [-100, -30]]}
    scenario = _scenario(wall)
    scenario = scenario.model_copy(update={"flight": scenario.flight.model_copy(
        update={"fence_margin_m": 0.0})})
    with pytest.raises(UserError, match="scenario no_fly: drone-1 route: no path .* refused"):
        _plan(scenario, (50.0, 0.0))


def test_the_sarasota_no_fly_config_puts_the_school_between_staging_and_drop():
    scenario = load(CONFIG)
    zones = no_fly.zones(scenario)
    assert [z.name for z in zones] == ["school", "tank farm"]
    drop = (72.6, 3.4)  # configs/sarasota.yaml's converged drop point (drop_points)
    assert LineString([scenario.staging, drop]).intersects(zones[0].shape())
    r, m = scenario.region, scenario.flight.fence_margin_m
    turns = no_fly.route(scenario.staging, drop, zones, scenario.flight.no_fly_margin_m,
                         (r.xmin - m, r.xmax + m, r.ymin - m, r.ymax + m))
    assert turns
    assert no_fly.path_clearance_m([scenario.staging, *turns, drop], zones) >= 9.9


def test_a_start_within_the_margin_leaves_it_and_a_start_inside_a_zone_is_refused():
    # A drone in flight that cut a corner: 4 m from the school's west edge (margin 10 m).
    zones = no_fly.zones(_scenario(SCHOOL))
    box = (-120.0, 120.0, -120.0, 120.0)
    start = (-34.0, -45.0)
    turns = no_fly.route(start, (50.0, 0.0), zones, 10.0, box)
    assert turns
    school = zones[0].shape()
    assert LineString([start, turns[0]]).distance(school) >= 0.9 * 4.0 - 1e-6
    assert LineString([turns[0], *turns[1:], (50.0, 0.0)]).distance(school) >= 9.9
    with pytest.raises(no_fly.NoFlyError, match="the start .* lies in no-fly zone 'school'"):
        no_fly.route((-10.0, -45.0), (50.0, 0.0), zones, 10.0, box)
    with pytest.raises(no_fly.NoFlyError, match="the goal .* within 10 m of no-fly zone"):
        no_fly.route((-80.0, -80.0), (5.0, -45.0), zones, 10.0, box)


def test_the_dry_run_lines_say_the_move_and_the_turns():
    from gcs.plan.summary import drop_lines

    scenario = _scenario(SCHOOL, TANK)
    moved = drop_lines(scenario, _plan(scenario, (-5.0, -45.0)))
    assert moved[0] == ("gcs plan: drone-1: drop goal [-5.0, -45.0] lies in no-fly zone "
                        "'school': moved 15.5 m to [10.5, -45.0], the nearest admissible point")
    (line,) = drop_lines(scenario, _plan(scenario, (50.0, 0.0)))
    assert "via 2 turns round no-fly zones" in line
