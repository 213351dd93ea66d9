"""Launching `gcs plan` and its vehicles as processes, and checking a complete sortie.

Real processes, real MAVLink over TCP, real Zenoh sessions (loopback only, free ports):
`run_gcs` runs a whole sortie with the embedded simulators (or against --connect/--zenoh),
`vehicles_sim` starts a separate `vehicles-sim`, `Vehicles` runs drones and ground robots in
the test process, as another party would, for a `start_gcs` that joins them.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from planner.scenario import from_dict
from protocol.mavlink import mavutil
from protocol.zenoh_session import loopback_config
from tests.support.events import read_events
from tests.support.incidents import SMALL_INCIDENT
from tests.support.ports import free_port
from tests.support.process_helpers import interrupt_then_kill
from vehicles_sim.clock import SimClock
from vehicles_sim.drone_fleet import DroneFleet
from vehicles_sim.ground_fleet import GroundFleet

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[2]
SPEEDUP = 40
CONTRACT_EVENT_TYPES = {"vehicle_found", "mission_uploaded", "mission_verified", "armed",
                        "takeoff", "waypoint_reached", "drop", "ground_goal", "robot_found",
                        "landed", "done"}


@contextlib.contextmanager
def vehicles_sim(scenario: Path, port: int, zenoh_port: int, *extra: str,
                 speedup: float = SPEEDUP, **popen: Any) -> Iterator[subprocess.Popen[str]]:
    """`vehicles-sim` (this checkout's code) with `extra` flags: drones from
    tcp:127.0.0.1:port, ground robots on tcp/127.0.0.1:zenoh_port (a free port, so that it
    neither takes 7447 nor meets the robots of other tests); ended by its PID."""
    sim = subprocess.Popen(
        [sys.executable, "-m", "vehicles_sim.cli", "--scenario", str(scenario),
         "--speedup", str(speedup), "--base-port", str(port), "--gps-delay", "5",
         "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}", *extra],
        text=True, env=dict(os.environ, MAVLINK20="1"), cwd=REPO, **popen,
    )
    try:
        deadline = time.monotonic() + 30
        while True:  # until the drone's port accepts connections
            assert sim.poll() is None, "vehicles-sim exited early"
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "vehicles-sim did not open its port"
                time.sleep(0.1)
        yield sim
    finally:
        interrupt_then_kill(sim, 10.0)


def run_gcs(tmp_path: Path, scenario: Path, *extra: str, timeout: float = 120
            ) -> subprocess.CompletedProcess[str]:
    # embedded robots listen on a free port; with --zenoh the GCS joins robots elsewhere
    listen = [] if "--zenoh" in extra else ["--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
    argv = [str(BIN / "gcs"), "plan", "--scenario", str(scenario), "--speedup", str(SPEEDUP),
            "--run-dir", str(tmp_path / "run"), "--events", str(tmp_path / "events.jsonl"),
            "--report", str(tmp_path / "report.json"), *listen, *extra]
    env = dict(os.environ, MAVLINK20="1")
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, env=env,
                          stdin=subprocess.DEVNULL)


def check_complete_run(tmp_path: Path, proc: subprocess.CompletedProcess[str],
                       tlog_types: set[str] | None = None) -> dict:
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["completed"] is True and report["failures"] == []
    assert all(report["stages"].values()), report["stages"]

    (drop,) = report["drops"]
    assert drop["vehicle"] == "drone-1"
    for point in (drop["planned"], drop["actual"]):
        assert {"lat", "lon", "enu"} <= point.keys()
    assert drop["error_m"] < 2.0
    assert math.dist(drop["planned"]["enu"], drop["actual"]["enu"]) == pytest.approx(
        drop["error_m"], abs=1e-3)
    assert drop["t"] > 0
    # Measured where it landed: placed (the default delivery) near the ground, on the plan.
    assert drop["method"] == "place" and drop["release"]["height_m"] < 4.5
    assert drop["landing_error_m"] < 2.0

    # The ground layer converged, to the same loss the offline simulation converges to.
    assert report["ground_converged"] is True
    assert report["final_loss"] == pytest.approx(report["offline"]["final_loss"], rel=0.02)
    assert set(report["time_to_loss_s"]) == {"0.5", "0.185"}
    assert report["time_to_loss_s"]["0.5"] is not None

    vehicles = {v["id"]: v for v in report["vehicles"]}
    assert {"drone-1", "ugv-1", "ugv-2", "ugv-3", "sensor-1"} <= vehicles.keys()
    for v in vehicles.values():
        assert {"id", "type", "sysid", "home"} <= v.keys()
        assert {"lat", "lon", "alt"} <= v["home"].keys()
    assert vehicles["drone-1"]["sysid"] == 3

    events = read_events(tmp_path / "events.jsonl")
    for ev in events:
        assert {"t", "type", "vehicle"} <= ev.keys()
    types = [ev["type"] for ev in events]
    assert set(types) >= CONTRACT_EVENT_TYPES, CONTRACT_EVENT_TYPES - set(types)
    assert types.count("drop") == 1 and types[-1] == "done"
    drop_ev = next(ev for ev in events if ev["type"] == "drop")
    assert {"lat", "lon", "alt", "enu"} <= drop_ev.keys()
    assert drop_ev["vehicle"] == "drone-1" and drop_ev["error_m"] == drop["error_m"]
    assert any(ev["type"] == "robot_found" and ev["vehicle"] == "sensor-1" for ev in events)
    assert any(ev["type"] == "landed" and ev["vehicle"] == "drone-1" for ev in events)
    check_drone_event_order(events, "drone-1")
    # The drop line is on the console, standing out.
    assert any(line.startswith("*** ") and "DROP drone-1" in line
               for line in proc.stdout.splitlines())

    # Every MAVLink byte received and sent went to a tlog that pymavlink reads back.
    (tlog,) = (tmp_path / "run").glob("*.tlog")
    log = mavutil.mavlink_connection(str(tlog))
    seen, sent = set(), set()
    while (msg := log.recv_match()) is not None:
        (sent if msg.get_srcSystem() == 255 else seen).add(msg.get_type())
    wanted = tlog_types or {"HEARTBEAT", "GLOBAL_POSITION_INT", "STATUSTEXT", "MISSION_REQUEST"}
    assert seen >= wanted, wanted - seen
    assert sent >= {"HEARTBEAT", "COMMAND_LONG", "MISSION_COUNT", "MISSION_ITEM_INT"}, sent
    assert (tmp_path / "run" / "loss.png").stat().st_size > 10_000
    rows = (tmp_path / "run" / "loss.csv").read_text().splitlines()
    assert rows[0] == "t_s,loss" and float(rows[1].split(",")[1]) == pytest.approx(1.0)
    assert float(rows[-1].split(",")[1]) == pytest.approx(report["final_loss"], rel=1e-5)
    return report


def check_drone_event_order(events: list[dict], drone: str) -> None:
    """Causal order: found, mission uploaded, armed, started, in the air; in the file and t."""
    order = ["vehicle_found", "mission_uploaded", "armed", "mission_started", "takeoff"]
    first = {}
    for i, ev in enumerate(events):
        if ev["vehicle"] == drone and ev["type"] in order:
            first.setdefault(ev["type"], (i, ev["t"]))
    assert list(first) == order, [ev["type"] for ev in events if ev["vehicle"] == drone]
    positions = [first[k][0] for k in order]
    assert positions == sorted(positions)
    times = [first[k][1] for k in order]
    assert times == sorted(times), dict(zip(order, times, strict=True))


class Vehicles:
    """Drones and ground robots of the small incident, as another party would run them."""

    def __init__(self, outputs: tuple[str, ...] = (), speedup: float = SPEEDUP,
                 incident: dict | None = None) -> None:
        self.scenario = from_dict(incident or SMALL_INCIDENT)
        self.clock = SimClock(speedup)
        self.zenoh_endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.ground = GroundFleet(self.scenario, clock=self.clock,
                                  zenoh_config=loopback_config(listen=[self.zenoh_endpoint]))
        self.drones = DroneFleet(self.scenario, speedup=speedup, base_port=0, clock=self.clock,
                                 outputs=outputs, on_drop=self._on_drop, gps_fix_delay_s=5.0)
        self.drops = []

    def _on_drop(self, drop) -> None:  # type: ignore[no-untyped-def]
        self.drops.append(drop)
        self.ground.spawn(drop.sensor_id, "dropped_sensor", drop.enu, 5.0)

    def __enter__(self) -> Vehicles:
        self.ground.start()
        self.drones.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.drones.stop()
        self.ground.stop()


def start_gcs(tmp_path: Path, connect: str, zenoh: str, *extra: str,
              speedup: float = SPEEDUP, incident: dict | None = None,
              zenoh_config_file: bool = False) -> subprocess.Popen[str]:
    """`gcs plan` joining the robots at `zenoh`: with --zenoh, or through a JSON5 file."""
    path = tmp_path / "small.json"
    path.write_text(json.dumps(incident or SMALL_INCIDENT), encoding="utf-8")
    join = ["--zenoh", zenoh]
    if zenoh_config_file:
        conf = tmp_path / "zenoh.json5"
        no_scouting = "scouting: {multicast: {enabled: false}, gossip: {enabled: false}}"
        conf.write_text(f'{{mode: "client", connect: {{endpoints: ["{zenoh}"]}}, {no_scouting}}}',
                        encoding="utf-8")
        join = ["--zenoh-config", str(conf)]
    argv = [str(BIN / "gcs"), "plan", "--scenario", str(path), "--speedup", str(speedup),
            "--run-dir", str(tmp_path / "run"), "--events", str(tmp_path / "events.jsonl"),
            "--report", str(tmp_path / "report.json"), "--connect", connect, *join,
            "--yes", *extra]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, MAVLINK20="1"), stdin=subprocess.DEVNULL)


def wait_for_event(path: Path, proc: subprocess.Popen[str], predicate, timeout: float = 60):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while True:
        if path.exists():
            for ev in read_events(path):
                if predicate(ev):
                    return ev
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < deadline, "event never came"
        time.sleep(0.05)


def finish(proc: subprocess.Popen[str], timeout: float = 90) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"gcs did not finish:\n{out[-3000:]}\n{err[-3000:]}")
