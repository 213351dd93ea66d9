"""One simulated ArduCopter: state machine, kinematic flight and its MAVLink face.

`SimDrone(scenario, agent, *, clock, gps_fix_delay_s=DEFAULT_GPS_FIX_DELAY_S, on_drop=None,
gcs_sysid=None)` is transport-free: `attach(write)` / `detach(write)` add or remove a byte
sink (a socket), `handle(msg)` takes one parsed pymavlink message, `update()` advances the
vehicle to the clock's present and sends whatever is due, returning the vehicle time of its
next deadline.
`drone_fleet.DroneFleet` runs many of them over real sockets.

ArduCopter behaviours kept: HEARTBEAT at 1 Hz (quadrotor, ArduPilotMega, base_mode with
CUSTOM_MODE_ENABLED and the armed flag); boots in STABILIZE; streams nothing else until asked;
the EKF starts using GPS `gps_fix_delay_s` after boot ("EKF3 IMU0 is using GPS"), which sets
home; before that arming is refused with "PreArm: Need Position Estimate"; armed on the
ground without taking off it disarms after DISARM_DELAY (10 s); RTL and LAND disarm on
touchdown ("Disarming motors"). While armed it obeys only the GCS flying it (`gcs_sysid`,
else the sysid that armed it; see _drone_authority). MAVLink 2 signing as ArduPilot does it
(`signing_key`, SETUP_SIGNING; see _drone_signing); each link's parser applies it
(`signing.configure(parser)`). All timestamps are vehicle time from
the shared SimClock.

`DropReport` is handed to `on_drop` once per released load, at the "Gripper load released"
moment; the load is modelled as landing straight below the drone. `on_drop` runs on the
thread that drives the drone, so it must be quick.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from planner import geo
from planner.scenario import Agent, Scenario
from protocol.mavlink import mavlink
from protocol.signing import SigningKey
from vehicles_sim import _drone_authority as authority
from vehicles_sim import _drone_commands as commands
from vehicles_sim import _drone_telemetry as telemetry
from vehicles_sim._drone_auto import AutoEngine, LandHere, ReturnHome
from vehicles_sim._drone_fence import Fence
from vehicles_sim._drone_flight import Kinematics
from vehicles_sim._drone_geo import LocalGeodetic
from vehicles_sim._drone_gripper import Gripper, GripperEvent
from vehicles_sim._drone_signing import DroneSigning
from vehicles_sim.clock import SimClock
from vehicles_sim.mission_store import MissionItem, MissionStore
from vehicles_sim.params import ParamTable, default_params

M = mavlink
log = logging.getLogger(__name__)

STABILIZE, ALT_HOLD, AUTO, GUIDED, LOITER, RTL, LAND, BRAKE = 0, 2, 3, 4, 5, 6, 9, 17
MODE_NAMES = {STABILIZE: "STABILIZE", ALT_HOLD: "ALT_HOLD", AUTO: "AUTO", GUIDED: "GUIDED",
              LOITER: "LOITER", RTL: "RTL", LAND: "LAND", BRAKE: "BRAKE"}
GUIDED_LIKE = frozenset({AUTO, GUIDED, LOITER, RTL})
ARMABLE = frozenset({STABILIZE, ALT_HOLD, GUIDED, LOITER})
NEEDS_POSITION = frozenset({AUTO, GUIDED, LOITER, RTL, BRAKE})

DEFAULT_GPS_FIX_DELAY_S = 20.0  # ArduCopter SITL needs about 41 s; kept shorter by default
DEFAULT_WP_SPEED_MPS = 5.0  # ArduCopter's modest WPNAV_SPEED until DO_CHANGE_SPEED
TICK_S = 0.1  # vehicle-time step of the state machine while armed
HEARTBEAT_S = 1.0
TIMESYNC_S = 10.0


@dataclass(frozen=True)
class DropReport:
    """A released load: where it landed (straight below the drone) and when.

    `alt_m` is the drone's height above home at release; `lat`/`lon`/`enu` are the ground
    point below it; `t_sim` is vehicle seconds on the shared clock.
    """

    drone_id: str
    sysid: int
    sensor_id: str
    t_sim: float
    lat: float
    lon: float
    alt_m: float
    enu: tuple[float, float]


class Battery:
    """4S pack draining linearly: hovering costs far more than idling."""

    FULL_V, EMPTY_V = 16.8, 14.0

    def __init__(self, capacity_mah: float) -> None:
        self.capacity_mah = capacity_mah
        self.consumed_mah = 0.0
        self.current_a = 0.5

    @property
    def remaining_pct(self) -> float:
        return max(0.0, 100.0 * (1.0 - self.consumed_mah / self.capacity_mah))

    @property
    def voltage_v(self) -> float:
        return self.EMPTY_V + (self.FULL_V - self.EMPTY_V) * self.remaining_pct / 100.0

    def drain(self, dt: float, flying: bool) -> None:
        self.current_a = 15.0 if flying else 0.5
        self.consumed_mah += self.current_a * dt / 3.6


class _Sink:
    """File-like target for pymavlink's encoder: collects packed bytes for the links.

    `flush()` hands everything collected to every link in one write, so a burst of
    telemetry costs one system call per link instead of one per message.
    """

    def __init__(self) -> None:
        self.writers: list[Callable[[bytes], None]] = []
        self._pending = bytearray()

    def write(self, data: bytes) -> None:
        self._pending += data

    def flush(self) -> None:
        if not self._pending:
            return
        data = bytes(self._pending)
        self._pending.clear()
        for w in list(self.writers):
            w(data)


class SimDrone:
    RTL_MODE, LAND_MODE = RTL, LAND

    def __init__(
        self,
        scenario: Scenario,
        agent: Agent,
        *,
        clock: SimClock,
        gps_fix_delay_s: float = DEFAULT_GPS_FIX_DELAY_S,
        on_drop: Callable[[DropReport], None] | None = None,
        gcs_sysid: int | None = None,
        signing_key: SigningKey | None = None,
    ) -> None:
        if gcs_sysid is not None and not 1 <= gcs_sysid <= 255:
            raise ValueError(f"gcs sysid {gcs_sysid}: MAVLink has 1-255")
        self.scenario = scenario
        self.gcs_sysid = gcs_sysid
        self.armed_by: int | None = None  # sysid whose command armed the drone
        self.agent = agent
        self.agent_id = agent.id
        self.sysid = scenario.sysid_of(agent)
        self.sensor_id = scenario.payload_id(agent)
        self.clock = clock
        self.on_drop = on_drop
        self._sink = _Sink()
        self.mav = M.MAVLink(self._sink, srcSystem=self.sysid, srcComponent=1)
        self.signing = DroneSigning(self.mav, signing_key)
        wp_speed = min(DEFAULT_WP_SPEED_MPS, agent.speed_mps)
        self.params = ParamTable(default_params(self.sysid, gripper=True,
                                                wp_speed_cms=wp_speed * 100.0))
        if gcs_sysid is not None:  # ArduPilot's name for the GCS it answers to
            self.params.set("MAV_GCS_SYSID", gcs_sysid)
        flight = scenario.flight
        start = scenario.start_of(agent)
        self.kin = Kinematics(speed_mps=wp_speed, max_speed_mps=agent.speed_mps,
                              climb_mps=flight.climb_mps, descent_mps=flight.descent_mps,
                              accel_mps2=flight.accel_mps2, east=start[0], north=start[1])
        self.acceptance_radius = flight.acceptance_radius_m
        self.gripper = Gripper(
            enabled=self.params.get("GRIP_ENABLE") == 1,
            loaded=agent.payload is not None,
            grab_pwm=int(self.params.get("GRIP_GRAB")),
            release_pwm=int(self.params.get("GRIP_RELEASE")),
            neutral_pwm=int(self.params.get("GRIP_NEUTRAL")))
        self.servo_pwm = [0] * 17  # 1-based like SERVOn; 0 = not driven
        self.servo_pwm[9] = self.gripper.pwm
        self.battery = Battery(self.params.get("BATT_CAPACITY"))
        self.missions = MissionStore(self.mav, self.emit, self.home_geodetic, self.statustext,
                                     lambda: self.mode == AUTO and self.auto.running,
                                     self._mission_changed)
        self.auto = AutoEngine(self)
        self.fence = Fence(self)
        self.streams = telemetry.StreamScheduler(
            catch_up_s=max(1.0, telemetry.CATCH_UP_WALL_S * clock.speedup))

        self.mode = STABILIZE
        self.armed = False
        self.landed = True
        self.gps_fix = False
        self.ekf_ok = False
        self.home_set = False
        self.home_enu = (start[0], start[1], 0.0)
        self._t = clock.now()
        self._gps_at = self._t + min(5.0, gps_fix_delay_s)
        self._ekf_at = self._t + gps_fix_delay_s
        self._ground_since = self._t
        self._behaviour: ReturnHome | LandHere | None = None
        self._next_heartbeat = self._t
        self._next_timesync = self._t + TIMESYNC_S
        self._geodetic = LocalGeodetic(scenario.origin)
        self._geo_cache: tuple[float, tuple[float, float, float]] | None = None
        self._item_enu: dict[MissionItem, tuple[float, float, float]] = {}
        self._failures: set[tuple[str, str]] = set()
        self.statustext("ArduCopter V4.7.0-dev (simulated)")
        self.statustext("Frame: QUAD/X")

    # Transport ---------------------------------------------------------------------
    def attach(self, write: Callable[[bytes], None]) -> None:
        self._sink.writers.append(write)

    def detach(self, write: Callable[[bytes], None]) -> None:
        if write in self._sink.writers:
            self._sink.writers.remove(write)

    def emit(self, msg) -> None:
        """Queue a message for the links; it leaves at the end of handle() / update()."""
        if msg is not None and self._sink.writers:
            self.signing.before_send()
            self.mav.send(msg)

    def flush(self) -> None:
        self._sink.flush()

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        self.emit(self.mav.statustext_encode(severity, text.encode()[:50]))

    # Time and position -------------------------------------------------------------
    def now(self) -> float:
        return self._t

    def time_boot_ms(self) -> int:
        return int(self._t * 1000.0) & 0xFFFFFFFF

    def time_usec(self) -> int:
        return int(self._t * 1e6)

    def position_geodetic(self) -> tuple[float, float, float]:
        """(lat, lon, alt AMSL) now, converted once per vehicle instant."""
        if self._geo_cache is None or self._geo_cache[0] != self._t:
            k = self.kin
            self._geo_cache = (self._t, self._geodetic.to_geodetic(k.east, k.north, k.up))
        return self._geo_cache[1]

    def home_geodetic(self) -> tuple[float, float, float]:
        e, n, _ = self.home_enu
        lat, lon, alt = geo.enu_to_geodetic(e, n, 0.0, self.scenario.origin)
        return float(lat), float(lon), float(alt)

    def item_enu(self, item: MissionItem) -> tuple[float, float, float]:
        """Target of a mission item in ENU, `up` above home; lat = lon = 0 means here."""
        if item.x == 0 and item.y == 0:
            return self.kin.east, self.kin.north, self.alt_to_up(item.z, item.relative_alt)
        cached = self._item_enu.get(item)
        if cached is None:
            cached = self.location_enu(item.x / 1e7, item.y / 1e7, item.z, item.relative_alt)
            self._item_enu[item] = cached
        return cached

    def location_enu(self, lat: float, lon: float, alt: float, relative: bool
                     ) -> tuple[float, float, float]:
        origin = self.scenario.origin
        e, n, _ = geo.geodetic_to_enu(lat, lon, origin.alt_m, origin)
        return float(e), float(n), self.alt_to_up(alt, relative)

    def alt_to_up(self, alt: float, relative: bool) -> float:
        """A MAVLink altitude (relative to home, or AMSL) -> metres above home."""
        return float(alt) if relative else float(alt) - self.home_geodetic()[2]

    def rtl_speed(self) -> float:
        rtl = self.params.get("RTL_SPEED")
        return (rtl if rtl > 0 else self.params.get("WPNAV_SPEED")) / 100.0

    def wp_speed(self) -> float:
        return self.params.get("WPNAV_SPEED") / 100.0

    # State the telemetry reports ---------------------------------------------------
    def heartbeat(self):
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.mode in GUIDED_LIKE:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                         base, self.mode, status)

    def landed_state(self) -> int:
        k = self.kin
        if self.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if k.target is not None and k.target[2] < 0:
            return M.MAV_LANDED_STATE_LANDING
        if k.v_up > 0.2 and k.up < 3.0:
            return M.MAV_LANDED_STATE_TAKEOFF
        return M.MAV_LANDED_STATE_IN_AIR

    def mission_progress(self) -> tuple[int, int, int]:
        """(seq, total, MISSION_STATE) for MISSION_CURRENT."""
        total = len(self.missions.mission) - 1
        if total <= 0:
            state = M.MISSION_STATE_NO_MISSION
        elif self.auto.complete:
            state = M.MISSION_STATE_COMPLETE
        elif self.auto.running and self.mode == AUTO:
            state = M.MISSION_STATE_ACTIVE
        elif self.auto.current > 0:
            state = M.MISSION_STATE_PAUSED
        else:
            state = M.MISSION_STATE_NOT_STARTED
        return self.auto.current, total, state

    def send_mission_current(self) -> None:
        self.emit(telemetry.build(self, telemetry.MISSION_CURRENT))

    def mission_item_reached(self, seq: int) -> None:
        self.statustext(f"Reached command #{seq}")
        self.emit(self.mav.mission_item_reached_encode(seq))

    # Modes and arming --------------------------------------------------------------
    def set_mode(self, mode: int) -> bool:
        if mode not in MODE_NAMES:
            return False
        if mode == self.mode:
            return True  # ArduCopter does not re-enter the mode it is in
        if mode in NEEDS_POSITION and not self.ekf_ok:
            return False
        if mode == AUTO:
            if not self.auto.has_nav():
                return False
            if self.armed and self.landed and not self.auto.first_nav_is_takeoff():
                self.statustext("Auto: Missing Takeoff Cmd", M.MAV_SEVERITY_CRITICAL)
                return False
        if self.mode == AUTO and mode != AUTO:
            self.auto.pause()
        self.mode = mode
        k = self.kin
        self._behaviour = None
        if mode == AUTO:
            self.kin.set_speed(self.wp_speed())
            self.auto.start(self._t)
        elif mode == RTL:
            self._behaviour = ReturnHome(self, self._t)
        elif mode == LAND:
            self._behaviour = LandHere(self)
        elif mode == LOITER and not self.landed:
            # LOITER follows the pilot's sticks, and SITL's throttle rests at the bottom
            # (RC3 1000): with no pilot it descends where it is until it touches down and
            # disarms, as real ArduCopter SITL does. Holding without a pilot is BRAKE.
            self._behaviour = LandHere(self)
        else:
            if mode == GUIDED:
                self.kin.set_speed(self.wp_speed())
            k.target = None if self.landed else (k.east, k.north, k.up)
        return True

    def arm(self, force: bool = False) -> tuple[bool, str]:
        if self.armed:
            return True, ""
        if not force:
            if not self.ekf_ok:
                return False, "PreArm: Need Position Estimate"
            armable = self.mode in ARMABLE or (
                self.mode == AUTO and int(self.params.get("AUTO_OPTIONS")) & 1)
            if not armable:
                return False, f"PreArm: Mode {MODE_NAMES[self.mode]} not armable"
        self.armed = True
        self.statustext("Arming motors")  # as ArduCopter SITL says
        self._ground_since = self._t
        if self.landed:
            self._set_home()
        if self.mode == AUTO:
            self.auto.start(self._t)
        return True, ""

    def disarm(self, reason: str = "", force: bool = False) -> bool:
        if not self.armed:
            return True
        if not self.landed and not force:
            return False
        self.armed = False
        self.kin.target = None
        self.kin.stop()
        if not self.landed:  # forced disarm in the air: the copter falls
            self.kin.up = 0.0
            self.landed = True
        self.statustext("Disarming motors")
        return True

    def _set_home(self) -> None:
        self.home_enu = (self.kin.east, self.kin.north, 0.0)
        self.home_set = True
        self.emit(telemetry.build(self, telemetry.HOME_POSITION))

    def _mission_changed(self) -> None:
        self._item_enu.clear()
        self.auto.mission_changed(self._t)

    # Payload -----------------------------------------------------------------------
    def gripper_action(self, release: bool) -> None:
        events = self.gripper.release(self._t) if release else self.gripper.grab(self._t)
        self._gripper_events(events)
        self.servo_pwm[9] = self.gripper.pwm

    def _gripper_events(self, events: list[GripperEvent]) -> None:
        for e in events:
            self.statustext(e.text, e.severity)
            if e.dropped:
                self._report_drop(e.t)

    def _report_drop(self, t: float) -> None:
        if self.on_drop is None:
            return
        k = self.kin
        lat, lon = geo.enu2_to_latlon((k.east, k.north), self.scenario.origin)
        report = DropReport(self.agent_id, self.sysid, self.sensor_id, t, lat, lon, k.up,
                            (k.east, k.north))
        try:
            self.on_drop(report)
        except Exception:  # noqa: BLE001 - the embedder's failure must not stop the drones
            log.exception("on_drop failed for %s", report)

    def run_do_item(self, item: MissionItem, t: float) -> None:
        cmd = item.command
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            commands.change_speed(self, item.param1, item.param2)
        elif cmd == M.MAV_CMD_DO_GRIPPER:
            release = item.param2 != M.GRIPPER_ACTION_GRAB
            if self.gripper.enabled:
                self.gripper_action(release)
            # ArduCopter's mission engine prints this even when no gripper exists.
            self.statustext("Gripper Released" if release else "Gripper Grabbed")
        elif (cmd == M.MAV_CMD_DO_SET_SERVO and math.isfinite(item.param1)
              and math.isfinite(item.param2)):  # int(nan) would raise in the flight loop
            commands.set_servo(self, int(item.param1), int(item.param2))

    # Message handling --------------------------------------------------------------
    def handle(self, msg) -> None:
        """One parsed message from a link; anything not for us or not understood is ignored."""
        kind = msg.get_type()
        if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
            return
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.sysid):
            return
        if kind == "SETUP_SIGNING":  # signed, or signing was off: the parser let it through
            self.signing.handle_setup(msg)
            self.flush()
            return
        if authority.refuse(self, msg):
            self.flush()
            return
        was_armed = self.armed
        try:
            if not self.missions.handle(msg, self._t):
                commands.handle(self, msg)
        except (ValueError, OverflowError, TypeError, ArithmeticError) as exc:
            # A well-formed non-command frame with absurd content is dropped like garbage:
            # the vehicle must keep flying. (Commands are always answered, see commands.)
            log.debug("sysid %d ignored %s: %s", self.sysid, kind, exc)
        if self.armed and not was_armed:
            self.armed_by = msg.get_srcSystem()  # the GCS flying it from now on
        self.flush()

    # Simulation --------------------------------------------------------------------
    def update(self) -> float:
        """Advance to the clock's present, send what is due; returns the next deadline."""
        now = self.clock.now()
        if now > self._t:
            if self.armed:
                while now - self._t > 1e-9:
                    dt = min(TICK_S, now - self._t)
                    self._t += dt
                    self._safe_tick(dt)
            else:
                dt, self._t = now - self._t, now
                self._safe_tick(dt)
        self._send_due()
        self.flush()
        nxt = min(self._next_heartbeat, self._next_timesync)
        due = self.streams.next_due()
        if due is not None:
            nxt = min(nxt, due)
        grip = self.gripper.next_event_time()
        if grip is not None:
            nxt = min(nxt, grip)
        if self.armed or self.missions.uploading or not self.ekf_ok:
            nxt = min(nxt, self._t + TICK_S)
        return nxt

    def _safe_tick(self, dt: float) -> None:
        """One step; a failure is logged (once per kind) and the next step runs anyway, so
        the vehicle keeps its heartbeat and telemetry whatever one handler did."""
        try:
            self._tick(dt)
        except Exception as exc:  # noqa: BLE001 - the loop must outlive any one handler
            self._log_failure("step", exc)

    def _log_failure(self, where: str, exc: Exception) -> None:
        key = (where, type(exc).__name__)
        if key not in self._failures:
            self._failures.add(key)
            log.error("sysid %d: %s failed: %s: %s (logged once)", self.sysid, where,
                      type(exc).__name__, exc, exc_info=exc)

    def _send_due(self) -> None:
        t = self._t
        if t >= self._next_heartbeat:
            self.emit(self.heartbeat())
            self._next_heartbeat = max(self._next_heartbeat + HEARTBEAT_S, t)
        if t >= self._next_timesync:
            self.emit(self.mav.timesync_encode(0, int(t * 1e9)))
            self._next_timesync = t + TIMESYNC_S
        if self._sink.writers:
            for msg_id in self.streams.pop_due(t):
                try:
                    self.emit(telemetry.build(self, msg_id))
                except Exception as exc:  # noqa: BLE001 - one bad message, not the stream
                    self._log_failure(f"message {msg_id}", exc)
        else:
            self.streams.pop_due(t)

    def _tick(self, dt: float) -> None:
        t = self._t
        if not self.gps_fix and t >= self._gps_at:
            self.gps_fix = True
        if not self.ekf_ok and t >= self._ekf_at:
            self.ekf_ok = True
            self.statustext("EKF3 IMU0 is using GPS")
            self._set_home()
        self._gripper_events(self.gripper.update(t))
        self.missions.update(t)
        self.battery.drain(dt, flying=self.armed and not self.landed)
        if not self.armed:
            return
        if self.mode == AUTO:
            self.auto.step(t)
        elif self._behaviour is not None and self._behaviour.step(t):
            self.disarm("landed")
            return
        k = self.kin
        if self.landed and k.target is not None and k.target[2] <= 0:
            k.target = None  # on the ground and not climbing: a copter does not taxi
        k.advance(dt)
        self._touchdown_or_liftoff(t)
        self.fence.check()
        if self.armed and self.landed:
            climbing = self.kin.target is not None and self.kin.target[2] > 0
            if climbing:
                self._ground_since = t
            elif t - self._ground_since >= self.params.get("DISARM_DELAY"):
                self.disarm("auto disarm")

    def _touchdown_or_liftoff(self, t: float) -> None:
        k = self.kin
        if self.landed:
            if k.up > 0.0:
                self.landed = False
            else:
                k.up = 0.0
                k.v_up = min(k.v_up, 0.0)
        elif k.up <= 0.0:
            k.up = 0.0
            k.stop()
            self.landed = True
            self._ground_since = t
