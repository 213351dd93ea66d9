"""Delivery in the plan: the scenario's fields, the wind convention, the ballistic fall
(against an independent integration) and the missions it shapes. No sockets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gcs.mavlink.autopilot import Autopilot
from gcs.plan.air_plan import PlannedDrop, drop_waypoint_seq, mission_items, release_drift
from planner.delivery import ballistic_drift, release_point, wind_vector
from planner.geo import latlon_to_enu2
from planner.scenario import ScenarioError, from_dict
from protocol.mission_item import MAV_CMD_NAV_WAYPOINT
from tests.support.incidents import small_incident


def _scenario(delivery=None, wind=None, **drone):
    data = small_incident()
    if wind is not None:
        data["importance"]["wind"] = wind
    data["agents"][0].update(drone)
    if delivery is not None:
        data["agents"][0]["delivery"] = delivery
    return from_dict(data, "s.yaml")


@pytest.mark.parametrize(("delivery", "where", "agent"), [
    ({"method": "drop"}, "agents[0].delivery.method = \"drop\": Input should be 'place' or "
     "'release'", 0),
    ({"max_descent": 40}, "agents[0].delivery.max_descent: unknown field (did you mean "
     "max_descent_m?)", 0),
    ({"release_height_m": 12}, "delivery.release_height_m 12 must be below altitude_m (10)", 0),
    ({"max_wind_mps": 0}, "agents[0].delivery.max_wind_mps = 0: Input should be greater than 0",
     0),
    ({"method": "place"}, "delivery is only for drones, not a ground_robot", 1),
])
def test_delivery_fields_are_checked_with_one_line_naming_the_field(delivery, where, agent):
    data = small_incident()
    data["agents"][agent]["delivery"] = delivery
    with pytest.raises(ScenarioError) as err:
        from_dict(data, "s.yaml")
    assert where in str(err.value) and "\n" not in str(err.value)
    assert str(err.value).startswith("s.yaml: ")


def test_defaults_place_a_sensor_robot_and_limits_follow_the_method():
    scen = _scenario()
    d = scen.drones[0]
    assert scen.delivery_of(d).method == "place" and scen.delivery_of(d).max_descent_m == 40
    assert scen.max_release_height_of(d) == 1.5 + 3.0
    assert scen.delivery_of(d).wind_limit_mps == 12.0
    rel = _scenario({"method": "release"})
    assert rel.max_release_height_of(rel.drones[0]) == 10 + 5.0
    assert rel.delivery_of(rel.drones[0]).wind_limit_mps == 8.0
    assert scen.payload_of(d).mass_kg == 2.5 and scen.payload_of(d).drag_area_m2 == 0.04


def test_wind_blows_from_from_deg_and_the_papers_form_from_the_south():
    west = _scenario(wind={"from_deg": 270, "speed_mps": 5.0}).importance
    assert wind_vector(west) == pytest.approx((5.0, 0.0), abs=1e-12)  # toward the east
    north_east = _scenario(wind={"from_deg": 45, "speed_mps": 2.0}).importance
    assert wind_vector(north_east) == pytest.approx((-math.sqrt(2), -math.sqrt(2)))
    assert wind_vector(_scenario(wind={"k": 0.1, "y0": 0, "speed_mps": 4}).importance) == (
        0.0, 4.0)


@pytest.mark.parametrize(("height", "wind", "velocity"), [
    (30.0, (5.0, 0.0), (0.0, 0.0, 0.0)), (80.0, (-3.0, 4.0), (2.0, 0.0, 0.0))])
def test_ballistic_fall_matches_an_independent_integration(height, wind, velocity):
    fall = ballistic_drift(height, 2.5, 0.04, wind, velocity)
    k = 0.5 * 1.225 * 0.04 / 2.5

    def rhs(_t, s):
        rel = s[3:] - np.array([*wind, 0.0])
        return np.concatenate([s[3:], -k * np.linalg.norm(rel) * rel - [0, 0, 9.80665]])

    ground = lambda _t, s: s[2]  # noqa: E731
    ground.terminal = True
    sol = solve_ivp(rhs, (0, 120), [0, 0, height, *velocity], events=ground, rtol=1e-10,
                    atol=1e-10)
    assert fall.drift == pytest.approx(tuple(sol.y_events[0][0][:2]), abs=1e-3)
    assert fall.time_s == pytest.approx(sol.t_events[0][0], abs=1e-3)
    assert release_point((10.0, 10.0), fall) == pytest.approx(
        (10.0 - fall.drift[0], 10.0 - fall.drift[1]))
    assert ballistic_drift(height, 2.5, 0.04, (0.0, 0.0)).drift == pytest.approx((0, 0))


def test_a_release_mission_flies_upwind_of_the_point_and_a_place_to_the_point():
    scen = _scenario({"method": "release"}, wind={"from_deg": 270, "speed_mps": 5.0},
                     altitude_m=30)
    drone = scen.drones[0]
    drift = release_drift(scen, drone, 29.5)
    assert drift[0] == pytest.approx(1.446, abs=0.01) and drift[1] == pytest.approx(0, abs=1e-9)
    placed = _scenario(altitude_m=30)
    assert release_drift(placed, placed.drones[0], 29.5) == (0.0, 0.0)  # a place: no fall
    from planner.geo import enu2_to_latlon

    lat, lon = enu2_to_latlon((20.0, 0.0), scen.origin)
    drop = PlannedDrop(drone.id, 3, "sensor-1", 5.0, 1.0, (20.0, 0.0), lat, lon, 30.0, 15.0,
                       method="release", drift=drift)
    items = mission_items(drop, scen, Autopilot.ARDUPILOT)
    wp = items[drop_waypoint_seq(items)]
    assert wp.command == MAV_CMD_NAV_WAYPOINT
    east, north = latlon_to_enu2(wp.lat, wp.lon, scen.origin)
    assert (east, north) == pytest.approx((20.0 - drift[0], 0.0), abs=0.02)  # upwind (west)
