"""Events JSONL, the report JSON and the loss plot, written from real data structures."""

from __future__ import annotations

import json
import math
import threading

import numpy as np
import pytest

from gcs.output.events import EventLog, GoalThrottle, make_event
from gcs.output.loss_plot import write_loss_plot
from gcs.output.report import STAGES, RunReport
from tests.support.events import read_events


def test_event_fields_follow_the_contract():
    ev = make_event(12.34567, "drop", "drone-1", lat=27.3, lon=-82.5, alt=30.0,
                    enu=np.array([1.23456, 2.0]), error_m=0.5)
    assert list(ev)[:3] == ["t", "type", "vehicle"]
    assert ev["t"] == 12.346
    assert ev["enu"] == [1.235, 2.0]
    assert ev["lat"] == 27.3 and ev["alt"] == 30.0 and ev["error_m"] == 0.5
    bare = make_event(1.0, "done")
    assert bare == {"t": 1.0, "type": "done", "vehicle": None}
    assert make_event(0, "x", extra=float("nan"))["extra"] is None


def test_event_log_writes_publishes_and_notifies(tmp_path):
    published, heard = [], []
    log = EventLog(tmp_path / "sub" / "events.jsonl", publish=published.append)
    log.add_listener(heard.append)
    log.emit(0.1, "vehicle_found", "drone-1", sysid=1)
    log.emit(2.0, "drop", "drone-1", enu=(1.0, 2.0))
    # The file is flushed per event: readable while the run goes on.
    assert [e["type"] for e in read_events(log.path)] == ["vehicle_found", "drop"]
    log.close()
    assert published == heard == log.events
    assert log.of_type("drop")[0]["enu"] == [1.0, 2.0]


def test_failing_publisher_does_not_stop_the_file(tmp_path, capsys):
    def broken(_ev):
        raise RuntimeError("session closed")

    log = EventLog(tmp_path / "e.jsonl", publish=broken)
    log.emit(0.0, "a")
    log.emit(1.0, "b")
    log.close()
    assert len(read_events(tmp_path / "e.jsonl")) == 2
    assert capsys.readouterr().err.count("cannot publish") == 1


def test_event_log_is_thread_safe(tmp_path):
    log = EventLog(tmp_path / "e.jsonl")

    def burst(name: str) -> None:
        for i in range(200):
            log.emit(float(i), "ground_goal", name)

    threads = [threading.Thread(target=burst, args=(f"r{k}",)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    log.close()
    lines = (tmp_path / "e.jsonl").read_text().splitlines()
    assert len(lines) == 800
    assert all(json.loads(line)["type"] == "ground_goal" for line in lines)


def test_goal_throttle_first_goal_then_moves_over_one_metre():
    th = GoalThrottle()
    assert th.should_emit("r", (0.0, 0.0))
    assert not th.should_emit("r", (0.6, 0.6))  # 0.85 m
    assert th.should_emit("r", (1.0, 0.6))  # 1.17 m from the last emitted
    assert not th.should_emit("r", (1.5, 0.6))
    th.forget("r")
    assert th.should_emit("r", (1.5, 0.6))


def test_report_contract_fields_and_drop_error(tmp_path):
    rep = RunReport(scenario="s.yaml", mode="embedded")
    rep.add_planned_drop("drone-1", "sensor-1", 27.3, -82.5, (100.0, 20.0), 30.0)
    rep.add_vehicle("drone-1", "drone", 1, {"lat": 27.1, "lon": -82.6, "alt": 5.0})
    entry = rep.record_actual_drop("drone-1", 27.30001, -82.5, (100.3, 20.4), 29.9, 41.25)
    assert entry["error_m"] == pytest.approx(0.5)
    rep.time_to_loss_s["0.5"] = 30.0
    rep.final_loss = 0.08
    rep.fail("vehicle drone-2 refused the mission")
    rep.fail("vehicle drone-2 refused the mission")  # once
    rep.stage("planned")
    with pytest.raises(KeyError):
        rep.stage("nonsense")
    path = tmp_path / "r" / "report.json"
    rep.write(path)
    data = json.loads(path.read_text())
    for key in ("drops", "time_to_loss_s", "final_loss", "vehicles", "completed", "failures"):
        assert key in data
    assert set(data["time_to_loss_s"]) == {"0.5", "0.185"}
    drop = data["drops"][0]
    assert drop["planned"]["enu"] == [100.0, 20.0] and drop["actual"]["lat"] == 27.30001
    assert drop["t"] == 41.25
    assert data["vehicles"][0]["home"] == {"lat": 27.1, "lon": -82.6, "alt": 5.0}
    assert data["failures"] == ["vehicle drone-2 refused the mission"]
    assert list(data["stages"]) == list(STAGES) and data["stages"]["planned"] is True
    assert not (tmp_path / "r" / "report.json.tmp").exists()


def test_unplanned_drop_is_still_reported():
    rep = RunReport(scenario="s", mode="connect")
    entry = rep.record_actual_drop("stray", 1.0, 2.0, (3.0, 4.0), None, 5.0)
    assert entry["planned"] is None and entry["error_m"] is None
    assert math.isclose(rep.to_dict()["drops"][0]["actual"]["enu"][0], 3.0)


def test_loss_plot_is_a_png(tmp_path):
    t = np.linspace(0, 100, 200)
    path = write_loss_plot(tmp_path / "loss.png", t, np.exp(-t / 30), t, np.exp(-t / 25),
                           live_drops=[20.0], offline_drop=18.0, title="test")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_gcs_plan_writes_its_loss_figure_in_the_format_and_dpi_asked_for(tmp_path,
                                                                        scenario_file):
    from types import SimpleNamespace

    from gcs.app.cli import build_parser, options_from_args
    from gcs.modules.ground_layer import GroundLayer
    from planner.scenario import load

    scenario = load(scenario_file)
    args = build_parser().parse_args(["plan", "--scenario", str(scenario_file), "--format",
                                      "svg", "--dpi", "72", "--run-dir", str(tmp_path)])
    options = options_from_args(args, scenario, tmp_path)
    assert (options.figure_format, options.figure_dpi) == ("svg", 72)
    t = [0.0, 10.0, 20.0]
    report = RunReport(scenario="s", mode="embedded")
    layer = SimpleNamespace(  # what the ground layer's closing reads of itself and the run
        ctx=SimpleNamespace(report=report, options=options, scenario=scenario,
                            plan=SimpleNamespace(offline=SimpleNamespace(
                                t=t, loss=[1.0, 0.6, 0.3], drop_time_s=5.0))),
        coverage=SimpleNamespace(write_csv=lambda p: p, curve=lambda: (t, [1.0, 0.5, 0.2])))
    GroundLayer._write_loss_outputs(layer)
    assert report.extra["loss_plot"] == str(tmp_path / "loss.svg")
    assert (tmp_path / "loss.svg").read_text().lstrip().startswith("<?xml")
    pdf = write_loss_plot(str(tmp_path / "loss.pdf"), t, [1.0, 0.5, 0.2], dpi=50)  # a str too
    assert pdf.read_bytes().startswith(b"%PDF")
    small = write_loss_plot(tmp_path / "small.png", t, [1.0, 0.5, 0.2], dpi=50)
    big = write_loss_plot(tmp_path / "big.png", t, [1.0, 0.5, 0.2], dpi=200)
    from PIL import Image

    with Image.open(small) as a, Image.open(big) as b:
        assert (a.width, b.width) == (400, 1600)  # 8 in wide


def test_boot_time_map_keeps_the_vehicles_time_through_a_stalled_link():
    """A drop's t is the vehicle's time of it: a link that held the release line back for
    0.2 s of wall time (8 s at 40x) must not make the drop 8 s late."""
    from gcs.core.clock import BootTimeMap

    rate, latency_s = 40.0, 0.002  # run seconds per wall second; a quick loopback
    boot_map = BootTimeMap()
    wall = 100.0
    for i in range(40):  # 10 Hz of vehicle time, delivered promptly; run t = boot + 5
        boot_s = 20.0 + i * 0.1
        wall = 100.0 + i * 0.1 / rate
        boot_map.observe(5.0 + boot_s + latency_s * rate, boot_s, wall)
    release_boot_s = 24.0
    stall_wall_s = 0.2
    for i in range(5):  # the stall: what was sent around the release arrives 0.2 s late
        boot_s = release_boot_s - 0.4 + i * 0.1
        arrive_wall = wall + stall_wall_s
        boot_map.observe(5.0 + boot_s + (latency_s + stall_wall_s) * rate, boot_s, arrive_wall)
    assert boot_map.run_time(release_boot_s) == pytest.approx(5.0 + release_boot_s, abs=0.1)


def test_boot_time_map_follows_a_vehicle_clock_at_another_rate():
    """A vehicle clock at half the run clock's rate: the map lags by at most the window's
    worth of drift (a fixed first offset would be 200 s off by the end)."""
    from gcs.core.clock import BootTimeMap

    boot_map = BootTimeMap()
    drift_per_wall_s = 40.0 - 20.0
    for i in range(201):  # 10 wall seconds; run clock 40x, vehicle clock 20x
        wall = i * 0.05
        boot_map.observe(run_t=wall * 40.0, boot_s=wall * 20.0, wall=wall)
        if i % 50 == 0 and i:
            lag = wall * 40.0 - boot_map.run_time(wall * 20.0)
            assert 0.0 <= lag <= BootTimeMap.WINDOW_WALL_S * drift_per_wall_s + 1e-6
