"""A large team across processes: `vehicles-sim --procs N`.

One Python process runs every drone on one thread; at 50 drones and 500 robots it falls
behind (drone clocks at 0.58x). With N processes the drones are cut into N contiguous shares
in scenario order (share k: drones [k*D//N, (k+1)*D//N)), each served by a child process;
the ground robots (and every dropped sensor robot) stay in the parent, on Zenoh as before.

- Ports and sysids do not move: drone i still listens on base_port + 10*i with its own
  sysid, whichever child serves it, so a GCS `--connect`s exactly as to one process. With
  base_port 0 each child picks free ports and the parent prints every drone's URL in
  scenario order.
- One vehicle time: the children's clocks start at the parent clock's CLOCK_MONOTONIC
  reading (SimClock wall0), so drones and robots read the same vehicle seconds.
- A child reports its endpoints, a start failure and every drop on one queue; the parent
  prints the drop and spawns the sensor robot, as one process does.
- The parent starts, watches and ends its children by PID: SIGINT / SIGTERM end all of
  them (SIGTERM, then SIGKILL after a grace period). A child that dies is said with its
  share and exit code and then all end, exit 1: a team with a share of its drones silently
  gone would look to a GCS like those drones being lost in flight. A child also ends when
  its parent is gone.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.process import BaseProcess
from typing import Any

from planner.scenario import Scenario, load
from protocol.signing import load_key
from vehicles_sim.clock import SimClock
from vehicles_sim.drone import DropReport
from vehicles_sim.drone_fleet import FleetStartError
from vehicles_sim.team import SimTeam

STOP_GRACE_S = 5.0  # wall seconds a child has to end after SIGTERM before SIGKILL
START_TIMEOUT_S = 120.0  # wall seconds for every child to open its ports (a loaded machine)


@dataclass(frozen=True)
class DroneOptions:
    """What every child needs to serve its drones (picklable: files, not keys)."""

    scenario_path: str
    speedup: float
    base_port: int
    outputs: tuple[str, ...]
    gps_fix_delay_s: float
    gcs_sysid: int | None
    signing_key_path: str | None


def shares(drone_ids: list[str], procs: int) -> list[list[str]]:
    """Contiguous shares in scenario order; none empty (at most one process per drone)."""
    n = max(1, min(procs, len(drone_ids)))
    return [drone_ids[k * len(drone_ids) // n:(k + 1) * len(drone_ids) // n] for k in range(n)]


def _serve_share(index: int, drone_ids: list[str], options: DroneOptions, wall0: float,
                 parent_pid: int, events: Any) -> None:
    """A child: serve `drone_ids` until SIGINT / SIGTERM or the parent is gone."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    scenario = load(options.scenario_path)
    key = load_key(options.signing_key_path) if options.signing_key_path else None
    team = SimTeam(scenario, base_port=options.base_port, outputs=options.outputs,
                   gps_fix_delay_s=options.gps_fix_delay_s, zenoh=None,
                   gcs_sysid=options.gcs_sysid, signing_key=key,
                   on_drop=lambda drop: events.put(("drop", index, drop)),
                   clock=SimClock(options.speedup, wall0=wall0), drone_ids=drone_ids)
    try:
        team.start()
    except (FleetStartError, ValueError) as exc:
        events.put(("error", index, str(exc)))
        events.close()
        events.join_thread()
        os._exit(2)
    events.put(("ready", index, team.endpoints))
    try:
        while not stop.wait(0.5):
            if os.getppid() != parent_pid:
                break
    finally:
        team.stop()
        events.close()
        events.join_thread()
    os._exit(0)


class ProcessTeam:
    """The parent: the ground robots here, the drones in `procs` children."""

    def __init__(self, scenario: Scenario, options: DroneOptions, procs: int,
                 ground: SimTeam | None, on_drop: Callable[[DropReport], None]) -> None:
        self.scenario = scenario
        self.options = options
        self.shares = shares([a.id for a in scenario.drones], procs)
        self.ground = ground
        self._on_drop = on_drop
        self._ctx = mp.get_context("spawn")  # no fork of a process with Zenoh threads
        self._events = self._ctx.Queue()
        self.children: list[BaseProcess] = []
        self.endpoints: list[tuple[str, int, str]] = []

    def describe(self, index: int) -> str:
        share = self.shares[index]
        names = share[0] if len(share) == 1 else f"{share[0]}..{share[-1]}"
        return f"process {index + 1}/{len(self.shares)} (drones {names}, pid " \
               f"{self.children[index].pid})"

    def start(self, wall0: float, stop: threading.Event) -> str | None:
        """Start every child and wait for its ports; an error line, or None when all serve
        (or `stop` was set meanwhile)."""
        for k, share in enumerate(self.shares):
            child = self._ctx.Process(target=_serve_share, name=f"vehicles-sim-{k + 1}",
                                      args=(k, share, self.options, wall0, os.getpid(),
                                            self._events), daemon=False)
            child.start()
            self.children.append(child)
        ready: dict[int, list[tuple[str, int, str]]] = {}
        deadline = time.monotonic() + START_TIMEOUT_S
        while len(ready) < len(self.shares) and not stop.is_set():
            if time.monotonic() > deadline:
                return f"the drone processes did not open their ports in {START_TIMEOUT_S:g} s"
            event = self._next_event(0.5)
            if event is None:
                if (dead := self.dead_child()) is not None:
                    return dead
                continue
            kind, index, payload = event
            if kind == "error":
                return payload
            if kind == "ready":
                ready[index] = payload
        self.endpoints = [e for k in sorted(ready) for e in ready[k]]
        return None

    def _next_event(self, timeout: float) -> tuple[str, int, Any] | None:
        try:
            event = self._events.get(timeout=timeout)
        except queue.Empty:
            return None
        if event[0] == "drop":
            self._drop(event[2])
            return None
        return event

    def _drop(self, drop: DropReport) -> None:
        if self.ground is not None:
            self.ground.released(drop)  # record, spawn the sensor robot, print (its on_drop)
        else:
            self._on_drop(drop)

    def dead_child(self) -> str | None:
        for k, child in enumerate(self.children):
            if child.exitcode is not None:
                return f"{self.describe(k)} exited with code {child.exitcode}; ending all"
        return None

    def watch(self, stop: threading.Event) -> str | None:
        """Relay drops until `stop` is set (None) or a child dies (its line)."""
        while not stop.is_set():
            self._next_event(0.5)
            if not stop.is_set() and (dead := self.dead_child()) is not None:
                return dead
        return None

    def stop(self) -> None:
        """SIGTERM every live child by PID, SIGKILL the ones still there after the grace."""
        for child in self.children:
            if child.exitcode is None and child.pid is not None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(child.pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        for child in self.children:
            child.join(max(0.0, deadline - time.monotonic()))
            if child.exitcode is None and child.pid is not None:
                print(f"vehicles-sim: {child.name} (pid {child.pid}) did not end in "
                      f"{STOP_GRACE_S:g} s: killed", file=sys.stderr, flush=True)
                with contextlib.suppress(ProcessLookupError):
                    os.kill(child.pid, signal.SIGKILL)
                child.join(STOP_GRACE_S)
        with contextlib.suppress(queue.Empty, OSError, ValueError):
            while True:  # drops sent while ending
                event = self._events.get_nowait()
                if event[0] == "drop":
                    self._drop(event[2])
        self._events.close()
