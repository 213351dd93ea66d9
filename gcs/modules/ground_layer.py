"""The ground layer, live: robots over Zenoh, Voronoi goals every replan period, the loss.

Joins the robots' Zenoh network (GroundBridge), waits for the initial layer's poses (H(0)
needs all of it), then every tick partitions the layer at the reported poses with the
planner's controller (gcs.zenoh.live_coverage over planner functions), publishes the centroids as
goals and updates the loss. A robot whose liveliness goes leaves the layer and the rest
re-partition; a robot that appears joins it (a dropped sensor: the paper's phase 3) if
gcs.modules.ground_admission lets it: unknown robots and undropped sensors are reported and kept
out.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Any

from gcs.core.module import RunModule
from gcs.errors import RunFailed
from gcs.modules.ground_admission import release_refusal
from gcs.output.events import GoalThrottle
from gcs.output.report import THRESHOLDS, threshold_key
from gcs.zenoh.ground_bridge import UNKNOWN_CAPACITY, GroundBridge
from gcs.zenoh.live_coverage import LiveCoverage
from protocol.zenoh_session import ZenohConfigError, ZenohSettings, config_from_args

ROBOTS_WAIT_S = 10.0  # wall seconds for the initial ground robots to announce themselves
# A key's samples per wall second the bridge takes: this many times the scenario's fastest
# stream (poses or readings, per simulated second), times the speedup; at least the floor.
KEY_RATE_MARGIN = 4.0
KEY_RATE_FLOOR_HZ = 20.0
# A robot's goal is sent again only when it moved more than the control deadband, or this
# many vehicle seconds after it was last sent (a robot that missed it, or restarted).
GOAL_REFRESH_S = 1.0


class GroundLayer(RunModule):
    def __init__(self, ctx: Any) -> None:
        super().__init__(ctx)
        self.coverage = LiveCoverage(ctx.scenario)
        self.bridge: GroundBridge | None = None
        self.layer: set[str] = set()
        self.converged_t: float | None = None
        self.robots_lost: list[str] = []
        self._throttle = GoalThrottle()
        self._sent: dict[str, tuple[tuple[float, float], float]] = {}  # robot -> (goal, t)
        self._resend_m = ctx.scenario.control.deadband_m
        self.goal_puts = 0  # goals sent so far (the others had not moved)
        self._lock = threading.Lock()
        self._speeds = {a.id: a.speed_mps for a in ctx.scenario.ground_agents}
        self._speeds.update({d.sensor_id: d.sensor_speed_mps for d in ctx.plan.drops})
        self._known = {a.id for a in ctx.scenario.ground_agents}
        self._sensors = {d.sensor_id for d in ctx.plan.drops}
        self._accept_unknown = ctx.options.accept_unknown_robots
        self._refused: dict[str, str] = {}  # robot -> why it is kept out now (reported once)
        self._unknown_seen: set[str] = set()
        self.rejected: dict[str, dict[str, int]] = {}  # robot -> {reason: times refused}
        ctx.ground = self  # the port the others see (gcs.core.module.GroundView)

    # Hooks: bring-up ---------------------------------------------------------------------
    def warm_up(self) -> None:
        self.coverage.warm_up()  # load the compiled kernels before any clock runs

    def on_start(self) -> None:
        """Join the robots: elsewhere (--zenoh / --zenoh-config) or the simulated ones."""
        options = self.ctx.options
        if options.joins_zenoh:
            try:
                settings = config_from_args(options.zenoh, options.zenoh_config)
            except ZenohConfigError as exc:
                raise RunFailed(str(exc)) from None
            self.ctx.console.info(f"zenoh: joining {settings.describe()} (steering the "
                                  "robots there)")
        else:
            settings = self.ctx.simulated.zenoh
        assert settings is not None
        self.connect(settings, all_required=not options.joins_zenoh)

    def on_resumed(self, record: dict[str, Any]) -> None:
        """The crashed run's H(0) and loss curve: the loss stays normalised by its own H(0)."""
        before = record.get("ground") or {}
        if before.get("h0") is not None:
            coverage = self.coverage
            coverage.controller.h0 = float(before["h0"])
            coverage.t[:0] = [float(t) for t in before.get("t", [])]
            coverage.loss[:0] = [float(x) for x in before.get("loss", [])]

    def connect(self, settings: ZenohSettings, *, all_required: bool) -> None:
        """Join the robots; `all_required`: every scenario robot must report (simulated)."""
        try:
            self.bridge = GroundBridge(self.ctx.scenario.incident, self.ctx.scenario.origin,
                                       settings, clock=self.ctx.now, rate=self.ctx.rate,
                                       on_change=self._on_robot_change,
                                       known_robots=self._known | self._sensors,
                                       unknown_capacity=UNKNOWN_CAPACITY
                                       if self._accept_unknown else 0,
                                       key_rate_hz=self._key_rate_hz(),
                                       ros2_robots=self.ctx.scenario.ground.ros2_robots(),
                                       on_ros2_event=self._on_ros2_event,
                                       deadband_m=self.ctx.scenario.control.deadband_m)
        except ZenohConfigError as exc:
            raise RunFailed(str(exc)) from None
        chem = self.ctx.scenario.chemical
        self.bridge.molar_mass_g_mol = chem.molar_mass_g_mol if chem is not None else None
        self.ctx.bridge = self.bridge
        self.ctx.events.set_publisher(self.bridge.publish_event)
        self.bridge.prepare_goals(self._known - set(self.ctx.scenario.ground.ros2_robots()))
        self._wait_initial_robots(all_required)

    def _key_rate_hz(self) -> float:
        sc = self.ctx.scenario
        fastest = max(sc.ground.pose_rate_hz, sc.estimation.reading_rate_hz)
        return max(KEY_RATE_MARGIN * fastest, KEY_RATE_FLOOR_HZ) * max(self.ctx.rate, 1.0)

    def _wait_initial_robots(self, all_required: bool) -> None:
        """H(0) needs the whole initial ground layer: wait for every scenario robot's pose.

        Simulated robots that do not show up are a failure; on a real Zenoh network the run
        goes on with whichever robots are there (and says so).
        """
        expected = {a.id for a in self.ctx.scenario.ground_agents}
        deadline = time.monotonic() + ROBOTS_WAIT_S
        while not expected <= set(self.positions()):
            if time.monotonic() > deadline:
                missing = sorted(expected - set(self.positions()))
                if all_required:
                    raise RunFailed(f"simulated ground robots {missing} did not report poses "
                                    f"within {ROBOTS_WAIT_S:g} s")
                self.ctx.console.info(f"zenoh: no pose yet from {', '.join(missing)}; "
                                      "starting with the robots that are there")
                return
            time.sleep(0.02)

    def alive(self) -> set[str]:
        return self.bridge.alive() if self.bridge is not None else set()

    def positions(self) -> dict[str, tuple[float, float]]:
        """The layer as reported: every live robot with a pose, by id."""
        if self.bridge is None:
            return {}
        alive = self.bridge.alive()
        poses = self.bridge.poses()
        return {rid: poses[rid].enu for rid in alive if rid in poses}

    def _on_robot_change(self, robot_id: str, alive: bool) -> None:
        """GroundBridge (Zenoh thread): a robot's liveliness token appeared or went."""
        if self.ctx.clock is None or self.ctx.finished:
            return  # before the run starts (the start reports who is there), or after
        if alive:
            self.ctx.emit("robot_found", robot_id)
        else:
            with self._lock:
                self.robots_lost.append(robot_id)
                # One that comes back is judged (and reported) afresh.
                self._refused.pop(robot_id, None)
                self._unknown_seen.discard(robot_id)
            self.ctx.emit("robot_lost", robot_id)

    def _on_ros2_event(self, kind: str, robot_id: str, **fields: object) -> None:
        """GroundBridge (a ROS 2 link's thread): ros2_goal_rejected / ros2_goal_aborted."""
        if self.ctx.clock is not None and not self.ctx.finished:
            self.ctx.emit(kind, robot_id, **fields)

    def admitted(self, positions: dict[str, tuple[float, float]],
                 t: float) -> dict[str, tuple[float, float]]:
        """The reported robots that may be planned; the others are reported once each."""
        out: dict[str, tuple[float, float]] = {}
        for rid, enu in positions.items():
            if rid in self._known or rid in self.layer:
                out[rid] = enu
                continue
            if rid in self._sensors:
                track = next((d for d in self.ctx.drones
                              if d.drop is not None and d.drop.sensor_id == rid), None)
                reason = "drone_not_connected" if track is None else release_refusal(track, enu)
                if reason is None:
                    out[rid] = enu
                else:
                    self._refuse(rid, "rejected_release", reason, t, enu)
                continue
            if rid not in self._unknown_seen:
                self._unknown_seen.add(rid)
                self.ctx.emit("unknown_robot", rid, at=t, enu=enu,
                              accepted=self._accept_unknown)
            if self._accept_unknown:
                out[rid] = enu
            else:
                self._refuse(rid, None, "unknown_robot", t, enu)
        return out

    def _refuse(self, rid: str, event: str | None, reason: str, t: float,
                enu: tuple[float, float]) -> None:
        """Keep `rid` out of the layer; count and report each new reason once."""
        with self._lock:
            if self._refused.get(rid) == reason:
                return
            self._refused[rid] = reason
            counts = self.rejected.setdefault(rid, {})
            counts[reason] = counts.get(reason, 0) + 1
        if event is not None:
            self.ctx.emit(event, rid, at=t, enu=enu, reason=reason)

    def _report_unknown(self, t: float) -> None:
        """Robots the bridge heard of and keeps no state for (at most its UNKNOWN_NAMED):
        reported once each, like the unknown robots it keeps."""
        assert self.bridge is not None
        for rid, enu in self.bridge.unknown_robots().items():
            if rid in self._unknown_seen or enu is None:
                continue
            self._unknown_seen.add(rid)
            self.ctx.emit("unknown_robot", rid, at=t, enu=enu, accepted=False)
            self._refuse(rid, None, "unknown_robot", t, enu)

    def on_tick(self, t: float) -> None:
        """Partition the layer at the reported poses, publish the centroids as goals."""
        self._report_unknown(t)
        positions = self.admitted(self.positions(), t)
        with self._lock:
            step = self.coverage.step(t, positions)
        if step is None:
            return
        joined = set(step.robot_ids)
        for rid in sorted(joined - self.layer):
            self.ctx.emit("layer_joined", rid, at=t, enu=positions[rid], layer_size=len(joined))
            self.ctx.hooks.call("on_robot_joined", rid, positions[rid], t)
        for rid in sorted(self.layer - joined):
            self._throttle.forget(rid)
            self._sent.pop(rid, None)
            self.ctx.emit("layer_left", rid, at=t, layer_size=len(joined))
        self.layer = joined
        assert self.bridge is not None
        due = self._due_goals(step.goals, t)
        self.goal_puts += len(due)
        self.bridge.set_goals(due, {r: self._speeds[r] for r in due if r in self._speeds})
        self.ctx.emit_many([(t, "ground_goal", rid, {"enu": goal})
                            for rid, goal in step.goals.items()
                            if self._throttle.should_emit(rid, goal)])
        self.ctx.console.update_loss(t, step.loss)

    def _due_goals(self, goals: dict[str, tuple[float, float]],
                   t: float) -> dict[str, tuple[float, float]]:
        """The goals worth a put: new, moved beyond the deadband, or due a refresh."""
        due: dict[str, tuple[float, float]] = {}
        sent, limit_sq = self._sent, self._resend_m ** 2
        for rid, goal in goals.items():
            last = sent.get(rid)
            if last is not None and t - last[1] < GOAL_REFRESH_S:
                (e0, n0), (e1, n1) = last[0], goal
                if (e1 - e0) ** 2 + (n1 - n0) ** 2 <= limit_sq:
                    continue
            due[rid] = goal
            sent[rid] = (goal, t)
        return due

    def set_importance(self, importance: Any) -> None:
        """Cover `importance` from the next tick on (gcs.modules.estimator's live estimate)."""
        with self._lock:
            self.coverage.set_importance(importance)

    def converged(self) -> bool:
        """Centroidal, with every sensor that can still come in the layer (a drone lost or
        sent home before its drop will not bring one)."""
        gone = {d.drop.sensor_id for d in self.ctx.drones
                if d.drop is not None and (d.machine.lost or d.machine.aborted)
                and not d.machine.has_dropped}
        sensors = {d.sensor_id for d in self.ctx.plan.drops} - gone
        with self._lock:
            # In the layer is not enough: the last partition must have had them too (a
            # sensor that has just joined is not covered yet; the run once ended there,
            # with the three robots' earlier convergence: loss 0.455 against 0.364).
            last = self.coverage.last
            partitioned = last is not None and sensors <= set(last.robot_ids)
            return self.coverage.converged(sensors <= self.layer and partitioned)

    def gone(self) -> bool:
        """No robot is left alive to cover anything."""
        return self.bridge is not None and not self.bridge.alive()

    # The end of the run: the ground layer's own rule ----------------------------------------
    def end_reason(self, t: float, drones_done: bool) -> str | None:
        """"converged"; or "gone": no robot left to cover, and no drone left to fly."""
        if self.converged():
            return "converged"
        if drones_done and self.gone():
            return "gone"
        return None

    def on_end(self, t: float, reason: str) -> None:
        if reason == "gone":
            self.ctx.emit("ground_done", None, converged=False, message="no vehicle is left "
                          "to fly and no robot to cover")
            return
        converged = reason == "converged" or self.converged()
        if converged:
            self.converged_t = t
            self.ctx.report.stage("ground_converged")
        self.ctx.emit("ground_done", None, converged=converged, loss=self.coverage.final_loss)

    # The port (gcs.core.module.GroundView) ---------------------------------------------------
    def layer_ids(self) -> set[str]:
        return set(self.layer)

    def last_step(self) -> Any:
        return self.coverage.last

    def curve(self) -> tuple[Sequence[float], Sequence[float]]:
        return self.coverage.curve()

    def final_loss(self) -> float | None:
        return self.coverage.final_loss

    def h0(self) -> float | None:
        return self.coverage.h0

    def importance(self) -> Any:
        return self.coverage.importance

    def on_finish(self) -> None:
        report = self.ctx.report
        cov = self.coverage
        for th in THRESHOLDS:
            report.time_to_loss_s[threshold_key(th)] = cov.time_to_loss(th)
        report.final_loss = cov.final_loss
        report.extra["loss_h0"] = cov.h0
        report.extra["converged_t"] = self.converged_t
        report.extra["ground_converged"] = self.converged_t is not None
        report.extra["robots_lost"] = list(self.robots_lost)
        report.extra["ground_layer"] = sorted(self.layer)
        with self._lock:
            layer_rejected = {rid: dict(c) for rid, c in self.rejected.items()}
        report.extra.setdefault("rejected", {}).update(
            zenoh=self.bridge.rejected() if self.bridge is not None else {},
            ground_layer=layer_rejected)
        report.extra["zenoh_dropped"] = self.bridge.dropped() if self.bridge is not None else {}
        self._write_loss_outputs()

    def _write_loss_outputs(self) -> None:
        """loss.csv and loss.png (or --format's kind) beside the report (a plot is not worth
        losing it over)."""
        from gcs.output.loss_plot import write_loss_plot

        report, run_dir = self.ctx.report, self.ctx.options.run_dir
        try:
            report.extra["loss_csv"] = str(self.coverage.write_csv(run_dir / "loss.csv"))
        except OSError as exc:
            report.extra["loss_csv_error"] = str(exc)
        t, loss = self.coverage.curve()
        offline = self.ctx.plan.offline
        live_drops = [d["t"] for d in report.drops if d.get("t") is not None]
        options = self.ctx.options
        path = run_dir / f"loss.{options.figure_format}"
        try:
            write_loss_plot(path, t, loss, offline.t, offline.loss, live_drops=live_drops,
                            dpi=options.figure_dpi,
                            offline_drop=offline.drop_time_s,
                            title=f"{self.ctx.scenario.name}: sensor loss, live run vs "
                                  "offline two-layer simulation")
        except Exception as exc:
            report.extra["loss_plot_error"] = str(exc)
            return
        report.extra["loss_plot"] = str(path)

    def close(self) -> None:
        if self.bridge is not None:
            self.ctx.events.set_publisher(None)
            self.bridge.close()
