"""Pre-flight checks per drone, before anything is armed: pass, warn or fail, with evidence.

Run by the `Preflight` module once a drone's mission (and fence) is on board and verified,
on that drone's prepare worker. Every result is a `preflight` event (`check`, `result`,
`evidence`) and goes into the report (`vehicles[].preflight`). Any fail refuses the whole
launch unless `gcs plan --force CHECK` names that check.

- gps: GPS_RAW_INT fix_type >= 3 (fail: no 3D fix within the wait);
- home: HOME_POSITION received (fail: none within the wait); a warn when it is more than
  STAGING_WARN_M from the drone's start in the scenario (the plan's flight and the ground
  layer assume that start; the mission itself takes off from the vehicle's home), a fail
  beyond flight.max_home_distance_m (1 km: a wrong origin, such as lat/lon swapped, would
  send the drone to a drop point thousands of km away);
- battery: level >= flight.min_battery_pct (fail: below it, or never reported);
- payload_release: ArduPilot GRIP_ENABLE = 1 and a SERVOn_FUNCTION = 28; PX4
  PD_GRIPPER_EN = 1 (read with PARAM_REQUEST_READ, gcs.mavlink.parameters);
- failsafe: ArduPilot FS_GCS_ENABLE and BATT_FS_LOW_ACT not 0; PX4 NAV_DLL_ACT and
  COM_LOW_BAT_ACT not 0;
- altitude: the planned altitude <= flight.max_altitude_m;
- drop_region: the drop point inside the scenario region;
- payload_loaded: ArduPilot: the gripper servo (SERVO_OUTPUT_RAW) at GRIP_GRAB (fail: at
  GRIP_RELEASE);
- delivery: how the payload is delivered (never a fail): a warn when an ArduPilot place's
  `max_descent_m` does not reach the ground at home altitude from the flight altitude (over
  flat ground it would end without releasing).

The payload check is what a real servo gripper can tell: it has no load sensor, but a gripper
still open at its release PWM has released and was not closed on a new payload since (an
operator who loads one closes it), so a second sortie without payload is refused here. A
gripper at neutral (after a reboot) is a warn: the GCS grabs before take-off, and only the
operator's eye knows whether a payload is in it. PX4 reports no gripper state over MAVLink
(warn).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

from gcs.core.module import DroneTrack, RunModule
from gcs.errors import RunFailed
from gcs.mavlink import parameters as params
from gcs.mavlink.autopilot import Autopilot
from gcs.mavlink.link import mavlink
from gcs.plan.air_plan import LOAD_HANG_M

CHECKS = ("gps", "home", "battery", "payload_release", "failsafe", "altitude", "drop_region",
          "payload_loaded")
FORCEABLE = (*CHECKS, "fence")  # `--force fence` flies without a geofence (gcs.modules.fence)
WAIT_WALL_S = 90.0  # for a 3D fix and home: ArduPilot SITL has them ~41 s after boot at 1x
SERVO_WAIT_S = 2.0  # vehicle seconds for a SERVO_OUTPUT_RAW (streamed at 2 Hz)
PWM_TOLERANCE = 50
GRIPPER_FUNCTION = 28
SERVO_CHANNELS = range(1, 17)


@dataclass(frozen=True)
class CheckResult:
    check: str
    result: str  # pass | warn | fail
    evidence: str
    fix: str = ""  # a fail: what to change for it to pass

    def as_dict(self) -> dict[str, str]:
        out = {"check": self.check, "result": self.result, "evidence": self.evidence}
        return {**out, "fix": self.fix} if self.fix else out


# What to change when a check fails (the home distance's own fix names the scenario's origin).
FIXES = {
    "gps": "wait for a 3D fix (open sky, GPS connected) and start again",
    "home": "wait for the autopilot to set home (it does once it has a 3D fix)",
    "battery": "charge or swap the battery, or check flight.min_battery_pct",
    "payload_release": "set GRIP_ENABLE 1 and SERVOn_FUNCTION 28 on the gripper's output "
                       "(ArduPilot), PD_GRIPPER_EN 1 (PX4)",
    "failsafe": "turn the failsafes on: FS_GCS_ENABLE and BATT_FS_LOW_ACT (ArduPilot), "
                "NAV_DLL_ACT and COM_LOW_BAT_ACT (PX4)",
    "altitude": "lower the drone's altitude_m or raise flight.max_altitude_m",
    "drop_region": "check the scenario's region and importance (the drop is planned there)",
    "payload_loaded": "load a payload and close the gripper (gripper grab)",
}


def _with_fix(result: CheckResult) -> CheckResult:
    if result.result != "fail" or result.fix:
        return result
    return CheckResult(result.check, result.result, result.evidence, FIXES.get(result.check, ""))


def _ardupilot_params() -> list[str]:
    return (["GRIP_ENABLE", "GRIP_GRAB", "GRIP_RELEASE", "GRIP_NEUTRAL", "FS_GCS_ENABLE",
             "BATT_FS_LOW_ACT"] + [f"SERVO{n}_FUNCTION" for n in SERVO_CHANNELS])


def _px4_params() -> list[str]:
    return ["PD_GRIPPER_EN", "NAV_DLL_ACT", "COM_LOW_BAT_ACT"]


def _value(values: dict[str, Any], name: str) -> float | None:
    got = values.get(name)
    return None if got is None else got[0]


def _shown(value: float | None) -> str:
    return "missing" if value is None else f"{value:g}"


def run_checks(track: DroneTrack, scenario: Any, *, wait_wall_s: float = WAIT_WALL_S
               ) -> list[CheckResult]:
    v = track.vehicle
    link, sysid, compid = v.link, v.sysid, v.compid
    ardupilot = v.autopilot is Autopilot.ARDUPILOT
    names = _ardupilot_params() if ardupilot else _px4_params()
    values = params.read_many(link, sysid, compid, names, autopilot=v.autopilot)
    gps, home = _gps_and_home(v, wait_wall_s)
    out = [gps, _home_near_start(home, v, track, scenario)]
    out.append(_battery(v, scenario.flight.min_battery_pct))
    servo = None
    if ardupilot:
        channels = [n for n in SERVO_CHANNELS
                    if _value(values, f"SERVO{n}_FUNCTION") == GRIPPER_FUNCTION]
        servo = channels[0] if channels else None
        grip = _value(values, "GRIP_ENABLE")
        ok = grip == 1 and servo is not None
        where = f"SERVO{servo}_FUNCTION = 28" if servo else "no SERVOn_FUNCTION = 28"
        out.append(CheckResult("payload_release", "pass" if ok else "fail",
                               f"GRIP_ENABLE = {_shown(grip)}, {where}"))
        gcs_fs, batt_fs = _value(values, "FS_GCS_ENABLE"), _value(values, "BATT_FS_LOW_ACT")
        ok = gcs_fs not in (None, 0) and batt_fs not in (None, 0)
        out.append(CheckResult("failsafe", "pass" if ok else "fail",
                               f"FS_GCS_ENABLE = {_shown(gcs_fs)}, "
                               f"BATT_FS_LOW_ACT = {_shown(batt_fs)}"))
    else:
        pd = _value(values, "PD_GRIPPER_EN")
        out.append(CheckResult("payload_release", "pass" if pd == 1 else "fail",
                               f"PD_GRIPPER_EN = {_shown(pd)}"))
        dll, bat = _value(values, "NAV_DLL_ACT"), _value(values, "COM_LOW_BAT_ACT")
        ok = dll not in (None, 0) and bat not in (None, 0)
        out.append(CheckResult("failsafe", "pass" if ok else "fail",
                               f"NAV_DLL_ACT = {_shown(dll)}, COM_LOW_BAT_ACT = {_shown(bat)}"))
    out.append(_altitude(track, scenario))
    out.append(_drop_region(track, scenario))
    out.append(_delivery(track, ardupilot))
    out.append(_payload_loaded(v, servo, values) if ardupilot else CheckResult(
        "payload_loaded", "warn", "PX4 reports no gripper state over MAVLink: check by eye"))
    return [_with_fix(r) for r in out]


def _gps_and_home(v: Any, wait_wall_s: float) -> list[CheckResult]:
    """Waits (up to `wait_wall_s`) for a 3D fix and a home, asking for HOME_POSITION."""
    deadline = time.monotonic() + wait_wall_s
    next_request = 0.0
    while True:
        state = v.state()
        fix = state.gps_fix_type if state is not None else None
        home = state.home if state is not None else None
        now = time.monotonic()
        if (fix is not None and fix >= 3 and home is not None) or now >= deadline:
            break
        if home is None and now >= next_request:
            v.link.send(mavlink.MAVLink_command_long_message(
                v.sysid, v.compid, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                float(mavlink.MAVLINK_MSG_ID_HOME_POSITION), 0, 0, 0, 0, 0, 0))
            next_request = now + max(0.1, 1.0 / v.clock_rate())
        v.link.wait_for(v.sysid, ("GPS_RAW_INT", "HOME_POSITION"), timeout=0.1,
                        compid=v.compid)
    sats = f", {state.satellites} satellites" if state and state.satellites is not None else ""
    gps = (CheckResult("gps", "pass", f"GPS_RAW_INT fix_type {fix}{sats}")
           if fix is not None and fix >= 3 else
           CheckResult("gps", "fail", f"GPS_RAW_INT fix_type {fix} after {wait_wall_s:g} s"
                       if fix is not None else f"no GPS_RAW_INT within {wait_wall_s:g} s"))
    home_check = (CheckResult("home", "pass", f"HOME_POSITION {home.lat:.7f}, {home.lon:.7f}, "
                              f"{home.alt_amsl_m:.1f} m AMSL") if home is not None else
                  CheckResult("home", "fail", f"no HOME_POSITION within {wait_wall_s:g} s"))
    return [gps, home_check]


STAGING_WARN_M = 50.0


def _home_near_start(check: CheckResult, v: Any, track: DroneTrack, scenario: Any
                     ) -> CheckResult:
    """The home check, turned into a warn when home is far from the scenario's start."""
    from planner.geo import latlon_to_enu2

    state = v.state()
    home = state.home if state is not None else None
    if check.result != "pass" or home is None:
        return check
    start = scenario.start_of(track.agent)
    off = math.dist(latlon_to_enu2(home.lat, home.lon, scenario.origin), start)
    if off <= STAGING_WARN_M:
        return check
    where = (f"{check.evidence}; {off:.0f} m from the drone's start in the scenario "
             f"({start[0]:.0f}, {start[1]:.0f}) m ENU")
    limit = scenario.flight.max_home_distance_m
    if off > limit:  # the mission would fly from here to a drop point planned elsewhere
        o = scenario.origin
        return CheckResult("home", "fail", f"{where}, beyond flight.max_home_distance_m "
                           f"{limit:g} m", f"the scenario's origin ({o.lat:g}, {o.lon:g}) "
                           "is not where this vehicle is: fix origin (lat/lon swapped?) or "
                           "bring the vehicle to the staging area")
    return CheckResult("home", "warn", f"{where}: the plan assumed it starts there")


def _battery(v: Any, minimum: float) -> CheckResult:
    state = v.state()
    pct = state.battery_pct if state is not None else None
    if pct is None:
        return CheckResult("battery", "fail", "no battery level reported (SYS_STATUS / "
                           "BATTERY_STATUS battery_remaining)")
    ok = pct >= minimum
    return CheckResult("battery", "pass" if ok else "fail",
                       f"{pct} % {'>=' if ok else '<'} flight.min_battery_pct {minimum:g} %")


def _altitude(track: DroneTrack, scenario: Any) -> CheckResult:
    ceiling = scenario.flight.max_altitude_m
    planned = track.drop.altitude_m if track.drop is not None else 0.0
    ok = planned <= ceiling
    return CheckResult("altitude", "pass" if ok else "fail",
                       f"planned {planned:g} m above home, flight.max_altitude_m {ceiling:g} m")


def _drop_region(track: DroneTrack, scenario: Any) -> CheckResult:
    if track.drop is None:
        return CheckResult("drop_region", "fail", "no planned drop")
    e, n = track.drop.enu
    ok = scenario.region.contains((e, n))
    return CheckResult("drop_region", "pass" if ok else "fail",
                       f"drop at ENU ({e:.1f}, {n:.1f}) m, region {scenario.region.bounds}")


def _delivery(track: DroneTrack, ardupilot: bool) -> CheckResult:
    drop = track.drop
    if drop is None:
        return CheckResult("delivery", "warn", "no planned drop")
    if drop.method == "release":
        return CheckResult("delivery", "pass",
                           f"release at {drop.altitude_m:g} m, {math.hypot(*drop.drift):.1f} m "
                           "upwind of the point in the scenario's wind")
    if not ardupilot:
        return CheckResult("delivery", "pass",
                           f"place: release {drop.release_height_m:g} m above home "
                           "(terrain-free: the ground taken at home altitude)")
    to_ground = drop.altitude_m - LOAD_HANG_M
    ok = drop.max_descent_m >= to_ground
    return CheckResult("delivery", "pass" if ok else "warn",
                       f"place: NAV_PAYLOAD_PLACE max descent {drop.max_descent_m:g} m, "
                       f"{to_ground:g} m to the ground at home altitude"
                       + ("" if ok else ": over flat ground it ends without releasing"))


def _payload_loaded(v: Any, servo: int | None, values: dict[str, Any]) -> CheckResult:
    if servo is None:
        return CheckResult("payload_loaded", "warn", "no gripper servo configured")
    msg = v.link.wait_for(v.sysid, "SERVO_OUTPUT_RAW",
                          timeout=max(0.5, SERVO_WAIT_S / v.clock_rate()), compid=v.compid)
    if msg is None:
        return CheckResult("payload_loaded", "warn",
                           f"no SERVO_OUTPUT_RAW within {SERVO_WAIT_S:g} s: check by eye")
    pwm = int(getattr(msg, f"servo{servo}_raw", 0))
    grab = _value(values, "GRIP_GRAB") or 1900
    release = _value(values, "GRIP_RELEASE") or 1100
    where = f"SERVO{servo} at {pwm} us"
    if abs(pwm - release) <= PWM_TOLERANCE:
        return CheckResult("payload_loaded", "fail",
                           f"{where} (GRIP_RELEASE {release:g}): the gripper is open since its "
                           "last release")
    if abs(pwm - grab) <= PWM_TOLERANCE:
        return CheckResult("payload_loaded", "pass", f"{where} (GRIP_GRAB {grab:g}): closed")
    return CheckResult("payload_loaded", "warn",
                       f"{where} (neither grab {grab:g} nor release {release:g}): the load "
                       "is not known; the GCS grabs before take-off")


class Preflight(RunModule):
    """The checks, per drone, once its mission and fence are verified (before arming)."""

    def __init__(self, ctx: Any, wait_wall_s: float = WAIT_WALL_S) -> None:
        super().__init__(ctx)
        self.wait_wall_s = wait_wall_s
        self.results: dict[str, list[CheckResult]] = {}

    def on_prepared(self, track: DroneTrack) -> None:
        if track.resumed:
            return  # flying already (gcs plan --resume): nothing is sent to it
        ctx = self.ctx
        forced = set(ctx.options.force)
        results = run_checks(track, ctx.scenario, wait_wall_s=self.wait_wall_s)
        self.results[track.name] = results
        for r in results:
            ctx.emit("preflight", track.name, check=r.check, result=r.result,
                     evidence=r.evidence, forced=r.result == "fail" and r.check in forced,
                     message=f"{r.check} {r.result}: {r.evidence}")
        entry = ctx.report.vehicle(track.name)
        if entry is not None:
            entry["preflight"] = [
                {**r.as_dict(), **({"forced": True} if r.result == "fail"
                                   and r.check in forced else {})} for r in results]
        failed = [r for r in results if r.result == "fail" and r.check not in forced]
        if failed:
            first = failed[0]
            more = f" (and {len(failed) - 1} more)" if len(failed) > 1 else ""
            fix = f"; {first.fix}" if first.fix else ""
            raise RunFailed(f"{track.name}: pre-flight check {first.check} failed: "
                            f"{first.evidence}{fix}{more}; not armed (--force {first.check} "
                            "to fly anyway)")
