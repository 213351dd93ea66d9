"""The live map's cost: the page's update rate, and the GCS's extra CPU with one page open.

For each team, the same `gcs plan` run (embedded simulators, same speedup and t_final) is
flown twice in a subprocess: without --web, then with --web and one WebSocket client
reading every push as the page does. Printed per run: wall and CPU seconds of the GCS
process (os.wait4's rusage), CPU per wall second; for the --web run also the messages and
state snapshots per second the client received, their mean size, the extra CPU against
the run without the map (CPU seconds: both runs fly the same vehicle time; on a shared
machine this difference carries the noise of the planning and the simulators),
and the map server thread's own CPU time (snapshots, JSON, sockets), from report.json.

Teams: the small test incident, Sarasota (configs/sarasota.yaml), and 10 drones + 100
robots (bench_gcs_loop's big team) unless BENCH_WEB_BIG=0. BENCH_WEB_T_FINAL caps t_final;
BENCH_WEB_ONLY=big flies the 10 + 100 team alone. Per update (a full state or an increment,
gcs.modules.web.delta) its mean size. 50 drones + 500 robots are measured by hand with
`vehicles-sim --procs` and `gcs plan --connect ... --web` (one process cannot fly them at
20x): report.json's web.server_cpu_s and web.push_bytes.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

T_FINAL = float(os.environ.get("BENCH_WEB_T_FINAL", "300"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class ClientCount:
    messages: int = 0
    states: int = 0  # full states and increments: one per push
    bytes: int = 0
    state_bytes: int = 0  # of those
    fulls: int = 0
    first: float | None = None
    last: float | None = None
    stop: threading.Event = field(default_factory=threading.Event)

    @property
    def rate(self) -> float:
        if self.first is None or self.last is None or self.last <= self.first:
            return 0.0
        return (self.states - 1) / (self.last - self.first)

    @property
    def message_rate(self) -> float:
        if self.first is None or self.last is None or self.last <= self.first:
            return 0.0
        return (self.messages - 1) / (self.last - self.first)


def read_pushes(port: int, count: ClientCount) -> None:
    """A WebSocket client that reads and parses every push, like the page."""
    import aiohttp

    async def main() -> None:
        while not count.stop.is_set():
            try:
                async with aiohttp.ClientSession() as s, s.ws_connect(
                        f"http://127.0.0.1:{port}/api/ws") as ws:
                    async for msg in ws:
                        if msg.type != aiohttp.WSMsgType.TEXT:
                            break
                        data = json.loads(msg.data)
                        now = time.monotonic()
                        count.first = now if count.first is None else count.first
                        count.last = now
                        count.messages += 1
                        count.bytes += len(msg.data)
                        if data.get("kind") in ("state", "delta"):
                            count.states += 1
                            count.state_bytes += len(msg.data)
                            count.fulls += data["kind"] == "state"
                    return  # the run is over: the server closed the socket
            except (aiohttp.ClientError, OSError):
                await asyncio.sleep(0.2)  # not serving yet (still planning)

    asyncio.run(main())


@dataclass
class RunCost:
    wall_s: float
    cpu_s: float
    returncode: int
    server_cpu_s: float | None = None  # the map server thread's own CPU (report.json)
    push_bytes: int | None = None  # the pushed states' size (report.json, when it says)

    @property
    def cpu_per_wall(self) -> float:
        return self.cpu_s / self.wall_s


def fly(scenario: Path, speedup: float, t_final: float, work: Path,
        web_port: int | None) -> RunCost:
    argv = [sys.executable, "-m", "gcs.app.cli", "plan", "--scenario", str(scenario),
            "--speedup", str(speedup), "--t-final", str(t_final), "--yes",
            "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--run-dir", str(work)]
    if web_port is not None:
        argv += ["--web", f"127.0.0.1:{web_port}"]
    env = dict(os.environ, MAVLINK20="1", MPLBACKEND="Agg",
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    start = time.monotonic()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            stdin=subprocess.DEVNULL, cwd=ROOT, env=env)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    server_cpu = push_bytes = None
    with contextlib.suppress(OSError, ValueError):
        report = json.loads((work / "report.json").read_text(encoding="utf-8"))
        server_cpu = report.get("web", {}).get("server_cpu_s")
        push_bytes = report.get("web", {}).get("push_bytes")
    return RunCost(time.monotonic() - start, usage.ru_utime + usage.ru_stime, proc.returncode,
                   server_cpu, push_bytes)


def bench(name: str, scenario: Path, speedup: float, t_final: float, tmp: Path) -> None:
    base = fly(scenario, speedup, t_final, tmp / f"{name}-plain", None)
    port = free_port()
    count = ClientCount()
    reader = threading.Thread(target=read_pushes, args=(port, count), daemon=True)
    reader.start()
    web = fly(scenario, speedup, t_final, tmp / f"{name}-web", port)
    count.stop.set()
    reader.join(timeout=10)
    extra = web.cpu_s - base.cpu_s  # the same vehicle-time work, so CPU seconds compare
    size = count.bytes / count.messages if count.messages else 0
    print(f"{name:28s} speedup {speedup:g}, t_final {t_final:g} s")
    print(f"  without --web: wall {base.wall_s:6.1f} s  CPU {base.cpu_s:6.1f} s  "
          f"CPU/wall {base.cpu_per_wall:5.2f}  (exit {base.returncode})")
    print(f"  with --web:    wall {web.wall_s:6.1f} s  CPU {web.cpu_s:6.1f} s  "
          f"CPU/wall {web.cpu_per_wall:5.2f}  (exit {web.returncode})")
    print(f"  page: {count.rate:4.2f} snapshots/s, {count.message_rate:4.2f} messages/s, "
          f"{size / 1024:5.1f} KiB a message; extra CPU {extra:+.2f} s "
          f"({100 * extra / base.cpu_s:+.0f} % of the run without the map)")
    if count.states:
        print(f"  updates: {count.states} ({count.fulls} full), "
              f"{count.state_bytes / count.states / 1024:7.1f} KiB an update")
    if web.server_cpu_s is not None:
        print(f"  the map server's own thread: {web.server_cpu_s:.2f} s CPU over "
              f"{web.wall_s:.1f} s = {100 * web.server_cpu_s / web.wall_s:.1f} % of a core "
              f"({1000 * web.server_cpu_s / max(1, count.states):.1f} ms a push)")


def main() -> None:
    from tests.support.incidents import wide_incident

    WEB_INCIDENT = wide_incident("Small test incident", "gcs-web-e2e")

    with tempfile.TemporaryDirectory(prefix="bench-web-") as tmpdir:
        tmp = Path(tmpdir)
        small = tmp / "small.yaml"
        small.write_text(yaml.safe_dump(WEB_INCIDENT), encoding="utf-8")
        if os.environ.get("BENCH_WEB_ONLY") != "big":
            bench("small test incident", small, 8, min(T_FINAL, 300), tmp)
            bench("Sarasota", ROOT / "configs" / "sarasota.yaml", 20, min(T_FINAL, 600), tmp)
        if os.environ.get("BENCH_WEB_BIG", "1") != "0":
            from bench_gcs_loop import big_team

            big = tmp / "big.yaml"
            big.write_text(yaml.safe_dump(big_team(10, 100).model_dump(mode="json")),
                           encoding="utf-8")
            bench("10 drones + 100 robots", big, 20, min(T_FINAL, 300), tmp)


if __name__ == "__main__":
    main()
