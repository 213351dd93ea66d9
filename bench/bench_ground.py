"""Ground robots on Zenoh: 200 simulated robots in one process, the GCS bridge in another.

Measures, on one machine (wall clock, time.time() shared by both processes):
- goal-to-robot latency: GroundBridge.set_goals call for the whole fleet -> the robot's goal
  subscriber has validated it (the latency of the last robot includes the batch's encoding);
- pose-to-GCS latency: the fleet's stepping thread about to put a pose -> GroundBridge
  has validated it;
- CPU share (percent of one core) of the GCS process and of the robot process;
- time for the GCS to see all 200 robots go after the robot process is SIGKILLed.
Baseline, measured in the same run: bare zenoh put -> subscriber callback between two
sessions over loopback TCP with the same traffic shape (bursts of one message per robot every
replan period); ratios are against its median.

    python bench/bench_ground.py [--robots 200] [--seconds 8]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gcs.zenoh.ground_bridge import GroundBridge, RobotPose  # noqa: E402
from planner.scenario import load, read_mapping  # noqa: E402
from protocol.zenoh_session import loopback_config, open_session  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_scenario(path: Path, robots: int) -> None:
    data = read_mapping(REPO / "configs" / "sarasota.yaml")
    data["incident"] = f"bench-{os.getpid()}"
    rng = np.random.default_rng(1)
    r = data["region"]
    agents = [a for a in data["agents"] if a["type"] == "drone"]
    for i in range(robots):
        start = [float(rng.uniform(r["xmin"], r["xmax"])), float(rng.uniform(r["ymin"], r["ymax"]))]
        agents.append({"id": f"r{i:03d}", "type": "ground_robot", "speed_mps": 1.25,
                       "start": start})
    data["agents"] = agents
    path.write_text(yaml.safe_dump(data), encoding="utf-8")


def cpu_seconds_of(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def own_cpu_seconds() -> float:
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def stats_ms(values: list[float]) -> tuple[float, float, int]:
    a = np.asarray(values) * 1000.0
    return float(np.median(a)), float(np.percentile(a, 95)), len(a)


def baseline_latencies(burst: int, period_s: float, seconds: float) -> list[float]:
    """Bare zenoh with the same traffic shape: every period, `burst` puts of a pose-sized
    JSON payload from one session to a callback in another (its client) over loopback TCP."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    hub = open_session(loopback_config(listen=[ep]))
    client = open_session(loopback_config(connect=[ep], mode="client"))
    got: list[float] = []
    def on_sample(sample: object) -> None:
        got.append(time.time() - json.loads(sample.payload.to_bytes())["w"])  # type: ignore[attr-defined]

    sub = client.declare_subscriber("bench/baseline/*", on_sample)
    pubs = [hub.declare_publisher(f"bench/baseline/{i}") for i in range(burst)]
    deadline = time.monotonic() + 5
    while not pubs[-1].matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    pad = "x" * 90
    next_t = time.monotonic()
    end = next_t + seconds
    while time.monotonic() < end:
        for pub in pubs:
            pub.put(f'{{"w":{time.time()!r},"pad":"{pad}"}}')
        next_t += period_s
        time.sleep(max(0.0, next_t - time.monotonic()))
    time.sleep(0.2)
    sub.undeclare()
    client.close()
    hub.close()
    return got


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=8.0)
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="bench_ground_"))
    scenario_path = tmp / "scenario.yaml"
    write_scenario(scenario_path, args.robots)
    scenario = load(scenario_path)
    robots = [a.id for a in scenario.ground_agents]
    rate = scenario.ground.pose_rate_hz
    replan = scenario.ground.replan_period_s
    trace_path = tmp / "trace.jsonl"

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "vehicles_sim.ground_fleet", "--scenario", str(scenario_path),
         "--listen", endpoint, "--trace", str(trace_path)],
        cwd=REPO, env=env, stdout=subprocess.PIPE, text=True,
    )
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.strip() == "READY":
            break
    else:
        print("robot process failed to start", file=sys.stderr)
        return 1

    received: list[tuple[str, float, float]] = []
    lock = threading.Lock()

    def on_pose(p: RobotPose) -> None:
        with lock:
            received.append((p.robot_id, p.t, p.received_wall))

    t0 = time.monotonic()
    bridge = GroundBridge(
        scenario.incident, scenario.origin,
        loopback_config(connect=[endpoint], mode="client"), on_pose=on_pose,
    )
    found = bridge.wait_alive(robots, 10.0)
    discovery_s = time.monotonic() - t0
    if not found:
        print(f"only {len(bridge.alive())} of {len(robots)} robots found", file=sys.stderr)
        proc.kill()
        return 1

    rng = np.random.default_rng(2)
    r = scenario.region
    sends: dict[tuple[str, int], float] = {}
    call_s: list[float] = []
    cpu_gcs0, cpu_fleet0, wall0 = own_cpu_seconds(), cpu_seconds_of(proc.pid), time.monotonic()
    next_t = time.monotonic()
    end = next_t + args.seconds
    while time.monotonic() < end:
        goals = {
            rid: (float(rng.uniform(r.xmin, r.xmax)), float(rng.uniform(r.ymin, r.ymax)))
            for rid in robots
        }
        sent_wall = time.time()
        c0 = time.perf_counter()
        seqs = bridge.set_goals(goals)
        call_s.append(time.perf_counter() - c0)
        for rid, seq in seqs.items():
            sends[(rid, seq)] = sent_wall
        next_t += replan
        time.sleep(max(0.0, next_t - time.monotonic()))
    wall = time.monotonic() - wall0
    cpu_gcs = (own_cpu_seconds() - cpu_gcs0) / wall * 100
    cpu_fleet = (cpu_seconds_of(proc.pid) - cpu_fleet0) / wall * 100
    time.sleep(0.3)

    # A clean stop writes the trace; the SIGKILL measurement uses a second robot process.
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=20)
    rows = [json.loads(line) for line in trace_path.read_text().splitlines()]
    goal_lat: list[float] = []
    per_batch: dict[float, list[float]] = {}
    for row in rows:
        sent_at = sends.get((row.get("robot"), row.get("seq"))) if row["kind"] == "goal" else None
        if sent_at is not None:
            goal_lat.append(row["wall"] - sent_at)
            per_batch.setdefault(sent_at, []).append(row["wall"] - sent_at)
    first_of_batch = [min(v) for v in per_batch.values()]
    last_of_batch = [max(v) for v in per_batch.values()]
    pose_sent = {(row["robot"], row["t"]): row["wall"] for row in rows if row["kind"] == "pose"}
    with lock:
        pose_lat = [w - pose_sent[(rid, t)] for rid, t, w in received if (rid, t) in pose_sent]

    bridge.close()
    # SIGKILL: every token must go.
    proc2 = subprocess.Popen(
        [sys.executable, "-m", "vehicles_sim.ground_fleet", "--scenario", str(scenario_path),
         "--listen", endpoint],
        cwd=REPO, env=env, stdout=subprocess.PIPE, text=True,
    )
    assert proc2.stdout is not None
    for line in proc2.stdout:
        if line.strip() == "READY":
            break
    bridge2 = GroundBridge(
        scenario.incident, scenario.origin, loopback_config(connect=[endpoint], mode="client")
    )
    bridge2.wait_alive(robots, 10.0)
    proc2.send_signal(signal.SIGKILL)
    k0 = time.monotonic()
    while bridge2.alive() and time.monotonic() - k0 < 10:
        time.sleep(0.002)
    kill_detect_ms = (time.monotonic() - k0) * 1000
    proc2.wait()
    bridge2.close()

    base = baseline_latencies(len(robots), replan, 4.0)
    b_med, b_p95, b_n = stats_ms(base)
    g_med, g_p95, g_n = stats_ms(goal_lat)
    p_med, p_p95, p_n = stats_ms(pose_lat)
    c_med = float(np.median(call_s)) * 1000
    print(f"robots {len(robots)}, poses at {rate:g} Hz, goals every {replan:g} s, "
          f"{args.seconds:g} s measured; discovery of all robots {discovery_s * 1000:.0f} ms")
    load1, _, _ = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores, load average {load1:.2f} at the end of the run "
          f"(other work on the machine inflates every figure)")
    print(f"baseline, bare zenoh bursts of {len(robots)} puts: median {b_med:.3f} ms, "
          f"p95 {b_p95:.3f} ms (n={b_n})")
    print(f"goal -> robot:  median {g_med:.3f} ms, p95 {g_p95:.3f} ms (n={g_n}, "
          f"expected {len(sends)}), median/baseline {g_med / b_med:.1f}x")
    print(f"  first robot of a batch: median {stats_ms(first_of_batch)[0]:.3f} ms; last: median "
          f"{stats_ms(last_of_batch)[0]:.3f} ms (the spread is the batch's own Python work)")
    print(f"pose -> GCS:    median {p_med:.3f} ms, p95 {p_p95:.3f} ms (n={p_n}), "
          f"median/baseline {p_med / b_med:.1f}x")
    print(f"set_goals for {len(robots)} robots: median {c_med:.2f} ms per call")
    print(f"CPU share (of one core): GCS process {cpu_gcs:.1f} %, robot process {cpu_fleet:.1f} %")
    print(f"SIGKILL of the robot process -> all {len(robots)} robots lost: {kill_detect_ms:.0f} ms")
    target = "met" if g_med < 5 and p_med < 5 else "NOT met"
    print(f"target median latency < 5 ms: {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
