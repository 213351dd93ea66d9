"""An operator finds the GCS: a `gcs plan` whose Zenoh port moved (the one asked for is
taken) says where it is, and `gcs command --incident ID` without --zenoh finds it through
its discovery file and is acknowledged. The per-user pointer lives under a test-owned
XDG_CACHE_HOME; the port is one this test occupies, not 7447."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest
import yaml

from tests.support.browser import map_address
from tests.support.events import read_events
from tests.support.one_drone import ENV, PY, ROOT, one_drone_incident
from tests.support.process_helpers import interrupt_then_kill


def _env(tmp_path: Path) -> dict[str, str]:
    return dict(ENV, XDG_CACHE_HOME=str(tmp_path / "cache"))


def _climbed(events: list[dict]) -> bool:
    return any(e["type"] == "waypoint_reached" and e.get("seq") == 1 for e in events)


def test_without_a_gcs_the_command_says_where_it_looked(tmp_path, free_port):
    env = dict(_env(tmp_path))
    pointer = tmp_path / "cache" / "hazmat-gcs" / "incidents" / "nobody.json"
    done = subprocess.run([*PY, "command", "--incident", "nobody", "--timeout", "2", "hold"],
                          capture_output=True, text=True, timeout=120, env=env, cwd=ROOT,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert f"looked for its discovery file: no {pointer}" in done.stderr, done.stderr
    # A pointer whose GCS is gone (a killed run) is not believed.
    pointer.parent.mkdir(parents=True)
    dead = subprocess.Popen(["true"])
    dead.wait()
    pointer.write_text(json.dumps({"incident": "nobody", "pid": dead.pid,
                                   "zenoh": f"tcp/127.0.0.1:{free_port()}"}))
    done = subprocess.run([*PY, "command", "--incident", "nobody", "--timeout", "2", "hold"],
                          capture_output=True, text=True, timeout=120, env=env, cwd=ROOT,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 1
    assert f"names pid {dead.pid}, which is not running" in done.stderr, done.stderr


# slow: an embedded sortie at 10x, held from another process, ~20 s
@pytest.mark.extended
@pytest.mark.timeout(300)
def test_gcs_command_finds_a_gcs_whose_zenoh_port_moved(tmp_path, free_port):
    env = _env(tmp_path)
    incident = one_drone_incident(f"find-{os.getpid()}")
    incident["agents"][0]["speed_mps"] = 3  # still flying when the command comes
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(incident), encoding="utf-8")
    run_dir = tmp_path / "run"
    taken = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    taken.bind(("127.0.0.1", 0))
    taken.listen(1)
    asked = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
    web = free_port()
    log_path = tmp_path / "gcs.log"
    log = log_path.open("w")
    plan = subprocess.Popen(
        [*PY, "plan", "--scenario", str(path), "--speedup", "10", "--run-dir", str(run_dir),
         "--zenoh-listen", asked, "--web", str(web)], stdout=log, stderr=subprocess.STDOUT,
        text=True, env=env, cwd=ROOT, stdin=subprocess.DEVNULL)
    pointer = tmp_path / "cache" / "hazmat-gcs" / "incidents" / f"{incident['incident']}.json"
    try:
        deadline = time.monotonic() + 120
        events_path = run_dir / "events.jsonl"
        while not (events_path.exists() and _climbed(read_events(events_path))):
            assert plan.poll() is None, log_path.read_text()
            assert time.monotonic() < deadline, "the drone never climbed"
            time.sleep(0.1)
        found = json.loads(pointer.read_text())
        assert found["pid"] == plan.pid and found["zenoh"] != asked
        assert json.loads((run_dir / "gcs.json").read_text()) == found
        assert not {"key", "token", "signing_key"} & set(found)
        done = subprocess.run([*PY, "command", "--incident", incident["incident"], "hold"],
                              capture_output=True, text=True, timeout=120, env=env, cwd=ROOT,
                              stdin=subprocess.DEVNULL)
        assert done.returncode == 0, done.stdout + done.stderr
        assert done.stdout.startswith("drone-1: hold acked"), done.stdout
        assert f"takes commands at {found['zenoh']}" in done.stderr
        # The map says the same (at the address the console printed, with its token).
        base, token = map_address(log_path, web, plan, timeout=60)
        with urllib.request.urlopen(f"{base}api/state?token={token}", timeout=10) as r:
            state = json.loads(r.read())
        assert state["find"] == {"incident": incident["incident"], "zenoh": found["zenoh"],
                                 "command": f"gcs command --incident {incident['incident']} "
                                            f"--zenoh {found['zenoh']} hold|resume|rtl|land|abort"}
        with urllib.request.urlopen(f"{base}?token={token}", timeout=10) as r:
            assert b'id="find-gcs"' in r.read()
    finally:
        interrupt_then_kill(plan)
        taken.close()
        log.close()
    said = log_path.read_text()
    line = next(x for x in said.splitlines() if "gcs command --incident" in x)
    assert f"incident {incident['incident']}" in line and found["zenoh"] in line
    assert re.search(rf"{re.escape(asked)} is taken; listening on {re.escape(found['zenoh'])}",
                     said)
    assert not pointer.exists() and not (run_dir / "gcs.json").exists()  # removed at the end
