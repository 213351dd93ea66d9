"""`gcs plan` when things go wrong, and on a PX4-like vehicle.

Each failure is one line on stderr, exit 1, and a report that says how far the run got.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from planner.geo import enu2_to_latlon
from planner.scenario import from_dict
from tests.support.events import read_events
from tests.support.gcs_runs import BIN, SPEEDUP, check_complete_run, run_gcs, vehicles_sim
from tests.support.incidents import SMALL_INCIDENT, write_yaml
from tests.support.ports import free_port
from tests.support.px4_like_vehicle import Px4LikeVehicle, mavlink


def _staging_home() -> tuple[float, float, float]:
    scenario = from_dict(SMALL_INCIDENT)
    lat, lon = enu2_to_latlon(scenario.staging, scenario.origin)
    return (lat, lon, scenario.origin.alt_m)


def _one_error_line(proc: subprocess.CompletedProcess[str]) -> str:
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


@pytest.mark.extended
def test_port_with_nothing_behind_it(tmp_path, scenario_file):
    port = free_port()
    proc = run_gcs(tmp_path, scenario_file, "--connect", f"tcp:127.0.0.1:{port}", "--yes")
    assert proc.returncode == 1
    line = _one_error_line(proc)
    assert f"tcp:127.0.0.1:{port}" in line and "refused" in line
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["completed"] is False
    assert report["stages"]["planned"] is True and report["stages"]["connected"] is False
    assert any("refused" in f for f in report["failures"])
    assert report["drops"][0]["planned"] is not None and report["drops"][0]["actual"] is None
    assert read_events(tmp_path / "events.jsonl")[-1]["type"] == "done"


class _RefusesMissions(Px4LikeVehicle):
    def _on_mission_count(self, msg, gcs):  # type: ignore[no-untyped-def]
        self._ack(gcs, mavlink.MAV_MISSION_DENIED)


@pytest.mark.e2e
def test_vehicle_that_refuses_the_mission(tmp_path, scenario_file):
    vehicle = _RefusesMissions("tcpin:127.0.0.1:0", sysid=3, speedup=SPEEDUP,
                               home=_staging_home()).start()
    try:
        proc = run_gcs(tmp_path, scenario_file, "--connect",
                       f"tcp:127.0.0.1:{vehicle.local_port}", "--yes")
    finally:
        vehicle.close()
    assert proc.returncode == 1
    line = _one_error_line(proc)
    assert "drone-1" in line and "MAV_MISSION_DENIED" in line
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["stages"]["connected"] is True
    assert report["stages"]["mission_uploaded"] is False and report["stages"]["armed"] is False
    assert not vehicle.armed  # nothing was armed after the refusal
    types = [e["type"] for e in read_events(tmp_path / "events.jsonl")]
    assert "vehicle_found" in types and "mission_uploaded" not in types and "error" in types


@dataclass(frozen=True)
class Px4Sortie:
    dir: Path
    proc: subprocess.CompletedProcess[str]
    vehicle: Px4LikeVehicle
    home: tuple[float, float, float]


# slow: a whole mission at 40x on the PX4-like vehicle, ~6 s, flown once for the three
# tests below (each asserted on a sortie of its own before; the one vehicle now stands
# both away from the staging point and above the origin).
@pytest.fixture(scope="module")
def px4_sortie(tmp_path_factory: pytest.TempPathFactory) -> Px4Sortie:
    """The small incident on a PX4-like vehicle whose home is 134 m from the scenario's
    staging point (120 m east, 60 m north) on ground 55 m above the scenario's origin."""
    tmp_path = tmp_path_factory.mktemp("px4_sortie")
    scenario = from_dict(SMALL_INCIDENT)
    east, north = scenario.staging
    lat, lon = enu2_to_latlon((east + 120.0, north + 60.0), scenario.origin)
    home = (lat, lon, scenario.origin.alt_m + 55.0)
    vehicle = Px4LikeVehicle("tcpin:127.0.0.1:0", sysid=3, speedup=SPEEDUP,
                             home=home, cruise_mps=15.0).start()
    try:
        proc = run_gcs(tmp_path, write_yaml(tmp_path / "small.yaml", SMALL_INCIDENT),
                       "--connect", f"tcp:127.0.0.1:{vehicle.local_port}", "--yes",
                       "--plan-out", str(tmp_path / "px4.plan"))
    finally:
        vehicle.close()
    return Px4Sortie(tmp_path, proc, vehicle, home)


@pytest.mark.e2e
@pytest.mark.timeout(300)
@pytest.mark.xdist_group("px4_sortie")
def test_px4_like_vehicle_end_to_end(px4_sortie):
    """No home item, DO/RTL items in MAV_FRAME_MISSION, MISSION_START arms, the drop seen
    only as the gripper item reached (repeated ten times: reported once)."""
    vehicle = px4_sortie.vehicle
    report = check_complete_run(px4_sortie.dir, px4_sortie.proc,
                                tlog_types={"HEARTBEAT", "MISSION_REQUEST_INT",
                                            "MISSION_ITEM_REACHED"})
    # PX4 shows an in-mission release only as mission progress past the gripper item.
    assert report["drops"][0]["evidence"] in ("mission_item_reached", "mission_current")
    assert report["vehicles"][0]["autopilot"] == "px4"
    assert vehicle.mission[0].command == 22  # no home item on PX4
    assert vehicle.reached_sent.count(3) > 1  # the gripper item, repeated by the vehicle


@pytest.mark.e2e
@pytest.mark.timeout(300)
@pytest.mark.xdist_group("px4_sortie")
def test_px4_take_off_is_built_on_the_vehicles_own_home_altitude(px4_sortie):
    """PX4's NAV_TAKEOFF altitude is AMSL: with home 60 m AMSL and the scenario origin at
    5 m, a take-off built on the origin would be 45 m below home (the vehicle refuses it)."""
    vehicle, home_alt = px4_sortie.vehicle, px4_sortie.home[2]
    assert home_alt == SMALL_INCIDENT["origin"]["alt_m"] + 55.0
    report = check_complete_run(px4_sortie.dir, px4_sortie.proc)
    # the .plan written for the operator is the mission uploaded, on the vehicle's home
    plan = json.loads((px4_sortie.dir / "px4.plan").read_text())["mission"]
    assert plan["plannedHomePosition"][2] == pytest.approx(home_alt, abs=0.01)
    assert plan["items"][0]["params"][6] == pytest.approx(vehicle.mission[0].z, abs=0.01)
    takeoff = vehicle.mission[0]
    assert takeoff.command == 22 and takeoff.frame == mavlink.MAV_FRAME_GLOBAL
    altitude = SMALL_INCIDENT["agents"][0]["altitude_m"]
    assert takeoff.z == pytest.approx(home_alt + altitude, abs=0.01)
    assert vehicle.refused_starts == 0
    assert report["vehicles"][0]["mission_home_alt_m"] == pytest.approx(home_alt, abs=0.01)


@pytest.mark.e2e
@pytest.mark.timeout(300)
@pytest.mark.xdist_group("px4_sortie")
def test_px4_takes_off_where_it_stands_not_at_the_scenarios_staging(px4_sortie):
    """PX4 flies to the take-off item's lat/lon first (seen on PX4 SITL: 268 m to the
    scenario's staging point at cruise speed): the item is built on the vehicle's home,
    and the home pre-flight check warns that it is far from the planned start."""
    lat, lon, _ = px4_sortie.home
    report = check_complete_run(px4_sortie.dir, px4_sortie.proc)
    takeoff = px4_sortie.vehicle.mission[0]
    assert takeoff.command == 22
    assert (takeoff.x, takeoff.y) == (round(lat * 1e7), round(lon * 1e7))
    (home,) = [c for c in report["vehicles"][0]["preflight"] if c["check"] == "home"]
    assert home["result"] == "warn" and "134 m from the drone's start" in home["evidence"]


class _RefusesToStart(Px4LikeVehicle):
    """Answers MISSION_START IN_PROGRESS, then DENIED 5 s of vehicle time later: by then
    the other drone of the run is in the air."""

    def _on_command_long(self, msg, gcs):  # type: ignore[no-untyped-def]
        if msg.command != mavlink.MAV_CMD_MISSION_START:
            super()._on_command_long(msg, gcs)
            return
        self._cmd_ack(gcs, msg.command, mavlink.MAV_RESULT_IN_PROGRESS, 0)
        self._deny_at = (self.clock.now() + 5.0, gcs)

    def _tick(self, t, dt):  # type: ignore[no-untyped-def]
        deny = getattr(self, "_deny_at", None)
        if deny is not None and t >= deny[0]:
            self._deny_at = None
            self._statustext("Mission start denied")
            self._cmd_ack(deny[1], mavlink.MAV_CMD_MISSION_START, mavlink.MAV_RESULT_DENIED)
        super()._tick(t, dt)


# slow: two PX4-like drones at 40x, one flies and is brought home, ~8 s
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_failed_start_brings_the_airborne_drone_home_and_watches_it_land(tmp_path):
    two = {**SMALL_INCIDENT, "agents": [
        *SMALL_INCIDENT["agents"],
        {"id": "drone-2", "type": "drone", "speed_mps": 15, "sysid": 4, "altitude_m": 10,
         "payload": {"id": "sensor-2", "speed_mps": 5}},
    ]}
    scenario = tmp_path / "two.yaml"
    scenario.write_text(yaml.safe_dump(two), encoding="utf-8")
    home = _staging_home()
    flies = Px4LikeVehicle("tcpin:127.0.0.1:0", sysid=3, speedup=SPEEDUP, home=home).start()
    refuses = _RefusesToStart("tcpin:127.0.0.1:0", sysid=4, speedup=SPEEDUP, home=home).start()
    try:
        proc = run_gcs(tmp_path, scenario, "--connect", f"tcp:127.0.0.1:{flies.local_port}",
                       "--connect", f"tcp:127.0.0.1:{refuses.local_port}", "--yes")
        # When the GCS has exited, the drone it started is already down and disarmed.
        landed_before_exit = not flies.armed and flies.up == 0.0
    finally:
        flies.close()
        refuses.close()
    assert proc.returncode == 1
    line = _one_error_line(proc)
    assert "drone-2" in line and "MAV_RESULT_DENIED" in line
    assert flies.rtl_commands == 1 and flies.refused_disarms == 0  # no disarm in the air
    assert landed_before_exit
    assert not refuses.armed
    report = json.loads((tmp_path / "report.json").read_text())
    aborted = report["launch_aborted"]
    assert aborted["rtl"] == ["drone-1"] and aborted["landed"] == ["drone-1"]
    assert aborted["still_airborne"] == []
    assert report["stages"]["started"] is False
    types = [(e["type"], e["vehicle"]) for e in read_events(tmp_path / "events.jsonl")]
    assert ("rtl_commanded", "drone-1") in types and ("landed", "drone-1") in types


# slow: a mission until its start, then SIGINT, ~6 s
@pytest.mark.timeout(300)
def test_ctrl_c_ends_cleanly_with_the_report(tmp_path, scenario_file):
    # At 10x the flight lasts seconds of wall time: the SIGINT lands while it is in the air.
    argv = [str(BIN / "gcs"), "plan", "--scenario", str(scenario_file), "--speedup", "10",
            "--run-dir", str(tmp_path),
            "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, MAVLINK20="1"), stdin=subprocess.DEVNULL)
    events = tmp_path / "events.jsonl"
    deadline = time.monotonic() + 60
    while not (events.exists() and '"waypoint_reached"' in events.read_text()):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline, "the run did not start the mission"
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 1
    assert "interrupted" in err and "Traceback" not in err
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["completed"] is False
    assert report["failures"][0] == "interrupted by the operator (Ctrl-C)"
    assert report["stages"]["started"] is True and report["stages"]["landed"] is False
    assert read_events(events)[-1]["type"] == "done"


# slow: a mission at 40x whose vehicle dies in flight, ~10 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_vehicle_lost_is_reported_within_3_s(tmp_path, scenario_file):
    port = free_port()
    events = tmp_path / "events.jsonl"
    argv = [str(BIN / "gcs"), "plan", "--scenario", str(scenario_file), "--speedup",
            str(SPEEDUP), "--run-dir", str(tmp_path / "run"), "--events", str(events),
            "--report", str(tmp_path / "report.json"), "--connect", f"tcp:127.0.0.1:{port}",
            "--yes", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--t-final", "60"]
    with vehicles_sim(scenario_file, port, free_port(), stdout=subprocess.DEVNULL,
                      stderr=subprocess.DEVNULL) as sim:
        gcs = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=dict(os.environ, MAVLINK20="1"), stdin=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 60
            while not (events.exists() and '"takeoff"' in events.read_text()):
                assert gcs.poll() is None, gcs.stderr.read()
                assert time.monotonic() < deadline, "no take-off"
                time.sleep(0.05)
            assert '"vehicle_lost"' not in events.read_text()
            sim.kill()  # the vehicle falls silent mid-flight
            # Reported after the link's 2.5 s without a HEARTBEAT (the event says so); the
            # 2.4-3.0 s of wall time are measured in one process, by tests/test_gcs_link.py's
            # test_vehicle_lost_within_3_s_and_found_again; across processes on a loaded
            # machine this bound only stops a hang.
            killed = time.monotonic()
            while '"vehicle_lost"' not in events.read_text():
                assert time.monotonic() - killed < 30.0, "vehicle_lost never reported"
                time.sleep(0.05)
            try:
                out, err = gcs.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                gcs.send_signal(signal.SIGINT)
                out, err = gcs.communicate(timeout=20)
                pytest.fail(f"the run did not end after the loss:\n{out[-3000:]}\n{err[-3000:]}")
        finally:
            if gcs.poll() is None:
                gcs.kill()
                gcs.wait()
    assert gcs.returncode == 1
    assert "drone-1 was lost" in err
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["completed"] is False and report["stages"]["landed"] is False
    lost = [e for e in read_events(events) if e["type"] == "vehicle_lost"]
    assert len(lost) == 1 and lost[0]["vehicle"] == "drone-1"
    assert lost[0]["message"] == "no HEARTBEAT for 2.5 s"


@pytest.mark.e2e
def test_real_endpoint_asks_before_arming_and_a_no_arms_nothing(tmp_path, scenario_file):
    from gcs.core.options import RunOptions
    from gcs.errors import RunFailed
    from gcs.run.orchestrator import execute
    from planner.scenario import load

    vehicle = Px4LikeVehicle("tcpin:127.0.0.1:0", sysid=3, speedup=SPEEDUP,
                             home=_staging_home()).start()
    asked: list[str] = []
    url = f"tcp:127.0.0.1:{vehicle.local_port}"
    options = RunOptions(
        scenario=load(scenario_file), scenario_path=str(scenario_file), connect=[url],
        zenoh=None, zenoh_listen=f"tcp/127.0.0.1:{free_port()}", speedup=SPEEDUP,
        run_dir=tmp_path, events_path=tmp_path / "events.jsonl",
        report_path=tmp_path / "report.json", plan_out=None, dry_run=False, yes=False,
        t_final=60.0, confirm=lambda question: asked.append(question) or False,
    )
    try:
        with pytest.raises(RunFailed, match="did not confirm"):
            execute(options)
    finally:
        vehicle.close()
    assert len(asked) == 1 and "drone-1 (sysid 3" in asked[0] and url in asked[0]
    assert not vehicle.armed
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["stages"]["mission_verified"] is True and report["stages"]["armed"] is False



# slow: a whole mission on a vehicles-sim at 40x watched by a GCS told 20x, ~5 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_vehicle_clock_off_the_speedup_is_warned_about_once(tmp_path, scenario_file):
    """With --connect, t is wall time x --speedup: a vehicle clock at 2x that is named."""
    port, zenoh_port = free_port(), free_port()
    with vehicles_sim(scenario_file, port, zenoh_port, speedup=40, stdout=subprocess.DEVNULL,
                      stderr=subprocess.DEVNULL):
        proc = run_gcs(tmp_path, scenario_file, "--connect", f"tcp:127.0.0.1:{port}", "--yes",
                       "--speedup", "20",  # the last --speedup wins
                       "--simulate-ground")  # the one warning is the clock's
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    warnings = [ev for ev in read_events(tmp_path / "events.jsonl") if ev["type"] == "warning"]
    assert len(warnings) == 1, warnings
    (warning,) = warnings
    assert warning["vehicle"] == "drone-1" and warning["sysid"] == 3
    assert warning["speedup"] == 20 and warning["clock_rate"] == pytest.approx(40, rel=0.1)
    assert "drone-1" in warning["message"] and "20" in warning["message"]
    lines = [line for line in proc.stdout.splitlines() if "runs its clock at" in line]
    assert len(lines) == 1 and "drone-1" in lines[0], proc.stdout[-2000:]


class _Mavlink1OnlyVehicle:
    """A TCP autopilot port whose vehicle (sysid 3, the scenario's) sends MAVLink 1 only."""

    def __init__(self) -> None:
        import socket
        import threading

        from pymavlink.dialects.v10 import ardupilotmega as v1

        enc = v1.MAVLink(None, srcSystem=3, srcComponent=1)
        self.frame = v1.MAVLink_heartbeat_message(2, 3, 81, 0, 3, 3).pack(enc)
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        self.server.settimeout(0.2)
        while not self.stop.is_set():
            try:
                conn, _ = self.server.accept()
            except OSError:
                continue
            with conn:
                while not self.stop.wait(0.1):
                    try:
                        conn.sendall(self.frame)
                    except OSError:
                        break

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        self.server.close()


# slow: waits out the GCS's 10 s for a MAVLink 2 HEARTBEAT
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_mavlink1_only_vehicle_is_named_with_what_to_change(tmp_path, scenario_file):
    vehicle = _Mavlink1OnlyVehicle()
    assert vehicle.frame[0] == 0xFE  # a MAVLink 1 frame
    try:
        proc = run_gcs(tmp_path, scenario_file, "--connect", f"tcp:127.0.0.1:{vehicle.port}",
                       "--yes")
    finally:
        vehicle.close()
    assert proc.returncode == 1
    line = _one_error_line(proc)
    assert "sysid 3" in line and "speaks MAVLink 1 only; set the autopilot to MAVLink 2" in line
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["stages"]["connected"] is False
    assert any("MAVLink 1 only" in f for f in report["failures"])
