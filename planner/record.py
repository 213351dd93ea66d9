"""The recorded data of one offline run: what metrics, figures and reports draw from.

Figures and summaries never re-run a simulation; they read a RunRecord. Agents are indexed
once for the whole run: drones, ground agents, then the sensors dropped by drones. An agent
that does not exist at a sample (a dropped sensor before its drop, a drone after it left
the coverage task) has `active == False` and NaN position there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class DropEvent:
    t: float
    drone_id: str
    sensor_id: str
    position: tuple[float, float]


@dataclass(frozen=True)
class TrappingEvent:
    agent_id: str
    t_start: float
    t_end: float
    mean_speed_fraction: float  # mean speed / speed limit over the interval
    distance_to_final_m: float  # at t_start


@dataclass
class RunRecord:
    strategy: str  # "ground-only" | "standard" | "two-layer"
    agent_ids: list[str]
    agent_types: list[str]  # drone | ground_robot | firefighter | dropped_sensor
    agent_layers: list[str]  # "air" | "ground": the layer the agent plans in
    speed_limits: np.ndarray  # (m,)
    bounds: tuple[float, float, float, float]
    t: np.ndarray  # (T,) sample times, s
    positions: np.ndarray  # (T, m, 2), NaN where inactive
    goals: np.ndarray  # (T, m, 2) centroid each agent is steering to, NaN where inactive
    speeds: np.ndarray  # (T, m) |u_i|, NaN where inactive
    active: np.ndarray  # (T, m) bool
    area_share: np.ndarray  # (T, m) importance mass of the agent's cell in its layer
    loss_raw: np.ndarray  # (T,) H(t) of the sensing agents
    loss: np.ndarray  # (T,) H(t) / H(0)
    drop_time_s: float | None = None
    drops: list[DropEvent] = field(default_factory=list)
    trapping: list[TrappingEvent] = field(default_factory=list)
    wall_time_s: float = 0.0
