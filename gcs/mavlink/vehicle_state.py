"""Plain dataclasses of what a vehicle reports over MAVLink.

`gcs.mavlink.link` keeps one `VehicleState` per autopilot component and hands out copies, so readers
never see a half-updated record.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

from gcs.mavlink.autopilot import Autopilot, mode_name

# MAV_LANDED_STATE (common.xml)
LANDED_STATE_ON_GROUND = 1
LANDED_STATE_IN_AIR = 2
LANDED_STATE_TAKEOFF = 3
AIRBORNE_ALT_M = 1.0  # above home: off the ground, whatever the landed state says


PITCH_270 = 25  # MAV_SENSOR_ROTATION_PITCH_270: a rangefinder looking down


def off_the_ground(landed_state: int | None, relative_alt_m: float | None) -> bool:
    """The one test of "in the air": the landed state, or the height above home."""
    return landed_state in (LANDED_STATE_IN_AIR, LANDED_STATE_TAKEOFF) or (
        relative_alt_m is not None and relative_alt_m > AIRBORNE_ALT_M)


@dataclass(frozen=True)
class Position:
    lat: float  # degrees WGS84
    lon: float
    alt_amsl_m: float
    relative_alt_m: float
    time_boot_ms: int


@dataclass
class VehicleState:
    sysid: int
    compid: int
    autopilot: Autopilot
    mav_type: int
    link_url: str = ""
    mode: str = ""
    custom_mode: int = 0
    base_mode: int = 0
    system_status: int = 0
    armed: bool = False
    mavlink2: bool = True
    position: Position | None = None
    ground_speed_mps: float | None = None
    heading_deg: float | None = None
    battery_pct: int | None = None
    battery_voltage_v: float | None = None
    gps_fix_type: int | None = None
    satellites: int | None = None
    home: Position | None = None
    landed_state: int | None = None  # MAV_LANDED_STATE, from EXTENDED_SYS_STATE
    mission_current: int | None = None
    mission_reached: int | None = None  # highest MISSION_ITEM_REACHED seq seen
    time_boot_ms: int | None = None  # latest vehicle time seen in any message
    clock_rate: float | None = None  # vehicle seconds per wall second (speedup), once known
    last_heartbeat_wall: float = 0.0  # time.monotonic() of the latest HEARTBEAT
    lost: bool = False
    heartbeat_age_s: float = 0.0  # filled in when a copy is handed out
    last_statustext: str = ""
    messages_received: int = 0
    loss_fraction: float = 0.0  # recent share of this vehicle's packets lost (sequence gaps)
    last_seq: int | None = None
    counts: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)  # implausible messages, by reason
    positions_before_fix: int = 0  # GLOBAL_POSITION_INT at 0, 0 before a fix: not positions
    # The vehicle's own wind estimate: ArduPilot's WIND (no variance), PX4's WIND_COV.
    wind_from_deg: float | None = None
    wind_mps: float | None = None
    wind_var_m2s2: float | None = None
    rangefinder_m: float | None = None  # DISTANCE_SENSOR facing down, where it has one

    @property
    def key(self) -> tuple[int, int]:
        return (self.sysid, self.compid)

    @property
    def in_air(self) -> bool:
        """Off the ground, by the landed state or the height above home (armed or not)."""
        rel = self.position.relative_alt_m if self.position is not None else None
        return off_the_ground(self.landed_state, rel)

    @property
    def flying(self) -> bool:
        """Armed and off the ground: a vehicle that would refuse a disarm."""
        return self.armed and self.in_air

    @property
    def vehicle_time_s(self) -> float | None:
        return None if self.time_boot_ms is None else self.time_boot_ms / 1000.0

    def snapshot(self, now_wall: float) -> VehicleState:
        return replace(
            self,
            heartbeat_age_s=max(0.0, now_wall - self.last_heartbeat_wall),
            counts=dict(self.counts),
            rejected=dict(self.rejected),
        )


LOSS_WINDOW = 200.0  # packets over which the loss estimate averages
MAV_MODE_FLAG_SAFETY_ARMED = 128


def apply_heartbeat(v: VehicleState, msg: Any, autopilot: Autopilot, v2: bool,
                    now: float) -> None:
    """Update `v` from one of its HEARTBEATs, received at `now` (monotonic)."""
    v.autopilot = autopilot
    v.mav_type = msg.type
    v.base_mode = msg.base_mode
    v.custom_mode = msg.custom_mode
    v.system_status = msg.system_status
    v.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
    v.mode = mode_name(autopilot, msg.custom_mode, msg.base_mode)
    v.mavlink2 = v2
    v.last_heartbeat_wall = now


def note_packet(v: VehicleState, msg: Any, mtype: str, clock: Any) -> None:
    """Count a packet, follow the sequence-gap loss estimate and the vehicle clock's rate
    (`clock`: the vehicle's gcs.mavlink.inbox.ClockEstimate)."""
    v.messages_received += 1
    seq = msg.get_seq()
    if v.last_seq is not None:
        missed = (seq - v.last_seq - 1) % 256
        if missed > 128:
            missed = 0  # reordered or restarted, not lost
        # Exponential average over about the last 200 packets.
        v.loss_fraction += (missed - v.loss_fraction * (missed + 1)) / LOSS_WINDOW
        v.loss_fraction = min(1.0, max(0.0, v.loss_fraction))
    v.last_seq = seq
    v.counts[mtype] = v.counts.get(mtype, 0) + 1
    boot_ms = getattr(msg, "time_boot_ms", None)
    if boot_ms is not None:
        v.time_boot_ms = int(boot_ms)
        rate = clock.update(time.monotonic(), int(boot_ms))
        if rate is not None:
            v.clock_rate = rate


def apply_telemetry(v: VehicleState, msg: Any, mtype: str) -> None:
    """Update `v` from one (already checked) message of its vehicle."""
    if mtype == "GLOBAL_POSITION_INT":
        v.position = Position(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0,
                              msg.relative_alt / 1000.0, int(msg.time_boot_ms))
        v.ground_speed_mps = (msg.vx**2 + msg.vy**2) ** 0.5 / 100.0
        if msg.hdg != 65535:
            v.heading_deg = msg.hdg / 100.0
    elif mtype == "SYS_STATUS":
        if msg.battery_remaining >= 0:
            v.battery_pct = int(msg.battery_remaining)
        if msg.voltage_battery != 65535:
            v.battery_voltage_v = msg.voltage_battery / 1000.0
    elif mtype == "BATTERY_STATUS":
        if msg.battery_remaining >= 0:
            v.battery_pct = int(msg.battery_remaining)
    elif mtype == "GPS_RAW_INT":
        v.gps_fix_type = int(msg.fix_type)
        v.satellites = int(msg.satellites_visible)
    elif mtype == "VFR_HUD":
        v.ground_speed_mps = float(msg.groundspeed)
    elif mtype == "HOME_POSITION":
        v.home = Position(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0,
                          0.0, v.time_boot_ms or 0)
    elif mtype == "EXTENDED_SYS_STATE":
        v.landed_state = int(msg.landed_state)
    elif mtype == "MISSION_CURRENT":
        v.mission_current = int(msg.seq)
    elif mtype == "MISSION_ITEM_REACHED":
        v.mission_reached = max(int(msg.seq), v.mission_reached or -1)
    elif mtype == "STATUSTEXT":
        v.last_statustext = statustext(msg)
    elif mtype == "WIND":  # direction: where the wind blows from, degrees
        v.wind_from_deg, v.wind_mps = float(msg.direction) % 360.0, float(msg.speed)
    elif mtype == "WIND_COV":  # wind_x / wind_y: the air's velocity north / east (NED)
        north, east = float(msg.wind_x), float(msg.wind_y)
        if math.isfinite(north) and math.isfinite(east):
            v.wind_mps = math.hypot(north, east)
            v.wind_from_deg = math.degrees(math.atan2(-east, -north)) % 360.0
        var = float(msg.var_horiz)
        v.wind_var_m2s2 = var if math.isfinite(var) else None
    elif mtype == "DISTANCE_SENSOR" and int(msg.orientation) == PITCH_270:
        v.rangefinder_m = msg.current_distance / 100.0


def statustext(msg: Any) -> str:
    """STATUSTEXT text without NUL padding and PX4's trailing tab."""
    text = msg.text
    if isinstance(text, bytes | bytearray):
        text = text.decode("utf-8", "replace")
    return text.split("\x00", 1)[0].rstrip("\t\r\n ")
