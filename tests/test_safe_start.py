"""Refused before arming: a scenario whose origin is not where the vehicles are.

The simulator runs as its own process on the real scenario (its drones' homes are in
Sarasota); `gcs plan --connect` is given the same scenario with the origin's latitude and
longitude swapped. The loader warns once; pre-flight fails the home check and says what to
change; nothing is armed, nothing takes off.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
from pathlib import Path

import pytest

from tests.support.events import read_events
from tests.support.one_drone import (
    ENV,
    PY,
    ROOT,
    SPEEDUP,
    one_drone_incident,
    swapped,
    vehicles_sim,
    write,
)


def test_dry_run_warns_once_that_the_origin_looks_swapped(tmp_path):
    path = write(tmp_path / "swapped.yaml", swapped(one_drone_incident("swap-dry")))
    done = subprocess.run([*PY, "plan", "--scenario", str(path), "--dry-run",
                           "--run-dir", str(tmp_path / "run")], capture_output=True, text=True,
                          timeout=300, env=ENV, cwd=ROOT, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stderr
    said = [line for line in (done.stdout + done.stderr).splitlines() if "swapped" in line]
    assert len(said) == 1, done.stdout + done.stderr
    assert "origin lat -82.528, lon 27.338" in said[0] and "lat 27.338, lon -82.528" in said[0]
    real = write(tmp_path / "real.yaml", one_drone_incident("swap-dry"))
    done = subprocess.run([*PY, "plan", "--scenario", str(real), "--dry-run",
                           "--run-dir", str(tmp_path / "run2")], capture_output=True,
                          text=True, timeout=300, env=ENV, cwd=ROOT, stdin=subprocess.DEVNULL)
    assert done.returncode == 0 and "swapped" not in done.stdout + done.stderr


# slow: one vehicle-sim process and a refused `gcs plan --connect` at 10x, ~20 s
@pytest.mark.extended
@pytest.mark.timeout(300)
def test_swapped_origin_is_refused_before_arming_against_vehicles_at_the_real_place(
        tmp_path, free_port):
    incident = one_drone_incident(f"swap-{os.getpid()}")
    real = write(tmp_path / "real.yaml", incident)
    wrong = write(tmp_path / "swapped.yaml", swapped(incident))
    port = free_port()
    with vehicles_sim(real, port):
        done = connect(tmp_path / "run", wrong, port, free_port())
        asked = connect(tmp_path / "asked", wrong, port, free_port(), "--simulate-ground")
    assert done.returncode in (1, 2), done.stdout[-2000:] + done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    assert len(re.findall("look swapped", done.stdout + done.stderr)) == 1
    refusal = next(line for line in done.stderr.splitlines()
                   if "pre-flight check home failed" in line)
    assert "beyond flight.max_home_distance_m 1000 m" in refusal
    assert "fix origin (lat/lon swapped?)" in refusal and "--force home" in refusal
    km = int(re.search(r"; (\d+) m from the drone's start", refusal).group(1)) / 1000
    assert 5000 < km < 20000  # Sarasota from the swapped origin in Antarctica
    events = read_events(tmp_path / "run" / "events.jsonl")
    types = [e["type"] for e in events]
    assert "takeoff" not in types and "armed" not in types and "mission_started" not in types
    home = next(e for e in events if e["type"] == "preflight" and e["check"] == "home")
    assert home["result"] == "fail" and not home["forced"]
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert not report["completed"] or report["failures"]
    drone = next(v for v in report["vehicles"] if v["id"] == "drone-1")
    check = next(c for c in drone["preflight"] if c["check"] == "home")
    assert check["result"] == "fail" and "origin" in check["fix"]

    # --connect without --zenoh: the robots are simulated, said once and in the report ...
    out = done.stdout + done.stderr
    assert out.count("the ground robots are SIMULATED") == 1, out[-3000:]
    assert report["simulated_ground"] is True
    assert any("SIMULATED" in w for w in report["warnings"])
    # ... and --simulate-ground asks for it: no warning, still in the report.
    assert asked.returncode == done.returncode, asked.stderr[-2000:]
    assert "SIMULATED" not in asked.stdout + asked.stderr
    asked_report = json.loads((tmp_path / "asked" / "report.json").read_text())
    assert asked_report["simulated_ground"] is True
    assert not asked_report.get("warnings")


def connect(run_dir: Path, scenario: Path, port: int, zenoh_port: int, *extra: str
            ) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*PY, "plan", "--scenario", str(scenario), "--connect", f"tcp:127.0.0.1:{port}",
         "--speedup", str(SPEEDUP), "--yes", "--run-dir", str(run_dir),
         "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}", *extra],
        capture_output=True, text=True, timeout=240, env=ENV, cwd=ROOT,
        stdin=subprocess.DEVNULL)


def test_simulate_ground_with_real_robots_is_refused_in_one_line(tmp_path):
    path = write(tmp_path / "s.yaml", one_drone_incident("sg"))
    done = subprocess.run([*PY, "plan", "--scenario", str(path), "--connect",
                           "tcp:127.0.0.1:5760", "--zenoh", "tcp/127.0.0.1:7447",
                           "--simulate-ground", "--yes"], capture_output=True, text=True,
                          timeout=120, env=ENV, cwd=ROOT, stdin=subprocess.DEVNULL)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "gcs plan: --simulate-ground: the ground robots are on --zenoh / --zenoh-config; "
        "pass one or the other"]
