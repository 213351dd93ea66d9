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
from collections.abc import Callable
from typing import Protocol

from protocol.mavlink import mavlink
from vehicles_sim.copter.battery import Battery
from vehicles_sim.copter.flight import Kinematics
from vehicles_sim.copter.outbox import Outbox
from vehicles_sim.copter.position import Positioning
from vehicles_sim.copter.servos import Servos
from vehicles_sim.copter.state import GUIDED_LIKE, CopterState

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
WIND = M.MAVLINK_MSG_ID_WIND  # ardupilotmega.xml: the wind estimate

# ArduCopter's REQUEST_DATA_STREAM groups, reduced to the messages we simulate.
STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS, MISSION_CURRENT, GPS_RAW_INT,
                                        EXTENDED_SYS_STATE),
    M.MAV_DATA_STREAM_RC_CHANNELS: (SERVO_OUTPUT_RAW,),
    M.MAV_DATA_STREAM_POSITION: (GLOBAL_POSITION_INT, LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (BATTERY_STATUS, SYSTEM_TIME, WIND),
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


class FenceStatus(Protocol):
    def sys_status_bits(self) -> tuple[int, int, int]: ...


class MissionStatus(Protocol):
    def mission_current(self): ...


class Telemetry:
    """Builds each message describing the copter now, from the components that know."""

    def __init__(self, *, outbox: Outbox, state: CopterState, kin: Kinematics,
                 battery: Battery, fence: FenceStatus, position: Positioning,
                 servos: Servos, mission: MissionStatus, sysid: int,
                 wind: Callable[[], tuple[float, float]] = lambda: (0.0, 0.0)) -> None:
        self._mav = outbox.mav
        self._state = state
        self._kin = kin
        self._battery = battery
        self._fence = fence
        self._position = position
        self._servos = servos
        self._mission = mission
        self._sysid = sysid
        self._wind = wind
        self._builders = {
            HEARTBEAT: self.heartbeat,
            SYS_STATUS: self._sys_status,
            GPS_RAW_INT: self._gps_raw_int,
            GLOBAL_POSITION_INT: self._global_position_int,
            LOCAL_POSITION_NED: self._local_position_ned,
            ATTITUDE: self._attitude,
            VFR_HUD: self._vfr_hud,
            SERVO_OUTPUT_RAW: self._servo_output_raw,
            MISSION_CURRENT: self._mission.mission_current,
            BATTERY_STATUS: self._battery_status,
            EXTENDED_SYS_STATE: self._extended_sys_state,
            HOME_POSITION: self._home_position,
            AUTOPILOT_VERSION: self._autopilot_version,
            SYSTEM_TIME: self._system_time,
            WIND: self._wind_message,
        }

    def build(self, msg_id: int):
        """The message `msg_id` describing the drone now, or None (e.g. home not yet set)."""
        fn = self._builders.get(msg_id)
        return fn() if fn is not None else None

    def _wind_message(self):
        """ArduPilot's WIND: the direction the wind blows from (degrees) and its speed.
        The simulated estimate is the true wind, once the EKF runs (before: calm)."""
        east, north = self._wind() if self._state.ekf_ok else (0.0, 0.0)
        speed = math.hypot(east, north)
        direction = math.degrees(math.atan2(-east, -north)) % 360.0 if speed > 0 else 0.0
        return self._mav.wind_encode(direction, speed, 0.0)

    def time_boot_ms(self) -> int:
        return int(self._state.t * 1000.0) & 0xFFFFFFFF

    def time_usec(self) -> int:
        return int(self._state.t * 1e6)

    def heartbeat(self):
        s = self._state
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if s.mode in GUIDED_LIKE:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if s.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        status = M.MAV_STATE_ACTIVE if s.armed else M.MAV_STATE_STANDBY
        return self._mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                          base, s.mode, status)

    def landed_state(self) -> int:
        k = self._kin
        if self._state.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if k.target is not None and k.target[2] < 0:
            return M.MAV_LANDED_STATE_LANDING
        if k.v_up > 0.2 and k.up < 3.0:
            return M.MAV_LANDED_STATE_TAKEOFF
        return M.MAV_LANDED_STATE_IN_AIR

    def _sys_status(self):
        ekf_ok = self._state.ekf_ok
        health = SENSORS if ekf_ok else SENSORS & ~M.MAV_SYS_STATUS_SENSOR_GPS
        if ekf_ok:
            health |= M.MAV_SYS_STATUS_PREARM_CHECK
        fence_present, fence_enabled, fence_health = self._fence.sys_status_bits()
        b = self._battery
        return self._mav.sys_status_encode(
            SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK | fence_present,
            SENSORS | M.MAV_SYS_STATUS_PREARM_CHECK | fence_enabled,
            health | fence_health, 150, int(b.voltage_v * 1000), int(b.current_a * 100),
            int(b.remaining_pct),
            0, 0, 0, 0, 0, 0)

    def _gps_raw_int(self):
        fix_ok = self._state.gps_fix
        lat, lon, alt = self._position.position_geodetic() if fix_ok else (0.0, 0.0, 0.0)
        k = self._kin
        return self._mav.gps_raw_int_encode(
            self.time_usec(), 3 if fix_ok else 1, int(lat * 1e7), int(lon * 1e7),
            int(alt * 1000), 80 if fix_ok else 9999, 120 if fix_ok else 9999,
            int(k.ground_speed() * 100), int(k.heading_deg() * 100), 12 if fix_ok else 0)

    def _global_position_int(self):
        k = self._kin
        if not self._state.ekf_ok:
            # ArduPilot sends its cached Location, zeroed until the EKF has an origin
            # (GCS_MAVLINK::send_global_position_int ignores AP_AHRS::get_location failing):
            # lat 0, lon 0, alt 0, no velocity.
            return self._mav.global_position_int_encode(
                self.time_boot_ms(), 0, 0, 0, 0, 0, 0, 0, int(k.heading_deg() * 100))
        lat, lon, alt = self._position.position_geodetic()
        return self._mav.global_position_int_encode(
            self.time_boot_ms(), int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
            int(k.up * 1000), int(k.v_north * 100), int(k.v_east * 100), int(-k.v_up * 100),
            int(k.heading_deg() * 100))

    def _local_position_ned(self):
        k = self._kin
        he, hn, _ = self._state.home_enu
        return self._mav.local_position_ned_encode(
            self.time_boot_ms(), k.north - hn, k.east - he, -k.up, k.v_north, k.v_east,
            -k.v_up)

    def _attitude(self):
        yaw = math.radians(self._kin.heading_deg())
        if yaw > math.pi:
            yaw -= 2 * math.pi
        return self._mav.attitude_encode(self.time_boot_ms(), 0.0, 0.0, yaw, 0.0, 0.0, 0.0)

    def _vfr_hud(self):
        k = self._kin
        alt = self._position.position_geodetic()[2] if self._state.ekf_ok else 0.0
        throttle = 45 if self._state.armed and not self._state.landed else 0
        return self._mav.vfr_hud_encode(k.ground_speed(), k.ground_speed(),
                                        int(k.heading_deg()), throttle, alt, k.v_up)

    def _servo_output_raw(self):
        armed, landed = self._state.armed, self._state.landed
        motor = 1500 if armed and not landed else (1100 if armed else 1000)
        s = self._servos.pwm
        return self._mav.servo_output_raw_encode(
            self.time_usec() & 0xFFFFFFFF, 0, motor, motor, motor, motor, s[5], s[6], s[7],
            s[8], s[9], s[10], s[11], s[12], s[13], s[14], s[15], s[16])

    def _battery_status(self):
        b = self._battery
        cells = [int(b.voltage_v * 1000)] + [0xFFFF] * 9
        return self._mav.battery_status_encode(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 0x7FFF, cells,
            int(b.current_a * 100), int(b.consumed_mah), -1, int(b.remaining_pct))

    def _extended_sys_state(self):
        return self._mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED,
                                                   self.landed_state())

    def _home_position(self):
        if not self._state.home_set:
            return None
        lat, lon, alt = self._position.home_geodetic()
        return self._mav.home_position_encode(
            int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.time_usec())

    def _autopilot_version(self):
        return self._mav.autopilot_version_encode(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            self._sysid)

    def _system_time(self):
        return self._mav.system_time_encode(0, self.time_boot_ms())


REQUESTABLE = frozenset({
    HEARTBEAT, SYS_STATUS, GPS_RAW_INT, GLOBAL_POSITION_INT, LOCAL_POSITION_NED, ATTITUDE,
    VFR_HUD, SERVO_OUTPUT_RAW, MISSION_CURRENT, BATTERY_STATUS, EXTENDED_SYS_STATE,
    HOME_POSITION, AUTOPILOT_VERSION, SYSTEM_TIME, WIND,
})
