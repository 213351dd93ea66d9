"""The three deployment strategies of the paper, simulated offline into a RunRecord.

- ground-only: no aerial assets. Every ground agent plus, in each drone's place, the sensor
  robot it would have carried (its payload id, speed and gain), walking from the drone's
  start. One Voronoi layer.
- standard: every agent, drones included, in one Voronoi layer, each with its own speed
  limit (the single-layer method with velocity limits). Drones sense; nothing drops.
- two-layer (paper section 7): the air layer (drones only) and the ground layer (ground
  agents only) are partitioned separately under the same phi. When the mean distance of the
  drones to their air-layer centroids falls below control.drop_tolerance_m, every drone drops
  its sensor at once (the paper's average-distance rule, applied to the whole air layer);
  each sensor appears at its drone's position, joins the ground layer at its own speed and
  gain, and the drones leave the coverage task.

The loss is H(t) of the sensing agents: the ground layer (drones only deliver sensors); in
the standard strategy every agent is in the one layer and counts. It is normalised by H(0)
with planner.coverage.normalised, the function the live ground layer's controller uses.
`drones_sense=True` counts the drones as sensors before the drop in the two-layer strategy
(H of drones and ground agents together), the alternative reported in docs/results.md.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from planner.record import DropEvent, RunRecord
from planner.scenario import Scenario

STRATEGIES = ("ground-only", "standard", "two-layer")
DEFAULT_SAMPLE_DT = 0.2  # s, spacing of the recorded curves
DEFAULT_MAX_STEP = 0.2  # s, RK4 step (docs/results.md: convergence study)
DEFAULT_STAGING_SPREAD_M = 0.1  # m, see spread_coincident
AIR, GROUND = 0, 1  # layer codes of planner.dynamics


class StrategyError(ValueError):
    """A strategy that cannot run on this scenario; the message is one line for the user."""


@dataclass(frozen=True)
class Team:
    """The agents of one strategy, indexed as the record is: drones, ground, sensors."""

    ids: list[str]
    types: list[str]
    layers: np.ndarray  # (m,) AIR | GROUND
    speed_limits: np.ndarray  # (m,)
    gains: np.ndarray  # (m,)
    starts: np.ndarray  # (m, 2)
    active: np.ndarray  # (m,) bool at t = 0
    drop_from: np.ndarray  # drone indices that drop
    drop_to: np.ndarray  # the sensor index each of them drops


def build_team(scenario: Scenario, strategy: str) -> Team:
    if strategy not in STRATEGIES:
        raise StrategyError(f"strategy {strategy!r}: expected one of {', '.join(STRATEGIES)}")
    ids: list[str] = []
    types: list[str] = []
    layers: list[int] = []
    limits: list[float] = []
    gains: list[float] = []
    starts: list[tuple[float, float]] = []
    active: list[bool] = []

    def add(agent_id: str, kind: str, layer: int, limit: float, gain: float,
            start: tuple[float, float], is_active: bool) -> int:
        ids.append(agent_id)
        types.append(kind)
        layers.append(layer)
        limits.append(limit)
        gains.append(gain)
        starts.append(start)
        active.append(is_active)
        return len(ids) - 1

    def payload_gain(drone) -> float:  # type: ignore[no-untyped-def]
        g = scenario.payload_of(drone).gain
        return g if g is not None else scenario.control.gain

    drone_index: list[int] = []
    if strategy != "ground-only":
        layer = AIR if strategy == "two-layer" else GROUND
        for d in scenario.drones:
            drone_index.append(add(d.id, "drone", layer, d.speed_mps, scenario.gain_of(d),
                                   scenario.start_of(d), True))
    for a in scenario.ground_agents:
        add(a.id, a.type, GROUND, a.speed_mps, scenario.gain_of(a), scenario.start_of(a), True)
    sensor_index: list[int] = []
    if strategy in ("ground-only", "two-layer"):
        walking = strategy == "ground-only"
        for d in scenario.drones:
            sensor_index.append(add(scenario.payload_id(d), "dropped_sensor", GROUND,
                                    scenario.payload_of(d).speed_mps, payload_gain(d),
                                    scenario.start_of(d), walking))
    two_layer = strategy == "two-layer"
    return Team(
        ids=ids,
        types=types,
        layers=np.array(layers, dtype=np.int64),
        speed_limits=np.array(limits, dtype=np.float64),
        gains=np.array(gains, dtype=np.float64),
        starts=np.array(starts, dtype=np.float64).reshape(-1, 2),
        active=np.array(active, dtype=np.bool_),
        drop_from=np.array(drone_index if two_layer else [], dtype=np.int64),
        drop_to=np.array(sensor_index if two_layer else [], dtype=np.int64),
    )


def spread_coincident(starts: np.ndarray, active: np.ndarray, layers: np.ndarray,
                      radius: float, bounds: tuple[float, float, float, float]) -> np.ndarray:
    """Move agents of one layer that start at exactly the same point onto a circle of
    `radius` around it: the one of rank r of m (by index) to angle 2 pi r / m.

    This is the tie rule of planner.voronoi made finite: from an exactly shared point the
    coverage dynamics has no unique solution (where the agents go depends on how the very
    first instants are resolved), while from distinct points it has one that an integrator
    can converge to. docs/results.md shows how much the radius matters.
    """
    out = starts.copy()
    if radius <= 0:
        return out
    groups: dict[tuple[int, float, float], list[int]] = {}
    for i in np.flatnonzero(active).tolist():
        groups.setdefault((int(layers[i]), float(starts[i, 0]), float(starts[i, 1])),
                          []).append(i)
    xmin, xmax, ymin, ymax = bounds
    for (_, x, y), members in groups.items():
        if len(members) < 2:
            continue
        for r, i in enumerate(members):
            angle = 2.0 * np.pi * r / len(members)
            out[i, 0] = min(max(x + radius * np.cos(angle), xmin), xmax)
            out[i, 1] = min(max(y + radius * np.sin(angle), ymin), ymax)
    return out


def simulate(
    scenario: Scenario,
    strategy: str,
    *,
    sample_dt: float = DEFAULT_SAMPLE_DT,
    max_step: float = DEFAULT_MAX_STEP,
    drones_sense: bool = False,
    staging_spread_m: float = DEFAULT_STAGING_SPREAD_M,
) -> RunRecord:
    """Simulate one strategy from t = 0 to control.t_final_s into a RunRecord."""
    # Imported here so that the CLI's --help and error paths never load numba.
    from planner import importance as importance_mod
    from planner.coverage import normalised
    from planner.dynamics import integrate
    from planner.metrics import trapping_events

    if not sample_dt > 0:
        raise StrategyError(f"sample_dt = {sample_dt}: expected a number > 0")
    if not max_step > 0:
        raise StrategyError(f"max_step = {max_step}: expected a number > 0")
    team = build_team(scenario, strategy)
    if strategy == "two-layer" and not drones_sense and not scenario.ground_agents:
        raise StrategyError(
            "two-layer: the scenario has no ground agents, so nobody senses before the drop "
            "and the loss H(0) is undefined; count the drones as sensors instead"
        )
    phi = importance_mod.from_scenario(scenario)
    bounds = np.array(scenario.region.bounds, dtype=np.float64)
    # RK4 on u = K (C - P) near the goal: keep h K <= 0.5 so the exponential approach is
    # resolved (the step is otherwise far below the time constants of the motion).
    # Samples land exactly on t_final: the spacing is the nearest that divides the horizon.
    t_final = float(scenario.control.t_final_s)
    sample_dt = t_final / max(1, round(t_final / sample_dt))
    step = min(max_step, sample_dt, 0.5 / float(team.gains.max()))
    ctl = scenario.control
    union = drones_sense and strategy == "two-layer"

    starts = spread_coincident(team.starts, team.active, team.layers, staging_spread_m,
                               scenario.region.bounds)
    # The first steps resolve agents separating from a spread of staging_spread_m.
    first_step = step
    if staging_spread_m > 0:
        first_step = min(step, staging_spread_m / (4.0 * float(team.speed_limits.max())))
    args = (starts, team.active, team.layers, team.speed_limits, team.gains,
            float(ctl.deadband_m), bounds, np.asarray(phi.params, dtype=np.float64))
    events = (float(ctl.drop_tolerance_m), team.drop_from, team.drop_to, union)
    if not integrate.signatures:
        # Compile (or load from the numba cache) on a one-sample run, so that wall_time_s is
        # the run itself; the bench reports this start-up separately.
        integrate(*args, float(sample_dt), float(sample_dt), float(step), first_step, *events)
    start = time.perf_counter()
    rows, t, pos, goals, speeds, active, masses, loss_raw, drop_row = integrate(
        *args, t_final, float(sample_dt), float(step), first_step, *events
    )
    wall = time.perf_counter() - start

    t, pos, goals = t[:rows].copy(), pos[:rows].copy(), goals[:rows].copy()
    speeds, active, masses = speeds[:rows].copy(), active[:rows].copy(), masses[:rows].copy()
    loss_raw = loss_raw[:rows].copy()
    drops: list[DropEvent] = []
    drop_time = None
    if drop_row >= 0:
        drop_time = float(t[drop_row])
        for d, s in zip(team.drop_from.tolist(), team.drop_to.tolist(), strict=True):
            p = pos[drop_row, s]
            drops.append(DropEvent(drop_time, team.ids[d], team.ids[s], (float(p[0]),
                                                                        float(p[1]))))
    record = RunRecord(
        strategy=strategy,
        agent_ids=list(team.ids),
        agent_types=list(team.types),
        agent_layers=["air" if lay == AIR else "ground" for lay in team.layers.tolist()],
        speed_limits=team.speed_limits.copy(),
        bounds=scenario.region.bounds,
        t=t,
        positions=pos,
        goals=goals,
        speeds=speeds,
        active=active,
        area_share=masses,
        loss_raw=loss_raw,
        loss=normalised(loss_raw),
        drop_time_s=drop_time,
        drops=drops,
        wall_time_s=wall,
    )
    record.trapping = trapping_events(record)
    return record
