"""`gcs plan`: plan, then fly the two-layer mission live and report what happened.

The run, in order (each stage is recorded in the report as it is reached):

1. plan the air layer (gcs.plan_drops) and write the QGC `.plan` files;
2. bring up the ground side: the embedded simulated robots on a loopback Zenoh session
   (default), or join `--zenoh ENDPOINT` and steer whatever robots announce themselves;
3. bring up the drones: embedded simulated drones (default), each reached over TCP like any
   SITL, or the `--connect` URLs; vehicles are matched to scenario drones by sysid, else in
   order of discovery;
4. per drone: telemetry streams, mission upload and read-back verification, payload grab
   where the autopilot needs it, arm and start as its autopilot needs;
5. the live loop, every `ground.replan_period_s` of vehicle time: partition the ground layer
   at the reported poses, publish the centroids as goals, update the loss, watch drops,
   lost vehicles and robots; until t_final or convergence, and the drones have landed.

The ground layer starts moving at the run's t = 0, while the drones are still being
connected and prepared, as in the paper (phases 1 and 2 both start at t = 0); the loss is
normalised by its value at that first step. The drops come later than offline by what a
real vehicle needs before it flies (position estimate, upload, arming, take-off climb).

Time: `t` everywhere is vehicle time in seconds since the run started (the simulated clock
for simulated vehicles; wall time times --speedup against SITL or real vehicles, with one
warning if a vehicle's time_boot_ms runs more than 20 % off that). A drop is stamped with the
vehicle's own time of its evidence, mapped onto the run clock (BootTimeMap), not with when
the GCS got to it.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import sys
import tempfile
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.autopilot import MAV_MODE_FLAG_SAFETY_ARMED
from gcs.cli import UserError
from gcs.console import RunConsole, VehicleStatus
from gcs.events import EventLog, GoalThrottle
from gcs.live_coverage import LiveCoverage
from gcs.plan_drops import AirPlan, PlannedDrop, mission_items, plan_air_layer
from gcs.qgc_plan import write_mission_plans
from gcs.report import THRESHOLDS, RunReport, threshold_key
from planner.geo import enu2_to_latlon as enu2_latlon
from planner.geo import latlon_to_enu2
from planner.scenario import Agent, Scenario

LOCAL_ZENOH_ENDPOINT = "tcp/127.0.0.1:7447"
HEARTBEAT_WAIT_S = 10.0  # wall seconds for every expected vehicle to show up
ROBOTS_WAIT_S = 10.0  # wall seconds for the initial ground robots to announce themselves
LAND_WAIT_S = 240.0  # vehicle seconds past the end for the drones to land
ARM_RETRY_WALL_S = 90.0  # ArduPilot arms once its EKF uses GPS, ~41 s after boot at 1x
CLOCK_RATE_TOLERANCE = 0.2  # a vehicle clock this far off --speedup is worth a warning
CLOCK_RATE_SETTLE_WALL_S = 1.0  # wall seconds of time_boot_ms before its rate is trusted
ARMED_HEARTBEAT_WAIT_WALL_S = 2.0  # after an ACK that armed, older disarmed HEARTBEATs lag


class RunFailed(RuntimeError):
    """The run could not do what it was asked; one line, the report says the rest."""


@dataclass
class RunOptions:
    scenario: Scenario
    scenario_path: str
    connect: list[str]
    zenoh: str | None
    zenoh_listen: str
    speedup: float
    run_dir: Path
    events_path: Path
    report_path: Path
    plan_out: Path | None
    dry_run: bool
    yes: bool
    t_final: float
    confirm: Callable[[str], bool] | None = None  # asks the operator; None: stdin prompt
    zenoh_config: str | None = None  # a Zenoh JSON5 file to join with (see protocol.zenoh_session)

    @property
    def joins_zenoh(self) -> bool:
        """The GCS joins robots elsewhere instead of simulating its own."""
        return self.zenoh is not None or self.zenoh_config is not None

    @classmethod
    def from_args(cls, args: Any, scenario: Scenario, default_run_dir: Path) -> RunOptions:
        from gcs.link import LinkError, parse_url

        for url in args.connect:
            try:
                parse_url(url)
            except LinkError as exc:
                raise UserError(f"--connect {exc}") from None
        from protocol.zenoh_session import (
            ZenohConfigError,
            config_from_args,
            loopback_config,
            parse_endpoint,
        )

        zenoh_config = getattr(args, "zenoh_config", None)
        if args.zenoh is not None:
            try:
                parse_endpoint(args.zenoh, what="--zenoh")
            except ZenohConfigError as exc:
                raise UserError(str(exc)) from None
        if zenoh_config is not None:
            try:
                config_from_args(args.zenoh, zenoh_config)
            except ZenohConfigError as exc:
                raise UserError(f"--zenoh-config {exc}") from None
        if (args.zenoh is not None or zenoh_config) and getattr(args, "zenoh_listen", None):
            raise UserError("--zenoh-listen is where the embedded robots listen; with --zenoh "
                            "or --zenoh-config the GCS steers the robots there instead")
        listen = getattr(args, "zenoh_listen", None) or LOCAL_ZENOH_ENDPOINT
        try:
            loopback_config(listen=[listen])
        except ZenohConfigError as exc:
            raise UserError(f"--zenoh-listen: {exc}") from None
        if args.connect and not args.yes and not args.dry_run and not sys.stdin.isatty():
            raise UserError(
                "--connect: arming real vehicles needs the operator's confirmation and there "
                "is no terminal to ask on; pass --yes to arm without asking"
            )
        run_dir = Path(args.run_dir) if args.run_dir else default_run_dir
        options = cls(
            scenario=scenario,
            scenario_path=str(args.scenario),
            connect=list(args.connect),
            zenoh=args.zenoh,
            zenoh_listen=listen,
            speedup=float(args.speedup),
            run_dir=run_dir,
            events_path=Path(args.events) if args.events else run_dir / "events.jsonl",
            report_path=Path(args.report) if args.report else run_dir / "report.json",
            plan_out=Path(args.plan_out) if args.plan_out else None,
            dry_run=bool(args.dry_run),
            yes=bool(args.yes),
            t_final=float(args.t_final or scenario.control.t_final_s),
            zenoh_config=zenoh_config,
        )
        options.check_writable()
        return options

    def check_writable(self) -> None:
        """Every output can be written: a bad path is the user's error, found before flying."""
        outputs = [("--events", self.events_path), ("--report", self.report_path),
                   ("--plan-out", self.plan_out)]
        dirs = [("--run-dir", self.run_dir)] if not self.dry_run else []
        dirs += [(flag, p.parent) for flag, p in outputs if p is not None]
        for flag, folder in dirs:
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise UserError(f"{flag} {folder}: cannot create: {exc.strerror}") from None
            try:  # os.access says yes to root everywhere: try for real
                tempfile.TemporaryFile(dir=folder).close()
            except OSError as exc:
                raise UserError(f"{flag} {folder}: not writable: {exc.strerror}") from None

    @property
    def mode(self) -> str:
        if self.dry_run:
            return "dry-run"
        return "connect" if self.connect else "embedded"


# Planning and its outputs ----------------------------------------------------------------

def new_report(options: RunOptions, plan: AirPlan) -> RunReport:
    scenario = options.scenario
    report = RunReport(scenario=options.scenario_path, mode=options.mode)
    for drop in plan.drops:
        report.add_planned_drop(
            drop.drone_id, drop.sensor_id, drop.lat, drop.lon, drop.enu, drop.altitude_m
        )
    for agent in scenario.agents:
        sysid = scenario.sysid_of(agent) if agent.type == "drone" else None
        report.add_vehicle(agent.id, agent.type, sysid, plan.homes[agent.id].as_dict())
    for drop in plan.drops:  # a dropped sensor starts where its drone is to release it
        home = {"lat": drop.lat, "lon": drop.lon, "alt": scenario.origin.alt_m}
        report.add_vehicle(drop.sensor_id, "dropped_sensor", None, home, carried_by=drop.drone_id)
    offline = plan.offline
    from planner.metrics import time_to_loss

    report.extra["offline"] = {
        "strategy": offline.strategy,
        "drop_time_s": offline.drop_time_s,
        "time_to_loss_s": {
            threshold_key(th): time_to_loss(offline.t, offline.loss, th) for th in THRESHOLDS
        },
        "final_loss": float(offline.loss[-1]) if len(offline.loss) else None,
        "air_layer_converged": plan.converged,
    }
    report.extra["t_final_s"] = options.t_final
    report.extra["speedup"] = options.speedup
    report.stage("planned")
    return report


def execute(options: RunOptions) -> RunReport:
    """Plan, write, and (unless dry-run) fly; RunFailed if the run failed (report written)."""
    plan = plan_air_layer(options.scenario)
    report = new_report(options, plan)
    if options.plan_out is not None:
        paths = write_mission_plans(options.plan_out, options.scenario, plan, {})
        report.extra["plan_files"] = {k: str(v) for k, v in paths.items()}
    if options.dry_run:
        report.completed = True
        report.write(options.report_path)
        print(f"gcs plan: dry run: plan written; report {options.report_path}")
        return report
    LiveRun(options, plan, report).run()
    return report


# The live run ------------------------------------------------------------------------------

class RunClock:
    """Vehicle seconds since the run started: a simulated clock, else wall time x rate."""

    def __init__(self, now: Callable[[], float]) -> None:
        self._now = now
        self._t0 = now()

    @classmethod
    def of_rate(cls, rate: float) -> RunClock:
        return cls(lambda: time.monotonic() * rate)

    def now(self) -> float:
        return self._now() - self._t0

    def of(self, raw: float) -> float:
        """Run time of a reading `raw` of the underlying clock (e.g. a simulator's t_sim)."""
        return raw - self._t0


class BootTimeMap:
    """A vehicle's time_boot_ms on the run clock: run t = boot s + offset.

    Every message that carries time_boot_ms gives a sample of the offset; delivery and
    processing delays only ever make a sample larger, so the smallest one of the last
    WINDOW_WALL_S is the truest: a stalled link or a busy GCS does not move it, and a
    vehicle clock that runs at another rate than the run clock (or a reboot) is followed
    within the window.
    """

    WINDOW_WALL_S = 1.0

    def __init__(self) -> None:
        self._samples: deque[tuple[float, float]] = deque()  # (wall, offset), offsets rising

    def observe(self, run_t: float, boot_s: float, wall: float | None = None) -> None:
        wall = time.monotonic() if wall is None else wall
        sample = run_t - boot_s
        samples = self._samples
        while samples and samples[-1][1] >= sample:
            samples.pop()
        samples.append((wall, sample))
        while len(samples) > 1 and samples[0][0] < wall - self.WINDOW_WALL_S:
            samples.popleft()

    @property
    def offset_s(self) -> float | None:
        return self._samples[0][1] if self._samples else None

    def run_time(self, boot_s: float) -> float | None:
        offset = self.offset_s
        return None if offset is None else boot_s + offset


@dataclass
class DroneTrack:
    """One scenario drone bound to one vehicle on one link, and what it has done so far."""

    agent: Agent
    drop: PlannedDrop | None
    link: Any
    sysid: int
    compid: int
    autopilot: Any
    items: list[Any] = field(default_factory=list)
    armed: bool = False
    airborne: bool = False
    landed: bool = False
    dropped: bool = False
    lost: bool = False
    reached: set[int] = field(default_factory=set)
    home_alt_m: float | None = None  # the vehicle's own home AMSL, where the mission used it
    started: bool = False  # MISSION_START accepted (and the vehicle armed)
    armed_by_ack_wall: float | None = None  # armed from an ACK, no armed HEARTBEAT yet
    found_wall: float = field(default_factory=time.monotonic)
    rate_warned: bool = False


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LiveRun:
    def __init__(self, options: RunOptions, plan: AirPlan, report: RunReport) -> None:
        self.options = options
        self.scenario = options.scenario
        self.plan = plan
        self.report = report
        self.console = RunConsole()
        self.events = EventLog(options.events_path)
        self.events.add_listener(self.console.on_event)
        self.coverage: LiveCoverage | None = None
        self.clock: RunClock | None = None
        self.drone_fleet: Any = None
        self.ground_fleet: Any = None
        self.bridge: Any = None
        self.links: list[Any] = []
        self.drones: list[DroneTrack] = []
        self.detectors: list[Any] = []
        self._unsubscribe: list[Callable[[], None]] = []
        self._lock = threading.RLock()
        self._sim_clock: Any = None
        self._goal_throttle = GoalThrottle()
        self._layer: set[str] = set()
        self._launch_t: float | None = None
        self._converged_t: float | None = None
        self._spawned: set[str] = set()
        self._interrupted = False
        self._ticker: threading.Thread | None = None
        self._tick_stop = threading.Event()
        self._tick_error: str | None = None
        self._robots_lost: list[str] = []
        self._initial_robots: set[str] = set()
        self._finished = False
        self._boot_maps: dict[tuple[str, int], BootTimeMap] = {}
        self._armed_lock = threading.Lock()  # armed events in the order of the transitions
        self.report.extra["events_file"] = str(options.events_path)
        self.report.extra["run_dir"] = str(options.run_dir)

    # Time ------------------------------------------------------------------------------
    def now(self) -> float:
        return self.clock.now() if self.clock is not None else 0.0

    def emit(self, type_: str, vehicle: str | None = None, *, at: float | None = None,
             **fields: Any) -> None:
        """Log an event at vehicle time `at` (default: now)."""
        self.events.emit(self.now() if at is None else at, type_, vehicle, **fields)

    # Orchestration ---------------------------------------------------------------------
    def run(self) -> None:
        options = self.options
        options.run_dir.mkdir(parents=True, exist_ok=True)
        failed: str | None = None
        try:
            self.coverage = LiveCoverage(self.scenario)
            self.coverage.warm_up()  # load the compiled kernels before any clock runs
            self.console.start(f"gcs plan: {self.scenario.name} ({options.mode}, "
                               f"{options.speedup:g}x)")
            self._start_drones()
            self._start_ground()
            self._start_ticking()  # the ground layer moves from t = 0, as in the paper
            self._connect()
            self._prepare_drones()
            self._confirm_arming()
            self._launch()
            self._wait_end()
        except RunFailed as exc:
            failed = str(exc)
        except KeyboardInterrupt:
            self._interrupted = True
            failed = "interrupted by the operator (Ctrl-C)"
        except Exception as exc:  # a bug or an unforeseen fault: one line, details on file
            trace = options.run_dir / "error.txt"
            trace.write_text(traceback.format_exc(), encoding="utf-8")
            failed = f"{type(exc).__name__}: {exc} (details in {trace})"
        finally:
            self._stop_ticking()
            if failed is not None:
                self.report.fail(failed)
                self.emit("error", message=failed)
            self._finish()
        if self.report.failures:
            raise RunFailed(failed or self.report.failures[0])

    # Ground side -----------------------------------------------------------------------
    def _start_ground(self) -> None:
        from gcs.ground import GroundBridge
        from protocol.zenoh_session import ZenohConfigError, config_from_args, loopback_config

        scenario = self.scenario
        if self.options.joins_zenoh:
            try:
                settings = config_from_args(self.options.zenoh, self.options.zenoh_config)
            except ZenohConfigError as exc:
                raise RunFailed(str(exc)) from None
            self.console.info(f"zenoh: joining {settings.describe()} (steering the robots there)")
        else:
            from vehicles_sim.clock import SimClock
            from vehicles_sim.ground_fleet import GroundFleet

            self._sim_clock = self._shared_sim_clock(SimClock)
            endpoint = self.options.zenoh_listen
            try:
                fleet = GroundFleet(scenario, clock=self._sim_clock,
                                    zenoh_config=loopback_config(listen=[endpoint])).start()
            except ZenohConfigError:
                taken = endpoint
                endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
                fleet = GroundFleet(scenario, clock=self._sim_clock,
                                    zenoh_config=loopback_config(listen=[endpoint])).start()
                self.console.info(f"zenoh: {taken} is taken; listening on {endpoint} instead")
            self.ground_fleet = fleet
            self.console.info(f"zenoh: simulated ground robots listening on {endpoint}")
            settings = loopback_config(listen=["tcp/127.0.0.1:0"], connect=[endpoint])
            self.report.extra["zenoh_endpoint"] = endpoint
        try:
            self.bridge = GroundBridge(scenario.incident, scenario.origin, settings,
                                       clock=self.now, on_change=self._on_robot_change)
        except ZenohConfigError as exc:
            raise RunFailed(str(exc)) from None
        self.events.set_publisher(self.bridge.publish_event)
        self._wait_initial_robots()

    def _wait_initial_robots(self) -> None:
        """H(0) needs the whole initial ground layer: wait for every scenario robot's pose.

        Simulated robots that do not show up are a failure; on a real Zenoh network the run
        goes on with whichever robots are there (and says so).
        """
        expected = {a.id for a in self.scenario.ground_agents}
        deadline = time.monotonic() + ROBOTS_WAIT_S
        while not expected <= set(self._ground_layer_positions()):
            if time.monotonic() > deadline:
                missing = sorted(expected - set(self._ground_layer_positions()))
                if self.ground_fleet is not None:
                    raise RunFailed(f"simulated ground robots {missing} did not report poses "
                                    f"within {ROBOTS_WAIT_S:g} s")
                self.console.info(f"zenoh: no pose yet from {', '.join(missing)}; starting "
                                  "with the robots that are there")
                return
            time.sleep(0.02)

    def _shared_sim_clock(self, sim_clock_type: Any) -> Any:
        """The one simulated clock of every simulated vehicle of this process."""
        if self._sim_clock is None:
            self._sim_clock = sim_clock_type(self.options.speedup)
        return self._sim_clock

    # Drones ----------------------------------------------------------------------------
    def _start_drones(self) -> None:
        if self.options.connect or not self.scenario.drones:
            return
        from vehicles_sim.drone_fleet import DroneFleet

        self.drone_fleet = DroneFleet(
            self.scenario, speedup=self.options.speedup, base_port=0, on_drop=self._on_sim_drop
        )
        self.drone_fleet.start()
        # One simulated clock for every simulated vehicle: the ground fleet shares it.
        self._sim_clock = self.drone_fleet.clock

    def _on_sim_drop(self, drop: Any) -> None:
        """A simulated drone released its sensor: the sensor robot appears where it landed."""
        if self.clock is not None:  # the simulator's own release moment, on the run clock
            sim_drops = self.report.extra.setdefault("simulated_drop_t", {})
            sim_drops[drop.drone_id] = round(self.clock.of(float(drop.t_sim)), 3)
        self._spawn_sensor(drop.sensor_id, (float(drop.enu[0]), float(drop.enu[1])))

    def _spawn_sensor(self, sensor_id: str, enu: tuple[float, float]) -> None:
        if self.ground_fleet is None or sensor_id in self._spawned:
            return
        self._spawned.add(sensor_id)
        drop = next((d for d in self.plan.drops if d.sensor_id == sensor_id), None)
        speed = drop.sensor_speed_mps if drop else 1.25
        gain = drop.sensor_gain if drop else None
        try:
            self.ground_fleet.spawn(sensor_id, "dropped_sensor", enu, speed, gain)
        except ValueError as exc:
            self.emit("error", sensor_id, message=f"cannot place the dropped sensor: {exc}")

    def _urls(self) -> list[str]:
        if self.options.connect:
            return list(self.options.connect)
        return [url for _agent, _sysid, url in self.drone_fleet.endpoints]

    def _connect(self) -> None:
        from gcs.link import LinkError, MavLink

        if not self.scenario.drones:
            self.report.stage("connected")
            return
        urls = self._urls()
        for i, url in enumerate(urls):
            tlog = self.options.run_dir / f"link{i + 1}-{_safe(url)}.tlog"
            try:
                link = MavLink.open(url, tlog_path=tlog)
            except LinkError as exc:
                raise RunFailed(str(exc)) from None
            self.links.append(link)
            self._unsubscribe.append(link.on_event(self._on_link_event))
            self._unsubscribe.append(link.subscribe(self._on_message_factory(link)))
        self.report.extra["tlogs"] = [str(link.tlog_path) for link in self.links]
        self._match_vehicles()
        self.report.stage("connected")

    def _match_vehicles(self) -> None:
        """Bind every scenario drone to a vehicle: by scenario sysid, else discovery order."""
        drones = self.scenario.drones
        wanted = {d.id: d.sysid for d in drones}
        deadline = time.monotonic() + HEARTBEAT_WAIT_S
        while True:
            found = [(link, v) for link in self.links for v in link.vehicles() if v.mavlink2]
            by_sysid = {v.sysid for _, v in found}
            explicit_ok = all(s in by_sysid for s in wanted.values() if s is not None)
            if explicit_ok and len(found) >= len(drones):
                break
            if time.monotonic() > deadline:
                missing = [f"{d.id} (sysid {d.sysid})" for d in drones
                           if d.sysid is not None and d.sysid not in by_sysid]
                where = ", ".join(link.url for link in self.links)
                seen = ", ".join(str(s) for s in sorted(by_sysid)) or "none"
                v1_only = sorted({v.sysid for link in self.links for v in link.vehicles()
                                  if not v.mavlink2} - by_sysid)
                if v1_only:
                    ids = ", ".join(str(s) for s in v1_only)
                    raise RunFailed(f"sysid {ids} on {where} speaks MAVLink 1 only; set the "
                                    "autopilot to MAVLink 2")
                if missing:
                    raise RunFailed(f"no HEARTBEAT from {', '.join(missing)} on {where} "
                                    f"within {HEARTBEAT_WAIT_S:g} s (sysids seen: {seen})")
                raise RunFailed(f"{len(found)} vehicle(s) on {where}, the scenario has "
                                f"{len(drones)} drones")
            time.sleep(0.05)
        taken: set[tuple[int, int]] = set()
        for drone in drones:
            choice = None
            for link, v in found:
                if (v.sysid, v.compid) in taken:
                    continue
                if drone.sysid is None and v.sysid in {s for s in wanted.values() if s}:
                    continue  # kept for the drone that names it
                if drone.sysid is None or v.sysid == drone.sysid:
                    choice = (link, v)
                    break
            if choice is None:
                raise RunFailed(f"no vehicle left for drone {drone.id}")
            link, v = choice
            taken.add((v.sysid, v.compid))
            drop = next((d for d in self.plan.drops if d.drone_id == drone.id), None)
            track = DroneTrack(drone, drop, link, v.sysid, v.compid, v.autopilot)
            self.drones.append(track)
            entry = self.report.vehicle(drone.id)
            if entry is not None:
                entry.update(sysid=v.sysid, link=link.url, autopilot=v.autopilot.value)
            self.emit("vehicle_found", drone.id, sysid=v.sysid, link=link.url,
                      autopilot=v.autopilot.value)

    def _prepare_drones(self) -> None:
        if not self.drones:
            for stage in ("mission_uploaded", "mission_verified"):
                self.report.stage(stage)
            return
        with ThreadPoolExecutor(max_workers=len(self.drones)) as pool:
            results = list(pool.map(self._prepare_one, self.drones))
        problems = [r for r in results if r]
        if problems:
            raise RunFailed("; ".join(problems))
        self.report.stage("mission_uploaded")
        self.report.stage("mission_verified")
        autopilots = {d.agent.id: d.autopilot for d in self.drones}
        home_alts = {d.agent.id: d.home_alt_m for d in self.drones if d.home_alt_m is not None}
        if self.options.plan_out is not None:
            write_mission_plans(self.options.plan_out, self.scenario, self.plan, autopilots,
                                home_alts)

    def _prepare_one(self, track: DroneTrack) -> str | None:
        """Streams, mission upload + verify, drop detector, payload grab; error line or None."""
        from gcs import commands, mission
        from gcs.autopilot import Autopilot, rules
        from gcs.link import LinkError
        from gcs.payload import DropDetector

        name = track.agent.id
        try:
            commands.request_streams(track.link, track.sysid, track.compid)
            if track.drop is None:
                return f"{name}: no planned drop"
            home_alt = None
            if rules(track.autopilot).takeoff_amsl:
                # An AMSL take-off altitude is only right above the vehicle's own home.
                vehicle = track.link.vehicle(track.sysid, track.compid)
                home_alt = commands.home_altitude(track.link, vehicle)
                track.home_alt_m = home_alt
            track.items = mission_items(track.drop, self.scenario, track.autopilot, home_alt)
            mission.upload(track.link, track.sysid, track.compid, track.items,
                           autopilot=track.autopilot)
            self.emit("mission_uploaded", name, items=len(track.items))
            back = mission.download(track.link, track.sysid, track.compid)
            problems = mission.verify(track.items, back, track.autopilot)
            if problems:
                return f"{name}: the mission read back differs: {problems[0]}"
            self.emit("mission_verified", name, items=len(back))
            self._watch_drops(track, DropDetector(
                track.autopilot, mission.gripper_seq(track.items), sysid=track.sysid))
            if track.autopilot is Autopilot.ARDUPILOT:
                # ArduPilot releases only a loaded gripper: grab the payload before take-off.
                commands.gripper(track.link, track.sysid, track.compid, release=False)
        except (mission.MissionError, commands.CommandError, LinkError) as exc:
            return f"{name}: {exc}"
        return None

    def _watch_drops(self, track: DroneTrack, detector: Any) -> None:
        """Feed the drop detector every message from and to this vehicle."""
        lock = threading.Lock()

        def on_message(msg: Any, sender: tuple[int, int]) -> None:
            if sender[0] != track.sysid:
                return
            with lock:
                drop = detector.feed(msg)
            if drop is not None:
                self._on_drop(track, drop)

        def on_sent(msg: Any) -> None:
            with lock:
                detector.feed_sent(msg)

        self._unsubscribe.append(track.link.subscribe(on_message))
        self._unsubscribe.append(track.link.subscribe_sent(on_sent))
        with self._lock:
            self.detectors.append(detector)

    def _confirm_arming(self) -> None:
        if not self.options.connect or self.options.yes or not self.drones:
            return
        names = ", ".join(f"{d.agent.id} (sysid {d.sysid} on {d.link.url})" for d in self.drones)
        question = f"Arm and start {names}? [y/N] "
        ask = self.options.confirm or _ask_stdin
        self.console.stop()
        try:
            ok = ask(question)
        finally:
            self.console.start()
        if not ok:
            raise RunFailed("the operator did not confirm arming")

    def _launch(self) -> None:
        with ThreadPoolExecutor(max_workers=max(1, len(self.drones))) as pool:
            results = list(pool.map(self._arm_and_start, self.drones))
        problems = [r for r in results if r]
        if problems:
            self._abort_launch()
            raise RunFailed("; ".join(problems))
        self.report.stage("armed")
        self.report.stage("started")
        self._launch_t = self.now()
        self.report.extra["launch_t"] = round(self._launch_t, 3)

    def _abort_launch(self) -> None:
        """A drone failed to start: nothing flies half a plan, and nothing flies unwatched.

        Drones still on the ground are disarmed; an airborne one would refuse that (and
        must not fall), so it is sent home (RTL) and watched until it has landed, been lost,
        or LAND_WAIT_S of vehicle time has passed. Recorded in the report.
        """
        from gcs import commands

        outcome: dict[str, list[str]] = {"disarmed": [], "rtl": [], "rtl_refused": []}
        for track in self.drones:
            try:
                state = track.link.vehicle(track.sysid, track.compid)
            except Exception:
                continue
            name = track.agent.id
            if not _in_air(state):
                try:
                    commands.disarm(track.link, state)
                    if state.armed:
                        outcome["disarmed"].append(name)
                    continue
                except Exception:
                    if not state.armed:
                        continue  # disarmed already: the refusal does not matter
                    # Armed and refusing to disarm: it has left the ground. Bring it home.
            track.airborne = True  # watched from here on: landing is detected as usual
            rtl = "RTL" if track.autopilot.value == "ardupilot" else "AUTO.RTL"
            try:
                commands.set_mode(track.link, state, rtl, confirm_s=None, retry_until_s=2.0)
                outcome["rtl"].append(name)
                self.emit("rtl_commanded", name, reason="another drone failed to start",
                          **self._position_fields(track))
            except Exception as exc:
                outcome["rtl_refused"].append(name)
                self.emit("error", name, message=f"RTL refused after a failed start: {exc}; "
                                                 "it flies its own mission")
        flying = [d for d in self.drones if d.airborne and not d.landed]
        self.report.extra["launch_aborted"] = outcome
        if flying:
            names = ", ".join(d.agent.id for d in flying)
            self.console.info(f"gcs plan: start failed; watching {names} until landed")
        start = self.now()
        while any(not (d.landed or d.lost) for d in flying):
            if self.now() - start > LAND_WAIT_S or self._tick_error is not None:
                break
            time.sleep(self.scenario.ground.replan_period_s / self._rate())
        outcome["landed"] = [d.agent.id for d in flying if d.landed]
        outcome["still_airborne"] = [d.agent.id for d in flying if not (d.landed or d.lost)]

    def _arm_and_start(self, track: DroneTrack) -> str | None:
        """ArduPilot: GUIDED, arm (retried), MISSION_START; PX4: MISSION_START arms.

        A vehicle without a position estimate yet refuses GUIDED and arming (FAILED or
        TEMPORARILY_REJECTED): that is a reason to wait and retry, until ARM_RETRY_WALL_S.
        """
        from gcs import commands
        from gcs.link import LinkError

        deadline = time.monotonic() + ARM_RETRY_WALL_S
        waited = False
        while True:
            try:
                vehicle = track.link.vehicle(track.sysid, track.compid)
                commands.start_mission(track.link, vehicle,
                                       arm_retry_until_s=max(1.0, deadline - time.monotonic()))
                break
            except commands.CommandError as exc:
                transient = exc.result in ("MAV_RESULT_FAILED", "MAV_RESULT_TEMPORARILY_REJECTED")
                if not transient or time.monotonic() >= deadline:
                    return f"{track.agent.id}: {exc}"
                if not waited:
                    waited = True
                    self.emit("waiting", track.agent.id, message=f"{exc}; retrying")
                time.sleep(max(0.05, 1.0 / track.link.clock_rate(track.sysid)))
            except LinkError as exc:
                return f"{track.agent.id}: {exc}"
        # The accepted start armed it (PX4 arms on MISSION_START): armed comes first even if
        # its armed HEARTBEAT has not arrived yet.
        self._set_armed(track, True, by_ack=True)
        with self._lock:
            track.started = True
        self.emit("mission_started", track.agent.id)
        return None

    def _set_armed(self, track: DroneTrack, armed: bool, *, by_ack: bool = False) -> None:
        """One armed/disarmed event per transition, from a HEARTBEAT or an accepted start."""
        with self._armed_lock:
            if by_ack:
                if track.armed:
                    return
                track.armed_by_ack_wall = time.monotonic()
            elif armed:
                track.armed_by_ack_wall = None
            elif track.armed_by_ack_wall is not None:
                if time.monotonic() - track.armed_by_ack_wall < ARMED_HEARTBEAT_WAIT_WALL_S:
                    return  # sent before the start took effect
                track.armed_by_ack_wall = None
            if armed == track.armed:
                return
            track.armed = armed
            # Emitted under the lock: no later transition can overtake it in the log.
            self.emit("armed" if armed else "disarmed", track.agent.id,
                      **self._position_fields(track))

    # MAVLink callbacks (reader threads) -----------------------------------------------------
    def _on_link_event(self, event: Any) -> None:
        track = next((d for d in self.drones if d.link.url == event.link_url
                      and d.sysid == event.sysid), None)
        name = track.agent.id if track else (f"sysid {event.sysid}" if event.sysid else None)
        if event.kind == "vehicle_lost":
            if track is not None:
                track.lost = True
            self.emit("vehicle_lost", name, sysid=event.sysid, link=event.link_url,
                      message=event.detail)
        elif event.kind == "vehicle_found" and event.again and track is not None:
            track.lost = False
            self.emit("vehicle_found", name, sysid=event.sysid, link=event.link_url, again=True)
        elif event.kind in ("link_closed", "link_restored"):
            self.emit(event.kind, None, link=event.link_url, message=event.detail)

    def _on_message_factory(self, link: Any) -> Callable[[Any, tuple[int, int]], None]:
        def on_message(msg: Any, sender: tuple[int, int]) -> None:
            boot_ms = getattr(msg, "time_boot_ms", None)
            if boot_ms is not None and self.clock is not None:
                key = (link.url, sender[0])
                boot_map = self._boot_maps.get(key)
                if boot_map is None:
                    boot_map = self._boot_maps.setdefault(key, BootTimeMap())
                boot_map.observe(self.now(), int(boot_ms) / 1000.0)
            mtype = msg.get_type()
            if mtype not in ("MISSION_ITEM_REACHED", "HEARTBEAT"):
                return
            track = next((d for d in self.drones if d.link is link and d.sysid == sender[0]
                          and d.compid == sender[1]), None)
            if track is None:
                return
            if mtype == "HEARTBEAT":
                self._set_armed(track, bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED))
                return
            if msg.seq in track.reached:
                return
            track.reached.add(msg.seq)
            self.emit("waypoint_reached", track.agent.id, seq=int(msg.seq),
                      **self._position_fields(track))

        return on_message

    def _on_drop(self, track: DroneTrack, drop: Any) -> None:
        """DropDetector: one call per release (the detector de-duplicates)."""
        self._record_drop(track, drop.lat, drop.lon, drop.relative_alt, drop.source,
                          detail=drop.detail, vehicle_time_s=drop.t_boot_s,
                          at=self._run_time_of(track, drop.t_boot_s))

    def _run_time_of(self, track: DroneTrack, boot_s: float | None) -> float | None:
        """The run's t of a moment the vehicle stamped with its time_boot_ms, if known."""
        boot_map = self._boot_maps.get((track.link.url, track.sysid))
        if boot_s is None or boot_map is None:
            return None
        t = boot_map.run_time(boot_s)
        return None if t is None else min(t, self.now())  # never in the future

    def _on_sensor_seen(self, sensor: str, enu: tuple[float, float]) -> None:
        """A planned sensor robot is on the ground and talking: its drone has dropped it.

        The fallback evidence for a release whose STATUSTEXT lines were both lost (a lossy
        radio): the position is where the sensor landed, not where its drone was.
        """
        track = next((d for d in self.drones if d.drop and d.drop.sensor_id == sensor), None)
        if track is None or track.dropped or not track.airborne or sensor in self._initial_robots:
            return  # a sensor already talking in its drone's gripper is not a drop
        lat, lon = enu2_latlon(enu, self.scenario.origin)
        self._record_drop(track, lat, lon, None, "sensor_appeared",
                          detail=f"{sensor} announced itself with no release seen from "
                                 f"{track.agent.id}")

    def _record_drop(self, track: DroneTrack, lat: float | None, lon: float | None,
                     alt: float | None, evidence: str, *, at: float | None = None,
                     **extra: Any) -> None:
        """The drop of `track`, exactly once: report entry, event, sensor robot.

        `at`: when it happened on the run clock (the vehicle's own time of the evidence);
        default now, for evidence with no vehicle time.
        """
        with self._lock:
            if track.dropped:
                return
            track.dropped = True
        t = self.now() if at is None else at
        sensor = track.drop.sensor_id if track.drop else None
        fields: dict[str, Any] = {"sensor": sensor, "evidence": evidence, **extra}
        enu: tuple[float, float] | None = None
        if lat is not None and lon is not None:
            enu = latlon_to_enu2(lat, lon, self.scenario.origin)
            entry = self.report.record_actual_drop(track.agent.id, lat, lon, enu, alt, t)
            entry["evidence"] = evidence
            fields.update(lat=lat, lon=lon, alt=alt, enu=enu, error_m=entry["error_m"])
        else:
            self.report.fail(f"{track.agent.id} dropped before reporting any position")
        self.emit("drop", track.agent.id, at=t, **fields)
        if self.drone_fleet is None and sensor is not None and enu is not None:
            self._spawn_sensor(sensor, enu)

    def _position_fields(self, track: DroneTrack) -> dict[str, Any]:
        try:
            v = track.link.vehicle(track.sysid, track.compid)
        except Exception:
            return {}
        if v.position is None:
            return {}
        p = v.position
        enu = latlon_to_enu2(p.lat, p.lon, self.scenario.origin)
        return {"lat": p.lat, "lon": p.lon, "alt": p.relative_alt_m, "enu": enu}

    # The live loop -------------------------------------------------------------------------
    def _start_ticking(self) -> None:
        """The run starts here: t = 0 is the ground layer's first step, as offline."""
        if self._sim_clock is not None:
            self.clock = RunClock(self._sim_clock.now)
        else:
            self.clock = RunClock.of_rate(self.options.speedup)
        self._initial_robots = set(self.bridge.alive())
        for robot in sorted(self._initial_robots):
            self.emit("robot_found", robot)
        self._tick_stop.clear()
        self._ticker = threading.Thread(target=self._tick_loop, name="gcs-ground-layer",
                                        daemon=True)
        self._ticker.start()

    def _stop_ticking(self) -> None:
        self._tick_stop.set()
        if self._ticker is not None:
            self._ticker.join(timeout=10.0)
            self._ticker = None

    def _tick_loop(self) -> None:
        """Every replan period of vehicle time: ground layer, drone states, console."""
        step_s = self.scenario.ground.replan_period_s
        next_t = self.now()
        while not self._tick_stop.is_set():
            try:
                self._watch_drones()
                self._update_console()
                self._ground_step(self.now())
            except Exception as exc:  # surfaced by _wait_end as the run's failure
                self._tick_error = f"ground layer loop: {type(exc).__name__}: {exc}"
                return
            next_t += step_s
            now = self.now()
            if next_t < now - step_s:  # fell behind (a loaded machine): skip, do not burst
                next_t = now
            self._tick_stop.wait(max(0.0, next_t - now) / self._rate())

    def _rate(self) -> float:
        return self._sim_clock.speedup if self._sim_clock is not None else self.options.speedup

    def _wait_end(self) -> None:
        """Until t_final or convergence, then until every drone has landed (or is lost)."""
        step_s = self.scenario.ground.replan_period_s
        t_final = self.options.t_final
        end_t: float | None = None
        while True:
            if self._tick_error is not None:
                raise RunFailed(self._tick_error)
            t = self.now()
            if end_t is None:
                converged = self._converged()
                if t >= t_final or converged:
                    end_t = t
                    if converged:
                        self._converged_t = t
                        self.report.stage("ground_converged")
                    self.emit("ground_done", None, converged=converged,
                              loss=self.coverage.final_loss if self.coverage else None)
            if end_t is not None and self._drones_settled():
                return
            if end_t is not None and t - end_t > LAND_WAIT_S:
                waiting = [d.agent.id for d in self.drones if not (d.landed or d.lost)]
                self.report.fail(f"{', '.join(waiting)} had not landed {LAND_WAIT_S:g} s "
                                 "after the end of the run")
                return
            time.sleep(step_s / self._rate())

    def _ground_layer_positions(self) -> dict[str, tuple[float, float]]:
        alive = self.bridge.alive()
        poses = self.bridge.poses()
        return {rid: poses[rid].enu for rid in alive if rid in poses}

    def _on_robot_change(self, robot_id: str, alive: bool) -> None:
        """GroundBridge (Zenoh thread): a robot's liveliness token appeared or went."""
        if self.clock is None or self._finished:
            return  # before the run starts (_start_ticking reports who is there), or after
        if alive:
            self.emit("robot_found", robot_id)
        else:
            with self._lock:
                self._robots_lost.append(robot_id)
            self.emit("robot_lost", robot_id)

    def _ground_step(self, t: float) -> None:
        """Partition the layer at the reported poses, publish the centroids as goals."""
        assert self.coverage is not None
        positions = self._ground_layer_positions()
        with self._lock:
            step = self.coverage.step(t, positions)
        if step is None:
            return
        joined = set(step.robot_ids)
        for rid in sorted(joined - self._layer):
            self.emit("layer_joined", rid, at=t, enu=positions[rid], layer_size=len(joined))
            self._on_sensor_seen(rid, positions[rid])
        for rid in sorted(self._layer - joined):
            self._goal_throttle.forget(rid)
            self.emit("layer_left", rid, at=t, layer_size=len(joined))
        self._layer = joined
        speeds = self._speeds()
        self.bridge.set_goals(step.goals, {r: speeds[r] for r in step.goals if r in speeds})
        for rid, goal in step.goals.items():
            if self._goal_throttle.should_emit(rid, goal):
                self.emit("ground_goal", rid, at=t, enu=goal)
        self.console.update_loss(t, step.loss)

    def _speeds(self) -> dict[str, float]:
        speeds = {a.id: a.speed_mps for a in self.scenario.ground_agents}
        speeds.update({d.sensor_id: d.sensor_speed_mps for d in self.plan.drops})
        return speeds

    def _converged(self) -> bool:
        assert self.coverage is not None
        sensors = {d.sensor_id for d in self.plan.drops}
        with self._lock:
            return self.coverage.converged(sensors <= self._layer)

    def _watch_drones(self) -> None:
        for track in self.drones:
            try:
                v = track.link.vehicle(track.sysid, track.compid)
            except Exception:
                continue
            name = track.agent.id
            self._check_clock_rate(track)
            rel_alt = v.position.relative_alt_m if v.position else None
            in_air = v.landed_state in (2, 3) or (rel_alt is not None and rel_alt > 1.0)
            if not track.airborne and track.started and v.armed and in_air:
                track.airborne = True
                self.emit("takeoff", name, **self._position_fields(track))
            # Landed = down and disarmed (both autopilots disarm after an RTL landing); the
            # landed state alone lags a take-off by up to a stream period.
            low = rel_alt is not None and rel_alt < 1.0
            on_ground = v.landed_state == 1 or (v.landed_state is None and low)
            if track.airborne and not track.landed and not v.armed and (on_ground or low):
                track.landed = True
                self.emit("landed", name, **self._position_fields(track))

    def _check_clock_rate(self, track: DroneTrack) -> None:
        """--connect: t is wall time x --speedup; say once if the vehicle's clock disagrees."""
        if self.drone_fleet is not None or track.rate_warned:
            return  # embedded drones run on the run's own clock
        if time.monotonic() - track.found_wall < CLOCK_RATE_SETTLE_WALL_S:
            return
        try:
            rate = track.link.vehicle(track.sysid, track.compid).clock_rate
        except Exception:
            return
        speedup = self.options.speedup
        if not rate or abs(rate - speedup) <= CLOCK_RATE_TOLERANCE * speedup:
            return
        track.rate_warned = True
        self.emit("warning", track.agent.id, sysid=track.sysid, clock_rate=round(rate, 2),
                  speedup=speedup,
                  message=f"{track.agent.id} (sysid {track.sysid}) runs its clock at "
                          f"{rate:.2f}x wall time, not --speedup {speedup:g}x: event t "
                          f"is wall time x {speedup:g}")

    def _drones_settled(self) -> bool:
        return all(d.landed or d.lost for d in self.drones)

    def _update_console(self) -> None:
        now_wall = time.monotonic()
        for track in self.drones:
            try:
                v = track.link.vehicle(track.sysid, track.compid)
            except Exception:
                continue
            p = v.position
            self.console.update_vehicle(VehicleStatus(
                id=track.agent.id, type="drone", sysid=v.sysid, mode=v.mode, armed=v.armed,
                lat=p.lat if p else None, lon=p.lon if p else None,
                alt=p.relative_alt_m if p else None, speed=v.ground_speed_mps,
                battery_pct=v.battery_pct, last_seen=now_wall - v.heartbeat_age_s,
                lost=v.lost,
            ))
        poses = self.bridge.poses() if self.bridge is not None else {}
        alive = self.bridge.alive() if self.bridge is not None else set()
        types = {a.id: a.type for a in self.scenario.ground_agents}
        types.update({d.sensor_id: "dropped_sensor" for d in self.plan.drops})
        wall = time.time()
        for rid, pose in poses.items():
            self.console.update_vehicle(VehicleStatus(
                id=rid, type=types.get(rid, "ground_robot"), lat=pose.lat, lon=pose.lon,
                enu=pose.enu, speed=pose.speed_mps,
                last_seen=now_wall - max(0.0, wall - pose.received_wall),
                lost=rid not in alive, mode="layer" if rid in self._layer else None,
            ))

    # The end -------------------------------------------------------------------------------
    def _finish(self) -> None:
        report = self.report
        restore = None
        if threading.current_thread() is threading.main_thread():
            # A second Ctrl-C must not cut the report short.
            restore = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            self._summarise()
        finally:
            self.emit("done", None, completed=not report.failures, failures=report.failures)
            report.completed = not report.failures
            self.console.stop()
            self._finished = True
            self.events.set_publisher(None)  # the bridge closes next
            self._close_all()
            self.events.close()
            self._write_plot()
            report.write(self.options.report_path)
            self.console.info(f"gcs plan: report {self.options.report_path}, events "
                              f"{self.options.events_path}")
            if restore is not None:
                signal.signal(signal.SIGINT, restore)

    def _summarise(self) -> None:
        report = self.report
        cov = self.coverage
        if cov is not None:
            for th in THRESHOLDS:
                report.time_to_loss_s[threshold_key(th)] = cov.time_to_loss(th)
            report.final_loss = cov.final_loss
            report.extra["loss_h0"] = cov.h0
        report.extra["converged_t"] = self._converged_t
        report.extra["ground_converged"] = self._converged_t is not None
        report.extra["robots_lost"] = list(self._robots_lost)
        report.extra["ground_layer"] = sorted(self._layer)
        for track in self.drones:  # the cause first: a lost vehicle explains a missing drop
            entry = report.vehicle(track.agent.id)
            if entry is not None:
                entry.update(landed=track.landed, lost=track.lost, dropped=track.dropped)
                if track.home_alt_m is not None:  # what the AMSL take-off was built on
                    entry["mission_home_alt_m"] = track.home_alt_m
                with contextlib.suppress(Exception):
                    home = track.link.vehicle(track.sysid, track.compid).home
                    if home is not None:  # where the autopilot says home is (HOME_POSITION)
                        entry["home_reported"] = {"lat": home.lat, "lon": home.lon,
                                                  "alt": home.alt_amsl_m}
            if track.lost:
                report.fail(f"{track.agent.id} was lost (no HEARTBEAT for "
                            f"{self.links[0].lost_after_s:g} s)")
        missing = [d.drone_id for d in self.plan.drops
                   if not any(r["vehicle"] == d.drone_id and r.get("actual")
                              for r in report.drops)]
        if self.plan.drops and not missing:
            report.stage("dropped")
        elif missing and self._launch_t is not None:
            report.fail(f"no drop from {', '.join(missing)}")
        if self.drones and all(d.landed for d in self.drones):
            report.stage("landed")
        # Vehicles are never commanded on the way out: those still flying fly their own
        # mission to its end (return to launch).
        report.extra["airborne_at_exit"] = [d.agent.id for d in self.drones
                                            if d.airborne and not d.landed and not d.lost]

    def _close_all(self) -> None:
        for unsubscribe in self._unsubscribe:
            with contextlib.suppress(Exception):
                unsubscribe()
        for link in self.links:
            with contextlib.suppress(Exception):
                link.close()
        if self.bridge is not None:
            with contextlib.suppress(Exception):
                self.bridge.close()
        if self.drone_fleet is not None:
            with contextlib.suppress(Exception):
                self.drone_fleet.stop()
        if self.ground_fleet is not None:
            with contextlib.suppress(Exception):
                self.ground_fleet.stop()

    def _write_plot(self) -> None:
        from gcs.loss_plot import write_loss_plot

        if self.coverage is None:
            return
        t, loss = self.coverage.curve()
        try:
            csv = self.coverage.write_csv(self.options.run_dir / "loss.csv")
            self.report.extra["loss_csv"] = str(csv)
        except OSError as exc:
            self.report.extra["loss_csv_error"] = str(exc)
        offline = self.plan.offline
        live_drops = [d["t"] for d in self.report.drops if d.get("t") is not None]
        path = self.options.run_dir / "loss.png"
        try:
            write_loss_plot(path, t, loss, offline.t, offline.loss, live_drops=live_drops,
                            offline_drop=offline.drop_time_s, title=f"{self.scenario.name}: "
                            "sensor loss, live run vs offline two-layer simulation")
        except Exception as exc:  # a plot is not worth losing the report over
            self.report.extra["loss_plot_error"] = str(exc)
            return
        self.report.extra["loss_plot"] = str(path)


def _in_air(state: Any) -> bool:
    """Armed and off the ground, by the landed state or the height above home."""
    rel_alt = state.position.relative_alt_m if state.position else None
    return bool(state.armed) and (state.landed_state in (2, 3)
                                  or (rel_alt is not None and rel_alt > 1.0))


def _safe(url: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in url).strip("_")


def _ask_stdin(question: str) -> bool:
    try:
        answer = input(question)
    except EOFError:
        return False
    return answer.strip().lower() in ("y", "yes")
