"""`gcs plan --resume RUN_DIR`: take over a run whose GCS crashed, without flying it again.

The crashed run left RUN_DIR/run.json (gcs.modules.run_record), its events and its last report. A
resume reads them back (`load_saved`), then, before anything in RUN_DIR is touched, checks
that the vehicles still fly this run (`check_vehicles`): every drone answers on its link as
the same (sysid, compid, autopilot), holds the mission this run uploaded (MISSION_CURRENT's
mission_id where the autopilot gives one, else the items downloaded and compared with
gcs.mavlink.mission.verify), and was started. Then the run goes on
(gcs.app.resume.execute_resume): the same
clock, a `resumed` event appended to the same events file, each drone put in the phase it
is in (`resume_tracks`) with no upload, no arm and no start, and the report completed.

A drop is counted once across the two runs: one the crashed run recorded (in its events or
report) is kept as it is; one that happened while no GCS was watching (the mission past its
gripper item, or the sensor robot talking on Zenoh) is recorded once, when the resume sees
it; one still to come is watched for as usual.

Only --connect runs whose robots live elsewhere (--zenoh / --zenoh-config) can be resumed:
the embedded simulators died with the GCS that hosted them.

Refusals are one line each and leave the run's events and report untouched: a missing or
corrupt record, a run that ended, or vehicles that fly another mission are the operator's
error (exit 2); vehicles that do not answer are a failed run (exit 1). The check's own tlog
is kept beside the run's.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.core.clock import RunClock
from gcs.core.module import DroneTrack, RunContext
from gcs.core.options import ResumeRefused, RunOptions, inside_run_dir
from gcs.errors import RunFailed, UserError
from gcs.mavlink.autopilot import Autopilot
from gcs.mavlink.link import LinkError, LinkSigning, MavLink
from gcs.mavlink.mission import MissionError, MissionItem, delivery_seq
from gcs.modules.run_record import RECORD_VERSION, RUN_RECORD, sha256_of
from gcs.modules.run_seal import SealError, check_seal
from gcs.output.events import Event
from gcs.output.report import RunReport
from gcs.run import resume_checks
from protocol.signing import TIMESTAMP_FILE, TimestampSource

HEARTBEAT_WAIT_S = 10.0  # wall seconds for each of the run's vehicles to answer
TELEMETRY_WAIT_S = 3.0  # wall seconds for a position and MISSION_CURRENT after connecting
MISSION_STATE_COMPLETE = 5  # MISSION_STATE (common.xml): the mission has run to its end


@dataclass
class SavedDrone:
    name: str
    link: str
    sysid: int
    compid: int
    autopilot: Autopilot
    items: list[MissionItem]
    home_alt_m: float | None
    mission_id: int | None
    home_latlon: tuple[float, float] | None = None


@dataclass
class SavedRun:
    """What the crashed run left in RUN_DIR."""

    run_dir: Path
    record: dict[str, Any]
    scenario_file: Path
    drones: dict[str, SavedDrone]
    events: list[Event]
    report: dict[str, Any] | None  # the last report it wrote (refreshed every 2 s), if any
    prefix: str | None = None  # this resume's tlog names (tlog_prefix)
    check_tlogs: list[str] = field(default_factory=list)  # check_vehicles' own
    # The signing timestamps check_vehicles started, which the run goes on with: one source
    # per process (a second would start a reservation ahead, past the vehicles' window).
    timestamps: TimestampSource | None = None

    def events_of(self, name: str) -> list[Event]:
        return [e for e in self.events if e.get("vehicle") == name]

    def recorded_drop(self, name: str) -> bool:
        """The crashed run recorded this drone's drop (a drop event or a report entry)."""
        if any(e["type"] == "drop" for e in self.events_of(name)):
            return True
        drops = (self.report or {}).get("drops") or []
        return any(d.get("vehicle") == name and d.get("actual") for d in drops)

    @property
    def crashed_at_t(self) -> float | None:
        return self.events[-1].get("t") if self.events else None


# Reading RUN_DIR ----------------------------------------------------------------------------

def load_saved(run_dir: Path) -> SavedRun:
    """RUN_DIR's record, events and report; UserError (one line) if it cannot be resumed."""
    flag = f"--resume {run_dir}"
    path = run_dir / RUN_RECORD
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"{flag}: no {RUN_RECORD} there (not the folder of a live run)"
                        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{flag}: {RUN_RECORD} is unreadable: {exc}") from None
    if not isinstance(record, dict):
        raise UserError(f"{flag}: {RUN_RECORD} is not a run record")
    try:
        return _saved_run(run_dir, record)
    except (ResumeRefused, SealError) as exc:
        raise UserError(f"{flag}: {RUN_RECORD}: {exc}") from None
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise UserError(f"{flag}: {RUN_RECORD} is incomplete or corrupt ({type(exc).__name__}: "
                        f"{exc})") from None


def _saved_run(run_dir: Path, record: dict[str, Any]) -> SavedRun:
    flag = f"--resume {run_dir}"
    if record.get("version") != RECORD_VERSION:
        raise UserError(f"{flag}: {RUN_RECORD} version {record.get('version')!r}, this GCS "
                        f"reads {RECORD_VERSION}")
    options = record["options"]
    if record["mode"] != "connect":
        raise UserError(f"{flag}: that run flew the embedded simulators, which ended with its "
                        "GCS: there is nothing left to resume")
    if not options.get("zenoh") and not options.get("zenoh_config"):
        raise UserError(f"{flag}: that run simulated its ground robots inside the GCS, which "
                        "ended with it; only runs with --zenoh can be resumed")
    check_seal(record)  # before anything but a refusal in it is believed
    resume_checks.check_record_numbers(record)
    scenario = record["scenario"]
    if not isinstance(scenario["copy"], str) or "/" in scenario["copy"] or "\\" in scenario["copy"]:
        raise ValueError(f"scenario.copy {scenario['copy']!r} is not a file name in RUN_DIR")
    scenario_file = inside_run_dir("scenario.copy", Path(scenario["copy"]), run_dir)
    if not scenario_file.is_file():
        raise UserError(f"{flag}: the scenario copy {scenario_file} is missing")
    if sha256_of(scenario_file) != scenario["sha256"]:
        raise UserError(f"{flag}: {scenario_file} changed since the run (sha256 differs)")
    drones = {}
    for name, d in record["drones"].items():
        if "items" not in d:
            raise UserError(f"{flag}: {name}'s mission was never verified in that run: "
                            "nothing was flown to resume")
        drones[name] = SavedDrone(
            name=name, link=str(d["link"]), sysid=int(d["sysid"]), compid=int(d["compid"]),
            autopilot=Autopilot(d["autopilot"]), items=[MissionItem(**it) for it in d["items"]],
            home_alt_m=d.get("home_alt_m"), mission_id=d.get("mission_id"),
            home_latlon=_latlon(d.get("home_latlon")))
    if not drones:
        raise UserError(f"{flag}: that run had found no drone yet: nothing to resume")
    events = _read_events(inside_run_dir("--events", Path(options["events_path"]), run_dir))
    resume_checks.check_events(events, record)
    if events and events[-1]["type"] == "done":
        raise UserError(f"{flag}: that run ended (its events end with done): nothing to resume")
    report = None
    report_path = inside_run_dir("--report", Path(options["report_path"]), run_dir)
    if report_path.is_file():
        try:
            report = json.loads(report_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            report = None  # rebuilt from the events
        if not isinstance(report, dict):
            report = None
    return SavedRun(run_dir, record, scenario_file, drones, events, report)


def _latlon(value: Any) -> tuple[float, float] | None:
    """A recorded [lat, lon] (the vehicle's home the mission was built on), or None."""
    if isinstance(value, list) and len(value) == 2:
        return (float(value[0]), float(value[1]))
    return None


def _read_events(path: Path) -> list[Event]:
    """The crashed run's events; a last line a SIGKILL cut short is left out."""
    events: list[Event] = []
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        return events
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"--resume: the events file {path} is unreadable: {exc}") from None
    for line in lines:
        try:
            ev = json.loads(line)
        except json.JSONDecodeError:
            continue
        events.append(ev)  # check_events says which line is not an event
    return events


def resume_options(saved: SavedRun, scenario: Any, given: dict[str, Any]) -> RunOptions:
    """The crashed run's own settings (RunOptions.from_record), with `given`: the flags the
    resume may take (--connect / --zenoh replace the run's own); UserError if they do not fit
    the run (a signed run without its key)."""
    try:
        options = RunOptions.from_record(saved.record["options"], scenario=scenario,
                                         run_dir=saved.run_dir, given=given)
        options.scenario_path = str(saved.scenario_file)  # the checked copy, not the original
        return options
    except ResumeRefused as exc:
        raise UserError(f"--resume {saved.run_dir}: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise UserError(f"--resume {saved.run_dir}: {RUN_RECORD}'s options are incomplete or "
                        f"corrupt ({type(exc).__name__}: {exc})") from None


# Before touching RUN_DIR: do the vehicles fly this run? ---------------------------------------

def tlog_prefix(saved: SavedRun) -> str:
    """`resumeN-`: the Nth resume's tlogs stand beside the crashed run's, never over them."""
    if saved.prefix is None:
        n = 1 + len(((saved.report or {}).get("resumes")) or [])
        while any(saved.run_dir.glob(f"resume{n}-*.tlog")):
            n += 1
        saved.prefix = f"resume{n}-"
    return saved.prefix


def check_vehicles(options: RunOptions, saved: SavedRun) -> None:
    """Every drone of the run answers as itself, flies the run's mission and was started.

    UserError if they fly something else, RunFailed if they cannot be reached; nothing is
    sent but a mission download (signed, for a signed run), and nothing in RUN_DIR is
    written but its tlog (`resumeN-check-linkI-URL.tlog`, the evidence of what was asked and
    answered) and, for a signed run, the signing timestamp's reservation.
    """
    links: dict[str, MavLink] = {}
    prefix = tlog_prefix(saved)
    timestamps = saved.timestamps = _signing_timestamps(options)
    try:
        for i, url in enumerate(options.connect):
            safe = "".join(c if c.isalnum() else "_" for c in url).strip("_")
            tlog = saved.run_dir / f"{prefix}check-link{i + 1}-{safe}.tlog"
            saved.check_tlogs.append(str(tlog))
            signing = None
            if timestamps is not None:  # a signed run is checked signed, strict from byte 1
                signing = LinkSigning(options.signing_key, timestamps, link_id=i + 1)
            try:
                links[url] = MavLink.open(url, tlog_path=tlog, signing=signing)
            except LinkError as exc:
                raise RunFailed(f"cannot resume: {exc}") from None
        for drone in saved.drones.values():
            _check_one(options, saved, drone, list(links.values()))
    finally:
        for link in links.values():
            link.close()


def _signing_timestamps(options: RunOptions) -> TimestampSource | None:
    """The run's own signing timestamps (RUN_DIR/signing_timestamp, past the crashed run's),
    or None for an unsigned run."""
    if options.signing_key is None:
        return None
    path = options.run_dir / TIMESTAMP_FILE
    try:
        return TimestampSource(path)
    except OSError as exc:
        raise RunFailed(f"{path}: cannot write the signing timestamp: {exc.strerror}") from None


def _check_one(options: RunOptions, saved: SavedRun, drone: SavedDrone,
               links: list[MavLink]) -> None:
    flag = f"--resume {options.run_dir}"
    who = f"{drone.name} (sysid {drone.sysid})"
    link, state = _find(links, drone)
    if state is None or link is None:
        raise RunFailed(f"cannot resume: no HEARTBEAT from {who} on "
                        f"{', '.join(options.connect)} within {HEARTBEAT_WAIT_S:g} s")
    if state.autopilot is not drone.autopilot:
        raise UserError(f"{flag}: {who} is {state.autopilot.value} now, the run flew "
                        f"{drone.autopilot.value}: not this run's vehicle")
    on_board = _mission_id(link, drone) if drone.mission_id else None
    if on_board is not None:
        if on_board != drone.mission_id:
            raise UserError(f"{flag}: {who} flies another mission (mission_id {on_board}, "
                            f"the run uploaded {drone.mission_id})")
    else:
        from gcs.mavlink import mission
        try:
            back = mission.download(link, drone.sysid, drone.compid)
        except MissionError as exc:
            raise RunFailed(f"cannot resume: {who}: {exc}") from None
        problems = mission.verify(drone.items, back, drone.autopilot)
        if problems:
            raise UserError(f"{flag}: {who} flies another mission than the run uploaded: "
                            f"{problems[0]}")
    started = any(e["type"] == "mission_started" for e in saved.events_of(drone.name))
    if not started and not state.armed:
        raise UserError(f"{flag}: {who} was never started in that run and stands disarmed: "
                        "nothing to resume (fly a new run)")


def _find(links: list[MavLink], drone: SavedDrone) -> tuple[MavLink | None, Any]:
    deadline = time.monotonic() + HEARTBEAT_WAIT_S
    while time.monotonic() < deadline:
        for link in links:
            for v in link.vehicles():
                if (v.sysid, v.compid) == (drone.sysid, drone.compid):
                    return link, v
        time.sleep(0.05)
    return None, None


def _mission_id(link: MavLink, drone: SavedDrone) -> int | None:
    msg = link.wait_for(drone.sysid, "MISSION_CURRENT", timeout=TELEMETRY_WAIT_S,
                        compid=drone.compid)
    mission_id = getattr(msg, "mission_id", 0) if msg is not None else 0
    return int(mission_id) or None


# The report the run goes on with --------------------------------------------------------------

def carried_report(saved: SavedRun, fresh: RunReport) -> RunReport:
    """The crashed run's report (or `fresh`, planned afresh, if it wrote none), completed
    with what its events say and its last refresh missed (the events are flushed per line)."""
    report = RunReport.from_dict(saved.report) if saved.report else fresh
    report.extra.pop("in_progress", None)
    seen = {e["type"] for e in saved.events}
    for stage, event in (("connected", "vehicle_found"), ("mission_uploaded", "mission_uploaded"),
                         ("mission_verified", "mission_verified"), ("armed", "armed"),
                         ("started", "mission_started")):
        if event in seen:
            report.stage(stage)
    for ev in saved.events:
        if ev["type"] != "drop" or "lat" not in ev or "enu" not in ev:
            continue
        entry = next((d for d in report.drops if d["vehicle"] == ev["vehicle"]), None)
        if entry is None or not entry.get("actual"):
            entry = report.record_actual_drop(ev["vehicle"], ev["lat"], ev["lon"],
                                              tuple(ev["enu"]), ev.get("alt"), ev["t"])
            entry["evidence"] = ev.get("evidence")
    return report


# Inside the resumed LiveRun -------------------------------------------------------------------

def begin(ctx: RunContext, saved: SavedRun) -> None:
    """The run's own clock, going on from where it is now, and every module's own state from
    the record (`on_resumed`: the ground layer's H(0) and loss curve so far); `resumed` is
    the first event."""
    clock = saved.record["clock"]
    rate = float(clock["rate"])
    ctx.clock = RunClock.of_rate(rate, start_t=(time.time() - float(clock["wall_at_t0"])) * rate)
    ctx.hooks.call("on_resumed", saved.record)
    ctx.emit("resumed", None, run_dir=str(saved.run_dir), previous_events=len(saved.events),
             last_event_t=saved.crashed_at_t,
             message=f"taking over the run in {saved.run_dir}: no upload, no arming")


def adopt(ctx: RunContext, saved: SavedRun, track: DroneTrack) -> None:
    """A drone just bound to its vehicle, before any of its messages reach the modules: its
    mission as uploaded, and the phase that the crashed run's events and its HEARTBEAT say."""
    from gcs.core.drone_machine import Phase

    drone = saved.drones.get(track.name)
    v = track.vehicle
    if drone is None or (v.sysid, v.compid, v.autopilot) != (drone.sysid, drone.compid,
                                                             drone.autopilot):
        raise RunFailed(f"{track.name}: {v.describe()} is not the vehicle the run flew")
    track.resumed = True
    track.items = list(drone.items)
    track.home_alt_m = drone.home_alt_m
    track.home_latlon = drone.home_latlon
    old = saved.events_of(track.name)
    types = {e["type"] for e in old}
    state = v.state()
    if "landed" in types:
        phase = Phase.LANDED
    elif "takeoff" in types or (state is not None and state.in_air):
        phase = Phase.AIRBORNE
    else:
        phase = Phase.STARTED
    reached = {int(e["seq"]) for e in old if e["type"] == "waypoint_reached" and "seq" in e}
    with track.lock:  # armed as it is now: a change while no GCS watched is not logged
        track.machine.resume_at(phase, armed=bool(state is not None and state.armed),
                                dropped=saved.recorded_drop(track.name), reached=reached)


def resume_tracks(ctx: RunContext, saved: SavedRun) -> None:
    """Every adopted drone watched from here on, as if just prepared, with no upload, arm or
    start; a drop that no GCS saw is recorded once (`on_release_unseen`)."""
    for track in ctx.drones:
        ctx.hooks.call("on_prepared", track)  # the drop detector first of all
    for track in ctx.drones:
        _take_over(ctx, track)
    launch_t = saved.record.get("launch_t")
    ctx.launch_t = float(launch_t) if launch_t is not None else ctx.now()
    report = ctx.report
    report.extra["launch_t"] = round(ctx.launch_t, 3)
    new_tlogs = [*saved.check_tlogs, *report.extra.get("tlogs", [])]
    old_tlogs = [*((saved.report or {}).get("tlogs", [])),
                 *(t for r in report.extra.get("resumes", []) for t in r.get("tlogs", []))]
    report.extra["tlogs"] = list(dict.fromkeys([*old_tlogs, *new_tlogs]))
    report.extra.setdefault("resumes", []).append({
        "t": round(ctx.now(), 3), "tlogs": new_tlogs,
        "drones": {d.name: d.machine.phase.name.lower() for d in ctx.drones}})


def _take_over(ctx: RunContext, track: DroneTrack) -> None:
    """Telemetry, the vehicle's state in a `vehicle_resumed` event, and a drop that happened
    while no GCS watched (the mission past its gripper item, the sensor robot on Zenoh)."""
    from gcs.core.drone_machine import Phase

    v = track.vehicle
    try:
        v.commands.request_streams()  # telemetry only (a vehicle may have kept the old rates)
    except Exception as exc:
        ctx.emit("warning", track.name, message=f"stream request: {exc}")
    current = _telemetry(v)
    state = v.state()
    past_gripper = _past_gripper(track.items, current)
    sensor = track.drop.sensor_id if track.drop else None
    sensor_pose = _sensor_pose(ctx, sensor)
    released = past_gripper or sensor_pose is not None
    with track.lock:
        if state is not None and state.in_air:
            track.machine.resume_at(Phase.AIRBORNE)
        already = track.machine.has_dropped
        ctx.emit("vehicle_resumed", track.name, phase=track.machine.phase.name.lower(),
                 mode=state.mode if state else None, armed=state.armed if state else None,
                 mission_current=current.seq if current is not None else None,
                 dropped=already or released, **ctx.position_fields(track))
    if already or not released:
        return
    # Released while no GCS watched: counted now, once, where the sensor says it came down.
    from planner.geo import enu2_to_latlon

    lat = lon = None
    if sensor_pose is not None:
        lat, lon = enu2_to_latlon(sensor_pose, ctx.scenario.origin)
    seq = current.seq if current is not None else "?"
    on_zenoh = f", {sensor} on Zenoh" if sensor_pose is not None else ""
    ctx.hooks.call("on_release_unseen", track, lat, lon,
                   "sensor_present_at_resume" if sensor_pose is not None
                   else "mission_past_gripper",
                   f"released while no GCS watched; seen on resume (MISSION_CURRENT "
                   f"{seq}{on_zenoh})")


def _telemetry(vehicle: Any) -> Any:
    """A MISSION_CURRENT from the vehicle (None if it sends none), once it reports a position."""
    deadline = time.monotonic() + TELEMETRY_WAIT_S
    msg = vehicle.link.wait_for(vehicle.sysid, "MISSION_CURRENT", timeout=TELEMETRY_WAIT_S,
                                compid=vehicle.compid)
    while time.monotonic() < deadline:
        state = vehicle.state()
        if state is not None and state.position is not None:
            break
        time.sleep(0.05)
    return msg


def _past_gripper(items: list[MissionItem], current: Any) -> bool:
    """MISSION_CURRENT says the mission went beyond its gripper item, or its payload place
    (or ran to its end)."""
    if current is None:
        return False
    gripper = delivery_seq(items)
    if getattr(current, "mission_state", 0) == MISSION_STATE_COMPLETE:
        return gripper is not None
    return gripper is not None and int(current.seq) > gripper


def _sensor_pose(ctx: RunContext, sensor: str | None) -> tuple[float, float] | None:
    bridge = ctx.bridge
    if sensor is None or bridge is None or sensor not in bridge.alive():
        return None
    pose = bridge.poses().get(sensor)
    return tuple(pose.enu) if pose is not None else None
