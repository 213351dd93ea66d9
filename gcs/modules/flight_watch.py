"""Flight phases from telemetry: armed, take-off, waypoints, landed, lost; clock-rate check.

Feeds each drone's state machine (gcs.core.drone_machine) from its HEARTBEATs, its
MISSION_ITEM_REACHED and, every tick, its latest state, and logs what the machine says. A
drone that disarms on the ground after its start (ArduCopter's "GCS Failsafe - Disarming",
a refusal) is a failure at once, with the autopilot's last STATUSTEXT as its reason.
Link events (a vehicle lost or found again, a link closed or restored) are logged here too,
each naming its link.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

from gcs.core.clock import BootTimeMap
from gcs.core.drone_machine import FlightSnapshot
from gcs.core.module import DroneTrack, RunModule
from gcs.mavlink.autopilot import MAV_MODE_FLAG_SAFETY_ARMED
from gcs.mavlink.link import LinkEvent, statustext

CLOCK_RATE_TOLERANCE = 0.2  # a vehicle clock this far off --speedup is worth a warning
CLOCK_RATE_SETTLE_WALL_S = 1.0  # wall seconds of time_boot_ms before its rate is trusted
# ... and this much of the vehicle's own time at --speedup: ArduCopter SITL at 1x, connected
# from power-up on a loaded machine, advanced 0.3 s in its first wall second (0.60x measured
# then, a false warning) and 0.99x over the whole run.
CLOCK_RATE_SETTLE_VEHICLE_S = 10.0
RECENT_LINES = 5  # STATUSTEXTs kept per drone: the reason of a disarm is among them


def clock_rate_off(rate: float | None, speedup: float, wall_since_found: float) -> bool:
    """A vehicle clock rate (measured since its first sample) worth a warning: off --speedup by
    more than CLOCK_RATE_TOLERANCE once it has run long enough for a start-up stall not to
    count (CLOCK_RATE_SETTLE_VEHICLE_S of its time at --speedup, CLOCK_RATE_SETTLE_WALL_S at
    least)."""
    settle = max(CLOCK_RATE_SETTLE_WALL_S, CLOCK_RATE_SETTLE_VEHICLE_S / speedup)
    if wall_since_found < settle or not rate:
        return False
    return abs(rate - speedup) > CLOCK_RATE_TOLERANCE * speedup


class FlightWatch(RunModule):
    def __init__(self, ctx: Any) -> None:
        super().__init__(ctx)
        self._rate_warned: set[str] = set()
        self._recent: dict[str, deque[tuple[int, str]]] = {}

    def on_message(self, track: DroneTrack, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
            with track.lock:
                was_grounded = track.machine.grounded
                self.ctx.emit_transitions(track, track.machine.heartbeat(armed, time.monotonic()))
                grounded = track.machine.grounded and not was_grounded
            if grounded:
                self._grounded(track)
        elif mtype == "STATUSTEXT":
            text = statustext(msg)
            if text:
                self._recent.setdefault(track.name, deque(maxlen=RECENT_LINES)).append(
                    (int(msg.severity), text))
        elif mtype == "MISSION_ITEM_REACHED":
            with track.lock:
                first = track.machine.waypoint_reached(int(msg.seq))
            if first:
                self.ctx.emit("waypoint_reached", track.name, seq=int(msg.seq),
                              **self.ctx.position_fields(track))

    def _grounded(self, track: DroneTrack) -> None:
        # The most severe of its last lines ("GCS Failsafe - Disarming" is CRITICAL, the
        # "Disarming motors" after it INFO), the latest of those.
        recent = list(self._recent.get(track.name, ()))
        said = min(reversed(recent), key=lambda line: line[0])[1] if recent else ""
        reason = f"the autopilot said {said!r}" if said else "no STATUSTEXT from the autopilot"
        message = (f"{track.name} disarmed on the ground after its start ({reason}); it will "
                   "not take off in this run")
        self.ctx.emit("error", track.name, reason=said, message=message,
                      **self.ctx.position_fields(track))
        self.ctx.report.fail(message)

    def on_link_event(self, event: LinkEvent, track: DroneTrack | None) -> None:
        name = track.name if track else (f"sysid {event.sysid}" if event.sysid else None)
        if event.kind == "vehicle_lost":
            if track is not None:
                track.machine.link_lost()
            self.ctx.emit("vehicle_lost", name, sysid=event.sysid, link=event.link_url,
                          message=event.detail)
        elif event.kind == "vehicle_found" and event.again and track is not None:
            track.machine.link_found()
            self.ctx.emit("vehicle_found", name, sysid=event.sysid, link=event.link_url,
                          again=True)
        elif event.kind == "vehicle_rebooted":
            if track is not None:  # its time_boot_ms restarted: map it onto the run afresh
                track.boot_map = BootTimeMap()
            self.ctx.emit("vehicle_rebooted", name, sysid=event.sysid, link=event.link_url,
                          message=event.detail)
        elif event.kind == "telemetry_rejected":
            self.ctx.emit("warning", name, sysid=event.sysid, link=event.link_url,
                          message=f"implausible telemetry dropped (counted in the report; "
                                  f"first: {event.detail})")
        elif event.kind == "position_jump":
            self.ctx.emit("warning", name, sysid=event.sysid, link=event.link_url,
                          message=f"position jumped and stayed: {event.detail}")
        elif event.kind in ("link_closed", "link_restored"):
            self.ctx.emit(event.kind, None, link=event.link_url, message=event.detail)

    def on_tick(self, t: float) -> None:
        for track in self.ctx.drones:
            state = track.vehicle.state()
            if state is None:
                continue
            self._check_clock_rate(track, state.clock_rate)
            with track.lock:
                self.ctx.emit_transitions(track, track.machine.observe(FlightSnapshot.of(state), t))

    def _check_clock_rate(self, track: DroneTrack, rate: float | None) -> None:
        """--connect: t is wall time x --speedup; say once if the vehicle's clock disagrees."""
        if self.ctx.embedded or track.name in self._rate_warned:
            return  # embedded drones run on the run's own clock
        speedup = self.ctx.options.speedup
        if not clock_rate_off(rate, speedup, time.monotonic() - track.found_wall):
            return
        self._rate_warned.add(track.name)
        sysid = track.vehicle.sysid
        self.ctx.emit("warning", track.name, sysid=sysid, clock_rate=round(rate, 2),
                      speedup=speedup,
                      message=f"{track.name} (sysid {sysid}) runs its clock at {rate:.2f}x "
                              f"wall time, not --speedup {speedup:g}x: event t is wall time "
                              f"x {speedup:g}")

    def on_finish(self) -> None:
        report = self.ctx.report
        for track in self.ctx.drones:  # the cause first: a lost vehicle explains a missing drop
            m = track.machine
            entry = report.vehicle(track.name)
            state = track.vehicle.state()
            if entry is not None:
                entry.update(landed=m.landed, lost=m.lost, dropped=m.has_dropped)
                if m.grounded:
                    entry["disarmed_on_ground"] = True
                if state is not None and state.rejected:
                    entry["rejected_telemetry"] = dict(state.rejected)
                if track.home_alt_m is not None:  # what the AMSL take-off was built on
                    entry["mission_home_alt_m"] = track.home_alt_m
                home = state.home if state is not None else None
                if home is not None:  # where the autopilot says home is (HOME_POSITION)
                    entry["home_reported"] = {"lat": home.lat, "lon": home.lon,
                                              "alt": home.alt_amsl_m}
            if m.lost:
                lost_after = track.vehicle.link.lost_after_s
                report.fail(f"{track.name} was lost (no HEARTBEAT for {lost_after:g} s)")
        if self.ctx.drones and all(d.machine.landed for d in self.ctx.drones):
            report.stage("landed")
        # Vehicles are never commanded on the way out: those still flying fly their own
        # mission to its end (return to launch).
        report.extra["airborne_at_exit"] = [d.name for d in self.ctx.drones if d.machine.flying]


def describe_drones(ctx: Any) -> list[str]:
    """Per drone, one line: what it is doing and what it will do without the GCS."""
    lines = []
    for track in ctx.drones:
        state, m = track.vehicle.state(), track.machine
        if state is None or m.lost:
            lines.append(f"  {track.name}: no link; it flies whatever it was flying")
            continue
        rel = state.position.relative_alt_m if state.position is not None else None
        where = f"{rel:.0f} m above home" if rel is not None else "position unknown"
        doing = f"{state.mode or 'mode ?'}, {'armed' if state.armed else 'disarmed'}, {where}"
        if not state.armed:
            plan = "stays on the ground"
        elif state.mode in ("RTL", "AUTO.RTL", "LAND", "AUTO.LAND"):
            plan = "is coming home and will land"
        elif state.mode in ("AUTO", "AUTO.MISSION"):
            item = state.mission_current
            plan = (f"flies its mission to its end (item {item}, then RTL)" if item is not None
                    else "flies its mission to its end (then RTL)")
        else:
            plan = "holds its mode: the pilot or its failsafes decide"
        lines.append(f"  {track.name} (sysid {track.vehicle.sysid}): {doing}; it {plan}")
    return ["gcs plan: stopping; the drones:", *lines] if lines else []
