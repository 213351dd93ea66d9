"""Command authority on an unsigned link, on real sockets: another process sends as this GCS.

A `vehicles-sim` process serves the drone on TCP; `python -m gcs plan --connect` flies it;
the test process is the neighbour on the link: it connects to the same drone as sysid/compid
255/190 (the GCS's own identity, which the simulated ArduCopter obeys while armed, as
ArduPilot does on an unsigned link) and disarms it in flight, or replaces its mission. The
GCS must say so: an `unexpected_change` event within 2 s of vehicle time of the vehicle
reporting it, an alarm line on the console, the report's `unexpected_changes`.

And a plain `gcs plan` started against a drone that flies a crashed run's mission: it
refuses (exit non-zero), names `--resume` and that run's folder, and sends not one
MISSION_ITEM_INT (counted in its tlogs).

At 10x with a slow drone: the neighbour's packets land mid-flight, and 2 s of vehicle time
is 0.2 s of wall time, well above a loaded machine's scheduling.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from protocol.mavlink import mavlink as M  # noqa: E402
from protocol.mavlink import mavutil  # noqa: E402
from tests.support.events import (
    events_so_far,  # noqa: E402
    read_events,  # noqa: E402
)
from tests.support.gcs_runs import vehicles_sim
from tests.support.incidents import SMALL_INCIDENT
from tests.support.ports import free_port

SPEEDUP = 10
SYSID = 3  # drone-1's, in SMALL_INCIDENT
WALL_TIMEOUT_S = 120.0  # bounds a hang only


def slow_incident(speed_mps: float) -> dict:
    drone = {**SMALL_INCIDENT["agents"][0], "speed_mps": speed_mps}
    return {**SMALL_INCIDENT, "agents": [drone, *SMALL_INCIDENT["agents"][1:]],
            "control": {**SMALL_INCIDENT["control"], "t_final_s": 200}}


def write_scenario(tmp_path: Path, speed_mps: float) -> Path:
    path = tmp_path / "small.yaml"
    path.write_text(yaml.safe_dump(slow_incident(speed_mps)), encoding="utf-8")
    return path


def start_gcs(scenario: Path, run_dir: Path, port: int, zenoh_port: int,
              *extra: str) -> subprocess.Popen[str]:
    argv = [sys.executable, "-m", "gcs", "plan", "--scenario", str(scenario), "--speedup",
            str(SPEEDUP), "--connect", f"tcp:127.0.0.1:{port}", "--zenoh",
            f"tcp/127.0.0.1:{zenoh_port}", "--yes", "--run-dir", str(run_dir), *extra]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL, env=dict(os.environ, MAVLINK20="1"))


@contextlib.contextmanager
def flown_beside_a_neighbour(tmp_path: Path, speed_mps: float = 3.0):  # type: ignore[no-untyped-def]
    """A `vehicles-sim` drone on TCP and `gcs plan --connect` flying it (60 s of vehicle time):
    yields (gcs, run_dir, port, stack); what the test opens on `stack` is closed before the
    GCS, if it still runs, is killed."""
    scenario = write_scenario(tmp_path, speed_mps)
    port, zenoh_port = free_port(), free_port()
    run_dir = tmp_path / "run"
    with vehicles_sim(scenario, port, zenoh_port, speedup=SPEEDUP,
                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL):
        gcs = start_gcs(scenario, run_dir, port, zenoh_port, "--t-final", "60")
        try:
            with contextlib.ExitStack() as stack:
                yield gcs, run_dir, port, stack
        finally:
            if gcs.poll() is None:
                gcs.send_signal(signal.SIGKILL)
            gcs.wait()


def wait_event(run_dir: Path, proc: subprocess.Popen[str], predicate) -> dict:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + WALL_TIMEOUT_S
    while True:
        for ev in events_so_far(run_dir / "events.jsonl"):
            if predicate(ev):
                return ev
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.monotonic() < deadline, "the event never came"
        time.sleep(0.02)


def end(proc: subprocess.Popen[str]) -> tuple[str, str]:
    """The GCS's output once it has finished (at most WALL_TIMEOUT_S), else SIGKILLed."""
    try:
        return proc.communicate(timeout=WALL_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"gcs did not finish:\n{out[-3000:]}\n{err[-3000:]}")


class Neighbour:
    """Another process's connection to the drone, sending as the GCS (255/190)."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255,
                                               source_component=190)

    def close(self) -> None:
        self.conn.close()

    def disarm(self) -> None:
        self.conn.mav.command_long_send(SYSID, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                        0, 21196, 0, 0, 0, 0, 0)

    def upload(self, items: list[tuple[int, int, float, float, float]]) -> int:
        """The mission protocol as a GCS runs it; the MISSION_ACK type."""
        self.conn.mav.mission_count_send(SYSID, 1, len(items), 0)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST",
                                             "MISSION_ACK"], blocking=True, timeout=1.0)
            if msg is None or msg.get_srcSystem() != SYSID or msg.target_system != 255 \
                    or (msg.get_type() != "MISSION_ACK" and msg.seq >= len(items)):
                continue
            if msg.get_type() == "MISSION_ACK":
                return int(msg.type)
            frame, command, lat, lon, alt = items[msg.seq]
            self.conn.mav.mission_item_int_send(
                SYSID, 1, msg.seq, frame, command, 0, 1, 0, 0, 0, 0,
                int(lat * 1e7), int(lon * 1e7), alt, 0)
        raise AssertionError("no MISSION_ACK for the neighbour's upload")


def gcs_sent(tlog: Path) -> dict[str, int]:
    """How many of each message the GCS (sysid 255) sent, in one tlog."""
    counts: dict[str, int] = {}
    log = mavutil.mavlink_connection(str(tlog))
    while (msg := log.recv_match()) is not None:
        if msg.get_srcSystem() == 255:
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    return counts


# slow: a flight at 10x disarmed by the neighbour, ~15 s
@pytest.mark.extended
@pytest.mark.timeout(300)
def test_a_disarm_in_flight_from_the_gcss_own_identity_is_an_alarm(tmp_path):
    with flown_beside_a_neighbour(tmp_path) as (gcs, run_dir, port, stack):
        wait_event(run_dir, gcs, lambda e: e["type"] == "takeoff")
        neighbour = Neighbour(port)  # from here on: what it reads is its own exchange
        stack.callback(neighbour.close)
        # Well clear of the ground (the take-off item climbs to 10 m).
        wait_event(run_dir, gcs, lambda e: e["type"] == "waypoint_reached"
                   or (e["type"] == "statustext" and "Reached" in e.get("text", "")))
        neighbour.disarm()
        change = wait_event(run_dir, gcs, lambda e: e["type"] == "unexpected_change")
        out, err = end(gcs)
    events = read_events(run_dir / "events.jsonl")
    (disarming,) = [e for e in events if e["type"] == "statustext"
                    and e["text"] == "Disarming motors"]
    assert change["what"] == "disarmed" and change["vehicle"] == "drone-1"
    assert change["seen"] == "disarmed" and change["expected"].startswith("armed in ")
    assert "this GCS sent no disarm" in change["message"]
    # Within 2 s of vehicle time of the vehicle saying it disarmed.
    assert -0.5 < change["t"] - disarming["t"] < 2.0, (change["t"], disarming["t"])
    assert [e["what"] for e in events if e["type"] == "unexpected_change"] == ["disarmed"]
    alarms = [line for line in out.splitlines() if "ALARM" in line]
    assert any("UNEXPECTED_CHANGE drone-1" in a and "disarmed" in a for a in alarms), out[-3000:]
    unsigned = [line for line in out.splitlines() if "anyone on this link can command" in line]
    assert len(unsigned) == 1, unsigned
    report = json.loads((run_dir / "report.json").read_text())
    (entry,) = report["unexpected_changes"]
    assert entry["what"] == "disarmed" and entry["vehicle"] == "drone-1"
    drone = next(v for v in report["vehicles"] if v["id"] == "drone-1")
    assert drone["alarm"].startswith("disarmed: ") and drone["unexpected_changes"] == 1
    assert gcs.returncode != 0  # no drop: the run failed, and says so


# slow: a flight at 10x whose mission the neighbour replaces, ~20 s
@pytest.mark.extended
@pytest.mark.timeout(300)
def test_a_mission_replaced_by_another_process_is_an_alarm_and_compared(tmp_path):
    lat, lon = SMALL_INCIDENT["origin"]["lat"], SMALL_INCIDENT["origin"]["lon"]
    foreign = [(0, M.MAV_CMD_NAV_WAYPOINT, lat, lon, 0.0),
               (3, M.MAV_CMD_NAV_TAKEOFF, lat, lon, 10.0),
               (3, M.MAV_CMD_NAV_WAYPOINT, lat + 0.0005, lon - 0.0005, 10.0),
               (2, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0.0, 0.0, 0.0)]
    with flown_beside_a_neighbour(tmp_path) as (gcs, run_dir, port, stack):
        wait_event(run_dir, gcs, lambda e: e["type"] == "takeoff")
        neighbour = Neighbour(port)  # from here on: what it reads is its own exchange
        stack.callback(neighbour.close)
        assert neighbour.upload(foreign) == M.MAV_MISSION_ACCEPTED
        change = wait_event(run_dir, gcs, lambda e: e["type"] == "unexpected_change")
        compared = wait_event(run_dir, gcs, lambda e: e["type"] == "mission_compared")
        out, err = end(gcs)  # the drone flies the neighbour's mission and lands
    assert change["what"] == "mission" and change["vehicle"] == "drone-1"
    events = read_events(run_dir / "events.jsonl")
    uploaded = next(e for e in events if e["type"] == "mission_uploaded")["items"]
    # Said at the vehicle's first sign of it (its MISSION_ACK to the neighbour, which may come
    # before the "Flight plan received" line), and within 2 s of that line at the latest.
    takeoff = next(e for e in events if e["type"] == "takeoff")
    theirs = [e for e in events if e["type"] == "statustext"
              and e["text"] == "Flight plan received"][1]
    assert takeoff["t"] < change["t"] < theirs["t"] + 2.0, (change["t"], theirs["t"])
    # One replacement, one change; its landing at the end of the new mission is no alarm.
    assert any(e["type"] == "landed" for e in events)
    assert [e["what"] for e in events if e["type"] == "unexpected_change"] == ["mission"]
    assert gcs.returncode != 0  # no drop: the run failed, and says so
    assert uploaded == 5  # home, take-off, speed, the payload place, RTL
    assert compared["same"] is False and compared["items_on_board"] == len(foreign)
    assert compared["items_uploaded"] == uploaded and compared["differences"]
    assert "hold" in compared["message"] and "abort" in compared["message"]
    alarms = [line for line in out.splitlines() if "ALARM" in line]
    assert any("UNEXPECTED_CHANGE drone-1" in a and "mission" in a for a in alarms), out[-3000:]
    assert any("MISSION_COMPARED drone-1" in a for a in alarms), out[-3000:]
    report = json.loads((run_dir / "report.json").read_text())
    entry = next(c for c in report["unexpected_changes"] if c["what"] == "mission")
    assert entry["compared"]["same"] is False
    assert entry["compared"]["items_on_board"] == len(foreign)


# slow: a run killed in flight and a plain `gcs plan` refused against its drone, ~20 s
@pytest.mark.extended
@pytest.mark.timeout(300)
def test_a_plain_plan_against_an_airborne_drone_uploads_nothing(tmp_path):
    scenario = write_scenario(tmp_path, speed_mps=1)  # ~150 s of flight: 15 s of wall
    port, zenoh_port = free_port(), free_port()
    first, second = tmp_path / "runs" / "first", tmp_path / "runs" / "second"
    with vehicles_sim(scenario, port, zenoh_port, speedup=SPEEDUP,
                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL):
        crashed = start_gcs(scenario, first, port, zenoh_port)
        try:
            wait_event(first, crashed, lambda e: e["type"] == "takeoff")
            crashed.send_signal(signal.SIGKILL)  # the GCS dies; the drone flies on
            crashed.communicate()
        finally:
            if crashed.poll() is None:
                crashed.kill()
                crashed.wait()
        restart = start_gcs(scenario, second, port, zenoh_port)
        out, err = end(restart)
    assert restart.returncode != 0, out[-2000:] + err[-2000:]
    assert "Traceback" not in out + err
    refusal = err.strip().splitlines()[-1]
    assert "drone-1 (sysid 3 on tcp:" in refusal and "armed" in refusal, refusal
    assert f"gcs plan --resume {first.resolve()}" in refusal, refusal
    tlogs = sorted(second.glob("*.tlog"))
    assert tlogs
    for tlog in tlogs:
        sent = gcs_sent(tlog)
        assert sent.get("HEARTBEAT", 0) > 0  # the link was up: the refusal is not a timeout
        assert sent.get("MISSION_ITEM_INT", 0) == 0 and sent.get("MISSION_COUNT", 0) == 0
        assert sent.get("COMMAND_LONG", 0) == 0, sent  # nothing armed, fenced or started
    events = read_events(second / "events.jsonl")
    types = {e["type"] for e in events}
    assert "refused_flying_vehicle" in types
    assert not {"mission_uploaded", "mission_verified", "fence_installed"} & types


# slow: a run at 10x whose drone another process keys on the pad, ~10 s
@pytest.mark.timeout(300)
def test_a_vehicle_keyed_by_another_process_under_the_gcs_is_an_alarm(tmp_path):
    """SETUP_SIGNING from sysid 66 before arming (the simulator, as ArduPilot, takes a key
    from anyone while disarmed): the drone signs from then on and ignores this GCS."""
    from protocol import signing as sig

    key = sig.SigningKey(bytes(range(7, 39)), "neighbour")
    with flown_beside_a_neighbour(tmp_path) as (gcs, run_dir, port, stack):
        wait_event(run_dir, gcs, lambda e: e["type"] == "vehicle_found")
        neighbour = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=66)
        stack.callback(neighbour.close)
        neighbour.mav.send(sig.setup_signing_message(key, SYSID, 1, sig.wall_timestamp()))
        change = wait_event(run_dir, gcs, lambda e: e["type"] == "unexpected_change"
                            and e["what"] == "signing")
    assert change["vehicle"] == "drone-1"
    assert change["expected"].startswith("unsigned packets")
    assert "a key this GCS did not set" in change["seen"]
    events = read_events(run_dir / "events.jsonl")
    assert not [e for e in events if e["type"] == "armed"]  # keyed before the GCS armed it
    assert len([e for e in events if e["type"] == "unexpected_change"
                and e["what"] == "signing"]) == 1
