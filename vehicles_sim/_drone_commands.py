"""Commands, parameters, stream requests and small services of the simulated copter.

Every COMMAND_LONG / COMMAND_INT is answered by COMMAND_ACK with ArduCopter's result:
ACCEPTED, FAILED (a precondition does not hold: not armed, no position, wrong mode), DENIED
(MISSION_START with p1/p2 not 0, DO_REPOSITION outside GUIDED, NaN or inf in a parameter
that must be an integer) or UNSUPPORTED (a command we do not implement). SET_MODE is
acknowledged with COMMAND_ACK command = 11, as ArduPilot does.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from protocol.mavlink import mavlink
from vehicles_sim import _drone_telemetry as telemetry

if TYPE_CHECKING:
    from vehicles_sim.drone import SimDrone

M = mavlink
ACCEPTED = M.MAV_RESULT_ACCEPTED
DENIED = M.MAV_RESULT_DENIED
FAILED = M.MAV_RESULT_FAILED
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
FORCE_MAGIC = 21196
FIRST_FREE_SERVO = 5  # outputs 1-4 drive the motors


def handle(d: SimDrone, msg) -> None:
    fn = _HANDLERS.get(msg.get_type())
    if fn is not None:
        fn(d, msg)


def _ack(d: SimDrone, msg, command: int, result: int) -> None:
    d.emit(d.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(),
                                    msg.get_srcComponent()))


def _command_long(d: SimDrone, msg) -> None:
    if msg.target_component not in (0, 1):
        return
    params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
              msg.param7]
    _run_and_ack(d, msg, params, M.MAV_FRAME_GLOBAL_RELATIVE_ALT)


def _command_int(d: SimDrone, msg) -> None:
    if msg.target_component not in (0, 1):
        return
    params = [msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z]
    _run_and_ack(d, msg, params, msg.frame)


def _run_and_ack(d: SimDrone, msg, params: list[float], frame: int) -> None:
    try:
        result = run_command(d, msg.command, params, frame)
    except (ValueError, OverflowError):
        # NaN or inf where an integer belongs (arm's force code, a servo channel, ...):
        # refused before any state changes, and still answered like every command.
        result = DENIED
    _ack(d, msg, msg.command, result)
    if result == ACCEPTED:
        _after_ack(d, msg.command, params)


def _after_ack(d: SimDrone, command: int, params: list[float]) -> None:
    """Messages a command asked for go out after its ACK, as on ArduPilot."""
    msg_id = None
    if command == M.MAV_CMD_REQUEST_MESSAGE:
        msg_id = int(params[0])
    elif command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES and params[0] == 1:
        msg_id = telemetry.AUTOPILOT_VERSION
    elif command == M.MAV_CMD_GET_HOME_POSITION:
        msg_id = telemetry.HOME_POSITION
    if msg_id is not None and msg_id in telemetry.REQUESTABLE:
        d.emit(telemetry.build(d, msg_id))


def run_command(d: SimDrone, command: int, p: list[float], frame: int) -> int:
    fn = _COMMANDS.get(command)
    if fn is None:
        return UNSUPPORTED
    return fn(d, p, frame)


# Commands ---------------------------------------------------------------------------
def _arm_disarm(d: SimDrone, p: list[float], frame: int) -> int:
    force = int(p[1]) == FORCE_MAGIC
    if p[0] == 1:
        ok, reason = d.arm(force)
        if not ok:
            d.statustext(reason, M.MAV_SEVERITY_CRITICAL)
        return ACCEPTED if ok else FAILED
    if p[0] == 0:
        return ACCEPTED if d.disarm("command", force) else FAILED
    return DENIED


def _do_set_mode(d: SimDrone, p: list[float], frame: int) -> int:
    if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return DENIED
    return ACCEPTED if d.set_mode(int(p[1])) else FAILED


def _takeoff(d: SimDrone, p: list[float], frame: int) -> int:
    alt = p[6]
    if d.mode != GUIDED_MODE or not d.armed or not d.landed or not alt > 0:
        return FAILED
    k = d.kin
    k.target = (k.east, k.north, float(alt))
    return ACCEPTED


def _mission_start(d: SimDrone, p: list[float], frame: int) -> int:
    if p[0] != 0 or p[1] != 0:
        return DENIED
    if d.mode == AUTO_MODE:
        if not d.auto.running:
            d.auto.start(d.now())
        return ACCEPTED
    return ACCEPTED if d.set_mode(AUTO_MODE) else FAILED


def _set_mission_current(d: SimDrone, p: list[float], frame: int) -> int:
    return ACCEPTED if d.auto.set_current(int(p[0]), d.now()) else FAILED


def _rtl(d: SimDrone, p: list[float], frame: int) -> int:
    return ACCEPTED if d.set_mode(RTL_MODE) else FAILED


def _land(d: SimDrone, p: list[float], frame: int) -> int:
    return ACCEPTED if d.set_mode(LAND_MODE) else FAILED


def change_speed(d: SimDrone, speed_type: float, speed: float) -> bool:
    """DO_CHANGE_SPEED: type 0/1 horizontal, 2 climb, 3 descent; speed <= 0 changes nothing."""
    if not speed > 0:
        return False
    k = d.kin
    kind = int(speed_type)
    flight = d.scenario.flight
    if kind == M.SPEED_TYPE_CLIMB_SPEED:
        k.climb_mps = min(speed, flight.climb_mps)
    elif kind == M.SPEED_TYPE_DESCENT_SPEED:
        k.descent_mps = min(speed, flight.descent_mps)
    else:
        k.set_speed(speed)
    return True


def _change_speed(d: SimDrone, p: list[float], frame: int) -> int:
    return ACCEPTED if change_speed(d, p[0], p[1]) else FAILED


def _reposition(d: SimDrone, p: list[float], frame: int) -> int:
    if d.mode != GUIDED_MODE:
        if not int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
            return DENIED
        if not d.set_mode(GUIDED_MODE):
            return FAILED
    if not d.armed or d.landed:
        return FAILED
    lat, lon, alt = p[4], p[5], p[6]
    if not (math.isfinite(lat) and math.isfinite(lon)) or (lat == 0 and lon == 0):
        target = d.kin.east, d.kin.north
    elif abs(lat) > 90 or abs(lon) > 180:
        return DENIED
    else:
        target = d.location_enu(lat, lon, 0.0, True)[:2]
    up = d.alt_to_up(alt, frame in _RELATIVE) if math.isfinite(alt) else d.kin.up
    if p[0] > 0:
        d.kin.set_speed(p[0])
    d.kin.target = (target[0], target[1], up)
    return ACCEPTED


def _gripper(d: SimDrone, p: list[float], frame: int) -> int:
    if not d.gripper.enabled:
        return FAILED
    action = int(p[1])
    if action not in (M.GRIPPER_ACTION_RELEASE, M.GRIPPER_ACTION_GRAB):
        return DENIED
    d.gripper_action(action == M.GRIPPER_ACTION_RELEASE)
    return ACCEPTED


def set_servo(d: SimDrone, channel: int, pwm: int) -> bool:
    """DO_SET_SERVO: only outputs with no function (ArduPilot refuses motors and gripper)."""
    name = f"SERVO{channel}_FUNCTION"
    in_use = d.params.index_of(name) is not None and d.params.get(name) != 0
    if not FIRST_FREE_SERVO <= channel <= 16 or in_use:
        d.statustext(f"ServoRelayEvent: Channel {channel} is already in use")
        return False
    d.servo_pwm[channel] = max(0, min(int(pwm), 65535))
    return True


def _set_servo(d: SimDrone, p: list[float], frame: int) -> int:
    return ACCEPTED if set_servo(d, int(p[0]), int(p[1])) else FAILED


def _set_home(d: SimDrone, p: list[float], frame: int) -> int:
    if not d.ekf_ok:
        return FAILED
    if p[0] == 1:
        e, n = d.kin.east, d.kin.north
    elif abs(p[4]) <= 90 and abs(p[5]) <= 180:
        e, n, _ = d.location_enu(p[4], p[5], 0.0, True)
    else:
        return DENIED
    d.home_enu = (e, n, 0.0)
    d.emit(telemetry.build(d, telemetry.HOME_POSITION))
    return ACCEPTED


def _request_message(d: SimDrone, p: list[float], frame: int) -> int:
    return ACCEPTED if int(p[0]) in telemetry.REQUESTABLE else FAILED


def _autopilot_capabilities(d: SimDrone, p: list[float], frame: int) -> int:
    return ACCEPTED


# SET_MESSAGE_INTERVAL with 0 asks for "the default rate". ArduPilot takes it from the
# message's SRn_* stream group; ours are the rates of a GCS link asking ~4 Hz of position,
# attitude and HUD and 2 Hz of status (MAVProxy's usual request), 1 Hz for anything else.
DEFAULT_INTERVAL_S = {
    telemetry.GLOBAL_POSITION_INT: 0.25, telemetry.LOCAL_POSITION_NED: 0.25,
    telemetry.ATTITUDE: 0.25, telemetry.VFR_HUD: 0.25,
    telemetry.SYS_STATUS: 0.5, telemetry.GPS_RAW_INT: 0.5, telemetry.MISSION_CURRENT: 0.5,
    telemetry.EXTENDED_SYS_STATE: 0.5, telemetry.SERVO_OUTPUT_RAW: 0.5,
    telemetry.BATTERY_STATUS: 0.5, telemetry.SYSTEM_TIME: 0.5,
}
FALLBACK_INTERVAL_S = 1.0
MAX_INTERVAL_US = 60_000_000  # ArduPilot caps a requested interval at 60 s


def _set_message_interval(d: SimDrone, p: list[float], frame: int) -> int:
    """p2 in microseconds: -1 stops the stream, 0 restores its default rate (MAVLink spec)."""
    msg_id, interval_us = int(p[0]), p[1]
    if msg_id not in telemetry.REQUESTABLE or msg_id == telemetry.HEARTBEAT:
        return FAILED
    if interval_us == -1:
        interval_s = None
    elif interval_us == 0:
        interval_s = DEFAULT_INTERVAL_S.get(msg_id, FALLBACK_INTERVAL_S)
    elif math.isfinite(interval_us) and interval_us > 0:
        interval_s = min(interval_us, MAX_INTERVAL_US) / 1e6
    else:
        return DENIED  # other negatives, NaN, inf: no meaning in the spec
    d.streams.set_interval(msg_id, interval_s, d.now())
    return ACCEPTED


def _get_message_interval(d: SimDrone, p: list[float], frame: int) -> int:
    msg_id = int(p[0])
    if msg_id == telemetry.HEARTBEAT:
        interval_us = 1_000_000
    else:
        interval = d.streams.interval(msg_id)
        interval_us = int(interval * 1e6) if interval else -1
    d.emit(d.mav.message_interval_encode(msg_id, interval_us))
    return ACCEPTED


# Other messages -----------------------------------------------------------------------
def _set_mode_message(d: SimDrone, msg) -> None:
    ok = bool(msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and d.set_mode(
        msg.custom_mode)
    _ack(d, msg, M.MAVLINK_MSG_ID_SET_MODE, ACCEPTED if ok else FAILED)


def _request_data_stream(d: SimDrone, msg) -> None:
    if msg.target_component not in (0, 1):
        return
    groups = (telemetry.STREAM_GROUPS if msg.req_stream_id == M.MAV_DATA_STREAM_ALL
              else {msg.req_stream_id: telemetry.STREAM_GROUPS.get(msg.req_stream_id, ())})
    rate = min(msg.req_message_rate, telemetry.MAX_RATE_HZ) if msg.start_stop else 0
    for ids in groups.values():
        for msg_id in ids:
            d.streams.set_interval(msg_id, 1.0 / rate if rate > 0 else None, d.now())


def _param_value(d: SimDrone, index: int) -> None:
    p = d.params.at(index)
    if p is not None:
        d.emit(d.mav.param_value_encode(p.name.encode(), p.value, p.ptype, len(d.params),
                                        index))


def _param_request_list(d: SimDrone, msg) -> None:
    for i in range(len(d.params)):
        _param_value(d, i)


def _param_request_read(d: SimDrone, msg) -> None:
    index = msg.param_index
    if index < 0:
        index = d.params.index_of(_param_name(msg.param_id))
    if index is not None:
        _param_value(d, index)


def _param_set(d: SimDrone, msg) -> None:
    name = _param_name(msg.param_id)
    p = d.params.set(name, msg.param_value)
    if p is None:
        return  # ArduPilot ignores unknown names
    if name == "WPNAV_SPEED" and d.mode in (AUTO_MODE, GUIDED_MODE):
        d.kin.set_speed(p.value / 100.0)
    _param_value(d, d.params.index_of(name))


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.rstrip("\x00")


def _ping(d: SimDrone, msg) -> None:
    if msg.target_system == 0:
        d.emit(d.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                 msg.get_srcComponent()))


def _timesync(d: SimDrone, msg) -> None:
    if msg.tc1 == 0:
        d.emit(d.mav.timesync_encode(int(d.now() * 1e9), msg.ts1))


def _position_target(d: SimDrone, msg) -> None:
    if d.mode != GUIDED_MODE or not d.armed or d.landed:
        return
    if msg.type_mask & 0x7 == 0x7:
        return  # no position in this target: velocity control is not simulated
    if not (abs(msg.lat_int) <= 900_000_000 and abs(msg.lon_int) <= 1_800_000_000):
        return
    if not math.isfinite(msg.alt):
        return
    relative = msg.coordinate_frame in _RELATIVE
    d.kin.target = d.location_enu(msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt, relative)


def _mission_set_current(d: SimDrone, msg) -> None:
    if d.auto.set_current(msg.seq, d.now()):
        return
    d.send_mission_current()


GUIDED_MODE, AUTO_MODE, RTL_MODE, LAND_MODE = 4, 3, 6, 9
_RELATIVE = frozenset({M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                       M.MAV_FRAME_GLOBAL_TERRAIN_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT})

_COMMANDS = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    M.MAV_CMD_DO_SET_MODE: _do_set_mode,
    M.MAV_CMD_NAV_TAKEOFF: _takeoff,
    M.MAV_CMD_MISSION_START: _mission_start,
    M.MAV_CMD_DO_SET_MISSION_CURRENT: _set_mission_current,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    M.MAV_CMD_NAV_LAND: _land,
    M.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    M.MAV_CMD_DO_REPOSITION: _reposition,
    M.MAV_CMD_DO_GRIPPER: _gripper,
    M.MAV_CMD_DO_SET_SERVO: _set_servo,
    M.MAV_CMD_DO_SET_HOME: _set_home,
    M.MAV_CMD_REQUEST_MESSAGE: _request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _autopilot_capabilities,
    M.MAV_CMD_GET_HOME_POSITION: _autopilot_capabilities,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
}

_HANDLERS = {
    "COMMAND_LONG": _command_long,
    "COMMAND_INT": _command_int,
    "SET_MODE": _set_mode_message,
    "REQUEST_DATA_STREAM": _request_data_stream,
    "PARAM_REQUEST_LIST": _param_request_list,
    "PARAM_REQUEST_READ": _param_request_read,
    "PARAM_SET": _param_set,
    "PING": _ping,
    "TIMESYNC": _timesync,
    "SET_POSITION_TARGET_GLOBAL_INT": _position_target,
    "MISSION_SET_CURRENT": _mission_set_current,
}
