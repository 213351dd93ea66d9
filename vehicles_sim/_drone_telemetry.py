"""Telemetry of a simulated drone: which messages stream at what rate, and how each is built.

Like ArduCopter, nothing but HEARTBEAT streams until a GCS asks: REQUEST_DATA_STREAM sets
whole groups (ArduPilot's stream ids), MAV_CMD_SET_MESSAGE_INTERVAL sets single messages.
Rates are in vehicle time, so at 10x speedup a 4 Hz stream arrives at 40 Hz of wall time.
Every stream is capped at 50 Hz (an interval below 20 ms is raised to it), as ArduPilot's
SRn_ rates stop at 50 Hz, so no client can make a drone flood its links. Rates belong to
the drone, not to a client: they hold for every client connected, as on ArduPilot.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from protocol.mavlink import mavlink

if TYPE_CHECKING:
    from vehicles_sim.drone import SimDrone

M = mavlink
SYS_STATUS = M.MAVLINK_MSG_ID_SYS_STATUS
GPS_RAW_INT = M.MAVLINK_MSG_ID_GPS_RAW_INT
ATTITUDE = M.MAVLINK_MSG_ID_ATTITUDE
LOCAL_POSITION_NED = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GLOBAL_POSITION_INT = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
SERVO_OUTPUT_RAW = M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW
MISSION_CURRENT = M.MAVLINK_MSG_ID_MISSION_CURRENT
VFR_HUD = M.MAVLINK_MSG_ID_VFR_HUD
BATTERY_STATUS = M.MAVLINK_MSG_ID_BATTERY_STATUS
EXTENDED_SYS_STATE = M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
HOME_POSITION = M.MAVLINK_MSG_ID_HOME_POSITION
AUTOPILOT_VERSION = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
SYSTEM_TIME = M.MAVLINK_MSG_ID_SYSTEM_TIME
HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT

# ArduCopter's REQUEST_DATA_STREAM groups, reduced to the messages we simulate.
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS, MISSION_CURRENT, GPS_RAW_INT,
                                        EXTENDED_SYS_STATE),
    M.MAV_DATA_STREAM_RC_CHANNELS: (SERVO_OUTPUT_RAW,),
    M.MAV_DATA_STREAM_POSITION: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (BATTERY_STATUS, SYSTEM_TIME),
}
STREAMABLE = frozenset(m for group in STREAM_GROUPS.values() for m in group)

CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
)
FLIGHT_SW_VERSION = (4 << 24) | (7 << 16) | (0 << 8) | 0  # 4.7.0 dev
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY)


MAX_RATE_HZ = 50.0
MIN_INTERVAL_S = 1.0 / MAX_RATE_HZ
CATCH_UP_WALL_S = 0.5  # a stall of the process shorter than this loses no telemetry


class StreamScheduler:
    """Per-message intervals (vehicle seconds) and the next time each is due."""

    def __init__(self, catch_up_s: float = 1.0) -> None:
        self.catch_up_s = catch_up_s
        self._interval: dict[int, float] = {}
        self._due: dict[int, float] = {}

    def set_interval(self, msg_id: int, interval_s: float | None, now: float) -> None:
        """Stream `msg_id` every `interval_s` seconds (at least MIN_INTERVAL_S); None,
        <= 0 or NaN stops it."""
        if interval_s is None or not interval_s > 0:
            self._interval.pop(msg_id, None)
            self._due.pop(msg_id, None)
            return
        interval_s = max(interval_s, MIN_INTERVAL_S)
        self._interval[msg_id] = interval_s
        self._due[msg_id] = min(self._due.get(msg_id, now), now + interval_s)

    def interval(self, msg_id: int) -> float | None:
        return self._interval.get(msg_id)

    def next_due(self) -> float | None:
        return min(self._due.values(), default=None)

    def pop_due(self, now: float) -> list[int]:
        """Messages due at `now`, each rescheduled one interval on.

        A late loop catches up (one message per call, so the average rate holds under
        scheduling jitter); beyond `catch_up_s` of lag the schedule restarts from now.
        """
        out = []
        for msg_id, due in self._due.items():
            if due <= now:
                out.append(msg_id)
                step = self._interval[msg_id]
                nxt = due + step
                self._due[msg_id] = nxt if nxt > now - self.catch_up_s else now + step
        return out


def build(drone: SimDrone, msg_id: int):
    """The message `msg_id` describing the drone now, or None (e.g. home not yet set)."""
    fn = _BUILDERS.get(msg_id)
    return fn(drone) if fn is not None else None


def _sys_status(d: SimDrone):
    health = SENSORS if d.ekf_ok else SENSORS & ~M.MAV_SYS_STATUS_SENSOR_GPS
    if d.ekf_ok:
        health |= M.MAV_SYS_STATUS_PREARM_CHECK
    fence_present, fence_enabled, fence_health = d.fence.sys_status_bits()
    b = d.battery
    return d.mav.sys_status_encode(
        SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK | fence_present,
        SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK | fence_enabled,
        health | fence_health, 150, int(b.voltage_v * 1000), int(b.current_a * 100),
        int(b.remaining_pct), 0, 0, 0, 0, 0, 0)


def _gps_raw_int(d: SimDrone):
    lat, lon, alt = d.position_geodetic()
    fix = 3 if d.gps_fix else 1
    return d.mav.gps_raw_int_encode(
        d.time_usec(), fix, int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
        80 if d.gps_fix else 9999, 120 if d.gps_fix else 9999,
        int(d.kin.ground_speed() * 100), int(d.kin.heading_deg() * 100),
        12 if d.gps_fix else 0)


def _global_position_int(d: SimDrone):
    lat, lon, alt = d.position_geodetic()
    k = d.kin
    return d.mav.global_position_int_encode(
        d.time_boot_ms(), int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
        int(k.up * 1000), int(k.v_north * 100), int(k.v_east * 100), int(-k.v_up * 100),
        int(k.heading_deg() * 100))


def _local_position_ned(d: SimDrone):
    k = d.kin
    he, hn, _ = d.home_enu
    return d.mav.local_position_ned_encode(
        d.time_boot_ms(), k.north - hn, k.east - he, -k.up, k.v_north, k.v_east, -k.v_up)


def _attitude(d: SimDrone):
    k = d.kin
    yaw = math.radians(k.heading_deg())
    if yaw > math.pi:
        yaw -= 2 * math.pi
    return d.mav.attitude_encode(d.time_boot_ms(), 0.0, 0.0, yaw, 0.0, 0.0, 0.0)


def _vfr_hud(d: SimDrone):
    k = d.kin
    _, _, alt = d.position_geodetic()
    throttle = 45 if d.armed and not d.landed else 0
    return d.mav.vfr_hud_encode(k.ground_speed(), k.ground_speed(), int(k.heading_deg()),
                                throttle, alt, k.v_up)


def _servo_output_raw(d: SimDrone):
    motor = 1500 if d.armed and not d.landed else (1100 if d.armed else 1000)
    s = d.servo_pwm
    return d.mav.servo_output_raw_encode(
        d.time_usec() & 0xFFFFFFFF, 0, motor, motor, motor, motor, s[5], s[6], s[7], s[8],
        s[9], s[10], s[11], s[12], s[13], s[14], s[15], s[16])


def _mission_current(d: SimDrone):
    seq, total, state = d.mission_progress()
    return d.mav.mission_current_encode(seq, total, state, 0)


def _battery_status(d: SimDrone):
    b = d.battery
    cells = [int(b.voltage_v * 1000)] + [0xFFFF] * 9
    return d.mav.battery_status_encode(
        0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 0x7FFF, cells,
        int(b.current_a * 100), int(b.consumed_mah), -1, int(b.remaining_pct))


def _extended_sys_state(d: SimDrone):
    return d.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, d.landed_state())


def _home_position(d: SimDrone):
    if not d.home_set:
        return None
    lat, lon, alt = d.home_geodetic()
    return d.mav.home_position_encode(int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                      0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                      d.time_usec())


def _autopilot_version(d: SimDrone):
    return d.mav.autopilot_version_encode(
        CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
        d.sysid)


def _system_time(d: SimDrone):
    return d.mav.system_time_encode(0, d.time_boot_ms())


def _heartbeat(d: SimDrone):
    return d.heartbeat()


_BUILDERS = {
    HEARTBEAT: _heartbeat,
    SYS_STATUS: _sys_status,
    GPS_RAW_INT: _gps_raw_int,
    GLOBAL_POSITION_INT: _global_position_int,
    LOCAL_POSITION_NED: _local_position_ned,
    ATTITUDE: _attitude,
    VFR_HUD: _vfr_hud,
    SERVO_OUTPUT_RAW: _servo_output_raw,
    MISSION_CURRENT: _mission_current,
    BATTERY_STATUS: _battery_status,
    EXTENDED_SYS_STATE: _extended_sys_state,
    HOME_POSITION: _home_position,
    AUTOPILOT_VERSION: _autopilot_version,
    SYSTEM_TIME: _system_time,
}
REQUESTABLE = frozenset(_BUILDERS)
