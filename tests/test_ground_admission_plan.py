"""`gcs plan` does not believe who is on Zenoh: an unknown robot and a sensor before its drop."""

from __future__ import annotations

import json
import threading

import pytest

from protocol import ground as proto
from protocol.zenoh_session import loopback_config, open_session
from tests.support.events import read_events
from tests.support.gcs_runs import Vehicles, finish, start_gcs, wait_for_event


class FakeRobot:
    """A liveliness token and poses at a fixed point, every 0.1 s, from its own session."""

    def __init__(self, session, incident: str, robot: str, enu: tuple[float, float]) -> None:  # type: ignore[no-untyped-def]
        self._pub = session.declare_publisher(proto.pose_key(incident, robot))
        self._token = session.liveliness().declare_token(proto.robot_token_key(incident, robot))
        self._payload = json.dumps({"enu": list(enu), "t": 0.0})
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        n = 0
        while not self._stop.wait(0.1):
            n += 1
            self._pub.put(self._payload.replace('"t": 0.0', f'"t": {0.1 * n}'))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self._token.undeclare()
        self._pub.undeclare()


# slow: a whole mission at 40x, ~10 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_an_unknown_robot_gets_no_goal_and_a_sensor_before_its_drop_is_no_drop(tmp_path):
    with Vehicles() as vehicles:
        incident = vehicles.scenario.incident
        session = open_session(loopback_config(connect=[vehicles.zenoh_endpoint]))
        evil = FakeRobot(session, incident, "evil-1", (20.0, 20.0))
        url = vehicles.drones.endpoints[0][2]
        gcs = start_gcs(tmp_path, url, vehicles.zenoh_endpoint)
        events = tmp_path / "events.jsonl"
        try:
            wait_for_event(events, gcs, lambda e: e["type"] == "takeoff")
            # The sensor talks at take-off, ~200 m from its planned drop point.
            sensor = FakeRobot(session, incident, "sensor-1", (-150.0, -150.0))
            first = wait_for_event(events, gcs, lambda e: e["type"] in (
                "drop", "rejected_release") or (e["type"] == "layer_joined"
                                                and e["vehicle"] == "sensor-1"))
            sensor.stop()  # gone before the real one lands
            out, err = finish(gcs)
        finally:
            if gcs.poll() is None:
                gcs.kill()
                gcs.wait()
            evil.stop()
            session.close()
    assert gcs.returncode == 0, err
    assert first["type"] == "rejected_release", first
    assert first["vehicle"] == "sensor-1" and first["reason"] in (
        "drop_waypoint_not_reached", "far_from_planned_drop")
    log = read_events(events)
    assert not [e for e in log if e["vehicle"] == "evil-1" and e["type"] in (
        "ground_goal", "layer_joined")]
    unknown = [e for e in log if e["type"] == "unknown_robot"]
    assert [(e["vehicle"], e["accepted"]) for e in unknown] == [("evil-1", False)]
    drops = [e for e in log if e["type"] == "drop"]
    assert len(drops) == 1 and drops[0]["evidence"] != "sensor_appeared"
    joined = next(i for i, e in enumerate(log)
                  if e["type"] == "layer_joined" and e["vehicle"] == "sensor-1")
    assert joined > log.index(drops[0])
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["drops"][0]["error_m"] < 2.0
    assert "evil-1" not in report["ground_layer"] and "sensor-1" in report["ground_layer"]
    layer = report["rejected"]["ground_layer"]
    assert layer["evil-1"] == {"unknown_robot": 1}
    assert sum(layer["sensor-1"].values()) >= 1
    assert set(layer["sensor-1"]) <= {"drop_waypoint_not_reached", "far_from_planned_drop"}
