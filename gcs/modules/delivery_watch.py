"""Delivery: the pre-drop checks, and a payload place that ended without releasing.

Once a drone heads for its drop item (MISSION_CURRENT at the drop waypoint), the pre-drop
checks run once, from what the vehicle itself reports:
- the gripper: pre-flight's `payload_release` (the gripper is configured and answered);
- the wind: the vehicle's own estimate (ArduPilot WIND, PX4 WIND_COV) at most the method's
  limit (`delivery.max_wind_mps`), its variance (PX4 only) at most `max_wind_var_m2s2`;
  with a `release`, the fall drift that wind predicts beside the planned offset: more than
  REOFFSET_M apart, the release point is moved upwind by the vehicle's own estimate (the
  mission re-uploaded and verified, gcs.modules.retarget; event `release_reoffset`);
- the height above the ground: a downward rangefinder where the vehicle has one, else the
  height above home, said as such (terrain-free: the ground is taken at home altitude).
A wind over the limit refuses the drop: the drone is sent home (RTL) with its payload, the
event `drop_refused` names the reason and the report fails. Every check goes into the
event `pre_drop` and the report's drop entry (`pre_drop`).

ArduCopter's "PayloadPlace: Reached maximum descent" means the place found no ground within
its maximum descent and climbed back without releasing: the event `place_failed`, a
failure in the report; the vehicle goes on with its mission (home).
"""

from __future__ import annotations

import math
import threading
from typing import Any

from gcs.core.module import DroneTrack, RunModule
from gcs.mavlink.vehicle_state import statustext
from gcs.plan.air_plan import LOAD_HANG_M, drop_waypoint_seq
from planner.delivery import ballistic_drift, wind_vector_from

PLACE_NO_GROUND = "PayloadPlace: Reached maximum descent"
REOFFSET_M = 0.5  # the vehicle's wind moves the release point more: upload the new point


class DeliveryWatch(RunModule):
    def __init__(self, ctx: Any) -> None:
        super().__init__(ctx)
        self._checked: set[str] = set()
        self._failed_places: set[str] = set()
        self._lock = threading.Lock()

    def on_message(self, track: DroneTrack, msg: Any) -> None:
        if msg.get_type() != "STATUSTEXT" or not statustext(msg).startswith(PLACE_NO_GROUND):
            return
        with self._lock:
            if track.name in self._failed_places:
                return
            self._failed_places.add(track.name)
        why = (f"{track.name}: payload place ended without releasing (no ground within "
               f"max_descent_m {track.drop.max_descent_m:g} m)" if track.drop else
               f"{track.name}: payload place ended without releasing")
        self.ctx.emit("place_failed", track.name, message=why, text=statustext(msg))
        self.ctx.report.fail(why)
        entry = self._entry(track)
        if entry is not None:
            entry["delivery"] = "no_release"

    def on_tick(self, t: float) -> None:
        for track in list(self.ctx.drones):
            if track.name in self._checked or track.drop is None:
                continue
            state = track.vehicle.state() if track.vehicle is not None else None
            wp = drop_waypoint_seq(track.items)
            with track.lock:
                dropped = track.machine.has_dropped
            if (state is None or wp is None or dropped or state.mission_current is None
                    or state.mission_current < wp):
                continue
            self._checked.add(track.name)
            self._check(track, state)

    def _check(self, track: DroneTrack, state: Any) -> None:
        drop = track.drop
        checks: dict[str, Any] = {"method": drop.method}
        preflight = (self.ctx.report.vehicle(track.name) or {}).get("preflight") or []
        grip = next((r for r in preflight if r.get("check") == "payload_release"), None)
        checks["gripper"] = grip.get("result", "unknown") if grip else "unknown"
        refusal = None
        if state.wind_mps is None:
            checks["wind"] = "no estimate from the vehicle"
        else:
            checks["wind"] = {"from_deg": round(state.wind_from_deg, 1),
                              "speed_mps": round(state.wind_mps, 2),
                              "limit_mps": drop.wind_limit_mps}
            if state.wind_mps > drop.wind_limit_mps:
                refusal = (f"wind {state.wind_mps:.1f} m/s is over the {drop.method} limit "
                           f"{drop.wind_limit_mps:g} m/s")
            if state.wind_var_m2s2 is not None:
                checks["wind"]["var_m2s2"] = round(state.wind_var_m2s2, 3)
                if state.wind_var_m2s2 > drop.wind_var_limit and refusal is None:
                    refusal = (f"wind variance {state.wind_var_m2s2:.2f} m2/s2 is over "
                               f"{drop.wind_var_limit:g}")
            if drop.method == "release":
                scen = self.ctx.scenario
                agent = next(a for a in scen.drones if a.id == track.name)
                payload = scen.payload_of(agent)
                fall = ballistic_drift(drop.altitude_m - LOAD_HANG_M, payload.mass_kg,
                                       payload.drag_area_m2,
                                       wind_vector_from(state.wind_from_deg, state.wind_mps))
                checks["drift_m"] = {"planned": [round(x, 2) for x in drop.drift],
                                     "vehicle_wind": [round(x, 2) for x in fall.drift]}
                if refusal is None and math.dist(fall.drift, drop.drift) > REOFFSET_M:
                    threading.Thread(target=self._reoffset, args=(track, fall.drift),
                                     daemon=True, name=f"reoffset-{track.name}").start()
        if state.rangefinder_m is not None:
            checks["height"] = {"m": round(state.rangefinder_m, 2), "source": "rangefinder"}
        else:
            rel = state.position.relative_alt_m if state.position is not None else None
            checks["height"] = {"m": None if rel is None else round(rel, 2),
                                "source": "above home (terrain-free: ground at home altitude)"}
        entry = self._entry(track)
        if entry is not None:
            entry["pre_drop"] = checks
        self.ctx.emit("pre_drop", track.name, refused=refusal is not None, **checks)
        if refusal is None:
            return
        why = f"{track.name}: drop refused: {refusal}; sent home with its payload"
        self.ctx.emit("drop_refused", track.name, message=why, reason=refusal)
        self.ctx.report.fail(why)
        if entry is not None:
            entry["delivery"] = "refused"
        operator = getattr(self.ctx, "operator", None)
        if operator is not None:  # the acks are awaited off the loop
            threading.Thread(target=operator.execute, args=("rtl", track.name),
                             kwargs={"source": "pre_drop"}, daemon=True,
                             name=f"refuse-{track.name}").start()

    def _reoffset(self, track: DroneTrack, drift: tuple[float, float]) -> None:
        """Move a release upwind by the drift of the vehicle's own wind estimate."""
        from gcs.modules.retarget import RetargetError, retarget, too_late

        late = too_late(track)
        old = track.drop.drift
        if late is not None:
            self.ctx.emit("release_reoffset", track.name, done=False, reason=late)
            return
        try:
            done = retarget(track, track.drop.enu, self.ctx.scenario, drift=drift)
        except RetargetError as exc:
            self.ctx.emit("release_reoffset", track.name, done=False, reason=str(exc))
            return
        self.ctx.emit("release_reoffset", track.name, done=True, heading=done.heading,
                      from_drift_m=[round(x, 2) for x in old],
                      to_drift_m=[round(x, 2) for x in drift],
                      message=f"{track.name}: release point moved upwind by the vehicle's "
                              f"wind estimate ({math.dist(old, drift):.1f} m)")

    def _entry(self, track: DroneTrack) -> dict[str, Any] | None:
        return next((d for d in self.ctx.report.drops if d["vehicle"] == track.name), None)
