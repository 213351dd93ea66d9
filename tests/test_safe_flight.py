"""Safe from the first second: the GCS's heartbeats against a vehicle clock at 10x, and a
drone that disarms on the pad after its start (ArduCopter's "GCS Failsafe - Disarming")."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import time

import pytest
import yaml

from gcs.core.drone_machine import DroneMachine, Phase
from gcs.mavlink.commands import request_streams
from gcs.mavlink.link import MavLink
from planner.scenario import from_dict
from protocol.mavlink import mavutil
from tests.support.events import read_events
from tests.support.one_drone import ENV, PY, ROOT, SPEEDUP, one_drone_incident, vehicles_sim, write
from vehicles_sim.drone import SimDrone
from vehicles_sim.drone_fleet import DroneFleet

AUTO = 3  # ArduCopter custom mode
FS_GCS_TIMEOUT_S = 5.0  # ArduCopter's default, in vehicle seconds


# slow: one vehicles-sim process at 10x, ~5 s
@pytest.mark.timeout(180)
def test_heartbeats_are_a_vehicle_second_apart_from_the_first_one_at_10x(tmp_path,
                                                                         free_port):
    path = write(tmp_path / "s.yaml", one_drone_incident("hb"))
    port = free_port()
    tlog = tmp_path / "link.tlog"  # both directions, wall-time stamps, from the first byte
    with vehicles_sim(path, port):
        link = MavLink.open(f"tcp:127.0.0.1:{port}", tlog_path=tlog)
        try:
            v = link.wait_vehicle(timeout=30)
            request_streams(link, v.sysid, v.compid)  # what carries time_boot_ms
            time.sleep(3.0)  # 30 s of the vehicle's time
        finally:
            link.close()
    log = mavutil.mavlink_connection(str(tlog))
    sent: list[float] = []
    boot: list[tuple[float, int]] = []
    while (m := log.recv_match()) is not None:
        if m.get_srcSystem() == link.source_system and m.get_type() == "HEARTBEAT":
            sent.append(m._timestamp)
        elif getattr(m, "time_boot_ms", None) is not None:
            boot.append((m._timestamp, m.time_boot_ms))
    log.close()
    # The simulator's own clock rate, from its time_boot_ms against the wall clock.
    (w0, b0), (w1, b1) = boot[0], boot[-1]
    rate = (b1 - b0) / 1000.0 / (w1 - w0)
    assert 8.0 < rate < 12.0, rate
    assert sent[0] < w0  # the first heartbeat went before anything was heard
    gaps = [(b - a) * rate for a, b in zip(sent, sent[1:], strict=False)]
    assert len(gaps) > 10
    # The first gap was 10 s of vehicle time (1 s of wall time before the rate was known);
    # then one vehicle second each (10 Hz, the cap). A loaded machine may be late by a wall
    # period now and then: half of FS_GCS_TIMEOUT bounds every gap.
    assert gaps[0] < 1.5, gaps[:3]
    assert max(gaps) < FS_GCS_TIMEOUT_S / 2, max(gaps)
    assert statistics.median(gaps) < 1.1, statistics.median(gaps)


def test_a_started_drone_disarmed_on_the_ground_is_settled_and_said_at_once():
    m = DroneMachine()
    m.prepared()
    assert m.start_accepted(wall=100.0) == ["armed", "mission_started"]
    assert m.heartbeat(False, wall=100.5) == []  # sent before the start took effect
    assert m.heartbeat(True, wall=101.0) == []
    assert not m.settled
    assert m.heartbeat(False, wall=103.0) == ["disarmed"]
    assert m.grounded and m.settled and not m.landed and m.phase is Phase.STARTED
    assert m.heartbeat(True, wall=104.0) == ["armed"] and not m.grounded  # re-armed
    # Disarmed by the GCS (a launch aborted), or after a flight: no such failure.
    g = DroneMachine()
    g.prepared()
    g.start_accepted(wall=0.0)
    g.abort(in_air=False)
    assert g.heartbeat(False, wall=5.0) == ["disarmed"] and not g.grounded
    f = DroneMachine()
    assert f.heartbeat(False, wall=0.0) == [] and f.heartbeat(True, 1.0) == ["armed"]
    assert f.heartbeat(False, 2.0) == ["disarmed"] and not f.grounded  # never started


def gcs_failsafe_on_the_pad(original):  # type: ignore[no-untyped-def]
    """ArduCopter SITL's GCS failsafe 3 s after the start, the drone still on the pad (held
    there: its take-off has not lifted it yet)."""
    def update(self: SimDrone) -> float:
        if not (self.armed and self.mode == AUTO) or "failsafe" in self.__dict__:
            return original(self)
        since = self.__dict__.setdefault("auto_since", self.now())
        if self.now() - since < 3.0:
            self.kin.__dict__["advance"] = lambda dt: None  # spooling up, not climbing yet
            return original(self)
        self.kin.__dict__.pop("advance", None)
        self.__dict__["failsafe"] = self.now()
        self.statustext("GCS Failsafe - Disarming", 2)
        self.disarm("failsafe")
        return original(self)

    return update


# slow: a refused sortie at 10x in another process, ~15 s
@pytest.mark.extended
@pytest.mark.timeout(300)
def test_a_failsafe_disarm_on_the_pad_fails_the_run_at_once_with_its_reason(
        tmp_path, free_port, monkeypatch):
    monkeypatch.setattr(SimDrone, "update", gcs_failsafe_on_the_pad(SimDrone.update))
    incident = one_drone_incident(f"pad-{os.getpid()}")
    scenario = from_dict(incident)
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(incident), encoding="utf-8")
    with DroneFleet(scenario, speedup=SPEEDUP, base_port=0, gps_fix_delay_s=5.0) as fleet:
        url = fleet.endpoints[0][2]
        begin = time.monotonic()
        done = subprocess.run(
            [*PY, "plan", "--scenario", str(path), "--connect", url, "--speedup",
             str(SPEEDUP), "--yes", "--t-final", "60", "--run-dir", str(tmp_path / "run"),
             "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"],
            capture_output=True, text=True, timeout=240, env=ENV, cwd=ROOT,
            stdin=subprocess.DEVNULL)
        wall = time.monotonic() - begin
        assert "failsafe" in fleet.drones[0].__dict__  # the failsafe happened
    assert done.returncode == 1, done.stdout[-2000:] + done.stderr[-2000:]
    events = read_events(tmp_path / "run" / "events.jsonl")
    types = [e["type"] for e in events]
    assert "takeoff" not in types
    error = next(e for e in events if e["type"] == "error"
                 and "disarmed on the ground" in e.get("message", ""))
    assert error["reason"] == "GCS Failsafe - Disarming", error  # not "Disarming motors"
    assert "GCS Failsafe - Disarming" in error["message"]
    started = next(e for e in events if e["type"] == "mission_started")
    assert error["t"] - started["t"] < 40.0  # seen at once (the ack lag is 2 wall seconds)
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert any("disarmed on the ground" in f for f in report["failures"]), report["failures"]
    assert not any("had not landed" in f for f in report["failures"]), report["failures"]
    drone = next(v for v in report["vehicles"] if v["id"] == "drone-1")
    assert drone["disarmed_on_ground"] is True and not drone["landed"]
    assert wall < 120.0  # --t-final 60 at 10x and no wait for a landing (240 s before)
