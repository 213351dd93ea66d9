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
else the sysid that armed it; see copter.authority). MAVLink 2 signing as ArduPilot does it
(`signing_key`, SETUP_SIGNING; see copter.signing); each link's parser applies it
(`signing.configure(parser)`). All timestamps are vehicle time from
the shared SimClock.

SimDrone composes the components of `vehicles_sim.copter` and keeps the vehicle's own
transitions (modes, arming, touchdown, the EKF) and its step loop. The clock only needs
`now()` and `speedup`: `clock.ManualClock` drives a drone step by step without sockets.

`DropReport` is handed to `on_drop` once per released load, when it reaches the ground: it
leaves at the "Gripper load released" moment (the report's `t_sim`) and falls from where it
hung (LOAD_HANG_M below the drone) with drag in the scenario's true wind
(copter.payload_fall) for `fall_s`; the report says where it came to rest. A
placed load rests straight below. `on_drop` runs on the thread that drives the drone, so it
must be quick. The drone reports the wind it flies in with ArduPilot's WIND message.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from planner import geo
from planner.scenario import Agent, Scenario
from protocol.mavlink import mavlink
from protocol.mission_item import MissionItem
from protocol.signing import SigningKey
from vehicles_sim.clock import Clock
from vehicles_sim.copter import telemetry
from vehicles_sim.copter.authority import SETUP_SIGNING_ARMED, Authority
from vehicles_sim.copter.auto import LOAD_HANG_M, AutoEngine, LandHere, ReturnHome
from vehicles_sim.copter.battery import Battery
from vehicles_sim.copter.commands import Commands
from vehicles_sim.copter.fence import Fence
from vehicles_sim.copter.flight import Kinematics
from vehicles_sim.copter.gripper import Gripper, GripperEvent
from vehicles_sim.copter.outbox import Outbox
from vehicles_sim.copter.payload_fall import fall, truth_wind
from vehicles_sim.copter.position import Positioning
from vehicles_sim.copter.servos import GRIPPER_OUTPUT, Servos
from vehicles_sim.copter.state import (  # noqa: F401 - the mode numbers, re-exported
    ALT_HOLD,
    ARMABLE,
    AUTO,
    BRAKE,
    GUIDED,
    GUIDED_LIKE,
    LAND,
    LOITER,
    MODE_NAMES,
    NEEDS_POSITION,
    RTL,
    STABILIZE,
    CopterState,
)
from vehicles_sim.copter.telemetry import StreamScheduler, Telemetry
from vehicles_sim.mission_store import MissionStore
from vehicles_sim.param_table import ParamTable, default_params

M = mavlink
log = logging.getLogger(__name__)

DEFAULT_GPS_FIX_DELAY_S = 20.0  # ArduCopter SITL needs about 41 s; kept shorter by default
TICK_S = 0.1  # vehicle-time step of the state machine while armed
HEARTBEAT_S = 1.0
TIMESYNC_S = 10.0


@dataclass(frozen=True)
class DropReport:
    """A released load: where it came to rest and when it left the drone.

    `alt_m` is the drone's height above home at release and `release_enu` the point below
    it; `lat`/`lon`/`enu` are where the load landed (its fall took `fall_s`); `t_sim` is
    vehicle seconds on the shared clock at the release.
    """

    drone_id: str
    sysid: int
    sensor_id: str
    t_sim: float
    lat: float
    lon: float
    alt_m: float
    enu: tuple[float, float]
    release_enu: tuple[float, float] = (0.0, 0.0)
    fall_s: float = 0.0


class SimDrone:
    RTL_MODE, LAND_MODE = RTL, LAND

    def __init__(
        self,
        scenario: Scenario,
        agent: Agent,
        *,
        clock: Clock,
        gps_fix_delay_s: float = DEFAULT_GPS_FIX_DELAY_S,
        on_drop: Callable[[DropReport], None] | None = None,
        gcs_sysid: int | None = None,
        signing_key: SigningKey | None = None,
    ) -> None:
        self.scenario = scenario
        self.agent = agent
        self.agent_id = agent.id
        self.sysid = scenario.sysid_of(agent)
        self.sensor_id = scenario.payload_id(agent)
        self.clock = clock
        self.on_drop = on_drop
        self.wind = truth_wind(scenario.true_importance)  # the air's (east, north) m/s
        self.out = Outbox(self.sysid, signing_key)
        self.authority = Authority(gcs_sysid, self.out)
        # ArduCopter's defaults (WPNAV_SPEED 1000 cm/s), whatever the airframe: the kinematics
        # cap the speed at the airframe's limit, as the real vehicle's performance would.
        self.params = ParamTable(default_params(self.sysid, gripper=True))
        if gcs_sysid is not None:  # ArduPilot's name for the GCS it answers to
            self.params.set("MAV_GCS_SYSID", gcs_sysid)
        flight = scenario.flight
        start = scenario.start_of(agent)
        t0 = clock.now()
        self.state = CopterState(t=t0, home_enu=(start[0], start[1], 0.0))
        self.kin = Kinematics(speed_mps=self._wp_speed(), max_speed_mps=agent.speed_mps,
                              climb_mps=flight.climb_mps, descent_mps=flight.descent_mps,
                              accel_mps2=flight.accel_mps2, east=start[0], north=start[1])
        self.acceptance_radius = flight.acceptance_radius_m
        self.position = Positioning(scenario.origin, self.kin, self.state)
        self.gripper = Gripper(
            enabled=self.params.get("GRIP_ENABLE") == 1,
            loaded=agent.payload is not None,
            grab_pwm=int(self.params.get("GRIP_GRAB")),
            release_pwm=int(self.params.get("GRIP_RELEASE")),
            neutral_pwm=int(self.params.get("GRIP_NEUTRAL")))
        self.servos = Servos(self.params, self._say)
        self.servos.pwm[GRIPPER_OUTPUT] = self.gripper.pwm
        self.battery = Battery(self.params.get("BATT_CAPACITY"))
        self.missions = MissionStore(self.out.mav, self.out.emit, self.position.home_geodetic,
                                     self._say,
                                     lambda: self.state.mode == AUTO and self.auto.running,
                                     self._mission_changed)
        self.auto = AutoEngine(missions=self.missions, kin=self.kin, state=self.state,
                               position=self.position, params=self.params,
                               radius_m=self.acceptance_radius, outbox=self.out,
                               say=self._say, vehicle=self, sysid=self.sysid)
        self.fence = Fence(self.params, lambda: self.missions.fence, self.kin, self.position,
                           self._say)
        self.streams = StreamScheduler(
            catch_up_s=max(1.0, telemetry.CATCH_UP_WALL_S * clock.speedup))
        self.telemetry = Telemetry(outbox=self.out, state=self.state, kin=self.kin,
                                   battery=self.battery, fence=self.fence,
                                   position=self.position, servos=self.servos,
                                   mission=self.auto, sysid=self.sysid,
                                   wind=lambda: self.wind)
        self.commands = Commands(outbox=self.out, state=self.state, kin=self.kin,
                                 flight=flight, params=self.params, streams=self.streams,
                                 telemetry=self.telemetry, position=self.position,
                                 servos=self.servos,
                                 gripper_enabled=lambda: self.gripper.enabled,
                                 mission=self.auto, vehicle=self, say=self._say)

        self._gps_at = t0 + min(5.0, gps_fix_delay_s)
        self._ekf_at = t0 + gps_fix_delay_s
        self._ground_since = t0
        self._behaviour: ReturnHome | LandHere | None = None
        self._next_heartbeat = t0
        self._next_timesync = t0 + TIMESYNC_S
        self._failures: set[tuple[str, str]] = set()
        self._falling: list[tuple[float, DropReport]] = []  # (touch-down time, its report)
        self.statustext("ArduCopter V4.7.0-dev (simulated)")
        self.statustext("Frame: QUAD/X")

    # The vehicle's status, as properties of the state every component reads ----------
    mode = property(lambda self: self.state.mode)
    armed = property(lambda self: self.state.armed)
    landed = property(lambda self: self.state.landed)
    gps_fix = property(lambda self: self.state.gps_fix)
    ekf_ok = property(lambda self: self.state.ekf_ok)
    home_set = property(lambda self: self.state.home_set)
    home_enu = property(lambda self: self.state.home_enu)
    signing = property(lambda self: self.out.signing)
    mav = property(lambda self: self.out.mav)
    _sink = property(lambda self: self.out.sink)
    gcs_sysid = property(lambda self: self.authority.gcs_sysid)
    armed_by = property(lambda self: self.authority.armed_by)

    # Transport ---------------------------------------------------------------------
    def attach(self, write: Callable[[bytes], None]) -> None:
        self.out.attach(write)

    def detach(self, write: Callable[[bytes], None]) -> None:
        self.out.detach(write)

    def emit(self, msg) -> None:
        """Queue a message for the links; it leaves at the end of handle() / update()."""
        self.out.emit(msg)

    def flush(self) -> None:
        self.out.flush()

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        self.out.statustext(text, severity)

    def _say(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        # Through statustext() so that whoever wraps the drone's lines sees every one.
        self.statustext(text, severity)

    # Time --------------------------------------------------------------------------
    def now(self) -> float:
        return self.state.t

    def time_boot_ms(self) -> int:
        return self.telemetry.time_boot_ms()

    # Modes and arming --------------------------------------------------------------
    def set_mode(self, mode: int) -> bool:
        s = self.state
        if mode not in MODE_NAMES:
            return False
        if mode == s.mode:
            return True  # ArduCopter does not re-enter the mode it is in
        if mode in NEEDS_POSITION and not s.ekf_ok:
            return False
        if mode == AUTO:
            if not self.auto.has_nav():
                return False
            if s.armed and s.landed and not self.auto.first_nav_is_takeoff():
                self.statustext("Auto: Missing Takeoff Cmd", M.MAV_SEVERITY_CRITICAL)
                return False
        if s.mode == AUTO and mode != AUTO:
            self.auto.pause()
        s.mode = mode
        k = self.kin
        self._behaviour = None
        if mode == AUTO:
            k.set_speed(self._wp_speed())
            self.auto.start(s.t)
        elif mode == RTL:
            self._behaviour = ReturnHome(k, s, self.params, self.acceptance_radius, s.t)
        elif mode == LAND:
            self._behaviour = LandHere(k, s, self.acceptance_radius)
        elif mode == LOITER and not s.landed:
            # LOITER follows the pilot's sticks, and SITL's throttle rests at the bottom
            # (RC3 1000): with no pilot it descends where it is until it touches down and
            # disarms, as real ArduCopter SITL does. Holding without a pilot is BRAKE.
            self._behaviour = LandHere(k, s, self.acceptance_radius)
        else:
            if mode == GUIDED:
                k.set_speed(self._wp_speed())
            k.target = None if s.landed else (k.east, k.north, k.up)
        return True

    def _wp_speed(self) -> float:
        return self.params.get("WPNAV_SPEED") / 100.0

    def arm(self, force: bool = False) -> tuple[bool, str]:
        s = self.state
        if s.armed:
            return True, ""
        if not force:
            if not s.ekf_ok:
                return False, "PreArm: Need Position Estimate"
            armable = s.mode in ARMABLE or (
                s.mode == AUTO and int(self.params.get("AUTO_OPTIONS")) & 1)
            if not armable:
                return False, f"PreArm: Mode {MODE_NAMES[s.mode]} not armable"
        s.armed = True
        self.statustext("Arming motors")  # as ArduCopter SITL says
        self._ground_since = s.t
        if s.landed:
            s.home_set = True
            self.set_home(self.kin.east, self.kin.north)
        if s.mode == AUTO:
            self.auto.start(s.t)
        return True, ""

    def disarm(self, reason: str = "", force: bool = False) -> bool:
        s = self.state
        if not s.armed:
            return True
        if not s.landed and not force:
            return False
        s.armed = False
        self.kin.target = None
        self.kin.stop()
        if not s.landed:  # forced disarm in the air: the copter falls
            self.kin.up = 0.0
            s.landed = True
        self.statustext("Disarming motors")
        return True

    def set_home(self, east: float, north: float) -> None:
        """Home moves to (east, north) on the ground; HOME_POSITION says so."""
        self.state.home_enu = (east, north, 0.0)
        self.emit(self.telemetry.build(telemetry.HOME_POSITION))

    def _mission_changed(self) -> None:
        self.position.forget_items()
        self.auto.mission_changed(self.state.t)

    # Payload -----------------------------------------------------------------------
    def gripper_action(self, release: bool) -> None:
        t = self.state.t
        events = self.gripper.release(t) if release else self.gripper.grab(t)
        self._gripper_events(events)
        self.servos.pwm[GRIPPER_OUTPUT] = self.gripper.pwm

    def _gripper_events(self, events: list[GripperEvent]) -> None:
        for e in events:
            self.statustext(e.text, e.severity)
            if e.dropped:
                self._report_drop(e.t)

    def place_release(self, t: float) -> bool:
        """NAV_PAYLOAD_PLACE opens the gripper; False when there is none to open."""
        if not self.gripper.enabled:
            return False
        self.gripper_action(True)
        return True

    def releasing(self) -> bool:
        return self.gripper.releasing

    def _report_drop(self, t: float) -> None:
        if self.on_drop is None:
            return
        k = self.kin
        payload = self.scenario.payload_of(self.agent)
        rest = fall(k.east, k.north, k.up - LOAD_HANG_M, (k.v_east, k.v_north, k.v_up),
                    payload.mass_kg, payload.drag_area_m2, self.wind)
        lat, lon = geo.enu2_to_latlon((rest.east, rest.north), self.scenario.origin)
        report = DropReport(self.agent_id, self.sysid, self.sensor_id, t, lat, lon, k.up,
                            (rest.east, rest.north), (k.east, k.north), rest.fall_s)
        self._falling.append((t + rest.fall_s, report))  # reported once it is on the ground
        self._landed_loads(self.state.t)

    def _landed_loads(self, now: float) -> None:
        """Hand on_drop every falling load that has reached the ground by `now`."""
        due = [r for at, r in self._falling if at <= now]
        if not due:
            return
        self._falling = [(at, r) for at, r in self._falling if at > now]
        for report in due:
            self._hand_over(report)

    def _hand_over(self, report: DropReport) -> None:
        if self.on_drop is None:
            return
        try:
            self.on_drop(report)
        except Exception:  # noqa: BLE001 - the embedder's failure must not stop the drones
            log.exception("on_drop failed for %s", report)

    def run_do_item(self, item: MissionItem, t: float) -> None:
        cmd = item.command
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            self.commands.change_speed(item.param1, item.param2)
        elif cmd == M.MAV_CMD_DO_GRIPPER:
            release = item.param2 != M.GRIPPER_ACTION_GRAB
            if self.gripper.enabled:
                self.gripper_action(release)
            # ArduCopter's mission engine prints this even when no gripper exists.
            self.statustext("Gripper Released" if release else "Gripper Grabbed")
        elif (cmd == M.MAV_CMD_DO_SET_SERVO and math.isfinite(item.param1)
              and math.isfinite(item.param2)):  # int(nan) would raise in the flight loop
            self.servos.set_servo(int(item.param1), int(item.param2))

    # Message handling --------------------------------------------------------------
    def handle(self, msg) -> None:
        """One parsed message from a link; anything not for us or not understood is ignored."""
        kind = msg.get_type()
        if kind == "BAD_DATA" or kind.startswith("UNKNOWN"):
            return
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.sysid):
            return
        if self.authority.refuse(msg, self.state.armed):
            self.flush()
            return
        if kind == "SETUP_SIGNING":  # signed, or signing was off: the parser let it through
            if self.state.armed:  # ArduPilot's GCS_Signing.cpp: never a new key in flight
                self.statustext(SETUP_SIGNING_ARMED, M.MAV_SEVERITY_ERROR)
            else:
                self.signing.handle_setup(msg)
            self.flush()
            return
        was_armed = self.state.armed
        try:
            if not self.missions.handle(msg, self.state.t):
                self.commands.handle(msg)
        except (ValueError, OverflowError, TypeError, ArithmeticError) as exc:
            # A well-formed non-command frame with absurd content is dropped like garbage:
            # the vehicle must keep flying. (Commands are always answered, see commands.)
            log.debug("sysid %d ignored %s: %s", self.sysid, kind, exc)
        if self.state.armed and not was_armed:
            self.authority.armed_from(msg.get_srcSystem())  # the GCS flying it from now on
        self.flush()

    # Simulation --------------------------------------------------------------------
    def update(self) -> float:
        """Advance to the clock's present, send what is due; returns the next deadline."""
        now = self.clock.now()
        s = self.state
        if now > s.t:
            if s.armed:
                while now - s.t > 1e-9:
                    dt = min(TICK_S, now - s.t)
                    s.t += dt
                    self._safe_tick(dt)
            else:
                dt, s.t = now - s.t, now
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
        if self._falling:
            nxt = min(nxt, min(at for at, _ in self._falling))
        if s.armed or self.missions.uploading or not s.ekf_ok:
            nxt = min(nxt, s.t + TICK_S)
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
        t = self.state.t
        if t >= self._next_heartbeat:
            self.emit(self.telemetry.heartbeat())
            self._next_heartbeat = max(self._next_heartbeat + HEARTBEAT_S, t)
        if t >= self._next_timesync:
            self.emit(self.mav.timesync_encode(0, int(t * 1e9)))
            self._next_timesync = t + TIMESYNC_S
        if self.out.connected:
            for msg_id in self.streams.pop_due(t):
                try:
                    self.emit(self.telemetry.build(msg_id))
                except Exception as exc:  # noqa: BLE001 - one bad message, not the stream
                    self._log_failure(f"message {msg_id}", exc)
        else:
            self.streams.pop_due(t)

    def _tick(self, dt: float) -> None:
        s = self.state
        t = s.t
        if not s.gps_fix and t >= self._gps_at:
            s.gps_fix = True
        if not s.ekf_ok and t >= self._ekf_at:
            s.ekf_ok = True
            self.statustext("EKF3 IMU0 is using GPS")
            s.home_set = True
            self.set_home(self.kin.east, self.kin.north)
        self._gripper_events(self.gripper.update(t))
        self._landed_loads(t)
        self.missions.update(t)
        self.battery.drain(dt, flying=s.armed and not s.landed)
        if not s.armed:
            return
        if s.mode == AUTO:
            self.auto.step(t)
        elif self._behaviour is not None and self._behaviour.step(t):
            self.disarm("landed")
            return
        k = self.kin
        if s.landed and k.target is not None and k.target[2] <= 0:
            k.target = None  # on the ground and not climbing: a copter does not taxi
        k.advance(dt)
        self._touchdown_or_liftoff(t)
        act = self.fence.check(airborne=s.armed and not s.landed)
        if act and s.mode not in (RTL, LAND) and not self.set_mode(RTL):
            self.set_mode(LAND)
        if s.armed and s.landed:
            climbing = k.target is not None and k.target[2] > 0
            if climbing:
                self._ground_since = t
            elif t - self._ground_since >= self.params.get("DISARM_DELAY"):
                self.disarm("auto disarm")

    def _touchdown_or_liftoff(self, t: float) -> None:
        k, s = self.kin, self.state
        if s.landed:
            if k.up > 0.0:
                s.landed = False
            else:
                k.up = 0.0
                k.v_up = min(k.v_up, 0.0)
        elif k.up <= 0.0:
            k.up = 0.0
            k.stop()
            s.landed = True
            self._ground_since = t
