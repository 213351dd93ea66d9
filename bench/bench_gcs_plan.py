"""Benchmarks of `gcs plan`, each against a baseline measured in the same run.

1. The Sarasota mission end to end at 20x (`gcs plan` in its own process, embedded
   simulators): wall time and CPU, against the ideal wall time (vehicle time / speedup).
2. Release to drop line: from the simulated drone sending "Gripper load releasing" to the
   DROP line written by the console (plain and live), over MAVLink TCP, target < 100 ms.

The loop step at scale is bench/bench_gcs_loop.py. Prints medians. Short by design: the
machine is shared. `--skip-mission` skips part 1.
"""

from __future__ import annotations

import io
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rich.console import Console  # noqa: E402
from teams import SARASOTA, big_team, free_port  # noqa: E402

from gcs.core.clock import RunClock  # noqa: E402
from gcs.core.drone_machine import FlightSnapshot  # noqa: E402
from gcs.core.module import DroneTrack  # noqa: E402
from gcs.core.options import RunOptions  # noqa: E402
from gcs.mavlink.autopilot import Autopilot  # noqa: E402
from gcs.mavlink.link import MavLink  # noqa: E402
from gcs.mavlink.vehicle import Vehicle  # noqa: E402
from gcs.output.events import EventLog  # noqa: E402
from gcs.output.report import RunReport  # noqa: E402
from gcs.plan.air_plan import AirPlan, PlannedDrop, home_of  # noqa: E402
from gcs.run.orchestrator import LiveRun  # noqa: E402
from gcs.ui.console import RunConsole  # noqa: E402
from planner.scenario import Scenario, load  # noqa: E402
from vehicles_sim import drone as sim_drone  # noqa: E402
from vehicles_sim.drone_fleet import DroneFleet  # noqa: E402

STEPS = 150




def live_run(scenario: Scenario, tmp: Path, console: RunConsole) -> LiveRun:
    """A LiveRun whose parts the benchmark wires up itself (no planning, no fleets)."""
    drops = []
    for d in scenario.drones:
        home = home_of(scenario, d)
        drops.append(PlannedDrop(d.id, scenario.sysid_of(d), scenario.payload_id(d), 1.25, 1.0,
                                 home.enu, home.lat, home.lon, d.altitude_m, d.speed_mps))
    homes = {a.id: home_of(scenario, a) for a in scenario.agents}
    plan = AirPlan(drops=drops, homes=homes, offline=None, converged=True)  # type: ignore[arg-type]
    options = RunOptions(
        scenario=scenario, scenario_path="bench", connect=[], zenoh=None,
        zenoh_listen="tcp/127.0.0.1:0", speedup=1.0, run_dir=tmp, events_path=tmp / "ev.jsonl",
        report_path=tmp / "report.json", plan_out=None, dry_run=False, yes=True,
        t_final=scenario.control.t_final_s,
    )
    run = LiveRun(options, plan, RunReport("bench", "embedded"))
    ctx = run.ctx
    ctx.console = console
    ctx.events.close()
    ctx.events = EventLog(options.events_path)
    ctx.events.add_listener(console.on_event)
    return run


# 1 ------------------------------------------------------------------------------------------
def bench_mission(speedup: float = 20.0) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        argv = [str(Path(sys.executable).parent / "gcs"), "plan", "--scenario", str(SARASOTA),
                "--speedup", f"{speedup:g}", "--yes", "--run-dir", tmp,
                "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(argv, capture_output=True, text=True, stdin=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            print(f"   mission failed: {proc.stderr.strip()}")
            return
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        text = Path(tmp, "events.jsonl").read_text(encoding="utf-8")
        events = [json.loads(line) for line in text.splitlines() if line]
        report = json.loads(Path(tmp, "report.json").read_text())
    vehicle_s = events[-1]["t"]
    ideal = vehicle_s / speedup
    drop = report["drops"][0]
    print(f"1. Sarasota end to end at {speedup:g}x: wall {wall:.1f} s for {vehicle_s:.0f} s of "
          f"vehicle time (ideal {ideal:.1f} s, ratio {wall / ideal:.2f}); CPU {cpu:.1f} s = "
          f"{100 * cpu / wall:.0f} % of one core")
    print(f"   drop error {drop['error_m']:.3f} m at t = {drop['t']:.1f} s; time to 0.5 / 0.185: "
          f"{report['time_to_loss_s']['0.5']:.1f} / {report['time_to_loss_s']['0.185']:.1f} s "
          f"(offline {report['offline']['time_to_loss_s']['0.5']:.1f} / "
          f"{report['offline']['time_to_loss_s']['0.185']:.1f} s); final loss "
          f"{report['final_loss']:.4f} (offline {report['offline']['final_loss']:.4f})")


# 2 ------------------------------------------------------------------------------------------
class _StampedFile(io.StringIO):
    """Console output that notes when each drone's DROP line was written."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: dict[str, float] = {}

    def write(self, s: str) -> int:
        now = time.perf_counter()
        if "DROP " in s:
            name = s.split("DROP ", 1)[1].split()[0]
            self.seen.setdefault(name, now)
        return super().write(s)


def bench_drop_latency(n_drones: int = 8) -> None:
    scenario = big_team(n_drones, 0)
    released: dict[int, float] = {}
    original = sim_drone.SimDrone.statustext

    def stamped(self, text, *args, **kwargs):  # type: ignore[no-untyped-def]
        if text.startswith("Gripper load releasing"):
            released.setdefault(self.sysid, time.perf_counter())
        return original(self, text, *args, **kwargs)

    sim_drone.SimDrone.statustext = stamped  # type: ignore[method-assign]
    fleet = DroneFleet(scenario, speedup=20.0, base_port=0, gps_fix_delay_s=1.0).start()
    plain, live = _StampedFile(), _StampedFile()
    links: list[MavLink] = []
    with tempfile.TemporaryDirectory() as tmp:
        run = live_run(scenario, Path(tmp), RunConsole(Console(file=plain, width=200),
                                                      live=False))
        ctx = run.ctx
        live_console = RunConsole(Console(file=live, width=200, force_terminal=True), live=True)
        ctx.events.add_listener(live_console.on_event)
        live_console.start("bench")
        ctx.clock = RunClock(fleet.clock.now)
        try:
            for agent, sysid, url in fleet.endpoints:
                link = MavLink.open(url, wait_heartbeat_s=10)
                links.append(link)
                drone = next(d for d in scenario.drones if d.id == agent)
                track = DroneTrack(drone, ctx.plan.drop_of(agent),
                                   Vehicle(link, sysid, 1, Autopilot.ARDUPILOT))
                # Released on the ground by a direct command: tell the drop checks it flies.
                track.machine.start_accepted(time.monotonic())
                track.machine.observe(FlightSnapshot(True, 2, 10.0), 0.0)
                ctx.drones.append(track)
                link.subscribe(run._dispatcher(link))
                track.vehicle.commands.request_streams()
                run.drops.on_prepared(track)
            time.sleep(0.3)  # positions streaming
            for track in ctx.drones:
                track.vehicle.commands.gripper(release=True)
                time.sleep(0.15)
            deadline = time.monotonic() + 5
            names = {d.id for d in scenario.drones}
            while not names <= plain.seen.keys() and time.monotonic() < deadline:
                time.sleep(0.02)
        finally:
            live_console.stop()
            for link in links:
                link.close()
            fleet.stop()
            ctx.events.close()
            sim_drone.SimDrone.statustext = original  # type: ignore[method-assign]
    for label, out in (("plain", plain), ("live", live)):
        lat = [out.seen[d.id] - released[scenario.sysid_of(d)] for d in scenario.drones
               if d.id in out.seen and scenario.sysid_of(d) in released]
        if not lat:
            print(f"2. release to DROP line ({label}): no drop line seen")
            continue
        print(f"2. release to DROP line ({label} console, {len(lat)} drops over MAVLink TCP): "
              f"median {1e3 * statistics.median(lat):.1f} ms, max {1e3 * max(lat):.1f} ms "
              f"(target < 100 ms: {'met' if max(lat) < 0.1 else 'MISSED'})")


def main() -> None:
    load(SARASOTA)  # fail early on a broken scenario
    if "--skip-mission" not in sys.argv:
        bench_mission()
    bench_drop_latency()


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    main()
