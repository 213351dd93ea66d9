"""Commands: COMMAND_LONG / COMMAND_INT with ACK wait and retries, and what is built on them.

Each command is addressed to one (sysid, compid) and its COMMAND_ACK is matched by command
and sender, so vehicles sharing a link never answer for each other. A retry resends the
command with `confirmation` incremented, as the spec asks. MAV_RESULT_IN_PROGRESS keeps the
command open (no resend) until a final ACK or `progress_timeout`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from gcs.mavlink.autopilot import Autopilot, custom_mode_of, rules, set_mode_params
from gcs.mavlink.link import MavLink, Message, mavlink
from gcs.mavlink.mission import (
    GRIPPER_GRAB,
    GRIPPER_RELEASE,
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_GRIPPER,
    SPEED_TYPE_GROUND,
    command_name,
)
from gcs.mavlink.vehicle_state import VehicleState

MAV_CMD_DO_SET_MODE = 176
MAV_CMD_MISSION_START = 300
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
COMMAND_RETRIES = 5  # on a healthy link; link.retries_for raises it on a measurably lossy one

# What the run needs, in Hz of vehicle time; position at 4 Hz or more (the drop position).
DEFAULT_STREAMS_HZ: dict[str, float] = {
    "GLOBAL_POSITION_INT": 10.0,
    "SYS_STATUS": 1.0,
    "BATTERY_STATUS": 1.0,
    "MISSION_CURRENT": 2.0,
    "EXTENDED_SYS_STATE": 1.0,
    "GPS_RAW_INT": 1.0,
    "SERVO_OUTPUT_RAW": 2.0,  # the gripper servo: drop evidence that survives a lossy link
}
# The wind estimate each autopilot streams (ardupilotmega.xml WIND; common.xml WIND_COV).
WIND_STREAMS_HZ: dict[Autopilot, dict[str, float]] = {
    Autopilot.ARDUPILOT: {"WIND": 1.0},
    Autopilot.PX4: {"WIND_COV": 1.0},
}
# REQUEST_DATA_STREAM groups for autopilots that refuse SET_MESSAGE_INTERVAL.
_FALLBACK_STREAMS = {
    "WIND": mavlink.MAV_DATA_STREAM_EXTRA3,
    "GLOBAL_POSITION_INT": mavlink.MAV_DATA_STREAM_POSITION,
    "SYS_STATUS": mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
    "GPS_RAW_INT": mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
    "MISSION_CURRENT": mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
    "BATTERY_STATUS": mavlink.MAV_DATA_STREAM_EXTRA3,
    "EXTENDED_SYS_STATE": mavlink.MAV_DATA_STREAM_EXTRA3,
    "SERVO_OUTPUT_RAW": mavlink.MAV_DATA_STREAM_RC_CHANNELS,
}


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT({result})"


class CommandError(RuntimeError):
    """A command that was refused or never answered; the message is one line."""

    def __init__(self, message: str, result: str | None = None) -> None:
        super().__init__(message)
        self.result = result  # MAV_RESULT name, or None when nothing answered


class CommandTimeout(CommandError):
    """No COMMAND_ACK arrived after every retry."""


@dataclass(frozen=True)
class CommandAck:
    sysid: int
    command: int
    result: int
    attempts: int
    progress: int | None = None  # the last IN_PROGRESS progress value seen
    in_progress_seen: bool = False
    result_param2: int = 0

    @property
    def accepted(self) -> bool:
        return self.result == mavlink.MAV_RESULT_ACCEPTED

    @property
    def name(self) -> str:
        return result_name(self.result)

    def check(self, what: str | None = None) -> CommandAck:
        """Self if accepted, else CommandError naming the command and the result."""
        if not self.accepted:
            label = what or command_name(self.command)
            raise CommandError(f"vehicle {self.sysid} refused {label}: {self.name}",
                               result=self.name)
        return self


def _ack_matches(link: MavLink, command: int) -> Callable[[Message], bool]:
    def match(m: Message) -> bool:
        return m.command == command and getattr(m, "target_system", 0) in (0, link.source_system)
    return match


def _send_and_wait(link: MavLink, sysid: int, compid: int, command: int,
                   build: Callable[[int], Message], *,
                   timeout: float, retries: int | None, progress_timeout: float) -> CommandAck:
    """Send build(attempt) until a final COMMAND_ACK for `command` arrives."""
    if retries is None:
        retries = link.retries_for(sysid, COMMAND_RETRIES)
    match = _ack_matches(link, command)
    progress: int | None = None
    in_progress = False
    with link.listen(sysid, compid, "COMMAND_ACK") as inbox:
        for attempt in range(retries + 1):
            link.send(build(attempt))
            deadline = time.monotonic() + timeout
            while True:
                ack = inbox.get_until(deadline, match)
                if ack is None:
                    break
                if ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                    # Still running: no resend, the final ACK may take a while.
                    in_progress = True
                    progress = int(ack.progress)
                    deadline = time.monotonic() + progress_timeout
                    continue
                return CommandAck(sysid, command, int(ack.result), attempt + 1, progress,
                                  in_progress, int(getattr(ack, "result_param2", 0)))
            if in_progress:
                break  # in progress but never finished: resending would start it again
    how = "no final COMMAND_ACK after IN_PROGRESS" if in_progress else "no COMMAND_ACK"
    raise CommandTimeout(f"vehicle {sysid}: {how} for {command_name(command)} "
                         f"after {retries + 1} attempts")


def command_long(link: MavLink, sysid: int, compid: int, command: int,
                 params: Sequence[float] = (), *, timeout: float = 1.0, retries: int | None = None,
                 progress_timeout: float = 10.0) -> CommandAck:
    """COMMAND_LONG with up to 7 params; the ACK (any result) or CommandTimeout."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    if len(p) != 7:
        raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")

    def build(attempt: int) -> Message:
        return mavlink.MAVLink_command_long_message(sysid, compid, command, min(attempt, 255),
                                                    *p)

    return _send_and_wait(link, sysid, compid, command, build, timeout=timeout,
                          retries=retries, progress_timeout=progress_timeout)


def command_int(link: MavLink, sysid: int, compid: int, command: int,
                params: Sequence[float] = (), *, frame: int = mavlink.MAV_FRAME_GLOBAL,
                x: int = 0, y: int = 0, z: float = 0.0, timeout: float = 1.0,
                retries: int | None = None, progress_timeout: float = 10.0) -> CommandAck:
    """COMMAND_INT (params 1-4, x/y as degrees * 1e7); the ACK or CommandTimeout."""
    p = [float(v) for v in params] + [0.0] * (4 - len(params))
    if len(p) != 4:
        raise ValueError(f"COMMAND_INT takes at most 4 params, got {len(params)}")

    def build(_attempt: int) -> Message:
        return mavlink.MAVLink_command_int_message(sysid, compid, frame, command, 0, 0,
                                                   *p, x, y, z)

    return _send_and_wait(link, sysid, compid, command, build, timeout=timeout,
                          retries=retries, progress_timeout=progress_timeout)


def change_speed(link: MavLink, sysid: int, compid: int, speed_mps: float, *,
                 timeout: float = 1.0, retries: int | None = None) -> CommandAck:
    """MAV_CMD_DO_CHANGE_SPEED (ground speed, throttle unchanged), as the mission's own item.

    Both autopilots take it in flight: ArduCopter in AUTO and GUIDED, PX4's navigator
    (which answers it ACCEPTED whatever it did)."""
    return command_long(link, sysid, compid, MAV_CMD_DO_CHANGE_SPEED,
                        [SPEED_TYPE_GROUND, speed_mps, -1.0], timeout=timeout, retries=retries)


# Telemetry streams ---------------------------------------------------------------------

def request_message(link: MavLink, sysid: int, compid: int, message_id: int, *,
                    timeout: float = 1.0, retries: int | None = None) -> CommandAck:
    """MAV_CMD_REQUEST_MESSAGE: ask for one message once (e.g. HOME_POSITION)."""
    return command_long(link, sysid, compid, MAV_CMD_REQUEST_MESSAGE, [message_id],
                        timeout=timeout, retries=retries)


def request_streams(link: MavLink, sysid: int, compid: int,
                    rates_hz: Mapping[str, float] | None = None, *, timeout: float = 1.0,
                    retries: int | None = None, home_position: bool = True) -> dict[str, str]:
    """Ask for the run's telemetry; what each request got, by message name.

    SET_MESSAGE_INTERVAL per message; where that is refused or unanswered, the matching
    REQUEST_DATA_STREAM group instead ("fallback"). HOME_POSITION via REQUEST_MESSAGE.
    """
    rates = dict(DEFAULT_STREAMS_HZ if rates_hz is None else rates_hz)
    outcome: dict[str, str] = {}
    fallback: dict[int, float] = {}
    for name, hz in rates.items():
        msg_id = _message_id(name)
        interval_us = -1 if hz <= 0 else round(1e6 / hz)
        try:
            ack = command_long(link, sysid, compid, MAV_CMD_SET_MESSAGE_INTERVAL,
                               [msg_id, interval_us], timeout=timeout, retries=retries)
            result = ack.name
        except CommandTimeout:
            result = "NO_ACK"
        if result == "MAV_RESULT_ACCEPTED":
            outcome[name] = "accepted"
        elif name in _FALLBACK_STREAMS and hz > 0:
            group = _FALLBACK_STREAMS[name]
            fallback[group] = max(fallback.get(group, 0.0), hz)
            outcome[name] = f"fallback ({result})"
        else:
            outcome[name] = f"refused ({result})"
    for group, hz in fallback.items():
        link.send(mavlink.MAVLink_request_data_stream_message(sysid, compid, group,
                                                              max(1, round(hz)), 1))
    if home_position:
        try:
            ack = request_message(link, sysid, compid, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
                                  timeout=timeout, retries=retries)
            outcome["HOME_POSITION"] = "accepted" if ack.accepted else f"refused ({ack.name})"
        except CommandTimeout:
            outcome["HOME_POSITION"] = "refused (NO_ACK)"
    return outcome


HOME_WAIT_S = 10.0  # wall seconds for a vehicle to tell its home altitude


def home_position(link: MavLink, vehicle: VehicleState, *, wait_s: float = HOME_WAIT_S,
                  position_after_s: float | None = None) -> tuple[float, float, float]:
    """The vehicle's own home (lat, lon degrees, alt AMSL m), waiting at most `wait_s`
    (wall) for it.

    HOME_POSITION first (re-requested about once a second of vehicle time, as a lossy link
    can eat it); once `position_after_s` has passed without one, GLOBAL_POSITION_INT's
    position with alt - relative_alt (the same altitude by definition; a vehicle that has
    not taken off stands at its home). CommandError (one line) when neither comes.
    """
    sysid, compid = vehicle.sysid, vehicle.compid
    start = time.monotonic()
    deadline = start + wait_s
    if position_after_s is None:
        position_after_s = wait_s / 3.0
    next_request = start
    while True:
        state = link.vehicle(sysid, compid)
        if state.home is not None:
            return (state.home.lat, state.home.lon, state.home.alt_amsl_m)
        now = time.monotonic()
        if state.position is not None and now - start >= position_after_s:
            p = state.position
            return (p.lat, p.lon, p.alt_amsl_m - p.relative_alt_m)
        if now >= deadline:
            raise CommandError(f"vehicle {sysid}: no HOME_POSITION or GLOBAL_POSITION_INT "
                               f"within {wait_s:g} s, so its home altitude (for the AMSL "
                               "take-off altitude) is unknown")
        if now >= next_request:
            link.send(mavlink.MAVLink_command_long_message(
                sysid, compid, MAV_CMD_REQUEST_MESSAGE, 0,
                float(mavlink.MAVLINK_MSG_ID_HOME_POSITION), 0, 0, 0, 0, 0, 0))
            next_request = now + max(0.1, 1.0 / link.clock_rate(sysid))
        link.wait_for(sysid, ("HOME_POSITION", "GLOBAL_POSITION_INT"),
                      timeout=min(0.1, max(0.0, deadline - now)), compid=compid)


def _message_id(name: str) -> int:
    msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
    if msg_id is None:
        raise ValueError(f"unknown MAVLink message {name!r}")
    return int(msg_id)


# Modes, arming, mission start, gripper --------------------------------------------------

def set_mode(link: MavLink, vehicle: VehicleState, mode_name: str, *, timeout: float = 1.0,
             retries: int | None = None, confirm_s: float | None = 3.0,
             retry_until_s: float = 0.0) -> CommandAck:
    """MAV_CMD_DO_SET_MODE for the vehicle's autopilot; with confirm_s, wait until the
    HEARTBEAT reports the mode. Refusals are retried until `retry_until_s` (wall) has passed
    (ArduPilot refuses GUIDED until it has a position). CommandError if refused to the end
    or not confirmed."""
    p1, p2, p3 = set_mode_params(vehicle.autopilot, mode_name)

    def once() -> CommandAck:
        return command_long(link, vehicle.sysid, vehicle.compid, MAV_CMD_DO_SET_MODE,
                            [p1, p2, p3], timeout=timeout, retries=retries)

    ack = _until_accepted(link, vehicle, once, retry_until_s, f"mode {mode_name}")
    if confirm_s is not None:
        want = custom_mode_of(vehicle.autopilot, mode_name)
        if not _wait_state(link, vehicle, lambda v: v.custom_mode == want, confirm_s):
            raise CommandError(f"vehicle {vehicle.sysid} accepted mode {mode_name} but its "
                               f"HEARTBEAT does not show it after {confirm_s:g} s")
    return ack


def _until_accepted(link: MavLink, vehicle: VehicleState, once: Callable[[], CommandAck],
                    retry_until_s: float, what: str,
                    retry_interval_s: float | None = None) -> CommandAck:
    """Call `once` until its ACK is ACCEPTED or `retry_until_s` has passed."""
    deadline = time.monotonic() + retry_until_s
    interval = retry_interval_s
    if interval is None:  # about one second of vehicle time between attempts
        interval = max(0.05, 1.0 / link.clock_rate(vehicle.sysid))
    attempts = 0
    while True:
        attempts += 1
        try:
            ack = once()
        except CommandTimeout:
            if time.monotonic() + interval > deadline:
                raise
            continue  # a lossy link ate every try: the deadline decides, not one command
        if ack.accepted:
            return ack
        if time.monotonic() + interval > deadline:
            state = link.vehicle(vehicle.sysid, vehicle.compid)
            why = f" (last STATUSTEXT: {state.last_statustext!r})" if state.last_statustext else ""
            span = f" over {retry_until_s:g} s" if attempts > 1 else ""
            raise CommandError(f"vehicle {vehicle.sysid} refused {what} {attempts} time"
                               f"{'s' if attempts > 1 else ''}{span}: {ack.name}{why}",
                               result=ack.name)
        time.sleep(interval)


def _wait_state(link: MavLink, vehicle: VehicleState,
                predicate: Callable[[VehicleState], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while True:
        if predicate(link.vehicle(vehicle.sysid, vehicle.compid)):
            return True
        if time.monotonic() >= deadline:
            return False
        link.wait_for(vehicle.sysid, "HEARTBEAT", timeout=min(0.2, deadline - time.monotonic()),
                      compid=vehicle.compid)


def arm(link: MavLink, vehicle: VehicleState, *, retry_until_s: float = 60.0,
        retry_interval_s: float | None = None, timeout: float = 1.0,
        force: bool = False) -> CommandAck:
    """Arm, retrying refusals until `retry_until_s` (wall) has passed.

    ArduPilot refuses arming until its EKF uses GPS (about 41 s of vehicle time after boot),
    so a refusal is a reason to try again, not a failure, until the deadline.
    """
    p2 = 21196.0 if force else 0.0  # the magic number that skips pre-arm checks

    def once() -> CommandAck:
        return command_long(link, vehicle.sysid, vehicle.compid, MAV_CMD_COMPONENT_ARM_DISARM,
                            [1.0, p2], timeout=timeout)

    return _until_accepted(link, vehicle, once, retry_until_s, "arming", retry_interval_s)


def disarm(link: MavLink, vehicle: VehicleState, *, timeout: float = 1.0,
           force: bool = False) -> CommandAck:
    p2 = 21196.0 if force else 0.0
    return command_long(link, vehicle.sysid, vehicle.compid, MAV_CMD_COMPONENT_ARM_DISARM,
                        [0.0, p2], timeout=timeout).check("disarm")


def start_mission(link: MavLink, vehicle: VehicleState, *, arm_retry_until_s: float = 60.0,
                  timeout: float | None = None) -> CommandAck:
    """Start the uploaded mission the way the vehicle's autopilot needs.

    ArduPilot: GUIDED, arm (both retried until accepted: it refuses them until its EKF has
    a GPS position), then MISSION_START with p1 = p2 = 0 (it switches to AUTO); then the
    HEARTBEAT must show it armed in AUTO, or its position must show it climbing. ArduPilot
    disarms a vehicle that sits armed for 10 s of vehicle time (0.25 s of wall time at 40x),
    which a lost ACK on a lossy link can cost, so a start that does not hold is repeated
    until `arm_retry_until_s` has passed, but only as far as the vehicle's latest state
    calls for (see `_restart_step`): a vehicle already taking off in AUTO whose heartbeats
    were lost is never sent GUIDED again.
    PX4: MISSION_START alone switches to mission mode and arms.

    `timeout` per command attempt defaults to 1 s of vehicle time (at least 0.1 s of wall).
    """
    if timeout is None:
        timeout = max(0.1, min(1.0, 1.0 / link.clock_rate(vehicle.sysid)))
    if not rules(vehicle.autopilot).start_needs_guided_arm:
        return command_long(link, vehicle.sysid, vehicle.compid, MAV_CMD_MISSION_START,
                            [0.0, 0.0], timeout=timeout).check("MISSION_START")
    deadline = time.monotonic() + arm_retry_until_s
    auto = custom_mode_of(vehicle.autopilot, "AUTO")
    guided = custom_mode_of(vehicle.autopilot, "GUIDED")
    settle_s = max(0.3, 3.0 / link.clock_rate(vehicle.sysid))
    step = "guided"
    ack: CommandAck | None = None
    accepted_wall = 0.0
    while True:
        if step == "guided":
            left = max(0.0, deadline - time.monotonic())
            set_mode(link, vehicle, "GUIDED", timeout=timeout, retry_until_s=left)
            arm(link, vehicle, retry_until_s=max(0.0, deadline - time.monotonic()),
                timeout=timeout)
        if step in ("guided", "start"):
            ack = command_long(link, vehicle.sysid, vehicle.compid, MAV_CMD_MISSION_START,
                               [0.0, 0.0], timeout=timeout).check("MISSION_START")
            accepted_wall = time.monotonic()
        assert ack is not None

        def started(v: VehicleState, since: float = accepted_wall) -> bool:
            # Climbing counts unless a HEARTBEAT since the start says it is disarmed.
            fresh = v.last_heartbeat_wall >= since
            return (v.armed and v.custom_mode == auto) or (
                v.in_air and (v.armed or not fresh))

        if _wait_state(link, vehicle, started, settle_s):
            return ack
        state = link.vehicle(vehicle.sysid, vehicle.compid)
        if time.monotonic() >= deadline:
            raise CommandError(f"vehicle {vehicle.sysid} accepted MISSION_START but is "
                               f"{'armed' if state.armed else 'disarmed'} in {state.mode}, "
                               f"not armed in AUTO")
        step = _restart_step(state, accepted_wall, guided)


def _restart_step(state: VehicleState, accepted_wall: float, guided: int) -> str:
    """What to repeat of a start that has not shown armed-in-AUTO yet, from the latest state.

    "wait": nothing (no HEARTBEAT since MISSION_START was accepted, so the state is stale
    and the vehicle may well be taking off in AUTO; or it is armed in a mode other than
    GUIDED, which only the pilot or a failsafe chose);
    "start": MISSION_START again (still armed in GUIDED: the start did not take);
    "guided": the whole sequence (it disarmed on the ground, e.g. ArduPilot's auto-disarm).
    """
    if state.last_heartbeat_wall < accepted_wall:
        return "wait"
    if state.armed:
        return "start" if state.custom_mode == guided else "wait"
    return "wait" if state.in_air else "guided"


def gripper(link: MavLink, sysid: int, compid: int, *, release: bool = True, instance: int = 1,
            timeout: float = 1.0, retries: int | None = None, progress_timeout: float = 10.0
            ) -> CommandAck:
    """MAV_CMD_DO_GRIPPER (p1 instance, p2 0 release / 1 grab); CommandError if refused.

    PX4 answers IN_PROGRESS at once and ACCEPTED when the gripper has moved (3 s of vehicle
    time); with no gripper it does not answer at all (CommandTimeout).
    """
    action = GRIPPER_RELEASE if release else GRIPPER_GRAB
    ack = command_long(link, sysid, compid, MAV_CMD_DO_GRIPPER, [float(instance), action],
                       timeout=timeout, retries=retries, progress_timeout=progress_timeout)
    return ack.check("gripper release" if release else "gripper grab")
