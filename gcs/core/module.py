"""The live run's feature modules, the context they share, and the one bus for their hooks.

Every feature of a live run (flight phases, drops, the ground layer, the console, ...) is
a `RunModule` with a few hooks, in the way MAVProxy modules have `mavlink_packet(m)` and
`idle_task()`. Every module is built in gcs.run.registry (`run_modules`, in hook order) and
every hook goes through `HookBus.call` (ctx.hooks): the orchestrator, launch, resume and
modules themselves (a robot joining the ground layer, a drop) call hooks there and never a
module directly. Modules never read or write each other's attributes: what one offers the
others is a narrow port on the context (`ctx.ground`: the ground layer's `GroundView`;
`ctx.simulated`: the embedded simulators' `Simulated`; `ctx.signing_for`; `ctx.operator`).

Hooks run on different threads: `on_message` on the link's reader thread, `on_sent` on the
thread that sent (the loop, a launch worker, the operator's worker), `on_link_event` on the
link's reader or watchdog thread, `on_tick` and `on_robot_joined` (from the ground layer's
tick) on the run's loop thread ("gcs-run-loop"), `on_prepared` on a launch worker thread
(one per drone; the main thread on resume), `on_drop` on whichever thread saw the evidence
(a link reader, the loop, the main thread on resume), and `warm_up`, `on_start`,
`on_drone`, `on_resumed`, `on_release_unseen`, `end_reason`, `on_end`, `on_finish` and
`close` on the main thread. A module that keeps state touched from two of them guards it
(DroneTrack.lock for per-drone state).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from gcs.core.clock import BootTimeMap, RunClock
from gcs.core.drone_machine import DroneMachine
from gcs.core.options import RunOptions
from gcs.mavlink.link import LinkEvent
from gcs.mavlink.vehicle import Vehicle
from gcs.output.events import EventLog
from gcs.output.report import RunReport
from gcs.plan.air_plan import AirPlan, PlannedDrop
from gcs.ui.console import RunConsole
from planner.geo import latlon_to_enu2
from planner.scenario import Agent


@dataclass
class DroneTrack:
    """One scenario drone bound to one vehicle, its flight phases and its mission."""

    agent: Agent
    drop: PlannedDrop | None
    vehicle: Vehicle
    machine: DroneMachine = field(default_factory=DroneMachine)
    items: list[Any] = field(default_factory=list)
    home_alt_m: float | None = None  # the vehicle's own home AMSL, where the mission used it
    home_latlon: tuple[float, float] | None = None  # and its position, likewise
    boot_map: BootTimeMap = field(default_factory=BootTimeMap)
    found_wall: float = field(default_factory=time.monotonic)
    lock: threading.RLock = field(default_factory=threading.RLock)
    # Taken over after a GCS restart (gcs.run.resume): on_prepared is called for it too, but
    # its mission and everything else is on board already: modules send it nothing.
    resumed: bool = False

    @property
    def name(self) -> str:
        return self.agent.id


class RunContext:
    """What every module of one live run shares: plan, report, log, clock, drones."""

    def __init__(self, options: RunOptions, plan: AirPlan, report: RunReport) -> None:
        self.options = options
        self.scenario = options.scenario
        self.plan = plan
        self.report = report
        self.console = RunConsole()
        self.events = EventLog(options.events_path, append=options.resumed)
        self.events.add_listener(self.console.on_event)
        self.clock: RunClock | None = None
        self.rate = options.speedup  # vehicle seconds per wall second
        self.drones: list[DroneTrack] = []
        self._track_index: dict[tuple[int, int, int], DroneTrack] = {}
        self._track_index_n = 0
        self.bridge: Any = None  # gcs.zenoh.ground_bridge.GroundBridge once the ground side is up
        self.embedded = options.embedded
        self.hooks = HookBus(report)  # every module, in hook order (gcs.run.registry)
        # Ports: what one module offers the others and the orchestrator.
        self.ground: GroundView | None = None  # the ground layer (gcs.modules.ground_layer)
        self.simulated = Simulated()  # what the embedded simulators are (gcs.modules.embedded)
        # The signing of the index-th link (1-based), or None (gcs.modules.signed_links).
        self.signing_for: Callable[[int], Any] = lambda _index: None
        self.zones: Any = None  # the live threat zones (gcs.modules.zones.LiveZones)
        # robot -> (ppm, mg/m3, t) of its last reading (gcs.modules.level_watch)
        self.last_readings: Callable[[], dict[str, tuple[float, float, float]]] = dict
        self.initial_robots: set[str] = set()  # the ground layer at t = 0
        self.launch_t: float | None = None
        self.tick_error: str | None = None  # the loop thread's failure, if any
        # Operator commands (hold, resume, rtl, land, abort), once a module provides them:
        # execute(command, vehicle_id or None for all) -> one result dict per drone.
        self.operator: Any = None
        self.finished = False
        self.lock = threading.RLock()

    @property
    def modules(self) -> list[RunModule]:
        return self.hooks.modules

    def now(self) -> float:
        return self.clock.now() if self.clock is not None else 0.0

    def emit(self, type_: str, vehicle: str | None = None, *, at: float | None = None,
             **fields: Any) -> None:
        """Log an event at vehicle time `at` (default: now)."""
        self.events.emit(self.now() if at is None else at, type_, vehicle, **fields)

    def emit_many(self, items: list[tuple[float, str, str | None, dict[str, Any]]]) -> None:
        """Several events (at, type, vehicle, fields) at once (gcs.output.events.emit_many)."""
        self.events.emit_many(items)

    def wall_s(self, vehicle_s: float) -> float:
        return vehicle_s / self.rate

    def track_of(self, link: Any, sender: tuple[int, int]) -> DroneTrack | None:
        # Indexed: every MAVLink message asks, and a linear scan per message of 250 drones
        # is quadratic in the fleet. Rebuilt when a drone joins (a track's vehicle is fixed).
        drones = self.drones
        if self._track_index_n != len(drones):
            self._track_index = {(id(d.vehicle.link), d.vehicle.sysid, d.vehicle.compid): d
                                 for d in list(drones)}
            self._track_index_n = len(drones)
        track = self._track_index.get((id(link), *sender))
        return track if track is not None and track.vehicle.owns(link, sender) else None

    def position_fields(self, track: DroneTrack) -> dict[str, Any]:
        state = track.vehicle.state()
        if state is None or state.position is None:
            return {}
        p = state.position
        enu = latlon_to_enu2(p.lat, p.lon, self.scenario.origin)
        return {"lat": p.lat, "lon": p.lon, "alt": p.relative_alt_m, "enu": enu}

    def emit_transitions(self, track: DroneTrack, names: list[str]) -> None:
        """Log a drone's state-machine transitions (called under track.lock, so that no
        later transition can overtake one in the log)."""
        for name in names:
            if name == "prepared":
                continue  # the mission_verified event says it
            self.emit(name, track.name, **self.position_fields(track))


class RunModule:
    """A feature of the live run. Every hook is optional."""

    def __init__(self, ctx: RunContext) -> None:
        self.ctx = ctx

    def on_drone(self, track: DroneTrack) -> None:
        """A scenario drone was bound to its vehicle."""

    def on_prepared(self, track: DroneTrack) -> None:
        """The drone's mission is on board and verified (track.items)."""

    def on_message(self, track: DroneTrack, msg: Any) -> None:
        """A message from the drone's own (link, sysid, compid)."""

    def on_sent(self, track: DroneTrack, msg: Any) -> None:
        """A message the GCS sent to the drone."""

    def on_link_event(self, event: LinkEvent, track: DroneTrack | None) -> None:
        """A link or vehicle came or went."""

    def on_robot_joined(self, robot_id: str, enu: tuple[float, float], t: float) -> None:
        """A robot joined the ground layer."""

    def on_tick(self, t: float) -> None:
        """Every replan period of vehicle time, on the run's loop thread."""

    def on_finish(self) -> None:
        """The run is over: put what this module knows into ctx.report."""

    def close(self) -> None:
        """Release what the module holds (sockets, sessions)."""

    def on_start(self) -> None:
        """Bring up what the module owns (simulators, the ground layer), in hook order,
        before the run's clock starts (a resume's clock is running already)."""

    def warm_up(self) -> None:
        """Load what is slow to load (compiled kernels) before anything is started."""

    def on_resumed(self, record: dict[str, Any]) -> None:
        """The run goes on from a crashed GCS's RUN_DIR/run.json (gcs.run.resume)."""

    def on_drop(self, track: DroneTrack, sensor: str, enu: tuple[float, float]) -> None:
        """The drone's drop was recorded, its sensor `sensor` released at `enu`."""

    def on_release_unseen(self, track: DroneTrack, lat: float | None, lon: float | None,
                          evidence: str, detail: str) -> None:
        """A resume found the drone released while no GCS watched: record it once."""

    def end_reason(self, t: float, drones_done: bool) -> str | None:
        """Why the run may end now (its own rule: e.g. "converged"), or None.

        `drones_done`: every drone was launched and has landed or is lost."""
        return None

    def on_end(self, t: float, reason: str) -> None:
        """The run ends at `t` for `reason` ("t_final" or a module's end_reason); the drones
        are then waited for until they have landed."""


class GroundView(Protocol):
    """The ground layer as the rest of the run sees it (ctx.ground)."""

    def alive(self) -> set[str]: ...
    def layer_ids(self) -> set[str]: ...
    def last_step(self) -> Any: ...  # gcs.zenoh.live_coverage.LayerStep or None
    def curve(self) -> tuple[Sequence[float], Sequence[float]]: ...  # (t, loss) so far
    def final_loss(self) -> float | None: ...  # the latest loss
    def h0(self) -> float | None: ...
    def importance(self) -> Any: ...  # the importance the layer covers now
    def set_importance(self, importance: Any) -> None: ...


@dataclass
class Simulated:
    """What the embedded simulators are, once started (ctx.simulated)."""

    urls: list[str] = field(default_factory=list)  # MAVLink URLs of the simulated drones
    clock_now: Callable[[], float] | None = None  # their clock: the run's, if any
    zenoh: Any = None  # protocol.zenoh_session.ZenohSettings to join their robots, if any


# Hooks whose failure in one module must not stop the others: on_finish's are collected
# into report.extra["finish_errors"]; close's are dropped (and modules close in reverse,
# so that the bridge closes before the simulators). Every other hook's failure propagates
# to its caller (the loop's tick_error, a refused drone, a link reader's own guard).
_COLLECTED = {"on_finish"}
_SUPPRESSED = {"close"}


class HookBus:
    """The one dispatcher of the run's hooks: `call(hook, *args)` on every module in order."""

    def __init__(self, report: RunReport) -> None:
        self._report = report
        self.modules: list[RunModule] = []
        self._bound: dict[str, list[Callable[..., Any]]] = {}

    def set_modules(self, modules: list[RunModule]) -> None:
        self.modules = list(modules)
        self._bound = {}

    def _handlers(self, hook: str) -> list[Callable[..., Any]]:
        """The modules' own implementations of `hook` (RunModule's no-ops are skipped)."""
        bound = self._bound.get(hook)
        if bound is None:
            default = getattr(RunModule, hook)  # AttributeError: not a hook
            modules = reversed(self.modules) if hook in _SUPPRESSED else self.modules
            bound = [getattr(m, hook) for m in modules
                     if getattr(type(m), hook, default) is not default]
            self._bound[hook] = bound
        return bound

    def call(self, hook: str, *args: Any) -> None:
        for handler in self._handlers(hook):
            if hook in _COLLECTED:
                try:
                    handler(*args)
                except Exception as exc:  # one module's summary is not worth the report
                    self._report.extra.setdefault("finish_errors", []).append(
                        f"{type(handler.__self__).__name__}: {type(exc).__name__}: {exc}")
            elif hook in _SUPPRESSED:
                with contextlib.suppress(Exception):
                    handler(*args)
            else:
                handler(*args)

    def first(self, hook: str, *args: Any) -> Any:
        """The first module's answer to `hook` that is not None, in hook order."""
        for handler in self._handlers(hook):
            answer = handler(*args)
            if answer is not None:
                return answer
        return None
