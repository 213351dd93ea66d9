"""The GCS's delivery rules from plain messages and a plain run report: the pre-drop checks
(a release in 10 m/s of wind refused, the drone sent home), a place that found no ground,
a release higher than the method allows, the landing from the sensor's first pose."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import pytest

from gcs.core.drone_machine import DroneMachine
from gcs.mavlink.autopilot import Autopilot
from gcs.mavlink.vehicle_state import Position, VehicleState
from gcs.modules.delivery_watch import DeliveryWatch
from gcs.modules.drop_watch import DropWatch
from gcs.output.report import RunReport
from gcs.plan.air_plan import PlannedDrop, mission_items
from planner.geo import enu2_to_latlon
from planner.scenario import from_dict
from protocol.mavlink import mavlink as M
from tests.support.incidents import small_incident

ENC = M.MAVLink(None)


def _setup(method: str, wind_mps: float | None, drift=(0.0, 0.0), **limits):
    data = small_incident()
    data["agents"][0]["delivery"] = {"method": method, **limits}
    scen = from_dict(data)
    drone = scen.drones[0]
    lat, lon = enu2_to_latlon((20.0, 10.0), scen.origin)
    d = scen.delivery_of(drone)
    drop = PlannedDrop(drone.id, 3, "sensor-1", 5.0, 1.0, (20.0, 10.0), lat, lon, 10.0, 15.0,
                       method=method, max_descent_m=d.max_descent_m,
                       max_release_height_m=scen.max_release_height_of(drone),
                       wind_limit_mps=d.wind_limit_mps, drift=drift)
    items = mission_items(drop, scen, Autopilot.ARDUPILOT)
    state = VehicleState(sysid=3, compid=1, autopilot=Autopilot.ARDUPILOT, mav_type=2,
                         mission_current=3, wind_mps=wind_mps, wind_from_deg=180.0,
                         position=Position(lat, lon, 15.0, 10.0, 0))
    machine = DroneMachine()
    track = SimpleNamespace(name="drone-1", items=items, machine=machine, drop=drop,
                            vehicle=SimpleNamespace(state=lambda: state),
                            lock=threading.RLock())
    report = RunReport("test", "connect")
    report.add_vehicle("drone-1", "drone", 3, None)
    report.add_planned_drop("drone-1", "sensor-1", lat, lon, (20.0, 10.0), 10.0)
    events: list[tuple[str, dict]] = []
    commanded: list[tuple] = []
    done = threading.Event()

    def execute(*args, **kw):
        commanded.append((args, kw))
        done.set()

    ctx = SimpleNamespace(
        report=report, drones=[track], scenario=scen, initial_robots=set(), now=lambda: 5.0,
        emit=lambda type_, vehicle=None, **f: events.append((type_, f)),
        operator=SimpleNamespace(execute=execute),
        hooks=SimpleNamespace(call=lambda *a, **k: None))
    return ctx, track, report, events, commanded, done


def test_a_release_in_10_mps_of_wind_is_refused_with_the_reason_and_the_drone_sent_home():
    ctx, _track, report, events, commanded, done = _setup("release", 10.0)
    watch = DeliveryWatch(ctx)
    watch.on_tick(1.0)
    watch.on_tick(2.0)  # once per drone
    types = [t for t, _ in events]
    assert types == ["pre_drop", "drop_refused"]
    assert events[1][1]["reason"] == "wind 10.0 m/s is over the release limit 8 m/s"
    assert done.wait(5.0) and commanded == [(("rtl", "drone-1"), {"source": "pre_drop"})]
    assert report.failures and "drop refused" in report.failures[0]
    assert report.drops[0]["delivery"] == "refused"
    assert report.drops[0]["pre_drop"]["height"]["source"].startswith("above home")


def test_a_place_in_the_same_wind_goes_on_and_says_where_its_height_comes_from():
    ctx, track, report, events, commanded, _ = _setup("place", 10.0)
    track.vehicle.state().rangefinder_m = 9.6
    DeliveryWatch(ctx).on_tick(1.0)
    assert [t for t, _ in events] == ["pre_drop"] and not commanded and not report.failures
    assert events[0][1]["height"] == {"m": 9.6, "source": "rangefinder"}
    assert events[0][1]["wind"] == {"from_deg": 180.0, "speed_mps": 10.0, "limit_mps": 12.0}


def test_reached_maximum_descent_is_a_place_that_ended_without_releasing():
    ctx, track, report, events, _, _ = _setup("place", 3.0)
    watch = DeliveryWatch(ctx)
    line = ENC.statustext_encode(M.MAV_SEVERITY_INFO, b"PayloadPlace: Reached maximum descent")
    watch.on_message(track, line)
    watch.on_message(track, line)  # repeated: one event
    assert [t for t, _ in events] == ["place_failed"]
    assert "ended without releasing" in report.failures[0]
    assert report.drops[0]["delivery"] == "no_release"


@pytest.mark.parametrize(("method", "alt", "too_high"), [
    ("place", 0.5, False), ("place", 10.0, True), ("release", 10.0, False),
    ("release", 16.0, True)])
def test_a_release_higher_than_the_method_allows_is_a_failure(method, alt, too_high):
    ctx, track, report, events, _, _ = _setup(method, 3.0)
    watch = DropWatch(ctx)
    lat, lon = enu2_to_latlon((20.5, 10.0), ctx.scenario.origin)
    watch.record(track, lat, lon, alt, "statustext")
    entry = report.drops[0]
    assert entry["release"]["height_m"] == alt and entry["method"] == method
    assert ("release_too_high" in [t for t, _ in events]) is too_high
    assert bool(report.failures) is too_high
    if method == "place":  # the place point is the landing until the sensor talks
        assert entry["landing"]["source"] == "place_point"
        assert entry["landing_error_m"] == pytest.approx(0.5, abs=1e-3)
    else:
        assert "landing" not in entry
    watch.on_robot_joined("sensor-1", (21.0, 10.0), 6.0)
    assert entry["landing"]["source"] == "sensor_first_pose"
    assert entry["landing_error_m"] == pytest.approx(1.0, abs=1e-3)


def test_a_release_is_moved_upwind_by_the_vehicles_own_wind_estimate(monkeypatch):
    import gcs.modules.retarget as retarget_mod
    from planner.delivery import ballistic_drift, wind_vector_from

    # planned in an east wind (a drift 1 m west); the vehicle measures 6 m/s from the west
    ctx, track, _report, events, _, _ = _setup("release", 6.0, drift=(-1.0, 0.0))
    track.vehicle.state().wind_from_deg = 270.0
    calls: list[tuple] = []
    moved = threading.Event()

    def fake_retarget(trk, enu, scenario, drift=None):
        calls.append((enu, drift))
        return retarget_mod.Retargeted(trk.drop, "DO_SET_MISSION_CURRENT")

    monkeypatch.setattr(retarget_mod, "retarget", fake_retarget)
    monkeypatch.setattr(retarget_mod, "too_late", lambda _t: None)
    ctx.emit = lambda type_, vehicle=None, **f: (events.append((type_, f)),
                                                 type_ == "release_reoffset" and moved.set())
    DeliveryWatch(ctx).on_tick(1.0)
    assert moved.wait(5.0)
    expected = ballistic_drift(10.0 - 0.5, 2.5, 0.04, wind_vector_from(270.0, 6.0)).drift
    ((enu, drift),) = calls
    assert enu == (20.0, 10.0) and drift == pytest.approx(expected)
    assert drift[0] > 0.1  # blown east: released west of the point
    done = dict(events)["release_reoffset"]
    assert done["done"] is True and done["to_drift_m"] == [round(x, 2) for x in expected]


def _statustext(text: str):
    msg = ENC.statustext_encode(M.MAV_SEVERITY_INFO, text.encode())
    msg._header = SimpleNamespace(srcSystem=3, srcComponent=1)  # pymavlink's get_srcSystem
    return msg


def _a_sensor_joined_at_5_s(monkeypatch):  # type: ignore[no-untyped-def]
    """A place's sensor joined at 5 s of run time, with the drone where a sensor may appear
    (gcs.modules.ground_admission's own rule is tested in test_ground_admission_plan): the
    watch, its run clock (settable), the track, report and events."""
    import gcs.modules.ground_admission as admission

    monkeypatch.setattr(admission, "release_refusal", lambda track, enu: None)
    clock = {"t": 5.0}
    ctx, track, report, events, _, _ = _setup("place", 3.0)
    ctx.now = lambda: clock["t"]
    watch = DropWatch(ctx)
    watch.on_robot_joined("sensor-1", (20.3, 10.0), 5.0)

    def at(t: float) -> None:
        clock["t"] = t
        watch.on_tick(t)

    return watch, at, track, report, events


def test_a_sensor_that_talks_before_its_release_line_waits_for_the_line(monkeypatch):
    """A place spawns the sensor at touch-down: over Zenoh it can beat the release line over
    MAVLink. The line, when it comes within the grace, is the drop (with its release)."""
    watch, at, track, report, events = _a_sensor_joined_at_5_s(monkeypatch)
    at(6.0)
    assert not report.drops[0].get("actual")  # waiting for the MAVLink evidence
    lat, lon = enu2_to_latlon((20.2, 10.0), watch.ctx.scenario.origin)
    watch.record(track, lat, lon, 0.4, "statustext")
    entry = report.drops[0]
    assert entry["evidence"] == "statustext" and entry["release"]["height_m"] == 0.4
    assert entry["landing"]["source"] == "sensor_first_pose"
    at(20.0)
    assert [t for t, _ in events].count("drop") == 1


def test_a_sensor_with_no_release_line_is_the_drop_after_the_grace(monkeypatch):
    _, at, _, report, events = _a_sensor_joined_at_5_s(monkeypatch)
    at(7.9)
    assert not report.drops[0].get("actual")
    at(8.1)
    entry = report.drops[0]
    assert entry["evidence"] == "sensor_appeared" and "release" not in entry
    assert [t for t, _ in events].count("drop") == 1


def test_a_touch_down_the_autopilot_reported_is_not_a_release_too_high():
    """The last position sample can trail a delayed stream by seconds (10 m up); ArduCopter's
    "PayloadPlace: Releasing the gripper" says the load touched down."""
    ctx, track, report, events, _, _ = _setup("place", 3.0)
    watch = DropWatch(ctx)
    watch.on_prepared(SimpleNamespace(**{**vars(track), "vehicle": SimpleNamespace(
        autopilot=Autopilot.ARDUPILOT, sysid=3, state=track.vehicle.state)}))
    watch.on_message(track, _statustext("PayloadPlace: Releasing the gripper"))
    lat, lon = enu2_to_latlon((20.5, 10.0), ctx.scenario.origin)
    watch.record(track, lat, lon, 10.0, "statustext")
    entry = report.drops[0]
    assert "touch-down" in entry["release"]["height_source"]
    assert "release_too_high" not in [t for t, _ in events] and not report.failures
