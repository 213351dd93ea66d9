"""The online coverage controller of one Voronoi layer: goals, loss and convergence.

One controller for the offline strategies and the live ground layer (as CoverageControl's
one controller interface drives both simulation and deployment). Given the layer's
positions it partitions Q with `planner.integrals.partition` and returns

- the goals: each agent's cell centroid C_i, which the agent seeks with the velocity-limited
  law of planner.control (paper eq. 5); `planner.dynamics` applies the same law inside its
  numba integrator, which stays the hot loop of offline runs;
- the loss H = sum of the cells' losses (eq. 9), raw and normalised by H0, its value at the
  first step (`normalised`: the offline record uses the same function, H0 = H(t = 0));
- whether the layer has converged (`ConvergenceRule`): every planned sensor has joined, and
  every agent has been within `goal_tolerance_m` of its centroid for `hold_s` (a
  centroidal Voronoi configuration, where the control law stops and the loss cannot fall
  further). `converged_time` applies the same rule to an offline record.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from planner.importance import Importance
    from planner.integrals import Partition
    from planner.record import RunRecord
    from planner.scenario import Scenario

GOAL_TOLERANCE_M = 0.5
HOLD_S = 5.0

Bounds = tuple[float, float, float, float]


def normalised(loss_raw: np.ndarray, h0: float | None = None) -> np.ndarray:
    """H(t) / H0, H0 = loss_raw[0] unless given; the paper's normalisation (curves start at 1)."""
    raw = np.asarray(loss_raw, dtype=float)
    ref = float(raw.reshape(-1)[0]) if h0 is None else float(h0)
    if not ref > 0:
        raise ValueError(f"the loss at t = 0 is {ref}; cannot normalise")
    return raw / ref


def goals_of(part: Partition) -> np.ndarray:
    """The goal of each agent: the centroid of its cell (paper eq. 5), (n, 2)."""
    return np.asarray(part.centroids, dtype=np.float64)


def max_goal_distance(positions: np.ndarray, goals: np.ndarray) -> float:
    """The largest distance of an agent to its goal (0 for an empty layer)."""
    d = np.hypot(*(np.asarray(goals, dtype=float) - np.asarray(positions, dtype=float)).T)
    return float(d.max()) if d.size else 0.0


def clip_to_region(positions: np.ndarray, bounds: Bounds) -> np.ndarray:
    """Positions clamped into Q: a fix just outside (GPS noise) still owns the cell beside it;
    the offline integrator clamps every step the same way."""
    xmin, xmax, ymin, ymax = bounds
    out = np.array(positions, dtype=np.float64).reshape(-1, 2)
    out[:, 0] = np.clip(out[:, 0], xmin, xmax)
    out[:, 1] = np.clip(out[:, 1], ymin, ymax)
    return out


@dataclass(frozen=True)
class ConvergenceRule:
    """Converged: all planned sensors joined, every agent within `goal_tolerance_m` of its
    centroid continuously for `hold_s` (of vehicle time, live; of simulated time, offline)."""

    goal_tolerance_m: float = GOAL_TOLERANCE_M
    hold_s: float = HOLD_S

    def near_since(self, since: float | None, t: float, distance_m: float) -> float | None:
        """The start of the current stretch within tolerance, after a step at `t`."""
        if distance_m <= self.goal_tolerance_m:
            return t if since is None else since
        return None

    def held(self, since: float | None, t: float, all_joined: bool) -> bool:
        return all_joined and since is not None and t - since >= self.hold_s


@dataclass(frozen=True)
class LayerStep:
    t: float
    robot_ids: list[str]
    goals: dict[str, tuple[float, float]]
    loss_raw: float
    loss: float  # H(t) / H0
    max_goal_distance_m: float
    # The partition itself (cells, masses, centroids in robot_ids order), for whoever shows
    # or exports the layer; None where a step is built by hand.
    partition: Partition | None = field(default=None, compare=False, repr=False)
    # The (clipped) positions partitioned, in robot_ids order.
    positions: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def cells(self) -> tuple[np.ndarray, ...]:
        """The layer's Voronoi cells in robot_ids order ((k, 2) ENU vertex arrays)."""
        return tuple(self.partition.cells) if self.partition is not None else ()


class CoverageController:
    """Goals, loss and convergence of one layer over time, from its agents' positions."""

    def __init__(self, importance: Importance, bounds: Bounds,
                 rule: ConvergenceRule = ConvergenceRule()) -> None:
        self.importance = importance
        self.bounds = tuple(float(b) for b in bounds)
        self.rule = rule
        self.h0: float | None = None
        self.last: LayerStep | None = None
        self._near_since: float | None = None

    @classmethod
    def from_scenario(cls, scenario: Scenario,
                      rule: ConvergenceRule = ConvergenceRule()) -> CoverageController:
        from planner.importance import from_scenario

        return cls(from_scenario(scenario), scenario.region.bounds, rule)

    def warm_up(self) -> None:
        """One partition that is not recorded: loads the compiled kernels (numba cache)."""
        from planner.integrals import partition  # numba: only when the controller runs

        xmin, xmax, ymin, ymax = self.bounds
        partition(np.array([[(xmin + xmax) / 2, (ymin + ymax) / 2]]), self.bounds,
                  self.importance)

    def step(self, t: float, positions: Mapping[str, tuple[float, float]]) -> LayerStep | None:
        """Partition the layer at `positions` (agent id -> ENU [east, north]).

        None for an empty layer, or before the first step with a positive loss (H0).
        """
        from planner.integrals import partition

        if not positions:
            return None
        ids = sorted(positions)
        pts = clip_to_region(np.array([positions[i] for i in ids], dtype=np.float64),
                             self.bounds)
        part = partition(pts, self.bounds, self.importance)
        goals = goals_of(part)
        loss_raw = part.total_loss
        if self.h0 is None:
            if not loss_raw > 0:
                return None
            self.h0 = loss_raw
        distance = max_goal_distance(pts, goals)
        step = LayerStep(
            t=float(t),
            robot_ids=ids,
            goals={rid: (float(g[0]), float(g[1])) for rid, g in zip(ids, goals, strict=True)},
            loss_raw=loss_raw,
            loss=float(normalised(loss_raw, self.h0)),
            max_goal_distance_m=distance,
            partition=part,
            positions=pts,
        )
        if self.last is not None and self.last.robot_ids != ids:
            self._near_since = None  # a member joined or left: judged afresh
        self._near_since = self.rule.near_since(self._near_since, step.t, distance)
        self.last = step
        return step

    def set_importance(self, importance: Importance) -> None:
        """Cover `importance` from the next step on (a live estimate replacing the prior).

        The loss stays continuous across the swap: H0 is rescaled by H_new / H_old of the
        last step's positions, so loss(t) is the chained ratio of H under the importance
        being covered, 1 at t = 0, and the swap alone moves it by nothing.
        """
        from planner.integrals import partition

        last = self.last
        if last is not None and self.h0 is not None and last.positions is not None:
            new_raw = partition(last.positions, self.bounds, importance).total_loss
            if new_raw > 0 and last.loss_raw > 0:
                self.h0 *= new_raw / last.loss_raw
        self.importance = importance
        self._near_since = None  # the goals moved: convergence is judged afresh

    def converged(self, all_planned_joined: bool) -> bool:
        """The rule at the last step; `all_planned_joined`: every planned sensor is in."""
        if self.last is None:
            return False
        return self.rule.held(self._near_since, self.last.t, all_planned_joined)


def converged_time(record: RunRecord, rule: ConvergenceRule = ConvergenceRule(),
                   layer: str = "ground") -> float | None:
    """The first recorded time at which `layer` meets `rule` (None: never), the offline
    reading of the live test: a planned sensor has joined once it is active (dropped)."""
    members = [i for i, lay in enumerate(record.agent_layers) if lay == layer]
    planned = [i for i in members if record.agent_types[i] == "dropped_sensor"]
    since: float | None = None
    for k, t in enumerate(record.t.tolist()):
        active = [i for i in members if record.active[k, i]]
        if not active:
            since = None
            continue
        distance = max_goal_distance(record.positions[k, active], record.goals[k, active])
        since = rule.near_since(since, t, distance)
        if rule.held(since, t, all(record.active[k, i] for i in planned)):
            return t
    return None
