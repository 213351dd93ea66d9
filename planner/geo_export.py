"""Geographic exports of a run: a GeoJSON FeatureCollection (RFC 7946) and the same as KML.

Pure: features are built from plain inputs (a scenario, ENU polygons, lines and points, a
RunRecord) and written to a file; no sockets, no clock. Coordinates are WGS84 longitude,
latitude (RFC 7946 order), converted from the scenario's ENU frame with planner.geo on the
origin's altitude; polygon rings are closed and counter-clockwise.

Every feature has `properties.kind`:

  region         the rectangle Q
  fence          Q grown by flight.fence_margin_m, when the scenario has one
  no_fly         a no-fly zone (name, shape polygon or circle; a circle as its 64-gon, with
                 center and radius_m)
  route          a drone's planned way round the no-fly zones (vehicle), where it turns
  cell           an agent's bounded Voronoi cell (agent, layer, mass)
  drop_planned   a drone's planned drop point (vehicle, sensor)
  drop_actual    where it released (vehicle, sensor, t, error_m)
  path           an agent's path (agent, type)
  position       an agent's last position (agent, type)
  staging, spill the scenario's staging point and the spill
  start          where an agent starts (the GCS's plan-only export)
  iso            an iso-line of phi (level: mass_fraction or peak_fraction, phi)
  threat_zone    where a level of concern is exceeded (planner.zone_sets: level, ppm, p,
                 basis, area_m2, downwind_m), a MultiPolygon with its own colours

`collection(...)` puts features into a FeatureCollection, `write_geojson` and `write_kml`
write one; `record_collection(record, scenario)` is the export of an offline run.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from planner.geo import enu_to_geodetic
from planner.record import RunRecord
from planner.scenario import Scenario

Feature = dict[str, Any]
FeatureCollection = dict[str, Any]

COORD_DIGITS = 9  # degrees: 0.1 mm, so shared cell vertices stay shared and cells valid
MASS_FRACTIONS = (0.5, 0.9)  # iso-lines around the smallest region holding this much of phi
PEAK_FRACTIONS = (0.5, 0.75, 0.9)  # iso-lines at these fractions of phi's maximum
ISO_RESOLUTION = 240  # grid nodes along the region's longer side
PATH_MIN_STEP_M = 0.5  # a path keeps a point only this far from the one before it

# simplestyle-spec colours (read by geojson.io and many viewers), and the KML styles.
STYLE: dict[str, dict[str, str]] = {
    "region": {"stroke": "#000000", "fill": "#ffffff"},
    "fence": {"stroke": "#d62728", "fill": "#d62728"},
    "cell": {"stroke": "#1f77b4", "fill": "#1f77b4"},
    "drop_planned": {"marker-color": "#ff7f0e"},
    "drop_actual": {"marker-color": "#d62728"},
    "path": {"stroke": "#2ca02c"},
    "position": {"marker-color": "#2ca02c"},
    "staging": {"marker-color": "#7f7f7f"},
    "start": {"marker-color": "#7f7f7f"},
    "spill": {"marker-color": "#9467bd"},
    "iso": {"stroke": "#9467bd"},
    "no_fly": {"stroke": "#b10026", "fill": "#b10026"},
    "route": {"stroke": "#ff7f0e"},
}
FILL_OPACITY = {"region": 0.0, "fence": 0.0, "cell": 0.15, "no_fly": 0.3}


# Coordinates ---------------------------------------------------------------------------------

def lonlat(points: np.ndarray | Sequence[Sequence[float]], scenario: Scenario) -> list[list[float]]:
    """ENU [east, north] points (n, 2) -> [[lon, lat], ...] on the origin's altitude."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    lat, lon, _ = enu_to_geodetic(pts[:, 0], pts[:, 1], np.zeros(len(pts)), scenario.origin)
    lat, lon = np.atleast_1d(lat), np.atleast_1d(lon)
    return [[round(float(x), COORD_DIGITS), round(float(y), COORD_DIGITS)]
            for x, y in zip(lon, lat, strict=True)]


def _dedupe(coords: list[list[float]]) -> list[list[float]]:
    out: list[list[float]] = []
    for c in coords:
        if not out or c != out[-1]:
            out.append(c)
    return out


def _signed_area(ring: list[list[float]]) -> float:
    return 0.5 * sum(a[0] * b[1] - b[0] * a[1] for a, b in zip(ring, ring[1:] + ring[:1],
                                                                strict=True))


def ring(vertices: np.ndarray | Sequence[Sequence[float]], scenario: Scenario
         ) -> list[list[float]] | None:
    """A closed, counter-clockwise lon/lat ring of an ENU polygon; None if degenerate."""
    coords = _dedupe(lonlat(vertices, scenario))
    if len(coords) > 1 and coords[0] == coords[-1]:
        coords.pop()
    if len(coords) < 3 or _signed_area(coords) == 0.0:
        return None
    if _signed_area(coords) < 0:
        coords.reverse()
    return [*coords, coords[0]]


def feature(geometry: dict[str, Any], kind: str, **properties: Any) -> Feature:
    props: dict[str, Any] = {"kind": kind, **properties}
    style = STYLE.get(kind, {})
    props.update(style)
    if kind in FILL_OPACITY:
        props["fill-opacity"] = FILL_OPACITY[kind]
    return {"type": "Feature", "geometry": geometry, "properties": _plain(props)}


def _plain(value: Any) -> Any:
    """JSON-ready: numpy numbers as Python numbers, NaN as null."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [_plain(v) for v in value]
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    return value


# Features ------------------------------------------------------------------------------------

def polygon_feature(vertices: np.ndarray | Sequence[Sequence[float]], scenario: Scenario,
                    kind: str, **properties: Any) -> Feature | None:
    outer = ring(vertices, scenario)
    if outer is None:
        return None
    return feature({"type": "Polygon", "coordinates": [outer]}, kind, **properties)


def rectangle(bounds: tuple[float, float, float, float]) -> np.ndarray:
    xmin, xmax, ymin, ymax = bounds
    return np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]], dtype=float)


def region_feature(scenario: Scenario) -> Feature:
    f = polygon_feature(rectangle(scenario.region.bounds), scenario, "region",
                        name=scenario.name, incident=scenario.incident)
    assert f is not None  # a validated region has a positive area
    return f


def fence_margin_m(scenario: Scenario) -> float | None:
    """The scenario's fence margin around Q, where the scenario has one."""
    margin = getattr(scenario.flight, "fence_margin_m", None)
    return float(margin) if margin is not None and margin > 0 else None


def fence_feature(scenario: Scenario) -> Feature | None:
    """Q grown by flight.fence_margin_m (None: the scenario has no fence)."""
    margin = fence_margin_m(scenario)
    if margin is None:
        return None
    xmin, xmax, ymin, ymax = scenario.region.bounds
    grown = (xmin - margin, xmax + margin, ymin - margin, ymax + margin)
    return polygon_feature(rectangle(grown), scenario, "fence", name="fence", margin_m=margin)


def point_feature(enu: Sequence[float], scenario: Scenario, kind: str,
                  **properties: Any) -> Feature:
    (coords,) = lonlat([enu[:2]], scenario)
    return feature({"type": "Point", "coordinates": coords}, kind,
                   enu=[float(enu[0]), float(enu[1])], **properties)


def line_feature(points: np.ndarray | Sequence[Sequence[float]], scenario: Scenario, kind: str,
                 **properties: Any) -> Feature | None:
    coords = _dedupe(lonlat(points, scenario))
    if len(coords) < 2:
        return None
    return feature({"type": "LineString", "coordinates": coords}, kind, **properties)


def thin_path(points: np.ndarray, min_step_m: float = PATH_MIN_STEP_M) -> np.ndarray:
    """The finite points of a path, each at least `min_step_m` from the one kept before it
    (and always the last): a slow robot's path stays a few hundred vertices."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 2:
        return pts
    kept = [pts[0]]
    for p in pts[1:]:
        if math.dist(p, kept[-1]) >= min_step_m:
            kept.append(p)
    if not np.array_equal(kept[-1], pts[-1]):
        kept.append(pts[-1])
    return np.array(kept)


def cell_features(cells: Iterable[tuple[str, str, np.ndarray, float | None]],
                  scenario: Scenario) -> list[Feature]:
    """(agent, layer, ENU vertices, mass) -> Polygon features (empty cells left out)."""
    out = []
    for agent, layer, vertices, mass in cells:
        f = polygon_feature(vertices, scenario, "cell", name=f"cell {agent}", agent=agent,
                            layer=layer, mass=mass)
        if f is not None:
            out.append(f)
    return out


def layer_cells(positions: Mapping[str, Sequence[float]], scenario: Scenario, layer: str,
                importance: Any = None) -> list[tuple[str, str, np.ndarray, float]]:
    """The bounded Voronoi cells of one layer at `positions` (planner.integrals.partition)."""
    from planner.coverage import clip_to_region
    from planner.importance import from_scenario
    from planner.integrals import partition

    if not positions:
        return []
    ids = sorted(positions)
    bounds = scenario.region.bounds
    pts = clip_to_region(np.array([positions[i][:2] for i in ids], dtype=float), bounds)
    part = partition(pts, bounds, importance or from_scenario(scenario))
    return [(agent, layer, cell, float(mass))
            for agent, cell, mass in zip(ids, part.cells, part.masses, strict=True)]


def mass_levels(phi: np.ndarray, cell_area: float, fractions: Sequence[float]) -> list[float]:
    """For each fraction f, the phi level whose super-level set holds f of phi's mass."""
    values = np.sort(phi.ravel())[::-1]
    mass = np.cumsum(values) * cell_area
    total = mass[-1]
    return [float(values[min(int(np.searchsorted(mass, f * total)), len(values) - 1)])
            for f in fractions]


def iso_features(scenario: Scenario, importance: Any = None, *,
                 mass_fractions: Sequence[float] = MASS_FRACTIONS,
                 peak_fractions: Sequence[float] = PEAK_FRACTIONS,
                 resolution: int = ISO_RESOLUTION) -> list[Feature]:
    """Iso-lines of phi (planner.importance) as MultiLineStrings, one per level."""
    from contourpy import contour_generator  # matplotlib's contouring

    from planner.importance import from_scenario

    imp = importance or from_scenario(scenario)
    xmin, xmax, ymin, ymax = scenario.region.bounds
    side = max(xmax - xmin, ymax - ymin)
    nx = max(8, round(resolution * (xmax - xmin) / side))
    ny = max(8, round(resolution * (ymax - ymin) / side))
    x, y = np.linspace(xmin, xmax, nx), np.linspace(ymin, ymax, ny)
    phi = np.asarray(imp.evaluate(*np.meshgrid(x, y)), dtype=float)
    cell_area = (x[1] - x[0]) * (y[1] - y[0])
    levels = [("mass_fraction", f, v) for f, v in
              zip(mass_fractions, mass_levels(phi, cell_area, mass_fractions), strict=True)]
    peak = float(phi.max())
    levels += [("peak_fraction", f, f * peak) for f in peak_fractions]
    gen = contour_generator(x, y, phi)
    out = []
    for what, fraction, level in levels:
        lines = [_dedupe(lonlat(line, scenario)) for line in gen.lines(level)]
        lines = [c for c in lines if len(c) >= 2]
        if lines:
            label = f"phi {fraction:.0%} of {'the mass' if what == 'mass_fraction' else 'peak'}"
            out.append(feature({"type": "MultiLineString", "coordinates": lines}, "iso",
                               name=label, **{what: fraction}, phi=level))
    return out


def no_fly_features(scenario: Scenario) -> list[Feature]:
    """The scenario's no-fly zones, one Polygon each (a circle as its inscribed 64-gon)."""
    from planner.no_fly import zones  # shapely: only for scenarios with zones

    out: list[Feature] = []
    for z in zones(scenario):
        vertices = np.asarray(z.shape().exterior.coords, dtype=float)[:-1]
        extra: dict[str, Any] = {}
        if z.center_latlon is not None:
            extra = {"center": [round(z.center_latlon[1], COORD_DIGITS),
                                round(z.center_latlon[0], COORD_DIGITS)],
                     "radius_m": z.radius_m}
        f = polygon_feature(vertices, scenario, "no_fly", name=z.name,
                            shape="circle" if z.is_circle else "polygon", **extra)
        if f is not None:
            out.append(f)
    return out


def route_feature(points: Sequence[Sequence[float]], scenario: Scenario, vehicle: str
                  ) -> Feature:
    """A drone's planned route (ENU points, start to drop) as a LineString."""
    return feature({"type": "LineString", "coordinates": lonlat(points, scenario)}, "route",
                   name=f"{vehicle} route", vehicle=vehicle)


def scenario_features(scenario: Scenario, importance: Any = None, *,
                      iso: bool = True) -> list[Feature]:
    """What the scenario alone gives: region, fence, no-fly zones, staging, spill, phi's
    iso-lines."""
    out = [region_feature(scenario)]
    fence = fence_feature(scenario)
    if fence is not None:
        out.append(fence)
    if scenario.no_fly:
        out += no_fly_features(scenario)
    out.append(point_feature(scenario.staging, scenario, "staging", name="staging"))
    out.append(point_feature(scenario.importance.spill, scenario, "spill", name="spill"))
    if iso:
        out += iso_features(scenario, importance)
    return out


def collection(features: Iterable[Feature | None], scenario: Scenario, **meta: Any
               ) -> FeatureCollection:
    """A FeatureCollection; `name` and the ENU origin ride along as foreign members."""
    origin = scenario.origin
    return {
        "type": "FeatureCollection",
        "name": scenario.name,
        "incident": scenario.incident,
        "origin": {"lat": origin.lat, "lon": origin.lon, "alt_m": origin.alt_m},
        **_plain(meta),
        "features": [f for f in features if f is not None],
    }


# An offline run ------------------------------------------------------------------------------

def last_positions(record: RunRecord) -> dict[str, tuple[float, float]]:
    """Each agent's last active position (a drone after its drop: where it dropped);
    agents never active are left out (planner.metrics.final_positions)."""
    from planner.metrics import final_positions

    return {agent: (float(p[0]), float(p[1]))
            for agent, p in zip(record.agent_ids, final_positions(record), strict=True)
            if np.all(np.isfinite(p))}


def planned_drops(record: RunRecord) -> dict[str, tuple[float, float]]:
    """The air layer's drop points (planner.drop_points); empty without an air layer."""
    from planner.drop_points import from_record

    if "air" not in record.agent_layers:
        return {}
    return from_record(record).points


def final_cells(record: RunRecord, scenario: Scenario, importance: Any = None
                ) -> list[tuple[str, str, np.ndarray, float]]:
    """The cells of every layer with active agents at the last sample."""
    k = len(record.t) - 1
    out = []
    for layer in dict.fromkeys(record.agent_layers):
        members = {record.agent_ids[i]: tuple(record.positions[k, i])
                   for i, lay in enumerate(record.agent_layers)
                   if lay == layer and record.active[k, i]}
        out += layer_cells(members, scenario, layer, importance)
    return out


def record_collection(record: RunRecord, scenario: Scenario) -> FeatureCollection:
    """The export of an offline run: the scenario's features, the cells at the end, drops
    planned and actual, every agent's path and last position."""
    from planner.importance import from_scenario

    imp = from_scenario(scenario)
    features: list[Feature | None] = scenario_features(scenario, imp)
    features += cell_features(final_cells(record, scenario, imp), scenario)
    sensors = {d.drone_id: d.sensor_id for d in record.drops}
    planned = planned_drops(record)
    for drone, enu in planned.items():
        features.append(point_feature(enu, scenario, "drop_planned", name=f"{drone} planned drop",
                                      vehicle=drone, sensor=sensors.get(drone)))
    for d in record.drops:
        error = math.dist(planned[d.drone_id], d.position) if d.drone_id in planned else None
        features.append(point_feature(d.position, scenario, "drop_actual",
                                      name=f"{d.drone_id} drop", vehicle=d.drone_id,
                                      sensor=d.sensor_id, t=d.t, error_m=error))
    for i, agent in enumerate(record.agent_ids):
        kind = record.agent_types[i]
        features.append(line_feature(thin_path(record.positions[:, i]), scenario, "path",
                                     name=f"{agent} path", agent=agent, type=kind))
    for agent, enu in last_positions(record).items():
        kind = record.agent_types[record.agent_ids.index(agent)]
        features.append(point_feature(enu, scenario, "position", name=agent, agent=agent,
                                      type=kind))
    return collection(features, scenario, strategy=record.strategy,
                      t_final_s=float(record.t[-1]) if len(record.t) else 0.0)


def geo_summary(record: RunRecord, scenario: Scenario) -> dict[str, Any]:
    """What `planner simulate --json` adds: `drop_points` (per drone: enu, lat, lon, and the
    sensor and t of its drop, null if it never dropped) and `final_positions` (per agent:
    enu, lat, lon of its last position)."""
    drops = {d.drone_id: d for d in record.drops}

    def located(enu: tuple[float, float]) -> dict[str, Any]:
        ((lon, lat),) = lonlat([enu], scenario)
        return {"enu": [float(enu[0]), float(enu[1])], "lat": lat, "lon": lon}

    drop_points = {}
    for drone, enu in planned_drops(record).items():
        d = drops.get(drone)
        drop_points[drone] = {**located(enu), "sensor": d.sensor_id if d else None,
                              "t": float(d.t) if d else None}
    return {
        "drop_points": drop_points,
        "final_positions": {a: located(p) for a, p in last_positions(record).items()},
    }


# Writers -------------------------------------------------------------------------------------

def write_geojson(path: Path | str, fc: FeatureCollection) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(fc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    return out


KML_NS = "http://www.opengis.net/kml/2.2"


def _kml_color(hex_rgb: str, alpha: float) -> str:
    """#rrggbb and an opacity -> KML's aabbggrr."""
    r, g, b = hex_rgb[1:3], hex_rgb[3:5], hex_rgb[5:7]
    return f"{round(alpha * 255):02x}{b}{g}{r}"


def _kml_coords(coords: Sequence[Sequence[float]]) -> str:
    return " ".join(f"{c[0]:.{COORD_DIGITS}f},{c[1]:.{COORD_DIGITS}f},0" for c in coords)


def _kml_geometry(parent: ET.Element, geometry: dict[str, Any]) -> None:
    kind, coords = geometry["type"], geometry["coordinates"]
    if kind == "Point":
        ET.SubElement(ET.SubElement(parent, "Point"), "coordinates").text = _kml_coords([coords])
    elif kind == "LineString":
        line = ET.SubElement(parent, "LineString")
        ET.SubElement(line, "tessellate").text = "1"
        ET.SubElement(line, "coordinates").text = _kml_coords(coords)
    elif kind == "MultiLineString":
        multi = ET.SubElement(parent, "MultiGeometry")
        for part in coords:
            _kml_geometry(multi, {"type": "LineString", "coordinates": part})
    elif kind == "Polygon":
        poly = ET.SubElement(parent, "Polygon")
        for n, rng in enumerate(coords):
            boundary = ET.SubElement(poly, "outerBoundaryIs" if n == 0 else "innerBoundaryIs")
            ET.SubElement(ET.SubElement(boundary, "LinearRing"), "coordinates").text = (
                _kml_coords(rng))
    elif kind == "MultiPolygon":
        multi = ET.SubElement(parent, "MultiGeometry")
        for part in coords:
            _kml_geometry(multi, {"type": "Polygon", "coordinates": part})
    else:
        raise ValueError(f"no KML for a {kind} geometry")


def _kml_styles(doc: ET.Element) -> None:
    for kind, style in STYLE.items():
        el = ET.SubElement(doc, "Style", id=kind)
        if "stroke" in style:
            line = ET.SubElement(el, "LineStyle")
            ET.SubElement(line, "color").text = _kml_color(style["stroke"], 1.0)
            ET.SubElement(line, "width").text = "2"
            poly = ET.SubElement(el, "PolyStyle")
            ET.SubElement(poly, "color").text = _kml_color(
                style.get("fill", style["stroke"]), FILL_OPACITY.get(kind, 0.0))
        if "marker-color" in style:
            icon = ET.SubElement(el, "IconStyle")
            ET.SubElement(icon, "color").text = _kml_color(style["marker-color"], 1.0)


SIMPLESTYLE_KEYS = {"stroke", "stroke-width", "fill", "fill-opacity", "marker-color"}


def _kml_inline_style(mark: ET.Element, props: Mapping[str, Any]) -> None:
    """A Placemark's own Style from its simplestyle properties."""
    el = ET.SubElement(mark, "Style")
    line = ET.SubElement(el, "LineStyle")
    ET.SubElement(line, "color").text = _kml_color(str(props["stroke"]), 1.0)
    ET.SubElement(line, "width").text = str(props.get("stroke-width", 2))
    poly = ET.SubElement(el, "PolyStyle")
    opacity = float(props.get("fill-opacity", 0.0) or 0.0)
    ET.SubElement(poly, "color").text = _kml_color(str(props.get("fill", props["stroke"])),
                                                   opacity)
    ET.SubElement(poly, "fill").text = "1" if opacity > 0 else "0"


def to_kml(fc: FeatureCollection) -> str:
    """The FeatureCollection as KML 2.2: one Folder per kind, a Placemark per feature (its
    properties as ExtendedData), styles per kind."""
    root = ET.Element("kml", xmlns=KML_NS)
    doc = ET.SubElement(root, "Document")
    ET.SubElement(doc, "name").text = str(fc.get("name", "hazmat-gcs export"))
    _kml_styles(doc)
    folders: dict[str, ET.Element] = {}
    for f in fc["features"]:
        props = f["properties"]
        kind = props["kind"]
        if kind not in folders:
            folders[kind] = ET.SubElement(doc, "Folder")
            ET.SubElement(folders[kind], "name").text = kind
        mark = ET.SubElement(folders[kind], "Placemark")
        ET.SubElement(mark, "name").text = str(props.get("name", kind))
        if kind in STYLE:
            ET.SubElement(mark, "styleUrl").text = f"#{kind}"
        elif "stroke" in props:  # a feature with its own colours (threat zones)
            _kml_inline_style(mark, props)
        data = ET.SubElement(mark, "ExtendedData")
        for key, value in props.items():
            if key in STYLE.get(kind, {}) or key in SIMPLESTYLE_KEYS:
                continue
            item = ET.SubElement(data, "Data", name=key)
            text = value if isinstance(value, str) else json.dumps(value)
            ET.SubElement(item, "value").text = text
        _kml_geometry(mark, f["geometry"])
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode")


def write_kml(path: Path | str, fc: FeatureCollection) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(to_kml(fc) + "\n", encoding="utf-8")
    return out
