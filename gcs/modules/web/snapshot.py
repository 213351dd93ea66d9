"""What the live map shows, as JSON: the fixed layer once, the live state at every push.

`static_layer` (computed once): the region, fence and no-fly zones as GeoJSON, the
importance field as a PNG with its lat/lon bounds, the planned drops with their routes round
the zones, and the offline loss curve. `live_state` (at
the push rate): `t`, `loss`, `vehicles` and `drops` in the report's form (each vehicle's
report entry with its live fields added), the ground layer's Voronoi cells as GeoJSON, the
trails and the loss curve. Coordinates go out as GeoJSON [lon, lat]; ENU points are
converted in one vectorised call per snapshot.
"""

from __future__ import annotations

import copy
import io
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from gcs.output.events import json_safe
from planner.geo import enu2_to_latlon, enu_to_geodetic
from planner.scenario import Scenario

IMPORTANCE_GRID = 96  # cells per side of the importance raster
LOSS_CURVE_MAX_POINTS = 400  # the page's chart needs no more


def _delivery_of(drop: Any, scenario: Any) -> dict[str, Any]:
    """The drop's method and, for a release offset upwind, where the drone lets go."""
    out: dict[str, Any] = {"method": getattr(drop, "method", "release")}
    if out["method"] == "release" and tuple(getattr(drop, "drift", (0.0, 0.0))) != (0.0, 0.0):
        lat, lon = enu2_to_latlon(drop.release_enu, scenario.origin)
        out["release"] = {"lat": lat, "lon": lon, "enu": list(drop.release_enu)}
    return out


def lonlat_of(enu: np.ndarray, scenario: Scenario) -> np.ndarray:
    """(n, 2) ENU metres -> (n, 2) [lon, lat] degrees (GeoJSON order), rounded to ~1 cm."""
    pts = np.asarray(enu, dtype=float).reshape(-1, 2)
    if not len(pts):
        return np.zeros((0, 2))
    lat, lon, _ = enu_to_geodetic(pts[:, 0], pts[:, 1], np.zeros(len(pts)), scenario.origin)
    return np.round(np.column_stack([np.atleast_1d(lon), np.atleast_1d(lat)]), 7)


def rectangle_ring(bounds: Sequence[float], per_side: int = 8) -> np.ndarray:
    """The ENU rectangle (xmin, xmax, ymin, ymax) as a closed ring, edges densified so that
    it stays the same rectangle once projected."""
    xmin, xmax, ymin, ymax = bounds
    s = np.linspace(0.0, 1.0, per_side, endpoint=False)
    edges = [np.column_stack([xmin + s * (xmax - xmin), np.full_like(s, ymin)]),
             np.column_stack([np.full_like(s, xmax), ymin + s * (ymax - ymin)]),
             np.column_stack([xmax - s * (xmax - xmin), np.full_like(s, ymax)]),
             np.column_stack([np.full_like(s, xmin), ymax - s * (ymax - ymin)])]
    ring = np.vstack(edges)
    return np.vstack([ring, ring[:1]])


def polygon_feature(ring_lonlat: np.ndarray, **props: Any) -> dict[str, Any]:
    return {"type": "Feature", "properties": props,
            "geometry": {"type": "Polygon", "coordinates": [ring_lonlat.tolist()]}}


def fence_bounds(scenario: Scenario) -> tuple[float, float, float, float]:
    """The region grown by flight.fence_margin_m where the scenario has one."""
    margin = float(getattr(scenario.flight, "fence_margin_m", 0.0) or 0.0)
    xmin, xmax, ymin, ymax = scenario.region.bounds
    return (xmin - margin, xmax + margin, ymin - margin, ymax + margin)


def importance_png(scenario: Scenario, n: int = IMPORTANCE_GRID, phi_of: Any = None) -> bytes:
    """phi over the region as a translucent heat map (north up), PNG bytes: the scenario's
    importance, or `phi_of` (the live estimate's, once there is one)."""
    from matplotlib import colormaps
    from matplotlib.image import imsave

    from planner.importance import from_scenario

    xmin, xmax, ymin, ymax = scenario.region.bounds
    xs = xmin + (np.arange(n) + 0.5) * (xmax - xmin) / n
    ys = ymax - (np.arange(n) + 0.5) * (ymax - ymin) / n  # row 0 is the north edge
    gx, gy = np.meshgrid(xs, ys)
    field = phi_of if phi_of is not None else from_scenario(scenario)
    phi = np.asarray(field.evaluate(gx.ravel(), gy.ravel()), dtype=float).reshape(n, n)
    # phi has a broad floor (the wind factor) under the plume: shade from its median up, so
    # that the plume, not the floor, is what the eye finds.
    finite = phi[np.isfinite(phi)]
    low, high = (float(np.median(finite)), float(finite.max())) if finite.size else (0.0, 0.0)
    level = np.clip((phi - low) / (high - low), 0.0, 1.0) if high > low else np.zeros_like(phi)
    level = np.nan_to_num(level)
    rgba = colormaps["YlOrRd"](level)
    rgba[..., 3] = 0.04 + 0.66 * level ** 0.8  # the plume stands out, the rest stays faint
    buf = io.BytesIO()
    imsave(buf, rgba, format="png")
    return buf.getvalue()


def static_layer(scenario: Scenario, plan: Any, *, tiles: bool) -> dict[str, Any]:
    """Everything on the map that does not move, computed once per run."""
    region = scenario.region.bounds
    fence = fence_bounds(scenario)
    corners = lonlat_of(np.array([[region[0], region[2]], [region[1], region[3]]]), scenario)
    offline = plan.offline
    t_off, loss_off = decimate(list(offline.t), list(offline.loss))
    staging = getattr(scenario, "staging", None)
    out: dict[str, Any] = {
        "name": scenario.name,
        "incident": scenario.incident,
        "origin": {"lat": scenario.origin.lat, "lon": scenario.origin.lon},
        "region": polygon_feature(lonlat_of(rectangle_ring(region), scenario), kind="region"),
        "fence": polygon_feature(lonlat_of(rectangle_ring(fence), scenario), kind="fence",
                                 margin_m=fence[1] - region[1]),
        # [[south, west], [north, east]]: Leaflet's image-overlay bounds.
        "importance": {"url": "api/importance.png",
                       "bounds": [[corners[0][1], corners[0][0]], [corners[1][1], corners[1][0]]]},
        "planned_drops": [
            {"vehicle": d.drone_id, "sensor": d.sensor_id, "lat": d.lat, "lon": d.lon,
             "enu": list(d.enu), **_delivery_of(d, scenario)} for d in plan.drops],
        "offline_loss": {"t": t_off, "loss": loss_off, "drop_t": offline.drop_time_s},
        "t_final": None,
        "tiles": "tiles/{z}/{x}/{y}" if tiles else None,
    }
    if staging is not None:
        lon, lat = lonlat_of(np.array([staging], dtype=float), scenario)[0]
        out["staging"] = {"lat": lat, "lon": lon}
    if getattr(scenario, "no_fly", None):
        out.update(no_fly_layers(scenario, plan))
    return json_safe(out)


def no_fly_layers(scenario: Scenario, plan: Any) -> dict[str, Any]:
    """The no-fly zones (a FeatureCollection, a circle as its 64-gon) and each drone's route
    round them ([lat, lon] points from its start to its drop; only drones that turn)."""
    from gcs.plan.air_plan import drop_route
    from planner.no_fly import zones

    features = []
    for z in zones(scenario):
        ring = lonlat_of(np.asarray(z.shape().exterior.coords, dtype=float), scenario)
        features.append(polygon_feature(ring, kind="no_fly", name=z.name,
                                        shape="circle" if z.is_circle else "polygon"))
    routes = []
    for d in plan.drops:
        turns = drop_route(d, scenario).out
        if not turns:
            continue
        start = plan.homes[d.drone_id].enu
        path = lonlat_of(np.array([start, *turns, d.enu], dtype=float), scenario)
        routes.append({"vehicle": d.drone_id, "path": [[lat, lon] for lon, lat in path]})
    return {"no_fly": {"type": "FeatureCollection", "features": features}, "routes": routes}


ELLIPSE_POINTS = 48


def estimate_layer(ev: dict[str, Any], scenario: Scenario) -> dict[str, Any] | None:
    """The live estimate for the map, from an `estimate` event: its source, the source's
    2-sigma ellipse as a GeoJSON polygon, and the figures the console line gives."""
    try:
        sx, sy = (float(c) for c in ev["source_enu"])
        major, minor, bearing = (float(c) for c in ev["ellipse_2sigma_m"])
    except (KeyError, TypeError, ValueError):
        return None
    b = math.radians(bearing)  # the major axis, clockwise from north
    u = np.array([math.sin(b), math.cos(b)])
    v = np.array([math.cos(b), -math.sin(b)])
    a = np.linspace(0.0, 2.0 * math.pi, ELLIPSE_POINTS, endpoint=False)
    ring = (np.array([sx, sy]) + np.outer(np.cos(a), u) * max(major, 0.5)
            + np.outer(np.sin(a), v) * max(minor, 0.5))
    ring = lonlat_of(np.vstack([ring, ring[:1]]), scenario)
    lon, lat = lonlat_of(np.array([[sx, sy]]), scenario)[0]
    keep = ("t", "wind_from_deg", "rate_gps", "share_above_threshold", "readings",
            "ellipse_2sigma_m", "source_error_m", "wind_error_deg")
    return json_safe({"source": {"lat": lat, "lon": lon, "enu": [sx, sy]},
                      "ellipse": polygon_feature(ring, kind="estimate"),
                      **{k: ev[k] for k in keep if k in ev}})


def decimate(t: list[float], values: list[float],
             max_points: int = LOSS_CURVE_MAX_POINTS) -> tuple[list[float], list[float]]:
    """At most max_points evenly picked samples, always keeping the last one."""
    n = len(t)
    if n <= max_points:
        return [round(float(x), 3) for x in t], [round(float(v), 5) for v in values]
    idx = np.unique(np.linspace(0, n - 1, max_points).round().astype(int))
    return ([round(float(t[i]), 3) for i in idx], [round(float(values[i]), 5) for i in idx])


def cells_geojson(step: Any, scenario: Scenario) -> dict[str, Any]:
    """The ground layer's last partition: one Polygon per robot with a non-empty cell."""
    features: list[dict[str, Any]] = []
    if step is None or not step.cells:
        return {"type": "FeatureCollection", "features": features}
    rings = [np.vstack([c, c[:1]]) for c in step.cells if len(c) >= 3]
    owners = [rid for rid, c in zip(step.robot_ids, step.cells, strict=True) if len(c) >= 3]
    flat = lonlat_of(np.vstack(rings), scenario) if rings else np.zeros((0, 2))
    at = 0
    for rid, ring in zip(owners, rings, strict=True):
        goal = step.goals.get(rid)
        features.append(polygon_feature(flat[at:at + len(ring)], robot=rid,
                                        goal_enu=[round(goal[0], 2), round(goal[1], 2)]
                                        if goal else None))
        at += len(ring)
    return {"type": "FeatureCollection", "features": features}


def safe_copy(value: Any) -> Any:
    """A deep copy of report data that another thread may be changing (one retry)."""
    for _ in range(3):
        try:
            return copy.deepcopy(value)
        except RuntimeError:  # changed size during the copy
            continue
    return []


def finite_or_none(x: float | None, digits: int = 3) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return round(float(x), digits)


WIND_ARROW_SHARE = 0.25  # of the region's longer side: the wind arrow's length


def zones_layer(zones: Any, basis: str, t: float | None, version: int,
                scenario: Scenario) -> dict[str, Any] | None:
    """The threat zones for the map (planner.zone_sets features: red / orange / yellow,
    p >= 0.5 filled, p >= 0.05 dashed) and the wind as an arrow from the estimated source
    downwind; None before the first zones are drawn."""
    if zones is None:
        return None
    from planner import geo_export, zone_sets

    features = zone_sets.zone_features(zones, lambda r: geo_export.lonlat(r, scenario), basis)
    xmin, xmax, ymin, ymax = scenario.region.bounds
    length = WIND_ARROW_SHARE * max(xmax - xmin, ymax - ymin)
    b = math.radians(zones.toward_deg)
    sx, sy = zones.reference_enu
    ends = lonlat_of(np.array([[sx, sy], [sx + length * math.sin(b), sy + length * math.cos(b)]]),
                     scenario)
    return json_safe({
        "version": version, "basis": basis, "t": t,
        "features": {"type": "FeatureCollection", "features": features},
        "wind": {"from_deg": round((zones.toward_deg + 180.0) % 360.0, 1),
                 "toward_deg": round(zones.toward_deg, 1), "tail": ends[0].tolist(),
                 "head": ends[1].tolist()},
        "zones": [{k: z[k] for k in ("level", "ppm", "p", "area_m2", "downwind_m")}
                  for z in zone_sets.summary(zones)]})
