"""`gcs plan --dry-run`: the plan and the missions are written, nothing is connected."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

from gcs.app.cli import main
from planner.geo import latlon_to_enu2
from planner.scenario import load

SCENARIO = "configs/sarasota.yaml"
# The keys QGroundControl's plan loader requires (PlanMasterController / MissionController /
# SimpleMissionItem::load).
QGC_ITEM_KEYS = {"autoContinue", "command", "doJumpId", "frame", "params", "type"}
QGC_MISSION_KEYS = {"version", "firmwareType", "vehicleType", "cruiseSpeed", "hoverSpeed",
                    "plannedHomePosition", "items"}


def test_dry_run_writes_a_qgc_plan_and_a_plan_only_report(tmp_path, capsys):
    plan_path = tmp_path / "drop.plan"
    report_path = tmp_path / "report.json"
    code = main(["plan", "--scenario", SCENARIO, "--dry-run", "--run-dir", str(tmp_path / "run"),
                 "--plan-out", str(plan_path), "--report", str(report_path)])
    assert code == 0, capsys.readouterr().err
    scenario = load(SCENARIO)
    report = json.loads(report_path.read_text())
    assert report["mode"] == "dry-run" and report["completed"] is True
    assert report["stages"]["planned"] and not report["stages"]["connected"]
    (drop,) = report["drops"]
    assert drop["vehicle"] == "drone-1" and drop["actual"] is None and drop["t"] is None
    planned = drop["planned"]
    assert math.dist(latlon_to_enu2(planned["lat"], planned["lon"], scenario.origin),
                     planned["enu"]) < 1e-6
    vehicles = {v["id"]: v for v in report["vehicles"]}
    assert set(vehicles) >= {a.id for a in scenario.agents}
    for v in vehicles.values():
        assert {"id", "type", "sysid", "home"} <= v.keys()
        assert {"lat", "lon", "alt"} <= v["home"].keys()
    assert vehicles["drone-1"]["sysid"] == 1
    assert report["time_to_loss_s"] == {"0.5": None, "0.185": None}
    assert report["offline"]["drop_time_s"] > 0  # the plan's own simulation

    doc = json.loads(plan_path.read_text())
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    mission = doc["mission"]
    assert mission.keys() >= QGC_MISSION_KEYS
    # QGC flies a multicopter's mission at hoverSpeed: the scenario's drone speed
    assert mission["hoverSpeed"] == mission["cruiseSpeed"] == scenario.drones[0].speed_mps
    assert mission["firmwareType"] == 3 and mission["vehicleType"] == 2
    home = vehicles["drone-1"]["home"]
    assert mission["plannedHomePosition"] == [home["lat"], home["lon"], home["alt"]]
    for item in mission["items"]:
        assert item.keys() >= QGC_ITEM_KEYS and item["type"] == "SimpleItem"
        assert len(item["params"]) == 7
    commands = [item["command"] for item in mission["items"]]
    # take-off, speed, the sensor robot placed at the drop point (the default delivery:
    # NAV_PAYLOAD_PLACE, param1 the maximum descent), return to launch
    assert commands == [22, 178, 94, 20]
    takeoff, speed, place, _rtl = mission["items"]
    assert takeoff["params"][6] == 30.0
    assert speed["params"][1] == 15.0
    assert abs(place["params"][4] - planned["lat"]) < 1e-7
    assert abs(place["params"][5] - planned["lon"]) < 1e-7
    assert place["params"][0] == 40.0 and place["params"][6] == 30.0
    assert doc["delivery"] == {"method": "place", "planned": [planned["lat"], planned["lon"]],
                               "max_descent_m": 40.0, "release_height_m": 1.5}
    assert not list((tmp_path / "run").glob("*.tlog"))  # nothing was connected


def test_console_script_dry_run(tmp_path):
    env = dict(os.environ, MAVLINK20="1")
    proc = subprocess.run(
        [os.path.join(os.path.dirname(sys.executable), "gcs"), "plan", "--scenario", SCENARIO,
         "--dry-run", "--run-dir", str(tmp_path)],
        capture_output=True, text=True, env=env, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "report.json").read_text())["completed"] is True
