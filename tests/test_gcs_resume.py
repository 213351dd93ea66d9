"""`gcs plan --resume RUN_DIR`: a GCS killed with SIGKILL mid-flight, and another one taking
its run over.

Real processes: a `vehicles-sim` at 40x (drones on TCP, robots on Zenoh, both outliving the
GCS), a `gcs plan --connect --zenoh` killed with SIGKILL right after an event, and a
`gcs plan --resume RUN_DIR`. What must hold: exactly one drop in the events and the report,
nothing uploaded, armed or started by the second GCS (its tlogs hold no MISSION_REQUEST and
no MISSION_ACK from the vehicle, its events no mission_uploaded / armed / mission_started), a
completed report with every stage, and a refusal for vehicles that fly another mission.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from gcs.app.cli import main
from gcs.modules.run_record import RECORD_VERSION
from protocol.mavlink import mavutil
from tests.support.events import events_so_far, read_events
from tests.support.gcs_runs import SPEEDUP, vehicles_sim
from tests.support.incidents import SMALL_INCIDENT
from tests.support.ports import free_port
from tests.support.resume_folder import folder_hashes

SYSID = 3  # drone-1's, in SMALL_INCIDENT
LAUNCH_EVENTS = {"mission_uploaded", "mission_verified", "armed", "mission_started"}


@pytest.fixture()
def scenario(tmp_path: Path) -> Path:
    # t_final well past the crash and the resume's start-up (both seconds of wall time at
    # 40x): the resumed run ends on convergence, as a whole run does.
    incident = {**SMALL_INCIDENT, "control": {**SMALL_INCIDENT["control"], "t_final_s": 3000}}
    path = tmp_path / "small.yaml"
    path.write_text(yaml.safe_dump(incident), encoding="utf-8")
    return path


def gcs(*args: str) -> list[str]:
    return [sys.executable, "-m", "gcs.app.cli", "plan", *args]  # this checkout's code


def fly_and_kill(run_dir: Path, scenario: Path, port: int, zenoh_port: int,
                 after: str, with_report: bool = False) -> list[dict]:
    """`gcs plan` against the simulator, SIGKILLed as soon as its `after` event is on disk
    (and, `with_report`, its in-progress report.json too: the run loop writes that after the
    launch's events, later on a loaded machine)."""
    proc = subprocess.Popen(
        gcs("--scenario", str(scenario), "--speedup", str(SPEEDUP), "--connect",
            f"tcp:127.0.0.1:{port}", "--zenoh", f"tcp/127.0.0.1:{zenoh_port}", "--yes",
            "--run-dir", str(run_dir)),
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not (any(ev["type"] == after for ev in events_so_far(run_dir / "events.jsonl"))
                   and (not with_report or (run_dir / "report.json").is_file())):
            assert proc.poll() is None, proc.communicate()[1][-2000:]
            assert time.monotonic() < deadline, f"no {after} event"
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()
    events = events_so_far(run_dir / "events.jsonl")
    assert events[-1]["type"] != "done" and (run_dir / "run.json").is_file()
    return events


def resume(run_dir: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(gcs("--resume", str(run_dir), *extra), capture_output=True,
                          text=True, timeout=180, stdin=subprocess.DEVNULL)


def vehicle_messages(tlog: Path, sysid: int) -> dict[str, int]:
    """How many of each message the vehicle `sysid` sent, in one tlog."""
    counts: dict[str, int] = {}
    log = mavutil.mavlink_connection(str(tlog))
    while (msg := log.recv_match()) is not None:
        if msg.get_srcSystem() == sysid:
            counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    return counts


def check_taken_over(run_dir: Path, before: list[dict],
                     proc: subprocess.CompletedProcess[str]) -> tuple[dict, list[dict]]:
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    events = read_events(run_dir / "events.jsonl")
    assert events[:len(before)] == before  # appended to, not rewritten
    after = events[len(before):]
    assert after[0]["type"] == "resumed" and after[-1]["type"] == "done"
    assert after[-1]["completed"] is True
    types = [ev["type"] for ev in events]
    assert types.count("drop") == 1 and types.count("done") == 1
    assert not LAUNCH_EVENTS & {ev["type"] for ev in after}
    assert any(ev["type"] == "vehicle_resumed" and ev["vehicle"] == "drone-1" for ev in after)
    assert any(ev["type"] == "landed" for ev in events)

    # No upload: the vehicle never asked the second GCS for an item, nor acknowledged one.
    tlogs = sorted(run_dir.glob("resume1-*.tlog"))
    assert len(tlogs) == 2  # the check before taking over, and the run
    for tlog in tlogs:
        sent = vehicle_messages(tlog, SYSID)
        assert sent.get("HEARTBEAT", 0) > 0
        assert not {"MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"} & sent.keys(), sent
    # ...while the first GCS's tlog shows that an upload does leave those traces.
    first = vehicle_messages(next(run_dir.glob("link1-*.tlog")), SYSID)
    assert {"MISSION_REQUEST", "MISSION_ACK"} <= first.keys()

    report = json.loads((run_dir / "report.json").read_text())
    assert report["completed"] is True and report["failures"] == [], report["failures"]
    assert all(report["stages"].values()), report["stages"]
    (drop,) = report["drops"]
    assert drop["actual"] is not None and drop["error_m"] < 2.0
    assert report["vehicles"][0]["landed"] is True
    assert len(report["resumes"]) == 1
    assert set(report["tlogs"]) >= {str(t) for t in tlogs}
    # The loss curve goes on from the crashed run's, normalised by its H(0).
    rows = (run_dir / "loss.csv").read_text().splitlines()
    assert float(rows[1].split(",")[1]) == pytest.approx(1.0)
    assert report["ground_converged"] is True
    return report, after


# slow: two runs against one vehicles-sim at 40x, ~25 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_resume_after_takeoff_counts_the_drop_made_while_no_gcs_watched(tmp_path, scenario):
    port, zenoh_port = free_port(), free_port()
    run_dir = tmp_path / "run"
    with vehicles_sim(scenario, port, zenoh_port, stdout=subprocess.DEVNULL,
                      stderr=subprocess.DEVNULL):
        before = fly_and_kill(run_dir, scenario, port, zenoh_port, after="takeoff")
        assert not [ev for ev in before if ev["type"] == "drop"]
        proc = resume(run_dir)
    report, after = check_taken_over(run_dir, before, proc)
    # At 40x the drone released (and landed) while no GCS watched: the resume saw it once.
    (drop_ev,) = [ev for ev in after if ev["type"] == "drop"]
    assert drop_ev["evidence"] in ("sensor_present_at_resume", "mission_past_gripper")
    assert report["drops"][0]["evidence"] == drop_ev["evidence"]


# slow: two runs against one vehicles-sim at 40x, ~25 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_resume_after_the_drop_keeps_it_and_does_not_count_it_again(tmp_path, scenario):
    port, zenoh_port = free_port(), free_port()
    run_dir = tmp_path / "run"
    with vehicles_sim(scenario, port, zenoh_port, stdout=subprocess.DEVNULL,
                      stderr=subprocess.DEVNULL):
        before = fly_and_kill(run_dir, scenario, port, zenoh_port, after="drop")
        (first_drop,) = [ev for ev in before if ev["type"] == "drop"]
        proc = resume(run_dir)
    report, after = check_taken_over(run_dir, before, proc)
    assert not [ev for ev in after if ev["type"] == "drop"]
    resumed = next(ev for ev in after if ev["type"] == "vehicle_resumed")
    assert resumed["dropped"] is True
    drop = report["drops"][0]
    assert drop["t"] == pytest.approx(first_drop["t"], abs=1e-3)
    assert drop["actual"]["lat"] == pytest.approx(first_drop["lat"])


# slow: two runs against one vehicles-sim at 40x, ~25 s
@pytest.mark.extended
@pytest.mark.timeout(300)
def test_a_copied_run_folder_resumes_into_itself(tmp_path, scenario):
    import shutil

    port, zenoh_port = free_port(), free_port()
    run_dir, copy = tmp_path / "run", tmp_path / "copy"
    with vehicles_sim(scenario, port, zenoh_port, stdout=subprocess.DEVNULL,
                      stderr=subprocess.DEVNULL):
        before = fly_and_kill(run_dir, scenario, port, zenoh_port, after="drop")
        shutil.copytree(run_dir, copy)
        original = {p.name: p.read_bytes() for p in run_dir.iterdir()}
        proc = resume(copy)
    check_taken_over(copy, before, proc)
    assert {p.name: p.read_bytes() for p in run_dir.iterdir()} == original


# slow: a run and a refused resume against two vehicles-sim processes at 40x, ~20 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_resume_against_vehicles_that_fly_another_mission_is_refused(tmp_path, scenario):
    port, zenoh_port = free_port(), free_port()
    run_dir = tmp_path / "run"
    with vehicles_sim(scenario, port, zenoh_port, stdout=subprocess.DEVNULL,
                      stderr=subprocess.DEVNULL):
        fly_and_kill(run_dir, scenario, port, zenoh_port, after="takeoff", with_report=True)
    # (a GCS killed at take-off under load may not have written its first report yet)
    before = folder_hashes(run_dir)
    # Another simulator, its drone (same sysid) holding no mission: not this run's vehicle.
    other, other_zenoh = free_port(), free_port()
    with vehicles_sim(scenario, other, other_zenoh, stdout=subprocess.DEVNULL,
                      stderr=subprocess.DEVNULL):
        proc = resume(run_dir, "--connect", f"tcp:127.0.0.1:{other}",
                      "--zenoh", f"tcp/127.0.0.1:{other_zenoh}")
    assert proc.returncode == 2, proc.stderr
    (line,) = proc.stderr.splitlines()
    assert line.startswith(f"gcs plan: --resume {run_dir}: drone-1 (sysid 3) flies another "
                           "mission"), line
    assert "Traceback" not in proc.stdout + proc.stderr
    # The run's folder is as the crashed GCS left it, but the check's own tlog.
    after = {name: h for name, h in folder_hashes(run_dir).items()
             if not name.startswith("resume1-check-")}
    assert after == before


# Refusals that need no vehicle: one line, exit 2 ------------------------------------------

def test_resume_refuses_a_folder_without_a_record(tmp_path, capsys):
    assert main(["plan", "--resume", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"gcs plan: --resume {tmp_path}: no run.json there (not the folder of a "
                   "live run)")


def test_resume_refuses_a_corrupt_record(tmp_path, capsys):
    (tmp_path / "run.json").write_text('{"version": 1, "mode": "conn', encoding="utf-8")
    assert main(["plan", "--resume", str(tmp_path)]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"gcs plan: --resume {tmp_path}: run.json is unreadable")


def test_resume_refuses_an_embedded_run(tmp_path, capsys):
    record = {"version": RECORD_VERSION, "mode": "embedded", "options": {}}
    (tmp_path / "run.json").write_text(json.dumps(record), encoding="utf-8")
    assert main(["plan", "--resume", str(tmp_path)]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert "embedded simulators" in line and "nothing left to resume" in line


def test_resume_takes_the_runs_own_settings(tmp_path, capsys):
    assert main(["plan", "--resume", str(tmp_path), "--scenario", "x.yaml"]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line == ("gcs plan: --resume takes the run's own settings from RUN_DIR/run.json: "
                    "drop --scenario")


def test_resume_refuses_an_older_record(tmp_path, capsys):
    record = {"version": RECORD_VERSION - 1, "mode": "connect", "options": {}}
    (tmp_path / "run.json").write_text(json.dumps(record), encoding="utf-8")
    assert main(["plan", "--resume", str(tmp_path)]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line == (f"gcs plan: --resume {tmp_path}: run.json version {RECORD_VERSION - 1}, "
                    f"this GCS reads {RECORD_VERSION}")


@pytest.mark.parametrize(("flags", "said"), [
    (["--speedup", "2"], "--resume takes the run's own settings from RUN_DIR/run.json: "
                         "drop --speedup"),
    (["--geojson", "x.geojson"], "--resume takes the run's own settings from RUN_DIR/run.json: "
                                 "drop --geojson"),
    (["--force", "gps"], "--resume takes the run's own settings from RUN_DIR/run.json: "
                         "drop --force"),
    (["--require-all"], "--resume takes the run's own settings from RUN_DIR/run.json: "
                        "drop --require-all"),
    (["--setup-signing"], "--resume: --setup-signing has no meaning when a run is taken over "
                          "(the vehicles hold the key already; give it with --signing-key): "
                          "drop it"),
    (["--dry-run"], "--resume: --dry-run has no meaning when a run is taken over (the run "
                    "flies already): drop it"),
])
def test_resume_refuses_what_would_change_the_run(tmp_path, capsys, flags, said):
    assert main(["plan", "--resume", str(tmp_path), *flags]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line == f"gcs plan: {said}"


def test_plan_without_scenario_or_resume_is_refused(capsys):
    assert main(["plan"]) == 2
    assert "--scenario" in capsys.readouterr().err
