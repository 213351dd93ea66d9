"""A pose flood of invented robot ids against a running `gcs plan`, from another process.

The attack: 45 s of poses at 5,400-9,900 msg/s for 10,000 invented ids left the GCS's loop
~6x slow for the rest of the run (the bridge kept every id and copied them all each tick;
RSS 223 -> 333 MB). Here the GCS runs as its own process at speedup 2 against vehicles run
in this process, the drone held by an operator command after take-off (so the run outlasts
baseline, flood and recovery, the ground layer ticking all along); another process holds
liveliness tokens for 1,000 of the invented ids and a third floods poses on all of them
for FLOOD_S wall seconds (shorter than the probe's 45 s to keep the test's wall time
modest; it prints the rate it reached). The loop's tick gap is read in vehicle time from
the goals the GCS sends ugv-1 (their `t`), so a loaded machine does not fail the test, only
a loop that does not keep up with its clock.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from protocol import ground as proto  # noqa: E402
from protocol.zenoh_session import loopback_config, open_session  # noqa: E402
from tests.support.gcs_runs import Vehicles, wait_for_event
from tests.support.incidents import SMALL_INCIDENT

SPEEDUP = 2.0
FLOOD_S = 20.0
FLOOD_IDS = 10_000
FLOOD_TOKENS = 1_000  # of them also announced by a liveliness token
REPLAN_S = 0.2
INCIDENT = {**SMALL_INCIDENT, "incident": "zenoh-flood"}

# argv: endpoint incident ids seconds tokens. With tokens > 0 it only holds that many
# liveliness tokens of invented robots for `seconds` (a session of its own: puts from a
# session holding many tokens go ~25x slower); otherwise it puts poses on all ids.
FLOODER = textwrap.dedent("""
    import sys, time
    from protocol.zenoh_session import loopback_config, open_session
    endpoint, incident = sys.argv[1], sys.argv[2]
    n_ids, seconds, n_tokens = int(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5])
    session = open_session(loopback_config(connect=[endpoint], mode="client"))
    keys = [f"hazmat/{incident}/ground/fake-{i}/pose" for i in range(n_ids)]
    if n_tokens:
        tokens = [session.liveliness().declare_token(k[: -len("/pose")])
                  for k in keys[:n_tokens]]
        print("ready", flush=True)
        time.sleep(seconds)
        for token in tokens:
            token.undeclare()
        session.close()
        sys.exit(0)
    payload = b'{"enu": [1.0, 2.0], "t": 5.0}'
    sent, start = 0, time.monotonic()
    while time.monotonic() - start < seconds:
        for key in keys[sent % n_ids: sent % n_ids + 500]:
            session.put(key, payload)
        sent += 500
    print(f"{sent} {sent / (time.monotonic() - start):.0f}", flush=True)
    session.close()
""")



def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS")


class GoalTimes:
    """The `t` (GCS run clock) and wall arrival of every goal the GCS sends ugv-1."""

    def __init__(self, session, incident: str) -> None:  # type: ignore[no-untyped-def]
        self.samples: list[tuple[float, float]] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(proto.goal_key(incident, "ugv-1"), self._on)

    def _on(self, sample) -> None:  # type: ignore[no-untyped-def]
        t = json.loads(sample.payload.to_bytes())["t"]
        with self._lock:
            self.samples.append((time.monotonic(), t))

    def gaps(self, since: float, until: float) -> tuple[float, float]:
        """(median, max) of the tick gaps (vehicle s) of the goals received in that time."""
        with self._lock:
            ts = [t for wall, t in self.samples if since <= wall <= until]
        assert len(ts) >= 5, f"only {len(ts)} goals between those times"
        gaps = sorted(b - a for a, b in zip(ts, ts[1:], strict=False))
        return gaps[len(gaps) // 2], gaps[-1]


@pytest.mark.extended
@pytest.mark.timeout(600)
def test_a_10000_id_pose_flood_leaves_the_loop_and_memory_as_they_were(tmp_path):
    root = Path(__file__).parent.parent
    env = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(root))
    with Vehicles(speedup=SPEEDUP, incident=INCIDENT) as vehicles:
        incident = vehicles.scenario.incident
        path = tmp_path / "incident.json"
        path.write_text(json.dumps(INCIDENT), encoding="utf-8")
        events = tmp_path / "events.jsonl"
        gcs = subprocess.Popen(
            [sys.executable, "-m", "gcs", "plan", "--scenario", str(path), "--speedup",
             str(SPEEDUP), "--run-dir", str(tmp_path / "run"), "--events", str(events),
             "--report", str(tmp_path / "report.json"), "--connect",
             vehicles.drones.endpoints[0][2], "--zenoh", vehicles.zenoh_endpoint, "--yes"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
            stdin=subprocess.DEVNULL, cwd=root)
        session = open_session(loopback_config(connect=[vehicles.zenoh_endpoint],
                                               mode="client"))
        flooder = holder = None
        try:
            goals = GoalTimes(session, incident)
            # The plan (an offline simulation) comes first: slow on a loaded machine.
            wait_for_event(events, gcs, lambda e: e["type"] == "takeoff", timeout=300)
            session.put(proto.commands_key(incident),
                        proto.encode_command("hold", None, "flood-test-hold", time.time()))
            wait_for_event(events, gcs, lambda e: e["type"] == "operator_command", timeout=30)
            time.sleep(3.0)
            before_wall = time.monotonic()
            time.sleep(3.0)
            rss_before = _rss_mb(gcs.pid)
            baseline = goals.gaps(before_wall, time.monotonic())
            holder = subprocess.Popen(
                [sys.executable, "-c", FLOODER, vehicles.zenoh_endpoint, incident,
                 str(FLOOD_IDS), str(FLOOD_S + 5.0), str(FLOOD_TOKENS)],
                stdout=subprocess.PIPE, text=True, env=env, cwd=root)
            assert holder.stdout is not None and holder.stdout.readline().strip() == "ready"
            flooder = subprocess.Popen(
                [sys.executable, "-c", FLOODER, vehicles.zenoh_endpoint, incident,
                 str(FLOOD_IDS), str(FLOOD_S), "0"], stdout=subprocess.PIPE,
                text=True, env=env, cwd=root)
            flood_out, _ = flooder.communicate(timeout=FLOOD_S + 60)
            holder.wait(timeout=60)
            flood_end = time.monotonic()
            sent, rate = (int(x) for x in flood_out.split())
            during = goals.gaps(flood_end - FLOOD_S, flood_end)
            time.sleep(10.0)
            after = goals.gaps(flood_end + 10.0 - 4.0, time.monotonic())
            rss_after = _rss_mb(gcs.pid)
            assert gcs.poll() is None, gcs.communicate()[1][-3000:]
            gcs.send_signal(signal.SIGINT)
            _out, err = gcs.communicate(timeout=90)
        finally:
            for proc in (gcs, flooder, holder):
                if proc is not None and proc.poll() is None:
                    proc.kill()
                    proc.wait()
            session.close()
    print(f"flood: {sent} poses in {FLOOD_S:g} s ({rate} msg/s) over {FLOOD_IDS} ids; "
          "tick gap (median, max) before %.2f, %.2f; during %.2f, %.2f; 6-10 s after "
          "%.2f, %.2f; " % (*baseline, *during, *after)
          + f"RSS {rss_before:.1f} -> {rss_after:.1f} MB")
    assert sent >= FLOOD_IDS, "the flooder did not cover every id once"
    # Back to the replan period: the median tick on time, no tick more than 3 periods late
    # (the attack left every gap at 0.92-1.20 s; one late tick is a loaded machine).
    assert after[0] <= REPLAN_S * 1.25, (baseline, after)
    assert after[1] <= REPLAN_S * 3.0, (baseline, after)
    assert rss_after - rss_before < 20.0, (rss_before, rss_after)
    report = json.loads((tmp_path / "report.json").read_text())
    dropped = report["zenoh_dropped"]
    assert dropped["unknown_robot"] >= FLOOD_IDS, dropped
    # Only the first few unknown ids are named; the log stays short whatever floods in.
    assert len(report["rejected"]["zenoh"]) <= 64, len(report["rejected"]["zenoh"])
    flood_lines = [line for line in err.splitlines() if "fake-" in line]
    assert len(flood_lines) < 20, flood_lines[:5]
