"""The live estimate end to end: `gcs plan` with embedded simulators whose true plume is far
from the planned one. Real MAVLink over TCP, real Zenoh sessions on loopback.

The ground robots (on the ground from t = 0) read the true plume; the GCS's particle filter
moves the estimate onto it; the drone, slow and not yet at its drop point, is re-targeted
(a new mission, verified by download) and drops within the release radius of the NEW point.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.support.events import read_events
from tests.support.incidents import TRUE_SOURCE, retarget_incident
from tests.support.ports import free_port


@pytest.mark.extended
@pytest.mark.e2e
def test_live_run_retargets_a_drone_onto_the_estimated_plume(tmp_path: Path) -> None:
    scenario = tmp_path / "live.yaml"
    data = retarget_incident(f"live-retarget-{os.getpid()}")
    scenario.write_text(yaml.safe_dump(data), encoding="utf-8")
    argv = [sys.executable, "-m", "gcs.app.cli", "plan", "--scenario", str(scenario),
            "--speedup", "20", "--run-dir", str(tmp_path / "run"),
            "--events", str(tmp_path / "events.jsonl"), "--report", str(tmp_path / "r.json"),
            "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, MAVLINK20="1"), stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["completed"] is True and report["failures"] == []

    events = read_events(tmp_path / "events.jsonl")
    estimates = [ev for ev in events if ev["type"] == "estimate"]
    assert len(estimates) >= 3
    for ev in estimates:
        assert {"source_enu", "lat", "lon", "rate_gps", "wind_from_deg", "ellipse_2sigma_m",
                "share_above_threshold", "readings"} <= ev.keys()
    # The estimate found the true source (the truth is known here: a simulated incident).
    assert math.dist(estimates[-1]["source_enu"], TRUE_SOURCE) < 30.0
    assert any(line.startswith("[") and "ESTIMATE" in line and "readings above threshold"
               in line for line in proc.stdout.splitlines())

    retargets = [ev for ev in events if ev["type"] == "retarget"]
    assert retargets and all(ev["vehicle"] == "drone-1" for ev in retargets)
    drop_ev = next(ev for ev in events if ev["type"] == "drop")
    assert all(ev["t"] < drop_ev["t"] for ev in retargets)  # only before the drop
    assert retargets[0]["moved_m"] > 20.0

    (drop,) = report["drops"]
    history = drop["retargets"]
    assert [h["to_enu"] for h in history] == [ev["to_enu"] for ev in retargets]
    original = history[0]["from"]["enu"]
    final = drop["planned"]["enu"]
    assert math.dist(final, history[-1]["to_enu"]) < 0.01
    # The drop landed on the NEW point, far from the one planned on the prior.
    radius = 10.0  # flight.release_radius_m's default is larger; this is what the sim does
    assert math.dist(drop["actual"]["enu"], final) < radius
    assert math.dist(drop["actual"]["enu"], original) > 40.0
    assert drop["error_m"] < radius
    assert "releases" not in report.get("rejected", {})

    est = report["estimation"]
    assert est["updates"] >= 3 and est["errors"] == []
    assert est["cpu_s_per_vehicle_s"] > 0
    assert est["estimate"]["source_error_m"] < 30.0
    assert est["truth"]["final_loss"] < 1.0
