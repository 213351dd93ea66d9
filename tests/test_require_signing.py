"""`gcs plan --require-signing`: an unsigned link is a pre-flight fail naming the link and
`--signing-key`, before anything is uploaded; a signed one flies. Real processes: the
embedded default's drone on TCP, the GCS as `python -m gcs` (this checkout's code)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gcs.app.keys import write_signing_key  # noqa: E402
from tests.support.events import read_events  # noqa: E402
from tests.support.gcs_runs import SPEEDUP
from tests.support.incidents import SMALL_INCIDENT
from tests.support.ports import free_port


def plan(tmp_path: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    scenario = tmp_path / "small.yaml"
    scenario.write_text(yaml.safe_dump(SMALL_INCIDENT), encoding="utf-8")
    argv = [sys.executable, "-m", "gcs", "plan", "--scenario", str(scenario), "--speedup",
            str(SPEEDUP), "--run-dir", str(tmp_path / "run"), "--zenoh-listen",
            f"tcp/127.0.0.1:{free_port()}", "--t-final", "60", *extra]
    return subprocess.run(argv, capture_output=True, text=True, timeout=240,
                          stdin=subprocess.DEVNULL, env=dict(os.environ, MAVLINK20="1"))


# slow: the embedded default started and refused, ~5 s
@pytest.mark.timeout(300)
def test_an_unsigned_link_is_refused_before_anything_is_uploaded(tmp_path):
    proc = plan(tmp_path, "--require-signing")
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "Traceback" not in proc.stdout + proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith("gcs plan: run failed: pre-flight: drone-1 (sysid 3 on tcp:"), line
    assert "is not signed and --require-signing refuses to fly unsigned" in line
    assert line.endswith("give the vehicle's key with --signing-key FILE"), line
    types = {ev["type"] for ev in read_events(tmp_path / "run" / "events.jsonl")}
    assert not {"mission_uploaded", "armed", "takeoff"} & types
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["completed"] is False and "pre-flight: drone-1" in report["failures"][0]


# slow: a whole signed mission at 40x, ~10 s
@pytest.mark.extended
@pytest.mark.timeout(300)
def test_a_signed_link_flies_with_require_signing(tmp_path):
    key = tmp_path / "fleet.key"
    write_signing_key(key)
    proc = plan(tmp_path, "--require-signing", "--signing-key", str(key))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "anyone on this link can command" not in proc.stdout
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["completed"] is True and report["drops"][0]["actual"] is not None
    assert report["unexpected_changes"] == []
