"""`gcs plan --geojson FILE / --kml FILE`: the run on a map, for a GIS or Google Earth.

A RunModule: every tick it keeps the drones' and robots' positions (their paths); at the
end it writes the region, the fence where the scenario has one, the ground layer's last
Voronoi cells, the planned and actual drops from the report, every vehicle's path and last
position, and phi's iso-lines. `write_plan_export` writes the plan alone (the `--dry-run`
export: the scenario's features, planned drops, starting points). The features and writers
are the planner's (planner.geo_export): the offline and live exports read alike.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from gcs.core.module import RunModule
from planner import geo_export
from planner.geo_export import PATH_MIN_STEP_M, Feature

PATHS_MAX_POINTS = 20_000  # per vehicle: a day at a point a few seconds is still bounded


def wants_export(options: Any) -> bool:
    return options.geojson_path is not None or options.kml_path is not None


def drop_features(drops: list[dict[str, Any]], scenario: Any) -> list[Feature]:
    """The report's drops (planned and, where flown, actual) as Point features, and the
    route round the no-fly zones (start, turns, drop) where the plan has one."""
    out = []
    starts = {a.id: scenario.start_of(a) for a in scenario.drones}
    for d in drops:
        planned, actual = d.get("planned"), d.get("actual")
        if planned and planned.get("route_enu") and d["vehicle"] in starts:
            points = [starts[d["vehicle"]], *planned["route_enu"], planned["enu"]]
            out.append(geo_export.route_feature(points, scenario, d["vehicle"]))
        if planned:
            out.append(geo_export.point_feature(
                planned["enu"], scenario, "drop_planned", name=f"{d['vehicle']} planned drop",
                vehicle=d["vehicle"], sensor=d.get("sensor"), alt=planned.get("alt")))
        if actual:
            out.append(geo_export.point_feature(
                actual["enu"], scenario, "drop_actual", name=f"{d['vehicle']} drop",
                vehicle=d["vehicle"], sensor=d.get("sensor"), t=d.get("t"),
                error_m=d.get("error_m")))
    return out


def write_files(options: Any, report: Any, features: list[Feature | None], **meta: Any) -> None:
    """The collection to --geojson and --kml; their paths (or why not) into the report."""
    fc = geo_export.collection(features, options.scenario, **meta)
    for flag, path, writer in (("geojson", options.geojson_path, geo_export.write_geojson),
                               ("kml", options.kml_path, geo_export.write_kml)):
        if path is None:
            continue
        try:
            report.extra[flag] = str(writer(path, fc))
        except OSError as exc:
            report.extra[f"{flag}_error"] = f"{path}: {exc.strerror or exc}"


def write_plan_export(options: Any, plan: Any, report: Any) -> None:
    """The plan alone: region, fence, staging, spill, iso-lines, planned drops, and where
    every agent starts."""
    if not wants_export(options):
        return
    scenario = options.scenario
    features: list[Feature | None] = geo_export.scenario_features(scenario)
    features += drop_features(report.drops, scenario)
    for agent in scenario.agents:
        features.append(geo_export.point_feature(scenario.start_of(agent), scenario, "start",
                                                 name=f"{agent.id} start", agent=agent.id,
                                                 type=agent.type))
    write_files(options, report, features, mode=options.mode)


class GeoOutputs(RunModule):
    """Paths over the run; the map export at its end."""

    def __init__(self, ctx: Any) -> None:
        super().__init__(ctx)
        self._paths: dict[str, list[tuple[float, float]]] = {}
        self._types: dict[str, str] = {a.id: a.type for a in ctx.scenario.agents}
        self._types.update({d.sensor_id: "dropped_sensor" for d in ctx.plan.drops})
        self._lock = threading.Lock()

    @property
    def enabled(self) -> bool:
        return wants_export(self.ctx.options)

    def _keep(self, vehicle: str, enu: Any) -> None:
        p = (float(enu[0]), float(enu[1]))
        if not all(np.isfinite(p)):
            return
        path = self._paths.setdefault(vehicle, [])
        if path and np.hypot(p[0] - path[-1][0], p[1] - path[-1][1]) < PATH_MIN_STEP_M:
            return
        if len(path) >= PATHS_MAX_POINTS:
            del path[1::2]  # keep the shape, halve the points
        path.append(p)

    def on_tick(self, t: float) -> None:
        if not self.enabled:
            return
        points: dict[str, Any] = {}
        for track in list(self.ctx.drones):
            enu = self.ctx.position_fields(track).get("enu")
            if enu is not None:
                points[track.name] = enu
        bridge = self.ctx.bridge
        if bridge is not None:
            points.update({rid: pose.enu for rid, pose in bridge.poses().items()})
        with self._lock:
            for vehicle, enu in points.items():
                self._keep(vehicle, enu)

    def paths(self) -> dict[str, list[tuple[float, float]]]:
        with self._lock:
            return {v: list(p) for v, p in self._paths.items()}

    def cell_features(self) -> list[Feature]:
        """The ground layer's cells at its last step."""
        step = self._last_step()
        if step is None or step.partition is None:
            return []
        part = step.partition
        cells = [(rid, "ground", cell, float(mass)) for rid, cell, mass in
                 zip(step.robot_ids, part.cells, part.masses, strict=True)]
        return geo_export.cell_features(cells, self.ctx.scenario)

    def _last_step(self) -> Any:
        """The ground layer's last partition (ctx.ground), if any."""
        return self.ctx.ground.last_step() if self.ctx.ground is not None else None

    def on_finish(self) -> None:
        if not self.enabled:
            return
        ctx = self.ctx
        scenario = ctx.scenario
        features: list[Feature | None] = geo_export.scenario_features(scenario)
        features += self.cell_features()
        features += drop_features(ctx.report.drops, scenario)
        for vehicle, path in sorted(self.paths().items()):
            kind = self._types.get(vehicle, "ground_robot")
            features.append(geo_export.line_feature(path, scenario, "path",
                                                    name=f"{vehicle} path", agent=vehicle,
                                                    type=kind))
            features.append(geo_export.point_feature(path[-1], scenario, "position",
                                                     name=vehicle, agent=vehicle, type=kind))
        if ctx.zones is not None:  # the live threat zones
            features += ctx.zones.features()
        step = self._last_step()
        write_files(ctx.options, ctx.report, features, mode=ctx.options.mode,
                    t=round(ctx.now(), 3), loss=step.loss if step is not None else None)
