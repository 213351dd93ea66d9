"""Operator commands during a run: hold, resume, rtl, land, abort, for one drone or all.

`ctx.operator.execute(command, vehicle)` is the one entry point, used by the console keys
(gcs.ui.console_keys), by `gcs command` over Zenoh (`hazmat/{incident}/commands`, through the
GroundBridge), by Ctrl-C's abort question and by anything else in the GCS (the web map).
Every command is a mode change, sent to the drones at once (in parallel) and acknowledged by
each vehicle, with COMMAND_ACK or with the new mode in its HEARTBEAT, within about a second
of vehicle time:

| command | ArduCopter                   | PX4          |
|---------|------------------------------|--------------|
| hold    | LOITER (stops, holds there)  | AUTO.LOITER  |
| resume  | AUTO (goes on at its current item) | AUTO.MISSION |
| rtl     | RTL                          | AUTO.RTL     |
| land    | LAND (where it is)           | AUTO.LAND    |
| abort   | RTL, every drone             | AUTO.RTL     |

Each result is an `operator_command` event (`command`, `vehicle`, `acked`, `detail`, `mode`,
`source`, and the request `id` and `of` (how many results the request gets) for a request
that came over Zenoh), so whoever asked learns the outcome on `hazmat/{incident}/events`.
Commands go only to drones the run has started (before that the launch owns them) and that
are armed; rtl, land and abort mark the drone aborted (no drop is expected of it any more),
resume clears that.

A mode change resets what the mission set: ArduCopter re-enters AUTO at WPNAV_SPEED (the
mission's DO_CHANGE_SPEED is behind it; on SITL 11.54 m/s before a hold, 10.00 after), so
resume sends the plan's cruise speed again (DO_CHANGE_SPEED, acknowledged) on ArduPilot and
PX4 alike; nothing else the mission sets is reset by entering AUTO. An acknowledged hold
marks the drone held (`DroneMachine.held`, HELD on the console) until another command.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from gcs.core.module import DroneTrack, RunModule
from gcs.mavlink.autopilot import Autopilot, ModeError, custom_mode_of, set_mode_params
from gcs.mavlink.commands import (
    MAV_CMD_DO_SET_MODE,
    CommandError,
    change_speed,
    command_long,
    result_name,
)
from protocol.ground import OPERATOR_COMMANDS, OperatorCommand

MODES: dict[Autopilot, dict[str, str]] = {
    # BRAKE, not LOITER: LOITER follows the pilot's throttle stick, and with no pilot (or
    # SITL's resting stick) an ArduCopter descends in it to the ground (seen on SITL).
    Autopilot.ARDUPILOT: {"hold": "BRAKE", "resume": "AUTO", "rtl": "RTL", "land": "LAND",
                          "abort": "RTL"},
    Autopilot.PX4: {"hold": "AUTO.LOITER", "resume": "AUTO.MISSION", "rtl": "AUTO.RTL",
                    "land": "AUTO.LAND", "abort": "AUTO.RTL"},
}
# Every drone answers, or is named as not answering, within ANSWER_S of vehicle time (3 s at
# 1x): ATTEMPTS sends of the COMMAND_LONG, ACK_WINDOW_S apart (the command protocol's
# resend on no ACK, confirmation counting up), then what is left to see the new mode in a
# HEARTBEAT (an ACK lost on a lossy link). The floors are a busy machine's scheduling.
ACK_WINDOW_S = 0.8
MIN_ATTEMPT_WALL_S = 0.3
ATTEMPTS = 3
ANSWER_S = 2.9
MIN_ANSWER_WALL_S = 2.4
MAX_PARALLEL = 64  # drones commanded at once (threads); a fleet of 250 in four waves at most
STALE_COMMAND_S = 60.0  # a command sent longer ago (sender's wall clock) is refused
ENDS_MISSION = frozenset({"rtl", "land", "abort"})


class OperatorCommands(RunModule):
    def __init__(self, ctx: Any) -> None:
        super().__init__(ctx)
        ctx.operator = self
        self._lock = threading.Lock()
        self._seen_ids: set[str] = set()
        self._queue: queue.Queue[tuple[str, str | None, dict[str, Any]] | None] = queue.Queue()
        self._worker: threading.Thread | None = None
        self._bridge: Any = None
        self._keys: Any = None  # gcs.ui.console_keys.KeyReader while the console takes keys
        self._keys_done = False  # the terminal was given back for good (Ctrl-C, the end)
        self.history: list[dict[str, Any]] = []

    # Entry points ------------------------------------------------------------------------
    def execute(self, command: str, vehicle: str | None = None, *, source: str = "api",
                request_id: str | None = None,
                vehicles: list[str] | tuple[str, ...] | None = None) -> list[dict[str, Any]]:
        """Send `command` to `vehicle` (a drone id), to `vehicles` (several) or to every drone
        (neither); wait for the acks. One result per drone: {"vehicle", "command", "acked",
        "detail", "mode"}; a drone that did not answer is named on the console too."""
        if command not in OPERATOR_COMMANDS:
            raise ValueError(f"command {command!r}: expected one of {', '.join(OPERATOR_COMMANDS)}")
        wanted = [vehicle] if vehicle is not None else list(vehicles or [])
        if command == "abort" and wanted:
            raise ValueError("abort sends every drone home: it takes no vehicle")
        drones = list(self.ctx.drones)
        by_name = {d.name: d for d in drones}
        wanted = list(dict.fromkeys(wanted))  # each drone once, in the order given
        targets = drones if not wanted else [by_name[n] for n in wanted if n in by_name]
        unknown = [n for n in wanted if n not in by_name]
        results = [self._result(n, command, False, f"no drone {n} in this run (drones: "
                                f"{', '.join(by_name) or 'none'})") for n in unknown[:20]]
        if not targets and not wanted:
            results = [self._result(None, command, False, "no drone in this run")]
        elif self.ctx.launch_t is None:
            results += [self._result(d.name, command, False, "the run has not started its "
                                     "drones yet") for d in targets]
        elif targets:
            with ThreadPoolExecutor(max_workers=min(len(targets), MAX_PARALLEL)) as pool:
                results += list(pool.map(lambda d: self._one(d, command), targets))
        extra: dict[str, Any] = {"source": source}
        if request_id is not None:
            extra.update(id=request_id, of=len(results))
        for r in results:
            self._log(r, extra)
        silent = not_answered(results)
        if len(results) > 1 and silent:
            self.ctx.console.info(f"gcs plan: {command}: {len(results) - len(silent)} of "
                                  f"{len(results)} drones acked; not acked: "
                                  f"{', '.join(silent)}")
        return results

    def submit(self, command: str, vehicle: str | None, *, source: str,
               request_id: str | None = None,
               vehicles: list[str] | tuple[str, ...] | None = None) -> None:
        """Queue a command for the worker thread (callers that must not block)."""
        self._ensure_worker()
        self._queue.put((command, vehicle, {"source": source, "request_id": request_id,
                                            "vehicles": vehicles}))

    def on_remote_command(self, cmd: OperatorCommand) -> None:
        """GroundBridge (a Zenoh thread): a valid command from `gcs command` or the like."""
        with self._lock:
            if cmd.id in self._seen_ids:
                return  # the same request again (a replay): done once
            self._seen_ids.add(cmd.id)
        age = time.time() - cmd.t
        if abs(age) > STALE_COMMAND_S:
            result = self._result(cmd.vehicle, cmd.command, False, f"refused: sent {age:.0f} s "
                                  f"ago by the sender's clock (more than {STALE_COMMAND_S:g} s)")
            self._log(result, {"source": "zenoh", "id": cmd.id, "of": 1})
            return
        self.submit(cmd.command, cmd.vehicle, source="zenoh", request_id=cmd.id,
                    vehicles=cmd.vehicles)

    # One drone -----------------------------------------------------------------------
    def _one(self, track: DroneTrack, command: str) -> dict[str, Any]:
        name = track.name
        state = track.vehicle.state()
        if state is None or state.lost:
            return self._result(name, command, False, "no link to the vehicle")
        if not state.armed:
            return self._result(name, command, False, "disarmed (on the ground): not "
                                "commanded")
        mode = MODES.get(track.vehicle.autopilot, MODES[Autopilot.PX4])[command]
        try:
            acked, detail = self._set_mode(track, mode)
        except ModeError as exc:
            return self._result(name, command, False, str(exc))
        if acked:
            with track.lock:
                track.machine.held = command == "hold"
                if command in ENDS_MISSION and not track.machine.has_dropped:
                    track.machine.abort(in_air=state.in_air)
                elif command == "resume":
                    track.machine.aborted = False
            if command == "resume":
                detail += "; " + self._restore_speed(track)
        return self._result(name, command, acked, detail, mode=mode)

    def _restore_speed(self, track: DroneTrack) -> str:
        """The plan's cruise speed again after AUTO reset it; what happened, for the result."""
        speed = planned_cruise_mps(track)
        v = track.vehicle
        rate = max(v.clock_rate(), self.ctx.rate, 1e-3)
        try:
            ack = change_speed(v.link, v.sysid, v.compid, speed,
                               timeout=max(MIN_ATTEMPT_WALL_S, ACK_WINDOW_S / rate),
                               retries=ATTEMPTS - 1)
        except CommandError as exc:
            ack, why = None, str(exc)
        if ack is not None and ack.accepted:
            return f"speed {speed:g} m/s restored (DO_CHANGE_SPEED {result_name(ack.result)})"
        if ack is not None:
            why = f"DO_CHANGE_SPEED {result_name(ack.result)}"
        message = (f"{track.name}: resumed, but its speed was not restored to {speed:g} m/s "
                   f"({why}): it flies the autopilot's default")
        self.ctx.emit("warning", track.name, message=message)
        return f"speed not restored ({why})"

    def _set_mode(self, track: DroneTrack, mode: str) -> tuple[bool, str]:
        """DO_SET_MODE; acked by an ACCEPTED COMMAND_ACK or by the mode in a HEARTBEAT."""
        v = track.vehicle
        p1, p2, p3 = set_mode_params(v.autopilot, mode)
        want = custom_mode_of(v.autopilot, mode)
        rate = max(v.clock_rate(), self.ctx.rate, 1e-3)
        attempt_s, answer_s = answer_windows(rate)
        deadline = time.monotonic() + answer_s
        try:
            ack = command_long(v.link, v.sysid, v.compid, MAV_CMD_DO_SET_MODE, [p1, p2, p3],
                               timeout=attempt_s, retries=ATTEMPTS - 1)
        except CommandError:
            ack = None
        if ack is not None and ack.accepted:
            return True, f"{mode}: COMMAND_ACK {result_name(ack.result)}"
        # Every ACK lost (a lossy link, a busy machine): the mode in a HEARTBEAT says it.
        while True:
            state = v.state()
            seen = state is not None and state.custom_mode == want
            if seen or (ack is not None and not ack.accepted) or time.monotonic() >= deadline:
                break
            time.sleep(0.02)
        if seen:
            return True, f"{mode}: seen in HEARTBEAT"
        if ack is None:
            return False, f"{mode}: no COMMAND_ACK after {ATTEMPTS} attempts"
        why = ""
        if state is not None and state.last_statustext:
            why = f" (last STATUSTEXT: {state.last_statustext!r})"
        return False, f"{mode}: refused, {result_name(ack.result)}{why}"

    # Results and events --------------------------------------------------------------
    @staticmethod
    def _result(vehicle: str | None, command: str, acked: bool, detail: str, *,
                mode: str | None = None) -> dict[str, Any]:
        return {"vehicle": vehicle, "command": command, "acked": acked, "detail": detail,
                "mode": mode}

    def _log(self, result: dict[str, Any], extra: dict[str, Any]) -> None:
        with self._lock:
            self.history.append({"t": round(self.ctx.now(), 3), **result, **extra})
        fields = {k: v for k, v in result.items() if k != "vehicle" and v is not None}
        self.ctx.emit("operator_command", result["vehicle"], **fields, **extra)

    # The worker and the console keys -------------------------------------------------
    def _ensure_worker(self) -> None:
        with self._lock:
            if self._worker is None:
                self._worker = threading.Thread(target=self._work, name="gcs-operator",
                                                daemon=True)
                self._worker.start()

    def _work(self) -> None:
        while (item := self._queue.get()) is not None:
            command, vehicle, kw = item
            try:
                self.execute(command, vehicle, **kw)
            except Exception as exc:  # a bug must not end the worker: say it, go on
                self.ctx.emit("error", vehicle, message=f"operator {command}: "
                              f"{type(exc).__name__}: {exc}")

    def on_drone(self, track: DroneTrack) -> None:
        bridge = self.ctx.bridge
        if bridge is not None and bridge is not self._bridge:
            self._bridge = bridge
            bridge.set_command_handler(self.on_remote_command)

    def on_tick(self, t: float) -> None:
        if self._keys is not None or self._keys_done or self.ctx.launch_t is None:
            return
        if not self._takes_keys():
            self._keys_done = True
            return
        from gcs.ui.console_keys import KeyCommands, KeyReader

        with self._lock:  # against stop_keys on the main thread (Ctrl-C)
            if self._keys_done:
                return
            keys = KeyCommands([d.name for d in self.ctx.drones], self._key_command,
                               self.ctx.console.set_keys_help)
            self._keys = KeyReader(keys)
            self._keys.start()

    def _takes_keys(self) -> bool:
        return bool(self.ctx.console.live_mode and self.ctx.drones and sys.stdin.isatty())

    def _key_command(self, command: str, vehicle: str | None) -> None:
        self.submit(command, vehicle, source="console")

    def stop_keys(self) -> None:
        """Give the terminal back (cooked mode) for good, e.g. before asking a question."""
        with self._lock:
            self._keys_done = True
            keys, self._keys = self._keys, None
        if keys is not None:
            keys.stop()
            self.ctx.console.set_keys_help(None)

    def offer_abort(self, ask: Any = None) -> list[dict[str, Any]] | None:
        """Ctrl-C with drones in the air and a terminal: ask whether to abort (RTL all);
        default no. Returns the results of an abort, or None."""
        self.stop_keys()
        flying = [d.name for d in self.ctx.drones if d.machine.flying]
        if not flying or self.ctx.launch_t is None:
            return None
        if ask is None:
            if not sys.stdin.isatty():
                return None
            ask = _ask_terminal
        if not ask(f"Abort: send {', '.join(flying)} home (RTL) now? [y/N] "):
            print("gcs plan: not aborted; the drones go on as above", flush=True)
            return None
        results = self.execute("abort", None, source="ctrl-c")
        for r in results:
            print(f"  {describe_result(r)}", flush=True)
        return results

    def on_finish(self) -> None:
        with self._lock:
            history = list(self.history)
        if history:
            self.ctx.report.extra["operator_commands"] = history

    def close(self) -> None:
        self.stop_keys()
        if self._bridge is not None:
            self._bridge.set_command_handler(None)
        if self._worker is not None:
            self._queue.put(None)
            self._worker.join(timeout=5.0)


def answer_windows(rate: float) -> tuple[float, float]:
    """(wall seconds of one attempt, wall seconds for the whole answer) at clock `rate`."""
    attempt_s = max(MIN_ATTEMPT_WALL_S, ACK_WINDOW_S / rate)
    return attempt_s, max(MIN_ANSWER_WALL_S, ANSWER_S / rate, ATTEMPTS * attempt_s)


def not_answered(results: list[dict[str, Any]]) -> list[str]:
    """The drones of `results` that did not acknowledge, by name."""
    return [str(r["vehicle"]) for r in results if not r.get("acked") and r.get("vehicle")]


def is_held(track: DroneTrack, mode: str | None) -> bool:
    """Held by the operator and still in the hold mode (a failsafe may have moved it on)."""
    hold = MODES.get(track.vehicle.autopilot, MODES[Autopilot.PX4])["hold"]
    return track.machine.held and mode == hold


def planned_cruise_mps(track: DroneTrack) -> float:
    """The speed the plan flies this drone at (its mission's DO_CHANGE_SPEED)."""
    return track.drop.cruise_speed_mps if track.drop is not None else track.agent.speed_mps


def describe_result(r: dict[str, Any]) -> str:
    """One line per drone, e.g. `drone-1: hold acked (LOITER: COMMAND_ACK MAV_RESULT_ACCEPTED)`."""
    state = "acked" if r.get("acked") else "NOT acked"
    return f"{r.get('vehicle') or '-'}: {r.get('command')} {state} ({r.get('detail', '')})"


def _ask_terminal(question: str) -> bool:
    try:
        answer = input(question)
    except (EOFError, KeyboardInterrupt):
        print(flush=True)
        return False
    return answer.strip().lower() in ("y", "yes")
