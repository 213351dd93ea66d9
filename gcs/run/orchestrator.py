"""`gcs plan`: plan, then fly the two-layer mission live and report what happened.

The run, in order (each stage is recorded in the report as it is reached):

1. plan the air layer (gcs.plan.air_plan) and write the QGC `.plan` files;
2. bring up what is simulated (gcs.modules.embedded: the embedded default's drones and robots, or
   only the robots for real drones), then join the robots over Zenoh (gcs.modules.ground_layer);
3. connect the MAVLink links and bind every scenario drone to a vehicle (gcs.run.launch);
4. per drone: telemetry streams, mission upload and read-back, payload grab, arm and start
   as its autopilot needs (gcs.run.launch);
5. the live loop, every `ground.replan_period_s` of vehicle time: every module's `on_tick`
   (flight phases, ground layer goals and loss, console); until t_final or convergence,
   and the drones have landed.

This module only orchestrates. Every feature is a RunModule (gcs.core.module) with hooks
for messages, ticks and the end of the run; gcs/run/registry.py lists them in hook order.

The ground layer starts moving at the run's t = 0, while the drones are still being
connected and prepared, as in the paper (phases 1 and 2 both start at t = 0); the loss is
normalised by its value at that first step. The drops come later than offline by what a
real vehicle needs before it flies (position estimate, upload, arming, take-off climb).

Time: `t` everywhere is vehicle time in seconds since the run started (gcs.core.clock): the
simulated clock for embedded vehicles; wall time times --speedup against SITL or real
vehicles, with one warning if a vehicle's time_boot_ms runs more than 20 % off that. A drop
is stamped with the vehicle's own time of its evidence, mapped onto the run clock.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
import traceback
from typing import Any

from gcs.core.clock import RunClock
from gcs.core.module import RunContext, RunModule
from gcs.core.options import RunOptions
from gcs.errors import Interrupted, RunFailed
from gcs.mavlink.link import LinkError, LinkEvent, MavLink
from gcs.modules.flight_watch import describe_drones
from gcs.modules.geo_outputs import write_plan_export
from gcs.output.loop_stats import LoopStats
from gcs.output.report import RunReport
from gcs.plan.air_plan import AirPlan, plan_air_layer
from gcs.plan.qgc_file import write_mission_plans
from gcs.plan.summary import drop_lines
from gcs.run import launch, resume
from gcs.run.plan_report import new_report
from gcs.run.registry import run_modules

LAND_WAIT_S = 240.0  # vehicle seconds past the end for the drones to land
REPORT_REFRESH_WALL_S = 2.0  # the report on disk is at most this old during a run
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

__all__ = ["RunFailed", "RunOptions", "execute", "LiveRun"]


# Planning and its outputs ----------------------------------------------------------------

def execute(options: RunOptions) -> RunReport:
    """Plan, write, and (unless dry-run) fly; RunFailed if the run failed (report written)."""
    plan = plan_air_layer(options.scenario)
    report = new_report(options, plan)
    if options.plan_out is not None:
        paths = write_mission_plans(options.plan_out, options.scenario, plan, {})
        report.extra["plan_files"] = {k: str(v) for k, v in paths.items()}
    if options.dry_run:
        write_plan_export(options, plan, report)
        report.completed = True
        report.write(options.report_path)
        from planner.importance import describe_shares, from_scenario, share_warnings

        importance = from_scenario(options.scenario)
        print(f"gcs plan: {describe_shares(importance)}")
        for line in share_warnings(importance):
            print(f"gcs plan: {line}")
        for line in drop_lines(options.scenario, plan):
            print(line)
        print(f"gcs plan: dry run: plan written; report {options.report_path}")
        return report
    LiveRun(options, plan, report).run()
    return report


# The live run ------------------------------------------------------------------------------

class LiveRun:
    def __init__(self, options: RunOptions, plan: AirPlan, report: RunReport,
                 saved: resume.SavedRun | None = None) -> None:
        """`saved`: what a crashed run left (gcs.run.resume): its drones are taken over, not
        launched."""
        ctx = self.ctx = RunContext(options, plan, report)
        self.saved = saved
        self._tlog_prefix = resume.tlog_prefix(saved) if saved is not None else ""
        self.hooks = ctx.hooks
        self.hooks.set_modules(run_modules(ctx, saved))
        self.links: list[MavLink] = []
        self._unsubscribe: list[Any] = []
        self._ticker: threading.Thread | None = None
        self._tick_stop = threading.Event()
        self.loop_stats: LoopStats | None = None
        report.extra["events_file"] = str(options.events_path)
        report.extra["run_dir"] = str(options.run_dir)

    @property
    def modules(self) -> list[RunModule]:
        return self.ctx.modules

    def run(self) -> None:
        ctx, options = self.ctx, self.ctx.options
        options.run_dir.mkdir(parents=True, exist_ok=True)
        failed: str | None = None
        try:
            self.hooks.call("warm_up")  # the compiled kernels, before any clock runs
            ctx.console.start(f"gcs plan: {ctx.scenario.name} ({options.mode}, "
                              f"{options.speedup:g}x)")
            self.hooks.call("on_start")  # the simulators, then the ground layer joins
            if self.saved is not None:
                resume.begin(ctx, self.saved)  # its clock goes on; `resumed` first
                # The drones first: the ground layer then knows a sensor that is already
                # down as dropped, not as a release to refuse.
                self._connect(options.connect)
                resume.resume_tracks(ctx, self.saved)
                self._start_ticking()
            else:
                for drop in ctx.plan.drops:  # a drop moved out of a no-fly zone is said
                    if drop.no_fly_note:
                        ctx.emit("warning", drop.drone_id, message=drop.no_fly_note)
                self._start_ticking()  # the ground layer moves from t = 0, as in the paper
                self._connect(ctx.simulated.urls or options.connect)
                self._launch()
            self._wait_end()
        except RunFailed as exc:
            failed = str(exc)
        except KeyboardInterrupt as exc:
            how = exc.how if isinstance(exc, Interrupted) else "by the operator (Ctrl-C)"
            failed = f"interrupted {how}"
            ctx.console.stop()
            for line in describe_drones(ctx):
                print(line, flush=True)
            if not isinstance(exc, Interrupted):  # Ctrl-C, not SIGTERM: ask on a terminal
                ctx.operator.offer_abort()
        except Exception as exc:  # a bug or an unforeseen fault: one line, details on file
            trace = options.run_dir / "error.txt"
            trace.write_text(traceback.format_exc(), encoding="utf-8")
            failed = f"{type(exc).__name__}: {exc} (details in {trace})"
        finally:
            self._stop_ticking()
            if failed is not None:
                ctx.report.fail(failed)
                ctx.emit("error", message=failed)
            self._finish()
        if ctx.report.failures:
            raise RunFailed(failed or ctx.report.failures[0])

    # Bring-up ----------------------------------------------------------------------------
    def _launch(self) -> None:
        """Upload, verify, confirm, arm and start every drone (gcs.run.launch)."""
        ctx = self.ctx
        if ctx.drones:
            launch.prepare(ctx)
        for stage in ("mission_uploaded", "mission_verified"):
            ctx.report.stage(stage)
        self._write_flown_plans()
        launch.confirm_arming(ctx)
        launch.start(ctx)
        for stage in ("armed", "started"):
            ctx.report.stage(stage)
        ctx.launch_t = ctx.now()
        ctx.report.extra["launch_t"] = round(ctx.launch_t, 3)

    def _connect(self, urls: list[str]) -> None:
        ctx = self.ctx
        if not ctx.scenario.drones:
            ctx.report.stage("connected")
            return
        for i, url in enumerate(urls):
            tlog = ctx.options.run_dir / f"{self._tlog_prefix}link{i + 1}-{_safe(url)}.tlog"
            try:
                link = MavLink.open(url, tlog_path=tlog, signing=ctx.signing_for(i + 1))
            except LinkError as exc:
                raise RunFailed(str(exc)) from None
            self.links.append(link)
            self._unsubscribe += [link.on_event(self._on_link_event),
                                  link.subscribe(self._dispatcher(link)),
                                  link.subscribe_sent(self._sent_dispatcher(link))]
        ctx.report.extra["tlogs"] = [str(link.tlog_path) for link in self.links]
        for track in launch.match_vehicles(ctx, self.links):
            if self.saved is not None:  # taken over: its phase before its messages count
                resume.adopt(ctx, self.saved, track)
            v = track.vehicle
            with ctx.lock:
                ctx.drones.append(track)
            entry = ctx.report.vehicle(track.name)
            if entry is not None:
                entry.update(sysid=v.sysid, link=v.link.url, autopilot=v.autopilot.value)
            ctx.emit("vehicle_found", track.name, sysid=v.sysid, link=v.link.url,
                     autopilot=v.autopilot.value)
            self.hooks.call("on_drone", track)
        ctx.report.stage("connected")

    def _write_flown_plans(self) -> None:
        """The .plan files again, as uploaded (PX4 take-off altitudes on the vehicle's home)."""
        ctx = self.ctx
        if ctx.options.plan_out is None or not ctx.drones:
            return
        autopilots = {d.name: d.vehicle.autopilot for d in ctx.drones}
        home_alts = {d.name: d.home_alt_m for d in ctx.drones if d.home_alt_m is not None}
        write_mission_plans(ctx.options.plan_out, ctx.scenario, ctx.plan, autopilots, home_alts)

    # Hooks -------------------------------------------------------------------------------
    def _dispatcher(self, link: MavLink) -> Any:
        foreign: set[tuple[int, int]] = set()

        def on_message(msg: Any, sender: tuple[int, int]) -> None:
            track = self.ctx.track_of(link, sender)
            if track is None:
                self._foreign(link, sender, foreign)
                return
            boot_ms = getattr(msg, "time_boot_ms", None)
            if boot_ms is not None and self.ctx.clock is not None:
                track.boot_map.observe(self.ctx.now(), int(boot_ms) / 1000.0)
            self.hooks.call("on_message", track, msg)

        return on_message

    def _foreign(self, link: MavLink, sender: tuple[int, int],
                 seen: set[tuple[int, int]]) -> None:
        """Another component of a drone's sysid: never that drone's; said once."""
        if sender in seen:
            return
        owner = next((d for d in self.ctx.drones if d.vehicle.link is link
                      and d.vehicle.sysid == sender[0]), None)
        if owner is not None:
            seen.add(sender)
            self.ctx.emit("foreign_component", owner.name, sysid=sender[0], compid=sender[1],
                          link=link.url, message=f"messages from sysid {sender[0]} compid "
                          f"{sender[1]} are not {owner.name}'s (compid "
                          f"{owner.vehicle.compid}); ignored")

    def _sent_dispatcher(self, link: MavLink) -> Any:
        def on_sent(msg: Any) -> None:
            target = getattr(msg, "target_system", None)
            if target is None:
                return
            track = self.ctx.track_of(link, (target, getattr(msg, "target_component", -1)))
            tracks = [track] if track is not None else [
                d for d in list(self.ctx.drones)
                if d.vehicle.link is link and d.vehicle.sysid == target]
            for track in tracks:
                self.hooks.call("on_sent", track, msg)

        return on_sent

    def _on_link_event(self, event: LinkEvent) -> None:
        track = next((d for d in self.ctx.drones if d.vehicle.link.url == event.link_url
                      and (d.vehicle.sysid, d.vehicle.compid) == (event.sysid, event.compid)),
                     None)
        self.hooks.call("on_link_event", event, track)

    # The live loop -------------------------------------------------------------------------
    def _start_ticking(self) -> None:
        """The run starts here: t = 0 is the ground layer's first step, as offline."""
        ctx = self.ctx
        clock_now = ctx.simulated.clock_now
        if clock_now is not None:
            ctx.clock = RunClock(clock_now)
        elif ctx.clock is None:  # (a resumed run's clock is already running)
            ctx.clock = RunClock.of_rate(ctx.options.speedup)
        ctx.initial_robots = set(ctx.ground.alive()) if ctx.ground is not None else set()
        for robot in sorted(ctx.initial_robots):
            ctx.emit("robot_found", robot)
        self._tick_stop.clear()
        self._ticker = threading.Thread(target=self._tick_loop, name="gcs-run-loop",
                                        daemon=True)
        self._ticker.start()

    def _stop_ticking(self) -> None:
        self._tick_stop.set()
        if self._ticker is not None:
            self._ticker.join(timeout=10.0)
            self._ticker = None

    def _tick_loop(self) -> None:
        """Every replan period of vehicle time: every module's on_tick (timed: `loop`)."""
        ctx = self.ctx
        step_s = ctx.scenario.ground.replan_period_s
        stats = self.loop_stats = LoopStats(ctx.wall_s(step_s))
        next_t = ctx.now()
        while not self._tick_stop.is_set():
            started = time.perf_counter()
            try:
                self.hooks.call("on_tick", ctx.now())
            except Exception as exc:  # surfaced by _wait_end as the run's failure
                ctx.tick_error = f"run loop: {type(exc).__name__}: {exc}"
                return
            took = time.perf_counter() - started
            if stats.record(took):
                ctx.console.info(stats.warning(took, ctx.rate))
            next_t += step_s
            now = ctx.now()
            if next_t < now - step_s:  # fell behind (a loaded machine): skip, do not burst
                next_t = now
            self._tick_stop.wait(ctx.wall_s(max(0.0, next_t - now)))

    def _wait_end(self) -> None:
        """Until t_final or convergence, then until every drone has landed (or is lost)."""
        ctx = self.ctx
        step_s = ctx.scenario.ground.replan_period_s
        end_t: float | None = None
        next_report = time.monotonic()
        while True:
            if ctx.tick_error is not None:
                raise RunFailed(ctx.tick_error)
            t = ctx.now()
            settled = all(d.machine.settled for d in ctx.drones)
            if end_t is None:
                # t_final is the run's; any other end is the rule of the module that owns
                # it (the ground layer: converged, or no robot left once no drone flies).
                reason = "t_final" if t >= ctx.options.t_final else self.hooks.first(
                    "end_reason", t, settled and ctx.launch_t is not None)
                if reason is not None:
                    end_t = t
                    self.hooks.call("on_end", t, reason)
            if end_t is not None and settled:
                return
            if time.monotonic() >= next_report:  # a SIGKILL leaves the last one whole
                self._write_report_in_progress()
                next_report = time.monotonic() + REPORT_REFRESH_WALL_S
            if end_t is not None and t - end_t > LAND_WAIT_S:
                waiting = [d.name for d in ctx.drones if not d.machine.settled]
                ctx.report.fail(f"{', '.join(waiting)} had not landed {LAND_WAIT_S:g} s "
                                "after the end of the run")
                return
            time.sleep(ctx.wall_s(step_s))

    def _write_report_in_progress(self) -> None:
        report = self.ctx.report
        report.extra["in_progress"] = {"t": round(self.ctx.now(), 3)}
        if self.loop_stats is not None:
            report.extra["loop"] = self.loop_stats.summary()
        # RuntimeError: a drop was recorded mid-copy; the next refresh writes it.
        with contextlib.suppress(OSError, RuntimeError):
            report.write(self.ctx.options.report_path)

    # The end -------------------------------------------------------------------------------
    def _finish(self) -> None:
        ctx, report = self.ctx, self.ctx.report
        restore = None
        if threading.current_thread() is threading.main_thread():
            # A second Ctrl-C must not cut the report short.
            restore = {sig: signal.signal(sig, signal.SIG_IGN) for sig in STOP_SIGNALS}
        report.extra.pop("in_progress", None)
        if self.loop_stats is not None:
            report.extra["loop"] = self.loop_stats.summary()
        try:
            self.hooks.call("on_finish")  # a module's failure: report.extra["finish_errors"]
        finally:
            ctx.emit("done", None, completed=not report.failures, failures=report.failures)
            report.completed = not report.failures
            ctx.console.stop()
            ctx.finished = True
            self._close_all()
            ctx.events.close()
            report.write(ctx.options.report_path)
            ctx.console.info(f"gcs plan: report {ctx.options.report_path}, events "
                             f"{ctx.options.events_path}")
            for sig, handler in (restore or {}).items():
                signal.signal(sig, handler)

    def _close_all(self) -> None:
        for unsubscribe in self._unsubscribe:
            with contextlib.suppress(Exception):
                unsubscribe()
        for link in self.links:
            with contextlib.suppress(Exception):
                link.close()
        self.hooks.call("close")  # in reverse: the bridge closes before the simulators


def _safe(url: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in url).strip("_")
