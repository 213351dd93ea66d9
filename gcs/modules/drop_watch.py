"""Drops: each drone's release, from what its autopilot reports, recorded exactly once.

Each prepared drone gets a DropDetector (gcs.mavlink.drop_detector) fed every message from its own
(link, sysid, compid) and every message sent to it. The fallback evidence, for a release
whose STATUSTEXT lines were all lost, is the drone's sensor robot joining the ground layer.
A drop goes into the report (planned vs actual, error), the event log and, where the GCS
hosts simulated ground robots for real drones, spawns the sensor robot there (the
`on_drop` hook, gcs.modules.embedded).

Each drop is measured where it landed: the report entry's `release` (where the drone let
go, its height above the ground: a downward rangefinder where the vehicle has one, else
above home), `landing` (the sensor robot's first pose on the ground, else for a place the
place point) and `landing_error_m` against the plan. A release higher than the method
allows (`max_release_height_m`) is the event `release_too_high` and a failure; after
ArduCopter's "PayloadPlace: Releasing the gripper" (its touch-down detection: the load is on
the ground) the release height is the autopilot's word, not the last position sample, which a
delayed telemetry stream can leave seconds and metres behind.

A sensor robot that joins while its drone has not yet reported a release waits
SENSOR_GRACE_S of run time for the MAVLink evidence (a place spawns the sensor at touch-down,
and Zenoh can beat the release line over MAVLink); only then is it the drop's evidence.
"""

from __future__ import annotations

import math
import threading
from typing import Any

from gcs.core.module import DroneTrack, RunModule
from gcs.mavlink import mission
from gcs.mavlink.drop_detector import Drop, DropDetector
from gcs.plan.air_plan import drop_waypoint_seq
from planner.geo import enu2_to_latlon, latlon_to_enu2

# report.extra["rejected"]["releases"] keys: why a release was not believed.
REJECT_CODES = ("before_takeoff", "before_drop_waypoint", "far_from_drop")
SENSOR_GRACE_S = 3.0  # run seconds a joined sensor waits for its drone's release evidence
_PLACE_RELEASING = "payloadplace: releasing the gripper"


def release_refusal(*, airborne: bool, direct: bool, progress: int | None,
                    waypoint: int | None, enu: tuple[float, float] | None,
                    planned_enu: tuple[float, float] | None,
                    radius_m: float) -> tuple[str, str] | None:
    """Why a release cannot be the drone's drop, as (code, sentence), or None: the rules a
    live release and a recorded one (gcs.run.resume_checks) both pass.

    `progress`: the mission's reached or current item (None: unknown); `direct`: a release
    the GCS commanded (exempt from the waypoint and the radius); `enu`: where it happened
    (None: no position, recorded as a drop without one).
    """
    if not airborne:
        return "before_takeoff", "the drone has not taken off"
    if not direct and waypoint is not None and progress is not None and progress < waypoint:
        return "before_drop_waypoint", (
            f"the mission is at item {progress}, before the drop waypoint (item {waypoint})")
    if enu is None or planned_enu is None:
        return None
    off = math.dist(enu, planned_enu)
    if not direct and not off <= radius_m:  # NaN is far
        return "far_from_drop", (f"{off:.0f} m from the planned drop point "
                                 f"(release_radius_m {radius_m:g})")
    return None


class DropWatch(RunModule):
    def __init__(self, ctx: Any) -> None:
        super().__init__(ctx)
        self._detectors: dict[str, DropDetector] = {}
        self.rejected: dict[str, int] = {}  # releases not believed, by reason code
        self._first_poses: dict[str, tuple[float, float]] = {}  # sensor id -> first pose
        self._placed: set[str] = set()  # drones whose autopilot said it released on touch-down
        # drone -> (sensor id, where it joined, run time): evidence waiting for MAVLink's
        self._pending: dict[str, tuple[str, tuple[float, float], float]] = {}
        self._pending_lock = threading.Lock()

    def on_prepared(self, track: DroneTrack) -> None:
        v = track.vehicle
        self._detectors[track.name] = DropDetector(v.autopilot, mission.gripper_seq(track.items),
                                                   sysid=v.sysid)

    def on_message(self, track: DroneTrack, msg: Any) -> None:
        detector = self._detectors.get(track.name)
        if detector is None:
            return
        if msg.get_type() == "STATUSTEXT" and str(msg.text).lower().startswith(_PLACE_RELEASING):
            self._placed.add(track.name)
        drop = detector.feed(msg)
        if drop is not None:
            self._on_drop(track, drop)

    def on_sent(self, track: DroneTrack, msg: Any) -> None:
        detector = self._detectors.get(track.name)
        if detector is not None:
            detector.feed_sent(msg)

    def _on_drop(self, track: DroneTrack, drop: Drop) -> None:
        refusal = self._implausible(track, drop)
        if refusal is not None:
            self._reject(track, drop, *refusal)
            return
        self.record(track, drop.lat, drop.lon, drop.relative_alt, drop.source,
                    detail=drop.detail, vehicle_time_s=drop.t_boot_s,
                    at=self._run_time_of(track, drop.t_boot_s))

    def _implausible(self, track: DroneTrack, drop: Drop) -> tuple[str, str] | None:
        """Why this release cannot be the drone's drop, as (code, sentence), or None.

        A release counts only after take-off, with the mission at or past the drop
        waypoint (the reached or current item; a direct release the GCS commanded is
        exempt) and within flight.release_radius_m of the planned point. The component
        is already the autopilot's: DropWatch only ever sees the drone's own messages.
        """
        with track.lock:
            airborne = track.machine.airborne
        waypoint = drop_waypoint_seq(track.items)
        state = track.vehicle.state()
        progress = None
        if state is not None:
            progress = max(state.mission_reached if state.mission_reached is not None else -1,
                           state.mission_current if state.mission_current is not None else -1)
        enu = None
        if drop.lat is not None and drop.lon is not None and track.drop is not None:
            enu = latlon_to_enu2(drop.lat, drop.lon, self.ctx.scenario.origin)
        return release_refusal(airborne=airborne, direct=drop.source == "command_ack",
                               progress=progress, waypoint=waypoint, enu=enu,
                               planned_enu=track.drop.enu if track.drop else None,
                               radius_m=self.ctx.scenario.flight.release_radius_m)

    def _reject(self, track: DroneTrack, drop: Drop, code: str, why: str) -> None:
        """Logged with its reason; the detector waits for the real release. The report
        counts refusals by `code` (REJECT_CODES), a key that does not change with the
        figures in the sentence."""
        detector = self._detectors.get(track.name)
        if detector is not None:
            detector.rearm()
        self.rejected[code] = self.rejected.get(code, 0) + 1
        fields: dict[str, Any] = {"evidence": drop.source, "reason": why, "code": code}
        if drop.lat is not None and drop.lon is not None:
            fields.update(lat=drop.lat, lon=drop.lon, alt=drop.relative_alt)
        self.ctx.emit("rejected_release", track.name, message=f"release not believed: {why}",
                      **fields)

    def _run_time_of(self, track: DroneTrack, boot_s: float | None) -> float | None:
        """The run's t of a moment the vehicle stamped with its time_boot_ms, if known."""
        if boot_s is None:
            return None
        t = track.boot_map.run_time(boot_s)
        return None if t is None else min(t, self.ctx.now())  # never in the future

    def on_robot_joined(self, robot_id: str, enu: tuple[float, float], t: float) -> None:
        """A planned sensor robot is on the ground and talking: its drone has dropped it.

        The fallback evidence for a release whose STATUSTEXT lines were both lost (a lossy
        radio): the position is where the sensor landed, not where its drone was.
        """
        track = next((d for d in self.ctx.drones if d.drop and d.drop.sensor_id == robot_id),
                     None)
        if track is None or robot_id in self.ctx.initial_robots:
            return  # a sensor already talking in its drone's gripper is not a drop
        from gcs.modules.ground_admission import release_refusal

        self._first_poses.setdefault(robot_id, (float(enu[0]), float(enu[1])))
        entry = self._entry(track)
        if entry is not None and entry.get("actual"):
            self._landing(entry, self._first_poses[robot_id], "sensor_first_pose")
        with track.lock:
            if track.machine.has_dropped or release_refusal(track, enu) is not None:
                return
        with self._pending_lock:
            self._pending.setdefault(track.name, (robot_id, (float(enu[0]), float(enu[1])),
                                                  self.ctx.now()))

    def on_tick(self, t: float) -> None:
        self._flush_pending(self.ctx.now() - SENSOR_GRACE_S)

    def _flush_pending(self, joined_by: float) -> None:
        """Sensors that joined by `joined_by` (run time) and still have no release from their
        drone: their joining is the drop."""
        with self._pending_lock:
            due = [(name, p) for name, p in self._pending.items() if p[2] <= joined_by]
            for name, _ in due:
                del self._pending[name]
        for name, (robot_id, enu, _) in due:
            track = next((d for d in self.ctx.drones if d.name == name), None)
            if track is None:
                continue
            with track.lock:
                if track.machine.has_dropped:
                    continue
            lat, lon = enu2_to_latlon(enu, self.ctx.scenario.origin)
            self.record(track, lat, lon, None, "sensor_appeared",
                        detail=f"{robot_id} announced itself with no release seen from {name}")

    def record(self, track: DroneTrack, lat: float | None, lon: float | None,
               alt: float | None, evidence: str, *, at: float | None = None,
               **extra: Any) -> None:
        """The drop of `track`, exactly once: report entry, event, sensor robot.

        `at`: when it happened on the run clock (the vehicle's own time of the evidence);
        default now, for evidence with no vehicle time.
        """
        with track.lock:
            if not track.machine.dropped():
                return
        ctx = self.ctx
        t = ctx.now() if at is None else at
        sensor = track.drop.sensor_id if track.drop else None
        fields: dict[str, Any] = {"sensor": sensor, "evidence": evidence, **extra}
        enu: tuple[float, float] | None = None
        if lat is not None and lon is not None:
            enu = latlon_to_enu2(lat, lon, ctx.scenario.origin)
            entry = ctx.report.record_actual_drop(track.name, lat, lon, enu, alt, t)
            entry["evidence"] = evidence
            fields.update(lat=lat, lon=lon, alt=alt, enu=enu, error_m=entry["error_m"])
            self._measure(track, entry, lat, lon, enu, alt, evidence)
            if entry.get("landing_error_m") is not None:
                fields["landing_error_m"] = entry["landing_error_m"]
        else:
            ctx.report.fail(f"{track.name} dropped before reporting any position")
        ctx.emit("drop", track.name, at=t, **fields)
        if sensor is not None and enu is not None:
            ctx.hooks.call("on_drop", track, sensor, enu)

    def _entry(self, track: DroneTrack) -> dict[str, Any] | None:
        return next((d for d in self.ctx.report.drops if d["vehicle"] == track.name), None)

    def _measure(self, track: DroneTrack, entry: dict[str, Any], lat: float, lon: float,
                 enu: tuple[float, float], alt: float | None, evidence: str) -> None:
        """The release and, where known yet, the landing of a recorded drop."""
        drop = track.drop
        if drop is None:
            return
        entry["method"] = drop.method
        if evidence != "sensor_appeared":  # the drone's own position at the release
            state = track.vehicle.state() if track.vehicle is not None else None
            ranged = state.rangefinder_m if state is not None else None
            height = ranged if ranged is not None else alt
            source = "rangefinder" if ranged is not None else "above home"
            touched_down = track.name in self._placed
            if touched_down:
                source = "autopilot touch-down (PayloadPlace); last position " + source
            entry["release"] = {
                "enu": [round(enu[0], 3), round(enu[1], 3)], "lat": lat, "lon": lon,
                "height_m": None if height is None else round(height, 2),
                "height_source": source}
            if not touched_down and height is not None and height > drop.max_release_height_m:
                why = (f"{track.name} released {height:.1f} m above the ground, higher than "
                       f"its {drop.method} allows ({drop.max_release_height_m:g} m)")
                self.ctx.emit("release_too_high", track.name, message=why,
                              height_m=round(height, 2), limit_m=drop.max_release_height_m)
                self.ctx.report.fail(why)
            if drop.method == "place":
                self._landing(entry, enu, "place_point")
        else:
            self._landing(entry, enu, "sensor_first_pose")
        first = self._first_poses.get(drop.sensor_id)
        if first is not None:
            self._landing(entry, first, "sensor_first_pose")

    def _landing(self, entry: dict[str, Any], enu: tuple[float, float], source: str) -> None:
        """Where the payload came to rest; the sensor's own pose wins over the place point."""
        if entry.get("landing", {}).get("source") == "sensor_first_pose":
            return
        lat, lon = enu2_to_latlon(enu, self.ctx.scenario.origin)
        entry["landing"] = {"enu": [round(enu[0], 3), round(enu[1], 3)], "lat": lat,
                            "lon": lon, "source": source}
        planned = entry.get("planned")
        entry["landing_error_m"] = (round(math.dist(planned["enu"], enu), 3) if planned
                                    else None)

    def on_release_unseen(self, track: DroneTrack, lat: float | None, lon: float | None,
                          evidence: str, detail: str) -> None:
        self.record(track, lat, lon, None, evidence, detail=detail)

    def on_finish(self) -> None:
        self._flush_pending(math.inf)
        report = self.ctx.report
        missing = [d.drone_id for d in self.ctx.plan.drops
                   if not any(r["vehicle"] == d.drone_id and r.get("actual")
                              for r in report.drops)]
        if self.ctx.plan.drops and not missing:
            report.stage("dropped")
        elif missing and self.ctx.launch_t is not None:
            report.fail(f"no drop from {', '.join(missing)}")
        if self.rejected:
            report.extra.setdefault("rejected", {})["releases"] = dict(self.rejected)

