"""The ground layer, live: Voronoi goals and the normalised sensor loss of actual positions.

Each step partitions the ground layer at the robots' reported positions with the planner's
`partition` (the same function the offline simulation integrates), giving at once every
robot's goal (its cell's centroid, which the robot seeks with its own velocity-limited
law) and the team's loss H = sum of the cells' losses. The loss is normalised by its value
at the run's first step, H(t) / H(0), as the offline simulation normalises by H at t = 0.

Convergence (our definition, used to end a run before t_final): every planned drop has
joined the layer, and every robot of the layer has been within `goal_tolerance_m` of its
centroid for `hold_s` of vehicle time: a centroidal Voronoi configuration, where the
control law stops and the loss cannot fall further.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.scenario import Scenario

CONVERGED_GOAL_TOLERANCE_M = 0.5
CONVERGED_HOLD_S = 5.0


@dataclass(frozen=True)
class LayerStep:
    t: float
    robot_ids: list[str]
    goals: dict[str, tuple[float, float]]
    loss_raw: float
    loss: float  # H(t) / H(0)
    max_goal_distance_m: float


class LiveCoverage:
    """Ground-layer goals and the loss curve over vehicle time."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        goal_tolerance_m: float = CONVERGED_GOAL_TOLERANCE_M,
        hold_s: float = CONVERGED_HOLD_S,
    ) -> None:
        from planner import importance  # numba-backed: only when a live run starts

        self._importance = importance.from_scenario(scenario)
        self._bounds = scenario.region.bounds
        self.goal_tolerance_m = goal_tolerance_m
        self.hold_s = hold_s
        self.h0: float | None = None
        self.t: list[float] = []
        self.loss: list[float] = []
        self._near_since: float | None = None
        self.last: LayerStep | None = None

    def warm_up(self) -> None:
        """One partition that is not recorded: loads the compiled kernels (numba cache)."""
        from planner.integrals import partition

        xmin, xmax, ymin, ymax = self._bounds
        partition(np.array([[(xmin + xmax) / 2, (ymin + ymax) / 2]]), self._bounds,
                  self._importance)

    def step(self, t: float, positions: dict[str, tuple[float, float]]) -> LayerStep | None:
        """Partition the layer at `positions` (robot id -> [east, north]); None if empty."""
        from planner.integrals import partition

        if not positions:
            return None
        ids = sorted(positions)
        pts = np.array([positions[i] for i in ids], dtype=np.float64).reshape(-1, 2)
        # A robot reporting a fix just outside Q (GPS noise) still owns the cell beside it.
        xmin, xmax, ymin, ymax = self._bounds
        pts[:, 0] = np.clip(pts[:, 0], xmin, xmax)
        pts[:, 1] = np.clip(pts[:, 1], ymin, ymax)
        part = partition(pts, self._bounds, self._importance)
        centroids = np.asarray(part.centroids, dtype=np.float64)
        loss_raw = float(np.sum(part.losses))
        if self.h0 is None:
            if not loss_raw > 0:
                return None
            self.h0 = loss_raw
        distance = float(np.max(np.hypot(*(centroids - pts).T)))
        step = LayerStep(
            t=float(t),
            robot_ids=ids,
            goals={rid: (float(c[0]), float(c[1])) for rid, c in zip(ids, centroids, strict=True)},
            loss_raw=loss_raw,
            loss=loss_raw / self.h0,
            max_goal_distance_m=distance,
        )
        self.t.append(step.t)
        self.loss.append(step.loss)
        if distance <= self.goal_tolerance_m:
            if self._near_since is None:
                self._near_since = step.t
        else:
            self._near_since = None
        self.last = step
        return step

    def converged(self, all_drops_joined: bool) -> bool:
        if not all_drops_joined or self._near_since is None or self.last is None:
            return False
        return self.last.t - self._near_since >= self.hold_s

    def time_to_loss(self, level: float) -> float | None:
        from planner.metrics import time_to_loss

        if not self.t:
            return None
        return time_to_loss(np.asarray(self.t), np.asarray(self.loss), level)

    @property
    def final_loss(self) -> float | None:
        return self.loss[-1] if self.loss else None

    def curve(self) -> tuple[Sequence[float], Sequence[float]]:
        return list(self.t), list(self.loss)

    def write_csv(self, path: Path) -> Path:
        """The live curve as CSV: t_s, loss (normalised), one row per step."""
        with path.open("w", encoding="utf-8") as f:
            f.write("t_s,loss\n")
            for t, loss in zip(self.t, self.loss, strict=True):
                f.write(f"{t:.3f},{loss:.6g}\n")
        return path
