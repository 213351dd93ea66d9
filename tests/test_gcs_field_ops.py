"""Field operations of `gcs plan`: pre-flight checks, the geofence, degraded and separated
starts, and what `--dry-run` tells the operator.

Real processes and real MAVLink over TCP: `vehicles-sim`, the embedded simulators and the
PX4-like vehicle, read back with pymavlink as a second GCS would.
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from gcs.mavlink import parameters as params
from gcs.mavlink.autopilot import Autopilot
from gcs.mavlink.link import MavLink
from gcs.mavlink.vehicle import Vehicle
from gcs.modules import fence
from planner.geo import enu2_to_latlon
from planner.scenario import ScenarioError, from_dict
from tests.support.events import read_events
from tests.support.gcs_runs import run_gcs, vehicles_sim
from tests.support.incidents import SMALL_INCIDENT
from tests.support.ports import free_port
from tests.support.px4_like_vehicle import Px4LikeVehicle
from tests.support.sim_drone_kit import Gcs, M

DRONE_2 = {"id": "drone-2", "type": "drone", "speed_mps": 15, "sysid": 4, "altitude_m": 10,
           "payload": {"id": "sensor-2", "speed_mps": 5}}
TWO_DRONES = {**SMALL_INCIDENT, "agents": [*SMALL_INCIDENT["agents"], DRONE_2]}


def _write(tmp_path: Path, name: str, data: dict) -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def _report(tmp_path: Path) -> dict:
    return json.loads((tmp_path / "report.json").read_text())


def test_a_flight_altitude_above_the_ceiling_is_refused_at_load():
    data = {**SMALL_INCIDENT, "agents": [{**SMALL_INCIDENT["agents"][0], "altitude_m": 500},
                                         *SMALL_INCIDENT["agents"][1:]]}
    with pytest.raises(ScenarioError, match=r"altitude_m 500 is above flight.max_altitude_m"):
        from_dict(data, "small.yaml")
    ok = from_dict({**data, "flight": {"max_altitude_m": 500}})
    assert ok.drones[0].altitude_m == 500


def test_force_names_only_known_checks(tmp_path):
    scenario = _write(tmp_path, "small.yaml", SMALL_INCIDENT)
    proc = run_gcs(tmp_path, scenario, "--dry-run", "--force", "gripper")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        proc.stderr.strip()] and "--force gripper: not a pre-flight check" in proc.stderr


def test_dry_run_prints_each_drop_with_its_altitude_band_and_the_fence(tmp_path):
    scenario = _write(tmp_path, "two.yaml", TWO_DRONES)
    proc = run_gcs(tmp_path, scenario, "--dry-run", "--plan-out", str(tmp_path / "m.plan"))
    assert proc.returncode == 0, proc.stderr
    lines = {d: next(line for line in proc.stdout.splitlines() if f": {d}: drop" in line)
             for d in ("drone-1", "drone-2")}
    report = _report(tmp_path)
    for drop in report["drops"]:
        line = lines[drop["vehicle"]]
        planned = drop["planned"]
        assert f"{planned['lat']:.7f}, {planned['lon']:.7f}" in line
        assert f"ENU {planned['enu'][0]:.1f}, {planned['enu'][1]:.1f} m" in line
        assert " m from its take-off" in line and "ETA " in line
    assert "at 10 m" in lines["drone-1"] and "at 15 m" in lines["drone-2"]  # 10 + 1 * 5
    for drone, alt in (("drone-1", 10.0), ("drone-2", 15.0)):
        doc = json.loads((tmp_path / f"m.{drone}.plan").read_text())
        takeoff = next(it for it in doc["mission"]["items"] if it["command"] == 22)
        assert takeoff["params"][6] == alt
        (polygon,) = doc["geoFence"]["polygons"]
        assert polygon["inclusion"] is True and len(polygon["polygon"]) == 4
        scen = from_dict(TWO_DRONES)
        sw = enu2_to_latlon((-120.0, -120.0), scen.origin)  # region -100 minus 20 m margin
        assert polygon["polygon"][0] == pytest.approx(list(sw), abs=1e-7)


# slow: one sortie's preparation against a vehicles-sim process, ~5 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_second_sortie_without_payload_is_refused_before_arming(tmp_path):
    """The drone released its load (a first sortie); a new `gcs plan` against the same
    vehicles-sim puts the fence on, then refuses at pre-flight, arming nothing."""
    scenario = _write(tmp_path, "small.yaml", SMALL_INCIDENT)
    port, zenoh_port = free_port(), free_port()
    with vehicles_sim(scenario, port, zenoh_port, speedup=20, stdout=subprocess.DEVNULL,
                      stderr=subprocess.DEVNULL):
        first = Gcs(f"tcp:127.0.0.1:{port}", target_system=3)
        try:
            first.recv("HEARTBEAT")
            ack = first.command(M.MAV_CMD_DO_GRIPPER, 1, M.GRIPPER_ACTION_RELEASE)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            first.recv("STATUSTEXT", 3.0, lambda m: m.text == "Gripper load released")
        finally:
            first.close()  # one client per port, as on SITL
        proc = run_gcs(tmp_path, scenario, "--connect", f"tcp:127.0.0.1:{port}",
                       "--zenoh", f"tcp/127.0.0.1:{zenoh_port}", "--yes")
        check = Gcs(f"tcp:127.0.0.1:{port}", target_system=3)
        try:
            check.recv("HEARTBEAT")
            fence_items = check.download(mission_type=M.MAV_MISSION_TYPE_FENCE)
            check.mav.param_request_read_send(3, 1, b"FENCE_ENABLE", -1)
            enabled = check.recv("PARAM_VALUE", 3.0, lambda m: m.param_id == "FENCE_ENABLE")
            heartbeat = check.recv("HEARTBEAT")
        finally:
            check.close()
    assert proc.returncode == 1
    assert "pre-flight check payload_loaded failed" in proc.stderr
    assert "--force payload_loaded" in proc.stderr
    assert not heartbeat.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    events = read_events(tmp_path / "events.jsonl")
    types = [e["type"] for e in events]
    assert "armed" not in types and "takeoff" not in types
    results = {e["check"]: e["result"] for e in events if e["type"] == "preflight"}
    assert results["payload_loaded"] == "fail"
    for check_name in ("gps", "home", "battery", "payload_release", "failsafe", "altitude",
                       "drop_region"):
        assert results[check_name] == "pass", (check_name, events)
    entry = _report(tmp_path)["vehicles"][0]
    assert {c["check"] for c in entry["preflight"]} == set(results)
    assert "1100 us" in next(c["evidence"] for c in entry["preflight"]
                             if c["check"] == "payload_loaded")
    # The fence went up before the checks, and stays on the vehicle.
    assert [m.command for m in fence_items] == [5001] * 4
    assert enabled.param_value == 1
    assert entry["fence"]["installed"] is True


def test_the_px4_like_vehicle_takes_the_fence_and_byte_encoded_parameters():
    scenario = from_dict(SMALL_INCIDENT)
    vehicle = Px4LikeVehicle("tcpin:127.0.0.1:0", sysid=3, speedup=20).start()
    link = MavLink.open(f"tcp:127.0.0.1:{vehicle.local_port}")
    try:
        deadline = time.monotonic() + 10
        while not link.vehicles():
            assert time.monotonic() < deadline, "no HEARTBEAT"
            time.sleep(0.05)
        v = Vehicle(link, 3, 1, Autopilot.PX4)
        assert params.read(link, 3, 1, "PD_GRIPPER_EN", autopilot=Autopilot.PX4) == 1.0
        outcome = fence.install(v, scenario)
        assert outcome.error is None
        assert outcome.params == {"GF_MAX_VER_DIST": 120.0, "GF_ACTION": 3.0}
        assert vehicle.params["GF_ACTION"][0] == 3  # decoded on the vehicle's side too
        assert [it.command for it in vehicle.fence] == [5001] * 4
        assert vehicle.mission == []  # the fence did not replace the mission
    finally:
        link.close()
        vehicle.close()


# slow: a sortie at 40x after a 10 s discovery wait, ~20 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_two_drone_scenario_with_one_drone_missing_flies_the_other(tmp_path):
    one = _write(tmp_path, "one.yaml", SMALL_INCIDENT)  # vehicles-sim serves drone-1 only
    two = _write(tmp_path, "two.yaml", TWO_DRONES)
    port, zenoh_port = free_port(), free_port()
    with vehicles_sim(one, port, zenoh_port, stdout=subprocess.DEVNULL,
                      stderr=subprocess.DEVNULL):
        proc = run_gcs(tmp_path, two, "--connect", f"tcp:127.0.0.1:{port}",
                       "--zenoh", f"tcp/127.0.0.1:{zenoh_port}", "--yes")
    said = [line for line in proc.stdout.splitlines()
            if line.startswith("gcs plan: drone-2 (sysid 4)")]
    assert len(said) == 1, proc.stdout
    assert "flying drone-1 without it" in said[0] and "--connect tcp:127.0.0.1:5790" in said[0]
    assert proc.returncode == 1  # not the incident as planned: the missing drone is a failure
    report = _report(tmp_path)
    assert report["failures"] == ["drone-2 (sysid 4) missing: no HEARTBEAT within 10 s; "
                                  "flown without it"]
    (drop,) = report["drops"]
    assert drop["vehicle"] == "drone-1" and drop["actual"] is not None
    assert report["missing_drones"] == [{"id": "drone-2", "sysid": 4}]
    types = [(e["type"], e["vehicle"]) for e in read_events(tmp_path / "events.jsonl")]
    assert ("drone_missing", "drone-2") in types and ("landed", "drone-1") in types


# slow: a 10 s discovery wait, nothing flies
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_require_all_restores_all_or_nothing(tmp_path):
    one = _write(tmp_path, "one.yaml", SMALL_INCIDENT)
    two = _write(tmp_path, "two.yaml", TWO_DRONES)
    port, zenoh_port = free_port(), free_port()
    with vehicles_sim(one, port, zenoh_port, stdout=subprocess.DEVNULL,
                      stderr=subprocess.DEVNULL):
        proc = run_gcs(tmp_path, two, "--connect", f"tcp:127.0.0.1:{port}",
                       "--zenoh", f"tcp/127.0.0.1:{zenoh_port}", "--yes", "--require-all")
    assert proc.returncode == 1
    assert "no HEARTBEAT from drone-2 (sysid 4)" in proc.stderr
    types = [e["type"] for e in read_events(tmp_path / "events.jsonl")]
    assert "mission_uploaded" not in types


# slow: two embedded drones at 40x, ~15 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_two_drones_take_off_in_their_own_bands_one_after_the_other(tmp_path):
    scenario = _write(tmp_path, "two.yaml", TWO_DRONES)
    proc = run_gcs(tmp_path, scenario, "--plan-out", str(tmp_path / "m.plan"))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    events = read_events(tmp_path / "events.jsonl")
    staggered = [e for e in events if e["type"] == "start_staggered"]
    assert [(e["vehicle"], e["delay_s"]) for e in staggered] == [("drone-2", 3.0)]
    armed = {e["vehicle"]: e["t"] for e in events if e["type"] == "armed"}
    assert armed["drone-2"] - armed["drone-1"] >= 3.0 * 0.8  # vehicle time
    for drone in ("drone-1", "drone-2"):
        results = {e["check"]: e["result"] for e in events
                   if e["type"] == "preflight" and e["vehicle"] == drone}
        assert results and set(results.values()) == {"pass"}, results
        assert any(e["type"] == "fence_installed" and e["vehicle"] == drone for e in events)
    alts = {d["vehicle"]: d["planned"]["alt"] for d in _report(tmp_path)["drops"]}
    assert alts == {"drone-1": 10.0, "drone-2": 15.0}
    tops = {e["vehicle"]: e["alt"] for e in events if e["type"] == "drop" and "alt" in e}
    assert set(tops) == {"drone-1", "drone-2"}
