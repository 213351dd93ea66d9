"""Scenario validation: the Sarasota file loads, and each kind of mistake is one clear line."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from planner import geo
from planner.scenario import ScenarioError, from_dict, load

ROOT = Path(__file__).resolve().parents[1]
SARASOTA = ROOT / "configs" / "sarasota.yaml"


@pytest.fixture()
def raw() -> dict:
    return yaml.safe_load(SARASOTA.read_text())


def test_sarasota_matches_the_paper() -> None:
    sc = load(SARASOTA)
    assert sc.region.bounds == (-225, 325, -225, 225)
    imp = sc.importance
    assert (imp.spill, imp.sigma_x, imp.sigma_y) == ((266.5, 30.0), 10, 120)
    assert imp.wind is not None and (imp.wind.k, imp.wind.y0) == (0.1, 20)
    assert (sc.control.gain, sc.control.deadband_m, sc.control.t_final_s) == (1.0, 0.02, 600)
    assert sc.control.drop_tolerance_m == 0.1
    assert [d.speed_mps for d in sc.drones] == [15]
    assert [g.speed_mps for g in sc.ground_agents] == [1.25, 1.25, 1.25]
    assert all(sc.start_of(a) == (-220, -140) for a in sc.agents)
    drone = sc.drones[0]
    assert sc.payload_of(drone).speed_mps == 1.25
    assert sc.sysid_of(drone) == 1


def test_origin_round_trip() -> None:
    sc = load(SARASOTA)
    lat, lon = geo.enu2_to_latlon((266.5, 30.0), sc.origin)
    assert 27.0 < lat < 28.0 and -83.0 < lon < -82.0
    e, n = geo.latlon_to_enu2(lat, lon, sc.origin)
    assert abs(e - 266.5) < 1e-6 and abs(n - 30.0) < 1e-6


def _error(data: dict) -> str:
    with pytest.raises(ScenarioError) as info:
        from_dict(data, "s.yaml")
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("s.yaml: ")
    return msg


def test_wrong_type_names_field_and_value(raw: dict) -> None:
    raw["agents"][1]["speed_mps"] = "fast"
    msg = _error(raw)
    assert "agents[1].speed_mps" in msg and '"fast"' in msg


def test_out_of_range_names_field(raw: dict) -> None:
    raw["agents"][0]["speed_mps"] = -3
    msg = _error(raw)
    assert "agents[0].speed_mps = -3" in msg and "greater than 0" in msg


def test_missing_field(raw: dict) -> None:
    del raw["importance"]["sigma_y"]
    assert "importance.sigma_y: missing" in _error(raw)


def test_unknown_field_is_rejected(raw: dict) -> None:
    raw["control"]["gian"] = 2
    assert "control.gian: unknown field" in _error(raw)


def test_region_order_and_points_inside(raw: dict) -> None:
    bad = copy.deepcopy(raw)
    bad["region"]["xmin"] = 400
    assert "xmin (400.0) must be below xmax" in _error(bad)
    bad = copy.deepcopy(raw)
    bad["staging"] = [-900, 0]
    assert "staging [-900.0, 0.0] lies outside" in _error(bad)


def test_firefighter_speed_and_drone_only_fields(raw: dict) -> None:
    bad = copy.deepcopy(raw)
    bad["agents"].append({"id": "ff-1", "type": "firefighter", "speed_mps": 4})
    assert "a firefighter on foot moves 1.0-2.0 m/s" in _error(bad)
    bad = copy.deepcopy(raw)
    bad["agents"][1]["sysid"] = 7
    assert "sysid is only for drones" in _error(bad)


def test_duplicate_ids_and_sysids(raw: dict) -> None:
    bad = copy.deepcopy(raw)
    bad["agents"][2]["id"] = "ugv-1"
    assert "'ugv-1' is used twice" in _error(bad)
    bad = copy.deepcopy(raw)
    bad["agents"].append({"id": "drone-2", "type": "drone", "speed_mps": 10, "sysid": 1})
    assert "sysids [1, 1] are not unique" in _error(bad)


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="no such file"):
        load(tmp_path / "absent.yaml")
    broken = tmp_path / "broken.yaml"
    broken.write_text("region: [1, 2\nname: x\n")
    with pytest.raises(ScenarioError, match=r"not valid YAML at line \d+"):
        load(broken)
    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(ScenarioError, match="expected a mapping"):
        load(listy)


def test_non_finite_and_absurd_numbers_are_rejected(raw: dict) -> None:
    for path, value, expected in [
        (("agents", 0, "speed_mps"), float("inf"), "finite number"),
        (("control", "t_final_s"), float("nan"), "finite number"),
        (("control", "t_final_s"), 1e9, "less than or equal to 86400"),
        (("agents", 1, "speed_mps"), 1000, "less than or equal to 100"),
        (("region", "xmax"), float("inf"), "finite number"),
        (("region", "xmax"), 2e5, "is not a local frame"),
        (("region", "xmax"), 1e7, "less than or equal to 1000000"),
    ]:
        bad = copy.deepcopy(raw)
        node = bad
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
        assert expected in _error(bad), path


def test_payload_ids_share_the_agents_name_space(raw: dict) -> None:
    bad = copy.deepcopy(raw)
    bad["agents"].append(bad["agents"].pop(0))  # the drone after the robot it collides with
    bad["agents"][-1]["payload"]["id"] = "ugv-1"
    assert "agents[3] payload id 'ugv-1' is used twice" in _error(bad)
    bad = copy.deepcopy(raw)
    bad["agents"][0]["payload"]["id"] = "sensor/1"
    assert "agents[0].payload.id" in _error(bad)
    bad = copy.deepcopy(raw)
    del bad["agents"][0]["payload"]["id"]
    bad["agents"][1]["id"] = "drone-1-sensor"  # the default payload id
    assert "id 'drone-1-sensor' is used twice (agents and their payload" in _error(bad)
