"""No run without its record: SIGTERM and SIGHUP end a run as Ctrl-C does, and the report on
disk is whole at every moment (refreshed during the run, written atomically)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.support.events import read_events
from tests.support.gcs_runs import BIN, SPEEDUP, wait_for_event
from tests.support.ports import free_port


def start_embedded(tmp_path: Path, scenario: Path) -> subprocess.Popen[str]:
    argv = [str(BIN / "gcs"), "plan", "--scenario", str(scenario), "--speedup", str(SPEEDUP),
            "--run-dir", str(tmp_path / "run"), "--events", str(tmp_path / "events.jsonl"),
            "--report", str(tmp_path / "report.json"),
            "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ), stdin=subprocess.DEVNULL)


# slow: part of a mission at 40x, ~4 s each
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_stop_signal_ends_the_run_with_its_record(tmp_path, scenario_file, sig):
    gcs = start_embedded(tmp_path, scenario_file)
    try:
        wait_for_event(tmp_path / "events.jsonl", gcs, lambda ev: ev["type"] == "takeoff")
        # Mid-run, the report on disk is already whole and says the run is in progress.
        deadline = time.monotonic() + 10
        while True:
            try:
                mid = json.loads((tmp_path / "report.json").read_text())
                if "in_progress" in mid:
                    break
            except (OSError, json.JSONDecodeError):
                pass
            assert time.monotonic() < deadline, "no report on disk during the run"
            time.sleep(0.05)
        assert mid["completed"] is False and mid["stages"]["started"] is True
        gcs.send_signal(sig)
        out, err = gcs.communicate(timeout=60)
    finally:
        if gcs.poll() is None:
            gcs.kill()
            gcs.wait()
    assert gcs.returncode == 1, err
    assert f"interrupted by {sig.name}" in err
    assert "the drones:" in out and "drone-1 (sysid 3)" in out  # what each drone will do
    events = read_events(tmp_path / "events.jsonl")
    assert events[-1]["type"] == "done" and events[-1]["completed"] is False
    report = json.loads((tmp_path / "report.json").read_text())
    assert "in_progress" not in report
    assert any(f"interrupted by {sig.name}" in f for f in report["failures"])
    assert report["airborne_at_exit"] == ["drone-1"]


# slow: part of a mission at 40x, ~4 s
@pytest.mark.extended
@pytest.mark.timeout(300)
def test_ctrl_c_ends_a_run_started_with_sigint_ignored(tmp_path, scenario_file):  # noqa: F811
    """A shell starts a background job (`cmd &` without job control, as CI scripts do) with
    SIGINT ignored, and Python keeps it ignored: the run then flew on to its end and exited
    0 on Ctrl-C (tests/test_operator.py and test_gcs_plan_faults.py failed so in CI)."""
    argv = [sys.executable, "-m", "gcs", "plan", "--scenario", str(scenario_file),
            "--speedup", str(SPEEDUP), "--run-dir", str(tmp_path / "run"),
            "--events", str(tmp_path / "events.jsonl"),
            "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
    gcs = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           stdin=subprocess.DEVNULL, cwd=Path(__file__).resolve().parents[1],
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        wait_for_event(tmp_path / "events.jsonl", gcs, lambda ev: ev["type"] == "takeoff")
        gcs.send_signal(signal.SIGINT)
        out, err = gcs.communicate(timeout=120)
    finally:
        if gcs.poll() is None:
            gcs.kill()
            gcs.wait()
    assert gcs.returncode == 1, out[-2000:] + err[-2000:]
    assert "interrupted by the operator (Ctrl-C)" in err
    events = read_events(tmp_path / "events.jsonl")
    assert events[-1]["type"] == "done" and events[-1]["completed"] is False
