"""Qualitative behaviour of the three strategies on Sarasota and on small scenarios."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from planner import scenario as scenario_mod
from planner.importance import from_scenario
from planner.integrals import partition
from planner.metrics import time_to_loss
from planner.strategies import STRATEGIES, StrategyError, simulate

SARASOTA = Path(__file__).resolve().parents[1] / "configs" / "sarasota.yaml"
GROUND_SPEED = 1.25
DRONE_SPEED = 15.0


@pytest.fixture(scope="module")
def sarasota() -> scenario_mod.Scenario:
    return scenario_mod.load(SARASOTA)


@pytest.fixture(scope="module")
def runs(sarasota: scenario_mod.Scenario) -> dict:
    return {s: simulate(sarasota, s) for s in STRATEGIES}


def small(agents: list[dict], t_final: float = 60.0, **control: float) -> scenario_mod.Scenario:
    return scenario_mod.from_dict({
        "name": "small", "incident": "small",
        "origin": {"lat": 27.0, "lon": -82.0},
        "region": {"xmin": -60, "xmax": 60, "ymin": -40, "ymax": 40},
        "importance": {"kind": "gaussian", "spill": [30, 5], "sigma_x": 8, "sigma_y": 12},
        "control": {"t_final_s": t_final, **control},
        "staging": [-55, -35],
        "agents": agents,
    })


def test_every_loss_curve_starts_at_one(runs: dict) -> None:
    for r in runs.values():
        assert r.loss[0] == 1.0
        assert r.loss_raw[0] > 0
        assert np.all(np.isfinite(r.loss))
        assert r.t[0] == 0.0 and r.t[-1] == pytest.approx(600.0)


def test_ground_only_never_exceeds_the_ground_speed(runs: dict) -> None:
    r = runs["ground-only"]
    assert "drone" not in r.agent_types
    assert "sensor-1" in r.agent_ids  # the drone's sensor walks in its place
    assert np.nanmax(r.speeds) <= GROUND_SPEED * (1 + 1e-9)
    assert np.nanmax(r.speeds) == pytest.approx(GROUND_SPEED)
    assert r.drop_time_s is None


def test_standard_lets_the_drone_exceed_the_ground_speed(runs: dict) -> None:
    r = runs["standard"]
    drone = r.agent_ids.index("drone-1")
    assert np.nanmax(r.speeds[:, drone]) > 2 * GROUND_SPEED
    assert np.nanmax(r.speeds[:, drone]) <= DRONE_SPEED * (1 + 1e-9)
    ground = [i for i, k in enumerate(r.agent_types) if k != "drone"]
    assert np.nanmax(r.speeds[:, ground]) <= GROUND_SPEED * (1 + 1e-9)
    assert set(r.agent_layers) == {"ground"}  # one layer


def test_two_layer_drops_at_the_air_centroid_after_distance_over_speed(
        runs: dict, sarasota: scenario_mod.Scenario) -> None:
    r = runs["two-layer"]
    assert r.drop_time_s is not None and len(r.drops) == 1
    drop = r.drops[0]
    assert (drop.drone_id, drop.sensor_id) == ("drone-1", "sensor-1")
    # One drone: its air-layer cell is all of Q, so its goal is phi's centroid over Q.
    phi = from_scenario(sarasota)
    goal = partition(np.array([sarasota.staging]), sarasota.region.bounds, phi).centroids[0]
    assert math.dist(drop.position, goal) < sarasota.control.drop_tolerance_m
    distance = math.dist(sarasota.staging, goal)
    # Full speed most of the way, then the gain-1 exponential approach into 0.1 m.
    assert distance / DRONE_SPEED < drop.t < distance / DRONE_SPEED + 8.0
    # The record holds the drop instant twice: the drone before, its sensor after.
    k = int(np.flatnonzero(r.t == drop.t)[1])
    d, s = r.agent_ids.index("drone-1"), r.agent_ids.index("sensor-1")
    assert r.active[k - 1, d] and not r.active[k - 1, s]
    assert r.active[k, s] and not r.active[k, d]
    assert np.allclose(r.positions[k, s], r.positions[k - 1, d])
    assert r.loss[k] < r.loss[k - 1]  # the sensor lands where it matters most
    assert not r.active[-1, d]


def test_two_layer_reaches_18_5_percent_far_earlier_with_a_similar_final_loss(
        runs: dict) -> None:
    t_two = time_to_loss(runs["two-layer"].t, runs["two-layer"].loss, 0.185)
    t_ground = time_to_loss(runs["ground-only"].t, runs["ground-only"].loss, 0.185)
    assert t_two is not None and t_ground is not None
    assert t_two < 0.5 * t_ground
    finals = [r.loss[-1] for r in runs.values()]
    assert max(finals) - min(finals) < 0.05 * max(finals)


def test_area_shares_of_the_sensing_layer_sum_to_one(runs: dict) -> None:
    for r in runs.values():
        ground = np.array([lay == "ground" for lay in r.agent_layers])
        shares = np.where(r.active[:, ground], r.area_share[:, ground], 0.0).sum(axis=1)
        assert np.allclose(shares, 1.0, atol=1e-9)


def test_agents_stay_within_their_speed_limits_and_the_region(runs: dict) -> None:
    for r in runs.values():
        assert np.all(np.nan_to_num(r.speeds) <= r.speed_limits[None, :] * (1 + 1e-9))
        xmin, xmax, ymin, ymax = r.bounds
        p = r.positions[r.active]
        assert np.all((p[:, 0] >= xmin) & (p[:, 0] <= xmax))
        assert np.all((p[:, 1] >= ymin) & (p[:, 1] <= ymax))


def test_several_drones_drop_together_and_firefighters_walk() -> None:
    sc = small([
        {"id": "d1", "type": "drone", "speed_mps": 8, "payload": {"id": "s1", "speed_mps": 0.5}},
        {"id": "d2", "type": "drone", "speed_mps": 6, "start": [50, -30],
         "payload": {"id": "s2", "speed_mps": 0.7}},
        {"id": "g1", "type": "ground_robot", "speed_mps": 0.5},
        {"id": "f1", "type": "firefighter", "speed_mps": 1.5, "start": [-50, 30]},
    ])
    r = simulate(sc, "two-layer")
    assert r.agent_ids == ["d1", "d2", "g1", "f1", "s1", "s2"]
    assert r.agent_layers == ["air", "air", "ground", "ground", "ground", "ground"]
    assert r.drop_time_s is not None and len(r.drops) == 2
    assert {d.t for d in r.drops} == {r.drop_time_s}
    k = int(np.flatnonzero(r.t == r.drop_time_s)[1])
    for drone, sensor in (("d1", "s1"), ("d2", "s2")):
        i, j = r.agent_ids.index(drone), r.agent_ids.index(sensor)
        assert np.allclose(r.positions[k, j], r.positions[k - 1, i])
        assert np.nanmax(r.speeds[:, j]) <= r.speed_limits[j] * (1 + 1e-9)
    # Before the drop the two drones split Q between them: their goals are apart.
    goals = r.goals[k - 1, :2]
    assert math.dist(goals[0], goals[1]) > 10
    f = r.agent_ids.index("f1")
    assert np.nanmax(r.speeds[:, f]) == pytest.approx(1.5)

    std = simulate(sc, "standard")
    assert std.agent_ids == ["d1", "d2", "g1", "f1"]
    assert std.drop_time_s is None
    assert np.nanmax(std.speeds[:, 0]) > 1.5

    ground = simulate(sc, "ground-only")
    assert ground.agent_ids == ["g1", "f1", "s1", "s2"]
    assert np.nanmax(ground.speeds[:, 2]) <= 0.5 * (1 + 1e-9)


def test_drop_time_converges_as_the_step_halves() -> None:
    sc = small([
        {"id": "d1", "type": "drone", "speed_mps": 10},
        {"id": "g1", "type": "ground_robot", "speed_mps": 1.0},
        {"id": "g2", "type": "ground_robot", "speed_mps": 1.0},
    ], t_final=40.0)
    events = []
    for step in (0.1, 0.05, 0.025):
        r = simulate(sc, "two-layer", max_step=step)
        events.append((r.drop_time_s, time_to_loss(r.t, r.loss, 0.5)))
    for a, b in zip(events, events[1:], strict=False):
        assert abs(a[0] - b[0]) < 0.01
        assert abs(a[1] - b[1]) < 0.01


def test_agents_at_rest_stay_put_and_the_run_ends_converged() -> None:
    sc = small([{"id": "g1", "type": "ground_robot", "speed_mps": 2.0},
                {"id": "g2", "type": "ground_robot", "speed_mps": 2.0}], t_final=120.0)
    r = simulate(sc, "ground-only")
    assert np.all(r.speeds[-50:] == 0.0)
    assert np.all(r.positions[-50:] == r.positions[-1])
    dist = np.hypot(*(r.goals[-1] - r.positions[-1]).T)
    assert np.all(dist <= sc.control.deadband_m)


def test_drones_sense_alternative_counts_the_drone_before_the_drop(runs: dict,
                                                                  sarasota) -> None:
    alt = simulate(sarasota, "two-layer", drones_sense=True)
    main = runs["two-layer"]
    assert alt.drop_time_s == pytest.approx(main.drop_time_s)
    k = int(np.flatnonzero(main.t == main.drop_time_s)[0])  # just before the drop
    # The drone sitting on the centroid covers Q far better than three slow robots do.
    assert alt.loss[k] < main.loss[k]
    assert alt.loss[-1] == pytest.approx(main.loss[-1], rel=1e-3)


def test_two_layer_without_ground_agents_is_a_clear_error() -> None:
    sc = small([{"id": "d1", "type": "drone", "speed_mps": 5}])
    with pytest.raises(StrategyError, match="no ground agents"):
        simulate(sc, "two-layer")
    r = simulate(sc, "two-layer", drones_sense=True)
    assert r.drop_time_s is not None and r.loss[0] == 1.0
