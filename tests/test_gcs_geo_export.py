"""`gcs plan --geojson/--kml`: the plan alone (--dry-run) and a flown embedded run on a map.

The live run is real: embedded simulated drone and robots, MAVLink over TCP and Zenoh on
loopback (free ports), the GCS in its own process. The exports are read back as a GIS
reads them (tests/support/geo_checks.py: shapely, pyproj, GDAL via pyogrio; defusedxml for KML).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from shapely.geometry import shape

from gcs.app.cli import main
from tests.support.geo_checks import check_geojson, check_kml, local_projection
from tests.support.incidents import small_incident, write_yaml
from tests.support.plan_files import read_plan_items

# the dry runs' incident; the flown run is tests/support/sorties.py's
SMALL_INCIDENT = small_incident(name="geo export live incident", incident="gcs-geo-export")
VEHICLES = {"drone-1", "ugv-1", "ugv-2", "ugv-3", "sensor-1"}


@pytest.fixture()
def scenario_file(tmp_path: Path) -> Path:
    return write_yaml(tmp_path / "small.yaml", SMALL_INCIDENT)


def test_dry_run_writes_the_plan_on_a_map(tmp_path, scenario_file, capsys):
    code = main(["plan", "--scenario", str(scenario_file), "--dry-run",
                 "--run-dir", str(tmp_path / "run"), "--report", str(tmp_path / "report.json"),
                 "--geojson", str(tmp_path / "plan.geojson"), "--kml", str(tmp_path / "plan.kml")])
    assert code == 0, capsys.readouterr().err
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["geojson"] == str(tmp_path / "plan.geojson")
    checked = check_geojson(tmp_path / "plan.geojson", cells=False)
    by_kind = checked["by_kind"]
    assert {"region", "iso", "staging", "spill", "drop_planned", "start"} <= by_kind.keys()
    assert "drop_actual" not in by_kind and "path" not in by_kind
    (planned,) = by_kind["drop_planned"]
    (drop,) = report["drops"]
    assert planned["geometry"]["coordinates"] == pytest.approx(
        [drop["planned"]["lon"], drop["planned"]["lat"]], abs=1e-8)
    assert {f["properties"]["agent"] for f in by_kind["start"]} == VEHICLES - {"sensor-1"}
    check_kml(tmp_path / "plan.kml", checked["fc"])


def test_geojson_to_a_directory_is_refused_before_anything_runs(tmp_path, scenario_file,
                                                                capsys):
    code = main(["plan", "--scenario", str(scenario_file), "--dry-run",
                 "--run-dir", str(tmp_path / "run"), "--kml", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "--kml" in err and "directory" in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.e2e
@pytest.mark.xdist_group("embedded_sortie")
def test_flown_run_exports_cells_drops_and_paths(embedded_sortie):
    """The small incident flown with the embedded simulators (tests/support/sorties.py, the
    sortie tests/test_gcs_plan_e2e.py checks end to end) with --geojson and --kml."""
    tmp_path, proc = embedded_sortie.dir, embedded_sortie.proc
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["completed"] is True
    assert report["geojson"] == str(tmp_path / "run.geojson")
    assert report["kml"] == str(tmp_path / "run.kml")

    checked = check_geojson(tmp_path / "run.geojson")  # the cells tile the region
    by_kind = checked["by_kind"]
    cells = {f["properties"]["agent"] for f in by_kind["cell"]}
    assert cells == set(report["ground_layer"]) == {"ugv-1", "ugv-2", "ugv-3", "sensor-1"}
    (drop,) = report["drops"]
    (planned,) = by_kind["drop_planned"]
    (actual,) = by_kind["drop_actual"]
    assert planned["properties"]["enu"] == pytest.approx(drop["planned"]["enu"])
    assert actual["geometry"]["coordinates"] == pytest.approx(
        [drop["actual"]["lon"], drop["actual"]["lat"]], abs=1e-8)
    assert actual["properties"]["t"] == drop["t"]
    paths = {f["properties"]["agent"]: f for f in by_kind["path"]}
    assert set(paths) == VEHICLES
    # the drone flew from its staging point to the drop and back: a path over 100 m long
    project = local_projection(checked["fc"]["origin"])
    assert project(shape(paths["drone-1"]["geometry"])).length > 100.0
    # the sensor's path starts where it was released
    first = paths["sensor-1"]["geometry"]["coordinates"][0]
    start_m = project(shape({"type": "Point", "coordinates": first}))
    release_m = project(shape(actual["geometry"]))
    assert math.dist(start_m.coords[0], release_m.coords[0]) < 5.0
    assert {f["properties"]["agent"] for f in by_kind["position"]} == VEHICLES
    check_kml(tmp_path / "run.kml", checked["fc"])


SCHOOL = {"name": "school", "polygon_enu": [[-30, -70], [0, -70], [0, -20], [-30, -20]]}
TANK = {"name": "tank farm", "center_enu": [40, 60], "radius_m": 20}


def test_a_dry_run_with_no_fly_zones_routes_round_them_in_every_output(tmp_path, capsys):
    # The school lies across the straight line from the staging point [-80, -80] to the drop.
    scenario_file = write_yaml(tmp_path / "zones.yaml",
                               {**SMALL_INCIDENT, "no_fly": [SCHOOL, TANK]})
    code = main(["plan", "--scenario", str(scenario_file), "--dry-run",
                 "--run-dir", str(tmp_path / "run"), "--report", str(tmp_path / "report.json"),
                 "--plan-out", str(tmp_path / "m.plan"),
                 "--geojson", str(tmp_path / "plan.geojson"), "--kml", str(tmp_path / "plan.kml")])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "via 2 turns round no-fly zones" in out.out
    report = json.loads((tmp_path / "report.json").read_text())
    assert [z["name"] for z in report["no_fly"]] == ["school", "tank farm"]
    (drop,) = report["drops"]
    turns = drop["planned"]["route_enu"]
    assert len(turns) == 2

    # The .plan: QGC's geoFence holds the zones as exclusions; the mission flies the turns.
    doc = json.loads((tmp_path / "m.plan").read_text())
    fence = doc["geoFence"]
    assert [p["inclusion"] for p in fence["polygons"]] == [True, False]
    assert len(fence["polygons"][1]["polygon"]) == 4
    (circle,) = fence["circles"]
    assert circle["inclusion"] is False and circle["circle"]["radius"] == 20.0
    # NAV_WAYPOINT (16) turns and the drop, a payload place (94) by default
    waypoints = [it for it in read_plan_items(doc) if it.command in (16, 94)]
    assert len(waypoints) == 2 * len(turns) + 1  # out, the drop, back

    # GeoJSON and KML: each zone a polygon, the route a line that clears them.
    checked = check_geojson(tmp_path / "plan.geojson", cells=False)
    by_kind = checked["by_kind"]
    zones = {f["properties"]["name"]: f for f in by_kind["no_fly"]}
    assert zones.keys() == {"school", "tank farm"}
    assert zones["tank farm"]["properties"]["shape"] == "circle"
    (route,) = by_kind["route"]
    project = local_projection(checked["fc"]["origin"])
    line = project(shape(route["geometry"]))
    school = project(shape(zones["school"]["geometry"]))
    assert line.distance(school) >= 9.9  # flight.no_fly_margin_m, 10 m by default
    check_kml(tmp_path / "plan.kml", checked["fc"])
