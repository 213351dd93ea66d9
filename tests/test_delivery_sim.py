"""Delivering the sensor robot in the simulator, measured where it lands.

A release at 30 m in a 5 m/s crosswind, once from the planned point and once from the
point the GCS offsets upwind (planner.delivery): the simulator's fall (its own integrator)
is compared with an independent integration (scipy's solve_ivp), and the landing errors
are measured. A payload place whose ground lies beyond the maximum descent releases
nothing, says ArduCopter's line and climbs back. All on the manual clock, no sockets.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gcs.mavlink.autopilot import Autopilot
from gcs.plan.air_plan import PlannedDrop, mission_items, release_drift
from planner.geo import enu2_to_latlon
from planner.scenario import Scenario, from_dict
from protocol.mavlink import mavlink as M
from tests.support.sim_drone_kit import SimBench

WIND_FROM_DEG = 270.0  # from the west: blows toward the east, across the northward track
WIND_MPS = 5.0
TARGET = (0.0, 40.0)


def _scenario(delivery: dict[str, Any], *, wind: bool = True) -> Scenario:
    importance: dict[str, Any] = {"spill": [10.0, 10.0], "sigma_x": 10, "sigma_y": 10}
    if wind:
        importance["wind"] = {"from_deg": WIND_FROM_DEG, "speed_mps": WIND_MPS}
    return from_dict({
        "name": "delivery", "incident": "delivery",
        "origin": {"lat": 27.338, "lon": -82.528, "alt_m": 5.0},
        "region": {"xmin": -50, "xmax": 50, "ymin": -50, "ymax": 50},
        "importance": importance, "staging": [0.0, -40.0],
        "agents": [{"id": "drone-1", "type": "drone", "speed_mps": 8.0, "altitude_m": 30,
                    "payload": {"id": "sensor-1", "mass_kg": 2.5, "drag_area_m2": 0.04},
                    "delivery": delivery},
                   {"id": "ugv-1", "type": "ground_robot", "speed_mps": 1.0}],
        "flight": {"climb_mps": 5.0, "descent_mps": 1.5, "accel_mps2": 5.0,
                   "acceptance_radius_m": 0.5, "hold_s": 1.0},
    })


def _planned(scen: Scenario, drift: tuple[float, float]) -> PlannedDrop:
    d = scen.drones[0]
    delivery = scen.delivery_of(d)
    lat, lon = enu2_to_latlon(TARGET, scen.origin)
    return PlannedDrop(d.id, 1, "sensor-1", 1.25, 1.0, TARGET, lat, lon, 30.0, d.speed_mps,
                       method=delivery.method, max_descent_m=delivery.max_descent_m,
                       release_height_m=delivery.release_height_m, drift=drift)


def _fly(scen: Scenario, drop: PlannedDrop, vehicle_s: float = 120.0):
    """Fly the GCS's mission for `drop` to its end; (drops, STATUSTEXT lines, drone)."""
    items = mission_items(drop, scen, Autopilot.ARDUPILOT)
    handed: list[float] = []  # vehicle time at which each report reached on_drop
    with SimBench(scen, speedup=1.0, gps_fix_delay_s=1.0,
                  on_drop=lambda _r: handed.append(bench.clock.now())) as bench:
        gcs = bench.gcs()
        gcs.recv("STATUSTEXT", timeout=5.0, condition=lambda m: m.text.startswith("EKF3"))
        ack = gcs.upload([(i.frame, i.command, i.param1, i.param2, i.param3, i.param4, i.x,
                           i.y, i.z) for i in items])
        assert ack.type == M.MAV_MISSION_ACCEPTED
        assert gcs.set_mode(4).result == M.MAV_RESULT_ACCEPTED  # GUIDED
        gcs.arm_when_ready()
        assert gcs.command(M.MAV_CMD_MISSION_START).result == M.MAV_RESULT_ACCEPTED
        lines = [m.text for m in gcs.collect(vehicle_s) if m.get_type() == "STATUSTEXT"]
        for report, at in zip(bench.drops, handed, strict=True):  # once it is on the ground
            assert at - report.t_sim == pytest.approx(report.fall_s, abs=0.11)
        return bench.drops, lines, bench.drones[0]


def _reference_landing(release: tuple[float, float], height: float,
                       wind: tuple[float, float]) -> np.ndarray:
    """An independent integration of the fall (adaptive RK45, tight tolerances)."""
    k = 0.5 * 1.225 * 0.04 / 2.5

    def rhs(_t, s):
        rel = s[3:] - np.array([wind[0], wind[1], 0.0])
        return np.concatenate([s[3:], -k * np.linalg.norm(rel) * rel - [0, 0, 9.80665]])

    ground = lambda _t, s: s[2]  # noqa: E731
    ground.terminal = True
    sol = solve_ivp(rhs, (0.0, 60.0), [release[0], release[1], height, 0, 0, 0],
                    events=ground, rtol=1e-10, atol=1e-10)
    return sol.y_events[0][0][:2]


def test_release_in_a_crosswind_lands_on_the_plan_only_with_the_upwind_offset():
    scen = _scenario({"method": "release"})
    offset = release_drift(scen, scen.drones[0], 30.0 - 0.5)
    assert offset[0] > 1.0 and abs(offset[1]) < 1e-9  # the wind blows it east
    errors = {}
    for name, drift in (("without", (0.0, 0.0)), ("with", offset)):
        drops, lines, _ = _fly(scen, _planned(scen, drift))
        assert len(drops) == 1 and "Gripper load released" in lines
        d = drops[0]
        height = d.alt_m - 0.5  # the load hangs half a metre below the drone
        assert d.alt_m == pytest.approx(30.0, abs=0.2)
        reference = _reference_landing(d.release_enu, height, (WIND_MPS, 0.0))
        assert math.dist(d.enu, reference) < 0.05  # the simulator's fall is the physics
        errors[name] = math.dist(d.enu, TARGET)
        if name == "without":  # the drift the ballistic model predicts, as measured
            drifted = np.subtract(d.enu, d.release_enu)
            assert drifted[0] == pytest.approx(offset[0], abs=0.05)
    assert errors["with"] < 2.0
    assert errors["with"] < 0.3 < offset[0] - 0.3 < errors["without"]


def test_place_releases_near_the_ground_and_the_robot_rests_below_the_drone():
    scen = _scenario({"method": "place", "max_descent_m": 40})
    drops, lines, drone = _fly(scen, _planned(scen, (0.0, 0.0)))
    assert len(drops) == 1
    d = drops[0]
    assert d.alt_m < 1.5  # released with the load on the ground, not from 30 m
    assert math.dist(d.enu, TARGET) < 0.6
    place = [t for t in lines if t.startswith("PayloadPlace")]
    assert place[0].startswith("PayloadPlace: payload release thrust threshold")
    assert "PayloadPlace: Releasing the gripper" in place
    assert lines.index("PayloadPlace: Releasing the gripper") < lines.index(
        "Gripper load released")
    assert not drone.armed and drone.landed  # climbed back, flew home (RTL) and landed


def test_place_without_ground_within_the_maximum_descent_releases_nothing_and_returns():
    scen = _scenario({"method": "place", "max_descent_m": 10})
    drops, lines, drone = _fly(scen, _planned(scen, (0.0, 0.0)))
    assert drops == []
    assert "PayloadPlace: Reached maximum descent" in lines
    assert "Gripper load released" not in lines and drone.gripper.loaded
    assert not drone.armed and drone.landed
    assert math.dist((drone.kin.east, drone.kin.north), (0.0, -40.0)) < 1.0  # home
