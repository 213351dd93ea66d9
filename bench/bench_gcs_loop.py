"""The live run's loop step at scale, against the bare partition measured in the same run.

One step is every RunModule's `on_tick` (gcs.run.orchestrator): flight phases of every drone
from its latest state, the ground layer (partition at the reported poses, goals published
over Zenoh, events), the console table. Ground robots are real: a GroundFleet in a process of
its own (python -m vehicles_sim.ground_fleet) on a loopback Zenoh endpoint, at 1x, so every
step sees the poses that came in during the replan period before it, as in a live run at 1x;
drone states are synthetic copies on several links, as gcs.mavlink.link hands them out. The
numbers are the GCS's own work (and RSS its own memory), not the simulators'.

Teams: 10 drones + 100 robots (1 link), 50 drones on 5 links + 500 robots, 250 drones on 10
links + 2,000 robots (BENCH_BIG=0 leaves the last out). Prints median and p99 of the step
and of each module, the bare partition of the same positions in the same steps, the step
against the replan period at 1x and the budget at 20x, late steps, the GCS's RSS and the
load average.
"""

from __future__ import annotations

import io
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from teams import big_team, big_team_data, free_port  # noqa: E402

from gcs.core.clock import RunClock  # noqa: E402
from gcs.core.module import DroneTrack  # noqa: E402
from gcs.core.options import RunOptions  # noqa: E402
from gcs.mavlink.autopilot import Autopilot  # noqa: E402
from gcs.mavlink.vehicle import Vehicle  # noqa: E402
from gcs.mavlink.vehicle_state import Position, VehicleState  # noqa: E402
from gcs.modules import ground_layer as gl  # noqa: E402
from gcs.modules.ground_layer import GroundLayer  # noqa: E402
from gcs.output.events import EventLog  # noqa: E402
from gcs.output.report import RunReport  # noqa: E402
from gcs.plan.air_plan import AirPlan, PlannedDrop, home_of  # noqa: E402
from gcs.run.orchestrator import LiveRun  # noqa: E402
from gcs.ui.console import RunConsole  # noqa: E402
from planner.importance import from_scenario  # noqa: E402
from planner.integrals import partition  # noqa: E402
from planner.scenario import Scenario  # noqa: E402
from protocol.zenoh_session import loopback_config  # noqa: E402

STEPS = int(os.environ.get("BENCH_STEPS", "100"))
BIG = os.environ.get("BENCH_BIG", "1") != "0"
FLEET_UP_S = 120.0  # wall seconds for the robot process to announce every robot




class StateLink:
    """A synthetic link: fixed vehicle states, handed out as copies like gcs.mavlink.link does."""

    def __init__(self, url: str, states: dict[int, VehicleState]) -> None:
        self.url = url
        self._states = states
        self.lost_after_s = 2.5

    def vehicle(self, sysid: int, compid: int | None = None) -> VehicleState:
        return self._states[sysid].snapshot(time.monotonic())

    def clock_rate(self, sysid: int) -> float:
        return 1.0

    def signing_counts(self, sysid: int, compid: int) -> tuple[int, int]:
        return (0, 0)


def bench_run(scenario: Scenario, tmp: Path) -> LiveRun:
    """A LiveRun whose parts the benchmark wires up itself (no planning, no fleets)."""
    drops = []
    for d in scenario.drones:
        home = home_of(scenario, d)
        drops.append(PlannedDrop(d.id, scenario.sysid_of(d), scenario.payload_id(d), 1.25, 1.0,
                                 home.enu, home.lat, home.lon, d.altitude_m, d.speed_mps))
    homes = {a.id: home_of(scenario, a) for a in scenario.agents}
    plan = AirPlan(drops=drops, homes=homes, offline=None, converged=True)  # type: ignore[arg-type]
    options = RunOptions(
        scenario=scenario, scenario_path="bench", connect=["bench"], zenoh="bench",
        zenoh_listen="tcp/127.0.0.1:0", speedup=1.0, run_dir=tmp,
        events_path=tmp / "ev.jsonl", report_path=tmp / "report.json", plan_out=None,
        dry_run=False, yes=True, t_final=scenario.control.t_final_s,
    )
    run = LiveRun(options, plan, RunReport("bench", "connect"))
    ctx = run.ctx
    ctx.console = RunConsole(Console(file=io.StringIO(), width=200), live=False)
    ctx.events.close()
    ctx.events = EventLog(tmp / "ev.jsonl")
    ctx.events.add_listener(ctx.console.on_event)
    return run


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def rss_mib() -> float:
    with open("/proc/self/status", encoding="ascii") as f:
        line = next(x for x in f if x.startswith("VmRSS:"))
    return int(line.split()[1]) / 1024.0


def robot_process(scenario_path: Path, endpoint: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "vehicles_sim.ground_fleet", "--scenario", str(scenario_path),
         "--listen", endpoint], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(ROOT)})


def bench_loop(n_drones: int, n_ground: int, n_links: int) -> None:
    import yaml

    scenario = big_team(n_drones, n_ground)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    period = scenario.ground.replan_period_s  # 1x: vehicle seconds are wall seconds
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "team.yaml"
        path.write_text(yaml.safe_dump(big_team_data(n_drones, n_ground)), encoding="utf-8")
        fleet = robot_process(path, endpoint)
        run = bench_run(scenario, Path(tmp))
        ctx = run.ctx
        ground = next(m for m in run.modules if isinstance(m, GroundLayer))
        try:
            ctx.clock = RunClock.of_rate(1.0)
            ground.warm_up()
            ground_wait = time.monotonic()
            gl.ROBOTS_WAIT_S = FLEET_UP_S
            ground.connect(loopback_config(connect=[endpoint]), all_required=True)
            ground_wait = time.monotonic() - ground_wait
            links = [StateLink(f"synthetic-{k}", {}) for k in range(n_links)]
            for i, d in enumerate(scenario.drones):
                sysid = scenario.sysid_of(d)
                link = links[i % n_links]
                link._states[sysid] = VehicleState(
                    sysid=sysid, compid=1, autopilot=Autopilot.ARDUPILOT, mav_type=2,
                    mode="AUTO", armed=True, ground_speed_mps=15.0, battery_pct=90,
                    landed_state=2, last_heartbeat_wall=time.monotonic(),
                    position=Position(27.338 + 1e-4 * i, -82.528, 35.0, 30.0, 1000))
                track = DroneTrack(d, ctx.plan.drop_of(d.id),
                                   Vehicle(link, sysid, 1, Autopilot.ARDUPILOT))
                track.machine.prepared()
                track.machine.start_accepted(time.monotonic())
                ctx.drones.append(track)
            per_module: dict[str, list[float]] = {type(m).__name__: [] for m in run.modules}
            step_s, part_s = [], []
            phi = from_scenario(scenario)
            next_wall = time.monotonic()
            for _ in range(STEPS):
                t = ctx.now()
                t0 = time.perf_counter()
                for module in run.modules:
                    m0 = time.perf_counter()
                    module.on_tick(t)
                    per_module[type(module).__name__].append(time.perf_counter() - m0)
                step_s.append(time.perf_counter() - t0)
                pts = np.array(list(ground.positions().values()))
                t0 = time.perf_counter()
                partition(pts, scenario.region.bounds, phi)
                part_s.append(time.perf_counter() - t0)
                next_wall += period
                time.sleep(max(0.0, next_wall - time.monotonic()))
            rss = rss_mib()
            puts = ground.goal_puts
        finally:
            ground.close()
            ctx.events.close()
            fleet.terminate()
            try:
                fleet.wait(timeout=20.0)
            except subprocess.TimeoutExpired:
                fleet.kill()
                fleet.wait()
    step, part = statistics.median(step_s), statistics.median(part_s)
    late = sum(1 for x in step_s if x > period)
    print(f"{n_drones} drones on {n_links} link(s) + {n_ground} robots "
          f"(load {os.getloadavg()[0]:.1f}): step median {1e3 * step:.2f} ms, p99 "
          f"{1e3 * pct(step_s, 99):.2f} ms; bare partition median {1e3 * part:.2f} ms, p99 "
          f"{1e3 * pct(part_s, 99):.2f} ms (step / partition {step / part:.1f}x, p99 "
          f"{pct(step_s, 99) / pct(part_s, 99):.1f}x); {late} of {len(step_s)} steps longer than "
          f"the {1e3 * period:.0f} ms period at 1x; median {100 * step / (period / 20):.0f} % "
          f"of the budget at 20x; GCS RSS {rss:.0f} MiB; {puts / len(step_s):.0f} goal puts a "
          f"step; robots up in {ground_wait:.1f} s")
    for name, values in per_module.items():
        if statistics.median(values) > 1e-5:
            print(f"   {name:16s} median {1e3 * statistics.median(values):7.3f} ms, "
                  f"p99 {1e3 * pct(values, 99):7.3f} ms")


def main() -> None:
    bench_loop(10, 100, 1)
    bench_loop(50, 500, 5)
    if BIG:
        bench_loop(250, 2000, 10)


if __name__ == "__main__":
    main()
