"""`planner simulate --geojson/--kml/--json` and `--geo-axes`: exports a GIS opens as it is.

A short two-layer run of a small incident through the real CLI; the export is read back
with shapely, pyproj and GDAL (pyogrio), the KML with defusedxml and GDAL's KML driver.
"""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import yaml

from planner import geo_export
from planner.geo import enu2_to_latlon
from planner.lab.cli import main
from planner.scenario import from_dict
from tests.support.geo_checks import check_geojson, check_kml
from tests.support.incidents import SMALL_INCIDENT, small_incident

# The small incident on a region that is not square, over a short horizon.
SMALL = small_incident(
    name="geo export incident", incident="geo-export",
    region={"xmin": -100, "xmax": 120, "ymin": -90, "ymax": 100},
    control={"t_final_s": 40, "drop_tolerance_m": 0.1}, flight=None,
    agents=[{k: v for k, v in SMALL_INCIDENT["agents"][0].items()
             if k not in ("sysid", "altitude_m")}, *SMALL_INCIDENT["agents"][1:]])
CONTRACT_KEYS = {"strategy", "drop_time_s", "time_to_loss_s", "final_loss", "max_speed_mps",
                 "trapping_events", "wall_time_s"}
DEGREES = re.compile(r"^(\d+(?:\.\d+)?)°([NSEW])$")


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> dict:
    tmp = tmp_path_factory.mktemp("geo")
    scenario_path = tmp / "small.yaml"
    scenario_path.write_text(yaml.safe_dump(SMALL), encoding="utf-8")
    return {"tmp": tmp, "scenario": scenario_path}


def test_simulate_writes_geojson_kml_and_json_with_drop_points(exported, capsys):
    tmp = exported["tmp"]
    code = main(["simulate", "--scenario", str(exported["scenario"]), "--strategy", "two-layer",
                 "--json", "--geojson", str(tmp / "run.geojson"), "--kml", str(tmp / "run.kml")])
    out, err = capsys.readouterr()
    assert code == 0, err
    summary = json.loads(out)
    scenario = from_dict(SMALL)

    # --json keeps every contract key and adds drop_points and final_positions
    assert summary.keys() >= CONTRACT_KEYS
    assert summary["drop_time_s"] is not None
    (drone,) = summary["drop_points"]
    drop = summary["drop_points"][drone]
    assert drop["sensor"] == "sensor-1" and drop["t"] == pytest.approx(summary["drop_time_s"])
    assert (drop["lat"], drop["lon"]) == pytest.approx(enu2_to_latlon(drop["enu"],
                                                                      scenario.origin), abs=1e-8)
    assert set(summary["final_positions"]) == {"drone-1", "ugv-1", "ugv-2", "ugv-3", "sensor-1"}
    for p in summary["final_positions"].values():
        assert scenario.region.contains(tuple(p["enu"]))
        assert (p["lat"], p["lon"]) == pytest.approx(enu2_to_latlon(p["enu"], scenario.origin),
                                                     abs=1e-8)

    checked = check_geojson(tmp / "run.geojson")
    by_kind = checked["by_kind"]
    assert {"region", "fence", "cell", "drop_planned", "drop_actual", "path", "position",
            "iso", "staging", "spill"} <= by_kind.keys()
    (fence,) = by_kind["fence"]  # the region plus flight.fence_margin_m (20 m by default)
    assert fence["properties"]["margin_m"] == 20.0
    assert {c["properties"]["layer"] for c in by_kind["cell"]} == {"ground"}
    assert len(by_kind["cell"]) == 4  # three robots and the dropped sensor
    assert sum(c["properties"]["mass"] for c in by_kind["cell"]) == pytest.approx(1.0, abs=1e-9)
    (planned,) = by_kind["drop_planned"]
    assert planned["properties"]["enu"] == pytest.approx(drop["enu"])
    (actual,) = by_kind["drop_actual"]
    assert actual["properties"]["error_m"] <= SMALL["control"]["drop_tolerance_m"] + 1.0
    paths = {f["properties"]["agent"]: f for f in by_kind["path"]}
    assert set(paths) == set(summary["final_positions"])
    # a path ends at the agent's final position
    for agent, f in paths.items():
        final = summary["final_positions"][agent]
        assert f["geometry"]["coordinates"][-1] == pytest.approx([final["lon"], final["lat"]],
                                                                 abs=1e-8)
    assert {f["properties"].get("mass_fraction") for f in by_kind["iso"]} >= {0.5, 0.9}
    check_kml(tmp / "run.kml", checked["fc"])


def test_a_fence_margin_gives_the_fence_polygon():
    data = {**SMALL, "flight": {**SMALL.get("flight", {}), "fence_margin_m": 35.0}}
    scenario = from_dict(data)
    fence = geo_export.fence_feature(scenario)
    assert fence is not None and fence["properties"]["margin_m"] == 35.0
    region = geo_export.region_feature(scenario)
    from shapely.geometry import shape

    # The fence is the region grown by the margin on every side.
    grown, inner = shape(fence["geometry"]), shape(region["geometry"])
    assert grown.contains(inner) and grown.area > inner.area


def test_ring_is_closed_ccw_and_degenerate_cells_are_left_out():
    scenario = from_dict(SMALL)
    cw = np.array([[0.0, 0.0], [0.0, 10.0], [10.0, 10.0], [10.0, 0.0]])
    ring = geo_export.ring(cw, scenario)
    assert ring is not None and ring[0] == ring[-1] and geo_export._signed_area(ring[:-1]) > 0
    assert geo_export.ring(np.array([[0.0, 0.0], [5.0, 5.0], [0.0, 0.0]]), scenario) is None
    assert geo_export.cell_features([("a", "ground", np.empty((0, 2)), 0.0)], scenario) == []


def test_geojson_flag_to_a_directory_is_a_usage_error(exported, capsys):
    code = main(["simulate", "--scenario", str(exported["scenario"]), "--strategy",
                 "two-layer", "--geojson", str(exported["tmp"])])
    err = capsys.readouterr().err
    assert code == 2 and "--geojson" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_geo_axes_figures_have_degree_ticks(exported):
    from planner.lab import figures
    from planner.lab.geo_axes import apply_geo_axes
    from planner.strategies import simulate

    scenario = from_dict(SMALL)
    record = simulate(scenario, "two-layer")
    out = exported["tmp"] / "figs"
    written = figures.write_run_figures(record, scenario, out, animation=False, geo_axes=True)
    assert (out / "two-layer_trajectories.png") in written
    assert all(p.stat().st_size > 10_000 for p in written)

    fig = apply_geo_axes(figures.plot_trajectories(record, scenario), scenario)
    ax = fig.axes[0]
    fig.canvas.draw()
    lats = [enu2_to_latlon((0.0, y), scenario.origin)[0] for y in (-90, 100)]
    lons = [enu2_to_latlon((x, 0.0), scenario.origin)[1] for x in (-100, 120)]
    for labels, (lo, hi), hemispheres in ((ax.get_xticklabels(), lons, "EW"),
                                          (ax.get_yticklabels(), lats, "NS")):
        texts = [t.get_text() for t in labels]
        assert len(texts) >= 2
        for text in texts:
            m = DEGREES.match(text)
            assert m is not None and m.group(2) in hemispheres, text
            value = float(m.group(1)) * (-1.0 if m.group(2) in "WS" else 1.0)
            assert lo - 1e-6 <= value <= hi + 1e-6, (text, lo, hi)
    assert ax.get_xlabel().startswith("longitude") and ax.get_ylabel().startswith("latitude")
    assert math.isclose(ax.get_xlim()[0], -100.0)  # still drawn in ENU metres
