"""`gcs plan` on networks it does not own: robots on someone else's Zenoh, a lossy radio.

The vehicles run in this test process (a DroneFleet and a GroundFleet on one simulated
clock), the GCS in its own process joins them with --connect and --zenoh, like a GCS
joining real vehicles.
"""

from __future__ import annotations

import json
import math

import pytest

from protocol.ground import events_key
from protocol.zenoh_session import loopback_config, open_session
from tests.support.events import read_events
from tests.support.gcs_runs import Vehicles, finish, start_gcs, wait_for_event
from tests.support.incidents import SMALL_INCIDENT
from tests.support.lossy_udp_proxy import LossyUdpProxy
from tests.support.ports import free_port


# slow: a whole mission at 40x with a robot killed after the drop, ~8 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_lost_robot_leaves_the_layer_and_the_others_repartition(tmp_path):
    published: list[dict] = []
    with Vehicles() as vehicles:
        watcher = open_session(loopback_config(connect=[vehicles.zenoh_endpoint]))
        watcher.declare_subscriber(events_key(SMALL_INCIDENT["incident"]),
                                   lambda s: published.append(json.loads(s.payload.to_bytes())))
        url = vehicles.drones.endpoints[0][2]
        gcs = start_gcs(tmp_path, url, vehicles.zenoh_endpoint)
        events = tmp_path / "events.jsonl"
        try:
            wait_for_event(events, gcs, lambda e: e["type"] == "layer_joined"
                           and e["vehicle"] == "sensor-1")
            vehicles.ground.kill("ugv-2")  # its liveliness token goes, as when a robot dies
            # How soon liveliness tells is measured in one process (tests/test_ground_process.py,
            # < 1 s); across processes on a loaded machine the timeout only stops a hang.
            wait_for_event(events, gcs, lambda e: e["type"] == "robot_lost"
                           and e["vehicle"] == "ugv-2", timeout=30)
            out, err = finish(gcs)
        finally:
            if gcs.poll() is None:
                gcs.kill()
                gcs.wait()
            watcher.close()
    assert gcs.returncode == 0, err
    log = read_events(events)
    # The same events went out on hazmat/{incident}/events for anyone watching.
    assert [e for e in published if e["type"] == "drop"] == [e for e in log if e["type"] == "drop"]
    assert {e["type"] for e in published} >= {"robot_lost", "layer_left", "drop", "ground_goal"}
    lost_at = next(i for i, e in enumerate(log) if e["type"] == "layer_left")
    assert log[lost_at]["vehicle"] == "ugv-2" and log[lost_at]["layer_size"] == 3
    after = {e["vehicle"] for e in log[lost_at:] if e["type"] == "ground_goal"}
    # ugv-2's cell went to its neighbours: their goals moved (events only for moves > 1 m).
    assert "ugv-2" not in after and after & {"ugv-1", "ugv-3", "sensor-1"}
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["robots_lost"] == ["ugv-2"]
    assert report["ground_layer"] == ["sensor-1", "ugv-1", "ugv-3"]
    assert report["ground_converged"] is True  # the three re-partitioned and settled
    # Three robots cover worse than four: the loss ends above the offline four-robot loss.
    assert report["final_loss"] > report["offline"]["final_loss"] * 1.05
    assert len(vehicles.drops) == 1 and report["drops"][0]["error_m"] < 2.0


# slow: a mission at 20x through a UDP proxy dropping 20 % each way, ~10 s. At 20x, not
# 40x: retried commands take wall seconds, and ArduPilot disarms 10 s of vehicle time after
# an arm without take-off.
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_lossy_link_uploads_and_reports_the_drop_once(tmp_path):
    gcs_port = free_port()
    speedup = 20
    with LossyUdpProxy(("127.0.0.1", gcs_port), 0.2, seed=7) as proxy, \
            Vehicles(outputs=(f"udpout:127.0.0.1:{proxy.port}",), speedup=speedup) as vehicles:
        # The run ends once the drone has landed: convergence is not what this tests.
        gcs = start_gcs(tmp_path, f"udpin:127.0.0.1:{gcs_port}", vehicles.zenoh_endpoint,
                        "--t-final", "30", speedup=speedup)
        try:
            out, err = finish(gcs)
        finally:
            if gcs.poll() is None:
                gcs.kill()
                gcs.wait()
        assert proxy.dropped["up"] > 0 and proxy.dropped["down"] > 0
    assert gcs.returncode == 0, err
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["stages"]["mission_verified"] and report["stages"]["dropped"]
    log = read_events(tmp_path / "events.jsonl")
    assert [e["type"] for e in log].count("drop") == 1
    assert len(vehicles.drops) == 1 and report["drops"][0]["error_m"] < 2.0


# slow: a whole mission at 40x, ~6 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_release_whose_lines_are_lost_is_still_reported_once(tmp_path, monkeypatch):
    """Both "Gripper load releas(ing|ed)" lines lost: the sensor announcing itself on the
    ground is the evidence, reported once, at the sensor's landing point."""
    from vehicles_sim.drone import SimDrone

    original = SimDrone.statustext

    def lossy_statustext(self, text, *args, **kwargs):  # type: ignore[no-untyped-def]
        if not text.startswith("Gripper load releas"):
            original(self, text, *args, **kwargs)

    monkeypatch.setattr(SimDrone, "statustext", lossy_statustext)
    with Vehicles() as vehicles:
        gcs = start_gcs(tmp_path, vehicles.drones.endpoints[0][2], vehicles.zenoh_endpoint,
                        "--t-final", "60")
        try:
            out, err = finish(gcs)
        finally:
            if gcs.poll() is None:
                gcs.kill()
                gcs.wait()
    assert gcs.returncode == 0, err
    drops = [e for e in read_events(tmp_path / "events.jsonl") if e["type"] == "drop"]
    assert len(drops) == 1 and drops[0]["evidence"] == "sensor_appeared"
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["drops"][0]["evidence"] == "sensor_appeared"
    assert report["drops"][0]["error_m"] < 2.0


# slow: a two-drone mission at 40x over one UDP link, ~5 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_two_drones_on_one_link_are_kept_apart_by_sysid(tmp_path):
    incident = json.loads(json.dumps(SMALL_INCIDENT))
    incident["agents"].insert(1, {"id": "drone-2", "type": "drone", "speed_mps": 12,
                                  "sysid": 4, "altitude_m": 15,
                                  "payload": {"id": "sensor-2", "speed_mps": 5}})
    gcs_port = free_port()
    with Vehicles(outputs=(f"udpout:127.0.0.1:{gcs_port}",), incident=incident) as vehicles:
        # joins the robots through a Zenoh JSON5 file (--zenoh-config) rather than --zenoh
        gcs = start_gcs(tmp_path, f"udpin:127.0.0.1:{gcs_port}", vehicles.zenoh_endpoint,
                        incident=incident, zenoh_config_file=True)
        try:
            out, err = finish(gcs)
        finally:
            if gcs.poll() is None:
                gcs.kill()
                gcs.wait()
        # the GCS steered these robots (the file's endpoint), not simulated ones of its own
        goals = vehicles.ground.goals()
    assert gcs.returncode == 0, err
    assert "zenoh: joining zenoh config" in out
    assert {"ugv-1", "sensor-1", "sensor-2"} <= {r for r, g in goals.items() if g is not None}
    report = json.loads((tmp_path / "report.json").read_text())
    assert all(report["stages"].values())
    by_drone = {d["vehicle"]: d for d in report["drops"]}
    assert set(by_drone) == {"drone-1", "drone-2"}
    assert all(d["error_m"] < 2.0 for d in by_drone.values())
    sysids = {v["id"]: v["sysid"] for v in report["vehicles"] if v["type"] == "drone"}
    assert sysids == {"drone-1": 3, "drone-2": 4}
    # Each drone flew its own mission: the simulator saw each sensor land at its own point.
    landed = {d.sensor_id: d.enu for d in vehicles.drops}
    for drone, sensor in (("drone-1", "sensor-1"), ("drone-2", "sensor-2")):
        planned = by_drone[drone]["planned"]["enu"]
        assert math.dist(landed[sensor], planned) < 2.0
