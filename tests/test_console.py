"""The console: vehicle table, loss sparkline, event log, plain lines off a terminal."""

from __future__ import annotations

import io
import time

from rich.console import Console

from gcs.output.events import make_event
from gcs.ui.console import RunConsole, VehicleStatus, event_line, sparkline


def _status(**kw) -> VehicleStatus:
    base = dict(
        id="drone-1", type="drone", sysid=7, mode="AUTO", armed=True, lat=27.338123,
        lon=-82.525456, alt=30.2, speed=14.9, battery_pct=87.0, last_seen=time.monotonic(),
    )
    base.update(kw)
    return VehicleStatus(**base)


def _recorded(width: int = 160) -> Console:
    return Console(record=True, width=width, force_terminal=True, file=io.StringIO())


def test_live_view_shows_every_vehicle_column_loss_and_events():
    con = _recorded()
    view = RunConsole(con, live=True)
    view.update_vehicle(_status())
    view.update_vehicle(VehicleStatus(id="ugv-1", type="ground_robot", enu=(-12.5, 40.0),
                                      speed=1.25, last_seen=time.monotonic()))
    for i, loss in enumerate([1.0, 0.8, 0.5, 0.3, 0.2]):
        view.update_loss(float(i), loss)
    view.on_event(make_event(3.0, "armed", "drone-1"))
    view.on_event(make_event(41.2, "drop", "drone-1", lat=27.3383, lon=-82.5253, alt=30.0,
                             enu=[266.1, 29.8], error_m=0.42))
    con.print(view.render())
    text = con.export_text()
    for needle in ("drone-1", "7", "drone", "AUTO", "ARMED", "27.338123,-82.525456",
                   "30.2 m", "14.90 m/s", "87 %", "ugv-1", "(-12.5, 40.0)", "sensor loss 0.2000",
                   "ARMED drone-1", "DROP drone-1", "error 0.42 m"):
        assert needle in text, needle
    assert sparkline([1.0, 0.8, 0.5, 0.3, 0.2]) in text


def test_drop_stands_out_in_the_event_log():
    con = _recorded()
    view = RunConsole(con, live=True)
    view.on_event(make_event(1.0, "armed", "drone-1"))
    view.on_event(make_event(2.0, "drop", "drone-1", enu=[1.0, 2.0]))
    con.print(view.log_panel())
    html = con.export_html(inline_styles=True)
    drop_row = next(line for line in html.splitlines() if "DROP drone-1" in line)
    armed_row = next(line for line in html.splitlines() if "ARMED drone-1" in line)
    assert "font-weight: bold" in drop_row and "background-color" in drop_row
    assert "background-color" not in armed_row


def test_plain_mode_prints_lines_at_once_and_skips_goal_noise():
    out = io.StringIO()
    view = RunConsole(Console(file=out, force_terminal=False, width=200), live=None)
    assert view.live_mode is False
    view.start("gcs plan: test")
    view.on_event(make_event(0.5, "vehicle_found", "drone-1"))
    view.on_event(make_event(0.6, "ground_goal", "ugv-1", enu=[1, 2]))
    view.on_event(make_event(9.0, "drop", "drone-1", lat=1.0, lon=2.0))
    lines = out.getvalue().splitlines()
    assert lines[0] == "gcs plan: test"
    assert lines[1].endswith("VEHICLE_FOUND drone-1")
    assert lines[2].startswith("*** ") and "DROP drone-1 at 1.000000,2.000000" in lines[2]
    assert not any("GROUND_GOAL" in line for line in lines)
    assert "\x1b[" not in out.getvalue()  # no terminal escapes in a pipe


def test_plain_mode_status_lines_are_periodic_in_vehicle_time():
    out = io.StringIO()
    view = RunConsole(Console(file=out, force_terminal=False, width=200))
    view.update_vehicle(_status())
    for t in range(0, 25):
        view.update_loss(float(t), 1.0 / (t + 1))
    status = [line for line in out.getvalue().splitlines() if "STATUS" in line]
    assert len(status) == 3  # t = 0, 10, 20
    assert "loss 1.0000" in status[0] and "drone-1 AUTO alt 30.2m" in status[0]


def test_lost_vehicle_and_sparkline_edges():
    con = _recorded()
    view = RunConsole(con, live=True)
    view.update_vehicle(_status(lost=True, last_seen=time.monotonic() - 4.0))
    con.print(view.vehicle_table())
    text = con.export_text()
    assert "LOST" in text and "4.0 s" in text
    assert sparkline([]) == ""
    assert sparkline([2.0, 2.0]) == "▁▁"
    assert sparkline([0.0, 1.0]) == "▁█"
    assert event_line(make_event(1, "done", None)) == "[    1.0s] DONE"


def test_a_big_fleet_is_summarised_drones_first():
    con = _recorded(width=200)
    view = RunConsole(con, live=True)
    for i in range(30):
        view.update_vehicle(VehicleStatus(id=f"ugv-{i:02d}", type="ground_robot",
                                          enu=(float(i), 0.0), lost=i < 4))
    view.update_vehicle(_status(id="drone-9"))
    con.print(view.vehicle_table())
    text = con.export_text()
    rows = [line for line in text.splitlines() if "ugv-" in line or "drone-" in line]
    assert "drone-9" in rows[0]
    assert sum("ugv-" in r for r in rows) == 12
    assert "+18 more" in text and "0 lost" in text  # the 4 lost ones are listed (ugv-00..03)


def test_a_held_drone_reads_held_with_its_mode_in_the_table_and_the_status_line():
    con = _recorded()
    view = RunConsole(con, live=True)
    view.update_vehicle(_status(mode="BRAKE", held=True))
    view.update_vehicle(_status(id="drone-2", mode="AUTO"))
    con.print(view.render())
    text = con.export_text()
    assert "HELD (BRAKE)" in text and text.count("HELD") == 1
    line = view.status_line()
    assert "drone-1 HELD (BRAKE) alt" in line and "drone-2 AUTO alt" in line
    assert _status(held=True, lost=True).mode_shown == "LOST"  # a lost one is lost first


def test_a_landed_drone_reads_landed_not_the_mode_it_ended_in():
    con = _recorded()
    view = RunConsole(con, live=True)
    view.update_vehicle(_status(mode="AUTO", alt=0.0, armed=False, landed=True))
    view.update_vehicle(_status(id="drone-2", mode="AUTO"))
    con.print(view.render())
    row = next(line for line in con.export_text().splitlines() if "drone-1" in line)
    assert "LANDED" in row and "AUTO" not in row
    line = view.status_line()
    assert "| drone-1 LANDED |" in line and "drone-2 AUTO alt 30.2m" in line


def test_the_console_feed_marks_a_drone_landed_once_its_machine_has_landed():
    import threading
    from types import SimpleNamespace

    from gcs.core.drone_machine import DroneMachine, Phase
    from gcs.mavlink.autopilot import Autopilot
    from gcs.modules.console_feed import ConsoleFeed

    view = RunConsole(_recorded(), live=True)
    state = SimpleNamespace(sysid=1, mode="AUTO", armed=False, position=None,
                            ground_speed_mps=0.0, battery_pct=80.0, heartbeat_age_s=0.1,
                            lost=False)
    machine = DroneMachine()
    track = SimpleNamespace(name="drone-1", machine=machine, lock=threading.Lock(),
                            vehicle=SimpleNamespace(state=lambda: state,
                                                    autopilot=Autopilot.ARDUPILOT))
    ctx = SimpleNamespace(console=view, drones=[track], bridge=None, ground=None,
                          scenario=SimpleNamespace(ground_agents=[]),
                          plan=SimpleNamespace(drops=[]))
    feed = ConsoleFeed(ctx)
    feed.on_tick(1.0)
    assert view.vehicle("drone-1").mode_shown == "AUTO"
    machine.phase = Phase.LANDED
    feed.on_tick(2.0)
    assert view.vehicle("drone-1").mode_shown == "LANDED"
