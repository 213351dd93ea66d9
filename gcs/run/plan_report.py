"""The report of a run before anything flies: the plan, the homes, the offline reference."""

from __future__ import annotations

from gcs.core.options import RunOptions
from gcs.output.report import THRESHOLDS, RunReport, threshold_key
from gcs.plan.air_plan import AirPlan, drop_route


def new_report(options: RunOptions, plan: AirPlan) -> RunReport:
    from planner.metrics import time_to_loss

    scenario = options.scenario
    report = RunReport(scenario=options.scenario_path, mode=options.mode)
    for drop in plan.drops:
        report.add_planned_drop(
            drop.drone_id, drop.sensor_id, drop.lat, drop.lon, drop.enu, drop.altitude_m
        )
    if scenario.no_fly:
        from planner import no_fly  # shapely: only for scenarios with zones

        zone_list = no_fly.zones(scenario)
        report.extra["no_fly"] = [z.as_dict() for z in zone_list]
        for entry, drop in zip(report.drops, plan.drops, strict=True):
            out = drop_route(drop, scenario).out
            entry["planned"]["route_enu"] = [[round(x, 2), round(y, 2)] for x, y in out]
            if drop.no_fly_note:
                entry["planned"]["no_fly_note"] = drop.no_fly_note
    for agent in scenario.agents:
        sysid = scenario.sysid_of(agent) if agent.type == "drone" else None
        report.add_vehicle(agent.id, agent.type, sysid, plan.homes[agent.id].as_dict())
    for drop in plan.drops:  # a dropped sensor starts where its drone is to release it
        home = {"lat": drop.lat, "lon": drop.lon, "alt": scenario.origin.alt_m}
        report.add_vehicle(drop.sensor_id, "dropped_sensor", None, home, carried_by=drop.drone_id)
    offline = plan.offline
    report.extra["offline"] = {
        "strategy": offline.strategy,
        "drop_time_s": offline.drop_time_s,
        "time_to_loss_s": {
            threshold_key(th): time_to_loss(offline.t, offline.loss, th) for th in THRESHOLDS
        },
        "final_loss": float(offline.loss[-1]) if len(offline.loss) else None,
        "air_layer_converged": plan.converged,
    }
    from planner.importance import from_scenario as importance_of

    report.extra["importance_shares"] = importance_of(scenario).shares
    report.extra["t_final_s"] = options.t_final
    report.extra["speedup"] = options.speedup
    report.stage("planned")
    return report
