"""`gcs plan` with MAVLink 2 signing, end to end: the small sortie flies signed.

Real processes, real MAVLink over TCP: the embedded default with --signing-key (the
embedded simulators sign from boot), with --setup-signing (they are given the key), and
--connect to a `vehicles-sim --signing-key`. The tlog holds signed packets, no key and no
SETUP_SIGNING; the key is in no output.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gcs.app.keys import write_signing_key
from protocol.mavlink import mavlink as M
from protocol.signing import TIMESTAMP_FILE, load_key
from tests.support.events import read_events
from tests.support.gcs_runs import SPEEDUP, check_complete_run, run_gcs, vehicles_sim
from tests.support.ports import free_port
from tests.support.sim_drone_kit import Gcs
from tests.support.tlog import tlog_packets
from vehicles_sim.drone_fleet import DroneFleet


@pytest.fixture()
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "fleet.key"
    write_signing_key(path)
    return path


def check_signed_run(tmp_path: Path, proc: subprocess.CompletedProcess[str], key_file: Path,
                     *, setup: bool) -> dict:
    report = check_complete_run(tmp_path, proc)
    key = load_key(key_file)
    drone = next(v for v in report["vehicles"] if v["id"] == "drone-1")
    assert drone["signing"]["signed"] is True
    assert drone["signing"]["verified_packets"] > 50
    if not setup:
        assert drone["signing"]["rejected_packets"] == 0
    assert report["signing"] == {"enabled": True, "setup_signing": setup,
                                 "timestamp_file": str(tmp_path / "run" / TIMESTAMP_FILE)}
    assert int((tmp_path / "run" / TIMESTAMP_FILE).read_text()) > 0
    # The tlog: every packet signed, no SETUP_SIGNING, no key.
    (tlog,) = (tmp_path / "run").glob("*.tlog")
    packets = tlog_packets(tlog)
    assert len(packets) > 50
    signed = [bool(p[2] & M.MAVLINK_IFLAG_SIGNED) for p in packets]
    if setup:  # what arrived before SETUP_SIGNING was not signed yet; nothing after it
        signed = signed[signed.index(True):]
        assert len(signed) > 50
    assert all(signed)
    msg_ids = {p[7] | p[8] << 8 | p[9] << 16 for p in packets}
    assert M.MAVLINK_MSG_ID_SETUP_SIGNING not in msg_ids
    # The key, in bytes or in hex, is nowhere the run wrote or printed.
    hex_key = key.secret.hex()
    for path in (tmp_path / "run").rglob("*"):
        if path.is_file():
            data = path.read_bytes()
            assert key.secret not in data and hex_key.encode() not in data, path
    for text in (proc.stdout, proc.stderr, (tmp_path / "report.json").read_text(),
                 (tmp_path / "events.jsonl").read_text()):
        assert hex_key not in text
    events = read_events(tmp_path / "events.jsonl")
    assert any(ev["type"] == "link_signed" and ev["vehicle"] == "drone-1" for ev in events)
    assert "signing: drone-1 link signed" in proc.stdout
    return report


# slow: a whole mission at 40x in subprocesses, ~6 s each
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_embedded_sortie_flies_signed(tmp_path, scenario_file, key_file):
    proc = run_gcs(tmp_path, scenario_file, "--signing-key", str(key_file))
    check_signed_run(tmp_path, proc, key_file, setup=False)


@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.timeout(300)
def test_embedded_sortie_with_setup_signing(tmp_path, scenario_file, key_file):
    proc = run_gcs(tmp_path, scenario_file, "--signing-key", str(key_file), "--setup-signing")
    check_signed_run(tmp_path, proc, key_file, setup=True)
    events = read_events(tmp_path / "events.jsonl")
    (setup,) = [ev for ev in events if ev["type"] == "signing_setup"]
    assert setup["vehicle"] == "drone-1" and setup["sysid"] == 3


@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.timeout(300)
def test_connect_to_a_signed_vehicles_sim(tmp_path, scenario_file, key_file):
    port, zenoh_port = free_port(), free_port()
    with vehicles_sim(scenario_file, port, zenoh_port, "--signing-key", str(key_file),
                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL):
        proc = run_gcs(tmp_path, scenario_file, "--connect", f"tcp:127.0.0.1:{port}",
                       "--zenoh", f"tcp/127.0.0.1:{zenoh_port}", "--yes",
                       "--signing-key", str(key_file))
    check_signed_run(tmp_path, proc, key_file, setup=False)


@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.timeout(300)
def test_connect_with_setup_signing_to_an_unsigned_vehicles_sim(tmp_path, scenario_file,
                                                                key_file):
    port, zenoh_port = free_port(), free_port()
    with vehicles_sim(scenario_file, port, zenoh_port,
                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL):
        proc = run_gcs(tmp_path, scenario_file, "--connect", f"tcp:127.0.0.1:{port}",
                       "--zenoh", f"tcp/127.0.0.1:{zenoh_port}", "--yes",
                       "--signing-key", str(key_file), "--setup-signing")
    check_signed_run(tmp_path, proc, key_file, setup=True)


@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_a_vehicle_without_the_key_is_named_and_nothing_flies(tmp_path, scenario_file,
                                                              key_file):
    port, zenoh_port = free_port(), free_port()
    with vehicles_sim(scenario_file, port, zenoh_port,
                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL):
        proc = run_gcs(tmp_path, scenario_file, "--connect", f"tcp:127.0.0.1:{port}",
                       "--zenoh", f"tcp/127.0.0.1:{zenoh_port}", "--yes",
                       "--signing-key", str(key_file))
    assert proc.returncode == 1
    assert "sysid 3" in proc.stderr and "unsigned or badly signed" in proc.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["stages"].get("armed") is not True


@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_setup_signing_is_refused_while_armed(tmp_path, scenario_file, key_file):
    from planner.scenario import load

    scenario = load(scenario_file)
    with DroneFleet(scenario, speedup=SPEEDUP, base_port=0, gps_fix_delay_s=1.0) as fleet:
        drone = fleet.drones[0]
        pilot = Gcs(fleet.endpoints[0][2], target_system=drone.sysid, source_system=200)
        try:  # someone else has it in the air
            deadline = time.monotonic() + 10
            while not drone.ekf_ok:
                assert time.monotonic() < deadline
                time.sleep(0.05)
            assert pilot.set_mode(4).result == M.MAV_RESULT_ACCEPTED
            pilot.arm_when_ready()
            pilot.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10)
            proc = run_gcs(tmp_path, scenario_file, "--connect", fleet.endpoints[0][2],
                           "--yes", "--signing-key", str(key_file), "--setup-signing")
        finally:
            pilot.close()
        assert not drone.signing.on
    assert proc.returncode == 1
    # The airborne guard refuses an armed vehicle before anything is sent to it (the
    # SETUP_SIGNING refusal of signed_links behind it is the same promise, kept twice).
    assert "is armed" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.extended
def test_flag_errors_are_one_line(tmp_path, scenario_file):
    env = dict(os.environ, MAVLINK20="1")
    bad = tmp_path / "bad.key"
    bad.write_text("12345\n")
    cases = [
        (["--setup-signing"], "--setup-signing: needs --signing-key FILE"),
        (["--signing-key", str(bad)], f"--signing-key {bad}: expected 64 hex characters"),
        (["--signing-key", str(tmp_path / "none.key")], "no such file"),
    ]
    for extra, why in cases:
        proc = subprocess.run(
            [sys.executable, "-m", "gcs.app.cli", "plan", "--scenario", str(scenario_file),
             "--run-dir", str(tmp_path / "run"), *extra],
            capture_output=True, text=True, timeout=60, env=env, stdin=subprocess.DEVNULL)
        assert proc.returncode == 2, proc.stderr
        assert why in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
        assert "12345" not in proc.stderr
    proc = subprocess.run(
        [sys.executable, "-m", "vehicles_sim.cli", "--scenario", str(scenario_file),
         "--signing-key", str(bad)], capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (f"vehicles-sim: --signing-key {bad}: expected 64 hex "
                                   "characters, found 5 (make one with `gcs keys new`)")
