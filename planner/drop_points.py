"""Where each drone drops its sensor: the converged air-layer centroids (paper section 7).

Phase 1 of the two-layer method: the drones cover Q as their own Voronoi layer and drop
their sensors once the layer is within control.drop_tolerance_m of its centroids. The drop
point of a drone is its goal (its cell's centroid) at the last sample before the drop, taken
from the offline two-layer simulation, so a live run flies to exactly the points the offline
method computes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.record import RunRecord
from planner.scenario import Scenario


@dataclass(frozen=True)
class DropPoints:
    points: dict[str, tuple[float, float]]  # drone id -> ENU [east, north], metres
    converged: bool  # False if the air layer did not reach its centroids before t_final
    record: RunRecord  # the offline two-layer run the points come from


def from_record(record: RunRecord) -> DropPoints:
    """Each air-layer agent's centroid at its last active sample (just before the drop)."""
    points: dict[str, tuple[float, float]] = {}
    for i, (agent_id, layer) in enumerate(zip(record.agent_ids, record.agent_layers, strict=True)):
        if layer != "air":
            continue
        rows = np.flatnonzero(record.active[:, i] & np.isfinite(record.goals[:, i, 0]))
        if rows.size == 0:
            raise ValueError(f"the offline simulation never planned drone {agent_id!r}")
        goal = record.goals[rows[-1], i]
        points[agent_id] = (float(goal[0]), float(goal[1]))
    return DropPoints(points=points, converged=record.drop_time_s is not None, record=record)


def drop_points(scenario: Scenario) -> DropPoints:
    """Run the offline two-layer simulation of `scenario` and take the drop points from it."""
    from planner.strategies import simulate  # numba: only when planning

    return from_record(simulate(scenario, "two-layer"))
