"""The GCS's bridge to the ground robots on Zenoh: goals out, poses and liveliness in.

Operator commands on `hazmat/{incident}/commands` are validated here (protocol.ground) and
handed to the handler set with `set_command_handler`.

Nothing Zenoh-typed leaves this module: robots are ids (str), poses are `RobotPose`
dataclasses, appear/disappear are `RobotChange` items on `changes` (a queue.Queue) and, if
given, calls of `on_change(robot_id, alive)` from a Zenoh thread (keep it short).

Robots are discovered by their liveliness tokens (`hazmat/{incident}/ground/{robot}`),
including those alive before the bridge joined. Goal `seq` follows the wall clock in
milliseconds (and grows by at least one per goal), so a restarted GCS keeps numbering above
what running robots have taken and a forged goal's seq jump, bounded per second by the
robots (protocol.ground.max_seq_step), is overtaken within about a second; the bridge also
holds a GCS liveliness token, whose appearance tells robots a new GCS numbers goals afresh.

State is kept for known robots only (`known_robots`, and up to `unknown_capacity` others:
gcs.zenoh.intake.Gate); samples of any other id are counted, not kept (`dropped()`), so a
flood of invented ids costs a counter each. Each known key takes at most `key_rate_hz`
samples a wall second (the excess: `rate_limited`). A pose's `t` (the robot's own clock) is
judged against its recent samples, never one alone (gcs.zenoh.intake.PoseClock). Every
refused sample of a known robot is counted by key and reason (`rejected()`).

Concentration readings (`hazmat/{incident}/ground/{robot}/reading`, protocol.ground) are
kept until `take_readings()` hands them on; a reading that does not decode (NaN, negative
or out-of-range ppm, a bad position) or comes from a robot outside `known_robots` is
dropped, counted by key and reason, and warned about once per robot and reason.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from gcs.zenoh.event_publisher import EventPublisher
from gcs.zenoh.goal_sender import GoalSender
from gcs.zenoh.ground_types import MAX_PENDING_READINGS, RobotChange, RobotPose, RobotReading
from gcs.zenoh.intake import (
    POSE_T_SLACK_S,
    REJECTED_KEYS_MAX,
    UNKNOWN_CAPACITY,
    UNKNOWN_NAMED,
    UNKNOWN_STALE_S,
    DropCounter,
    Gate,
    PoseClock,
    WarnLimiter,
    call_user,
)
from gcs.zenoh.ros2_robot import Ros2RobotLink
from planner.scenario import Origin, Ros2Robot
from protocol import ground as proto
from protocol.zenoh_session import ZenohSettings, open_session

log = logging.getLogger(__name__)

__all__ = ["POSE_T_SLACK_S", "UNKNOWN_CAPACITY", "UNKNOWN_NAMED", "UNKNOWN_STALE_S",
           "GroundBridge", "RobotChange", "RobotPose", "RobotReading"]

DROP_WARN_S = 10.0
# Samples a known key takes per wall second by default, times max(rate, 1).
DEFAULT_KEY_RATE_HZ = 50.0


class GroundBridge:
    def __init__(
        self,
        incident: str,
        origin: Origin,
        zenoh_config: ZenohSettings,
        *,
        on_change: Callable[[str, bool], None] | None = None,
        on_pose: Callable[[RobotPose], None] | None = None,
        clock: Callable[[], float] | None = None,
        rate: float = 1.0,
        known_robots: set[str] | None = None,
        ros2_robots: dict[str, Ros2Robot] | None = None,
        on_ros2_event: Callable[..., None] | None = None,
        deadband_m: float = 0.02,
        unknown_capacity: int | None = None,
        key_rate_hz: float | None = None,
    ) -> None:
        """Join Zenoh and start watching `incident`'s robots.

        `on_change(robot_id, alive)` and `on_pose(pose)` are called from Zenoh threads for
        every change and every accepted pose. `clock` gives the `t` of goals (seconds of the
        GCS's run clock); by default seconds since the bridge opened. `rate`: vehicle seconds
        per wall second of the robots' clocks (the run's speedup), for the pose t window.
        `known_robots`: the robots whose state is kept (None: anyone's, up to
        UNKNOWN_CAPACITY); `unknown_capacity`: how many robots outside it are kept too (by
        default 0, or UNKNOWN_CAPACITY without `known_robots`). `key_rate_hz`: samples a
        key takes per wall second (DEFAULT_KEY_RATE_HZ x max(rate, 1)). `ros2_robots`: the
        robots reached over ROS 2 (gcs.zenoh.ros2_robot) instead of the hazmat keys, by id; their
        events (`ros2_goal_rejected`, ...) go to `on_ros2_event(kind, robot_id, **fields)`.
        """
        self.incident = proto.validate_id(incident, "incident")
        self.origin = origin
        # The released chemical's molar mass: a reading of c_mg_m3 alone becomes ppm with it.
        self.molar_mass_g_mol: float | None = None
        self.changes: queue.Queue[RobotChange] = queue.Queue()
        self._on_change = on_change
        self._on_pose_cb = on_pose
        start = time.monotonic()
        self._clock = clock if clock is not None else (lambda: time.monotonic() - start)
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._poses: dict[str, RobotPose] = {}
        self._rate = float(rate)
        self._clocks: dict[str, PoseClock] = {}
        self._drops = DropCounter(log, DROP_WARN_S)
        self._gate = Gate(
            set(known_robots or ()) | set(ros2_robots or {}),
            unknown_capacity if unknown_capacity is not None
            else UNKNOWN_CAPACITY if known_robots is None else 0,
            float(key_rate_hz) if key_rate_hz is not None
            else DEFAULT_KEY_RATE_HZ * max(float(rate), 1.0),
            self._drops, self._forget_locked)
        self._warn_limiter = WarnLimiter()
        self._readings: list[RobotReading] = []
        self._readings_warned: set[tuple[str, str]] = set()
        self._closed = False
        self._command_handler: Callable[[proto.OperatorCommand], None] | None = None
        # Set before any subscriber can call back: these robots' hazmat keys are refused.
        self._ros2_ids = set(ros2_robots or {})
        self._ros2: dict[str, Ros2RobotLink] = {}
        self._session = open_session(zenoh_config)
        try:
            self._events = EventPublisher(self._session, self.incident)
            self._pose_sub = self._session.declare_subscriber(
                proto.all_poses_key(self.incident), self._on_pose
            )
            self._token_sub = self._session.liveliness().declare_subscriber(
                proto.all_tokens_key(self.incident), self._on_token, history=True
            )
            self._reading_sub = self._session.declare_subscriber(
                proto.all_readings_key(self.incident), self._on_reading
            )
            self._command_sub = self._session.declare_subscriber(
                proto.commands_key(self.incident), self._on_command
            )
            self._gcs_token = self._session.liveliness().declare_token(
                proto.gcs_token_key(self.incident, str(self._session.info.zid()))
            )
        except Exception:
            self._session.close()
            raise
        self._ros2_events = on_ros2_event
        try:
            for robot, settings in (ros2_robots or {}).items():
                self._ros2[robot] = Ros2RobotLink(
                    self._session, proto.validate_id(robot), settings, origin,
                    on_pose=self._on_ros2_pose, on_alive=self._set_alive,
                    on_event=self._on_ros2_event, deadband_m=deadband_m)
        except Exception:
            self.close()
            raise
        self._goals = GoalSender(self._session, self.incident, origin,
                                 {r: link.send_goal for r, link in self._ros2.items()})
        # The subscriber's history is a query that can miss a token declared while it is in
        # flight (about 1 in 10 in a tight loop); a second query after the subscriber is up
        # catches it. Replies go through _on_token, which ignores robots already known.
        threading.Thread(target=self._query_tokens, name="zenoh-tokens", daemon=True).start()

    def _query_tokens(self) -> None:
        # A callback, not the default channel (256 deep): get() answers from the session's
        # token cache before returning, and a full channel stalled the session (>256 robots).
        def on_reply(reply: zenoh.Reply) -> None:
            if not self._closed and reply.ok is not None:
                self._on_token(reply.ok)

        try:
            self._session.liveliness().get(proto.all_tokens_key(self.incident), on_reply,
                                           timeout=5.0)
        except Exception as exc:  # a closed session or a refused query: the subscriber stays
            log.debug("liveliness query: %s", exc)

    # Inbound -------------------------------------------------------------------------
    def _intake(self, robot: str, key: str, mono: float) -> bool:
        """Whether a sample of `robot` on `key` is looked at (gcs.zenoh.intake.Gate)."""
        with self._lock:
            taken, line = self._gate.let_in(robot, key, mono, self._alive)
        if line is not None:
            log.warning("%s", line)
        return taken

    def _forget_locked(self, robot: str) -> None:
        self._poses.pop(robot, None)
        self._clocks.pop(robot, None)

    def _on_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        robot = self._robot_of(key, "", "ignored liveliness token")
        if robot is None:
            return
        if robot in self._ros2_ids:
            self._count(key, "wrong_interface")  # its presence is its ROS graph's
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        if not alive:
            with self._lock:
                if robot in self._gate.admitted:
                    self._gate.admitted[robot] = time.monotonic()
                elif robot not in self._gate.known:
                    return  # never kept
        elif not self._intake(robot, key, time.monotonic()):
            return
        self._set_alive(robot, alive)

    def _set_alive(self, robot: str, alive: bool) -> None:
        with self._lock:
            if alive == (robot in self._alive):
                return
            if alive:
                self._alive.add(robot)
            else:
                self._alive.discard(robot)
                # A robot that comes back is a new run with a new clock: judged afresh.
                clock = self._clocks.get(robot)
                if clock is not None:
                    clock.restart()
        change = RobotChange(robot, alive, time.time())
        self.changes.put(change)
        if self._on_change is not None:
            call_user("on_change", self._on_change, robot, alive)

    def _on_pose(self, sample: zenoh.Sample) -> None:
        received = time.time()
        mono = time.monotonic()
        key = str(sample.key_expr)
        robot = self._robot_of(key, "/pose", "dropped pose on")
        if robot is None:
            return
        if robot in self._ros2_ids:
            self._warn_limited("wrong_interface", "dropped pose on %s: %s speaks ROS 2, not "
                               "these keys", key, robot)
            self._count(key, "wrong_interface")
            return
        if not self._intake(robot, key, mono):
            self._place_unknown(robot, sample)
            return
        try:
            pose = proto.decode_pose(sample.payload.to_bytes(), self.origin)
        except proto.ProtocolError as exc:
            log.warning("dropped pose on %s: %s", key, exc)
            self._count(key, "malformed")
            return
        self._take_pose(robot, key, pose.enu, pose.lat, pose.lon, pose.speed_mps, pose.t,
                        received, mono)

    def _place_unknown(self, robot: str, sample: zenoh.Sample) -> None:
        """Where a named unknown robot says it is, once (for its `unknown_robot` report)."""
        with self._lock:
            named = self._gate.named_unknown
            if robot not in named or named[robot] is not None:
                return
        try:
            enu = proto.decode_pose(sample.payload.to_bytes(), self.origin).enu
        except proto.ProtocolError:
            return
        with self._lock:
            self._gate.named_unknown[robot] = enu

    def _on_ros2_pose(self, robot: str, key: str, enu: tuple[float, float], lat: float,
                      lon: float, speed_mps: float | None, t: float) -> None:
        """A ROS 2 robot's decoded pose (its link's thread): the same rules as any pose."""
        mono = time.monotonic()
        if not self._intake(robot, key, mono):
            return
        if not all(abs(c) <= proto.MAX_ENU_M for c in enu):
            self._count(key, "malformed")
            return
        self._take_pose(robot, key, enu, lat, lon, speed_mps, t, time.time(), mono)

    def _on_ros2_event(self, kind: str, robot: str, **fields: Any) -> None:
        if kind == "ros2_pose_refused":
            self._count(str(fields.get("key", robot)), str(fields.get("reason", "malformed")))
            return
        if self._ros2_events is not None:
            call_user("on_ros2_event", functools.partial(self._ros2_events, **fields),
                            kind, robot)

    def _take_pose(self, robot: str, key: str, enu: tuple[float, float], lat: float,
                   lon: float, speed_mps: float | None, t: float, received: float,
                   mono: float) -> None:
        with self._lock:
            clock = self._clocks.get(robot)
            if clock is None:
                if not self._gate.kept(robot):
                    return  # forgotten meanwhile
                clock = self._clocks[robot] = PoseClock(self._rate)
            last_t = clock.last_t
            reason = clock.verdict(t, mono)
            if reason is None:
                latest = RobotPose(robot, enu, lat, lon, speed_mps, t, received)
                self._poses[robot] = latest
            else:
                self._count_locked(key, reason)
        if reason == "t_older":
            self._warn_limited(key + reason, "dropped pose on %s: t %g is older than %g",
                               key, t, last_t)
            return
        if reason is not None:
            self._warn_limited(key + reason, "dropped pose on %s: t %g does not follow the "
                               "robot's recent clock (last taken %s)", key, t, last_t)
            return
        if self._on_pose_cb is not None:
            call_user("on_pose", self._on_pose_cb, latest)

    def _on_reading(self, sample: zenoh.Sample) -> None:
        received = time.time()
        key = str(sample.key_expr)
        robot = self._robot_of(key, "/reading", "dropped reading on")
        if robot is None:
            return
        if not self._intake(robot, key, time.monotonic()):
            self._refuse_reading(key, robot, "unknown_robot",
                                 f"{robot} is neither a scenario robot nor a planned sensor",
                                 count=False)
            return
        try:
            reading = proto.decode_reading(sample.payload.to_bytes(), self.origin,
                                           self.molar_mass_g_mol)
        except proto.ProtocolError as exc:
            self._refuse_reading(key, robot, exc.reason, str(exc))
            return
        with self._lock:
            self._readings.append(RobotReading(robot, reading, received))
            if len(self._readings) > MAX_PENDING_READINGS:
                del self._readings[: len(self._readings) - MAX_PENDING_READINGS]

    def _refuse_reading(self, key: str, robot: str, reason: str, why: str,
                        count: bool = True) -> None:
        """Count a refused reading; warn once per robot and reason (of the named ones)."""
        with self._lock:
            if count:
                self._count_locked(key, reason)
            first = ((robot, reason) not in self._readings_warned
                     and len(self._readings_warned) < REJECTED_KEYS_MAX
                     and (reason != "unknown_robot" or robot in self._gate.named_unknown))
            if first:
                self._readings_warned.add((robot, reason))
        if first:
            log.warning("dropped readings of %s (%s): %s; further ones are counted only",
                        robot, reason, why)

    def take_readings(self) -> list[RobotReading]:
        """The readings accepted since the last call, oldest first."""
        with self._lock:
            out, self._readings = self._readings, []
        return out

    def set_command_handler(self, handler: Callable[[proto.OperatorCommand], None] | None
                            ) -> None:
        """Where valid operator commands from `hazmat/{incident}/commands` go (a Zenoh
        thread calls it: hand the work on). None: commands are dropped."""
        self._command_handler = handler

    def _on_command(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            command = proto.decode_command(sample.payload.to_bytes())
        except proto.ProtocolError as exc:
            log.warning("dropped operator command on %s: %s", key, exc)
            self._count(key, "malformed")
            return
        handler = self._command_handler
        if handler is None:
            log.warning("dropped operator command %s: nothing takes commands", command.id)
            self._count(key, "no_handler")
            return
        call_user("on_command", handler, command)

    def _robot_of(self, key: str, suffix: str, dropped: str) -> str | None:
        """The robot id in `key`, or None: warned (`dropped` KEY: why, at most once a second
        for each kind) and counted bad_key."""
        try:
            return proto.robot_of_key(key, self.incident, suffix)
        except proto.ProtocolError as exc:
            self._warn_limited(dropped, "%s %s: %s", dropped, key, exc)
            self._count(key, "bad_key")
            return None

    def _warn_limited(self, kind: str, message: str, *args: object) -> None:
        """log.warning, at most once a second for each `kind` (floods must not fill logs)."""
        with self._lock:
            due = self._warn_limiter.due(kind, time.monotonic())
        if due:
            log.warning(message, *args)

    def _count(self, key: str, reason: str) -> None:
        with self._lock:
            self._count_locked(key, reason)

    def _count_locked(self, key: str, reason: str) -> None:
        self._gate.count(key, reason)

    def rejected(self) -> dict[str, dict[str, int]]:
        """Samples refused so far: {key: {reason: count}} (keys of known robots, and of the
        first UNKNOWN_NAMED unknown ones)."""
        with self._lock:
            return {key: dict(counts) for key, counts in self._gate.rejected.items()}

    def dropped(self) -> dict[str, int]:
        """Every sample refused so far, by reason (`unknown_robot`, `rate_limited`,
        `bad_key`, `malformed`, `t_older`, ...), whatever its key."""
        with self._lock:
            return dict(self._drops.counts)

    def unknown_robots(self) -> dict[str, tuple[float, float] | None]:
        """The first UNKNOWN_NAMED robot ids heard of and not kept, with the position of
        their first pose (None: a token or reading only)."""
        with self._lock:
            return dict(self._gate.named_unknown)

    # Queries -------------------------------------------------------------------------
    def alive(self) -> set[str]:
        with self._lock:
            return set(self._alive)

    def poses(self) -> dict[str, RobotPose]:
        """Latest pose of every robot that has sent one (also of robots since lost)."""
        with self._lock:
            return dict(self._poses)

    def wait_alive(self, robots: set[str] | list[str], timeout: float) -> bool:
        """Block until all `robots` are alive (True) or `timeout` seconds pass (False)."""
        wanted = set(robots)
        deadline = time.monotonic() + timeout
        while not wanted <= self.alive():
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    # Outbound ------------------------------------------------------------------------
    def set_goals(
        self, goals: dict[str, tuple[float, float]], speeds: dict[str, float] | None = None
    ) -> dict[str, int]:
        """Send each robot its goal ([east, north] m); returns the seq used per robot
        (gcs.zenoh.goal_sender)."""
        if self._closed:
            raise RuntimeError("GroundBridge is closed")
        return self._goals.send(goals, speeds, float(self._clock()))

    def prepare_goals(self, robots: set[str] | list[str]) -> None:
        """Declare these robots' goal publishers now, not in the first replan."""
        self._goals.prepare(robots)

    @property
    def _seq_base(self) -> int:
        return self._goals.seq_base

    @_seq_base.setter
    def _seq_base(self, value: int) -> None:
        self._goals.seq_base = value

    def publish_event(self, event: dict[str, Any]) -> None:
        """Republish a GCS event object on `hazmat/{incident}/events`."""
        if self._closed:
            raise RuntimeError("GroundBridge is closed")
        self._events.publish(event)  # queued: it may come from a Zenoh callback

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for link in self._ros2.values():
            link.close()
        with contextlib.suppress(AttributeError):  # (a bridge that failed half-way up)
            self._events.close()
        self._session.close()

    def __enter__(self) -> GroundBridge:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
