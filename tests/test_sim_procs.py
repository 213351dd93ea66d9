"""`vehicles-sim --procs N`: drones served from child processes, started and ended by PID."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

from tests.support.ports import free_port
from tests.support.sim_drone_kit import Gcs, small_scenario
from vehicles_sim.drone_fleet import DroneFleet
from vehicles_sim.procs import shares


def test_shares_are_contiguous_in_scenario_order_and_never_empty():
    ids = [f"d{i}" for i in range(7)]
    assert shares(ids, 3) == [["d0", "d1"], ["d2", "d3"], ["d4", "d5", "d6"]]
    assert shares(ids[:2], 5) == [["d0"], ["d1"]]


def test_a_share_keeps_each_drones_port_and_sysid_from_the_whole_scenario():
    base = free_port()
    with DroneFleet(small_scenario(3), base_port=base, drone_ids=["drone-3"]) as fleet:
        assert fleet.endpoints == [("drone-3", 3, f"tcp:127.0.0.1:{base + 20}")]


def _scenario_file(tmp_path, n_drones: int) -> str:
    path = tmp_path / "three.json"
    agents = [{"id": f"drone-{i + 1}", "type": "drone", "speed_mps": 8.0,
               "start": [-40.0 + 2 * i, -40.0]} for i in range(n_drones)]
    path.write_text(json.dumps({
        "name": "procs", "incident": "procs",
        "origin": {"lat": 27.338, "lon": -82.528, "alt_m": 5.0},
        "region": {"xmin": -50, "xmax": 50, "ymin": -50, "ymax": 50},
        "importance": {"spill": [10.0, 10.0], "sigma_x": 10, "sigma_y": 10},
        "staging": [-40.0, -40.0],
        "agents": agents + [{"id": "ugv-1", "type": "ground_robot", "speed_mps": 1.0}],
    }))
    return str(path)


def _start(scenario: str) -> tuple[subprocess.Popen, dict[str, str], list[int]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "vehicles_sim.cli", "--scenario", scenario, "--procs", "2",
         "--base-port", "0", "--no-ground", "--gps-delay", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, MAVLINK20="1"))
    assert proc.stdout is not None
    urls: dict[str, str] = {}
    pids: list[int] = []
    deadline = time.monotonic() + 90  # bounds a hang only: two interpreters start
    while len(urls) < 3 and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if m := re.search(r"pid (\d+)\)", line):
            pids.append(int(m.group(1)))
        if m := re.match(r"\s+drone (\S+) sysid \d+: (tcp:\S+)", line):
            urls[m.group(1)] = m.group(2)
    return proc, urls, pids


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _clock_offset(url: str, sysid: int) -> float:
    """Vehicle seconds minus this machine's monotonic seconds (TIMESYNC), at the least
    round trip seen: CLOCK_MONOTONIC is one clock for every process."""
    gcs = Gcs(url, target_system=sysid)
    try:
        best = -1e9
        for ts1 in range(1, 11):
            gcs.mav.timesync_send(0, ts1)
            msg = gcs.recv("TIMESYNC", timeout=10, condition=lambda m, t=ts1: m.ts1 == t)
            assert msg.get_srcSystem() == sysid
            best = max(best, msg.tc1 / 1e9 - time.monotonic())
        return best
    finally:
        gcs.close()


def _end_all(proc: subprocess.Popen[str], pids: list[int]) -> None:
    """The parent and every child it started, killed by PID if still there."""
    if proc.poll() is None:
        proc.kill()
        proc.wait(10)
    for pid in pids:
        if not _gone(pid):
            os.kill(pid, signal.SIGKILL)


def test_drones_in_two_processes_share_one_vehicle_time_and_sigterm_ends_all(tmp_path):
    proc, urls, pids = _start(_scenario_file(tmp_path, 3))
    try:
        assert sorted(urls) == ["drone-1", "drone-2", "drone-3"] and len(pids) == 2
        # drone-1 in the first process, drone-3 in the second: one clock start.
        assert abs(_clock_offset(urls["drone-1"], 1) - _clock_offset(urls["drone-3"], 3)) < 0.25
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 0, err
        assert "vehicles-sim: stopped" in out
        assert all(_gone(pid) for pid in pids)
    finally:
        _end_all(proc, pids)


def test_a_child_that_dies_is_said_and_ends_the_run(tmp_path):
    proc, urls, pids = _start(_scenario_file(tmp_path, 3))
    try:
        assert len(pids) == 2
        os.kill(pids[1], signal.SIGKILL)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 1
        assert f"drones drone-2..drone-3, pid {pids[1]}) exited with code -9; ending all" in err
        assert all(_gone(pid) for pid in pids)
    finally:
        _end_all(proc, pids)
