"""Metrics of one recorded run: loss thresholds, speeds, area shares and agent trapping.

Everything here reads a `RunRecord` (or plain arrays) and never re-runs a simulation.
A record may hold the same time twice (just before and just after a drop), so that the
jump of the loss at a drop is a vertical segment and a threshold crossed by the jump is
reported at the drop time exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.record import RunRecord, TrappingEvent

LOSS_LEVELS = (0.5, 0.185)


@dataclass(frozen=True)
class TrappingRule:
    """When a fast agent counts as trapped (docs/results.md, "Agent trapping").

    An agent whose speed limit is at least `speed_ratio` times the slowest other active agent
    of its layer, moving below `slow_fraction` of its own limit for at least `min_duration_s`
    continuously while more than `min_distance_m` from where it ends up (its last active
    position). Each maximal such interval is one event.
    """

    speed_ratio: float = 2.0
    slow_fraction: float = 0.5
    min_duration_s: float = 2.0
    min_distance_m: float = 10.0


def time_to_loss(t: np.ndarray, loss: np.ndarray, level: float) -> float | None:
    """First time the loss reaches `level`, linearly interpolated between samples.

    None when it never does. A jump (two samples at the same time) crosses at that time.
    """
    t = np.asarray(t, dtype=float)
    loss = np.asarray(loss, dtype=float)
    below = np.flatnonzero(loss <= level)
    if below.size == 0:
        return None
    k = int(below[0])
    if k == 0:
        return float(t[0])
    l0, l1 = loss[k - 1], loss[k]
    t0, t1 = t[k - 1], t[k]
    frac = (l0 - level) / (l0 - l1)  # l0 > level >= l1, so 0 < frac <= 1
    return float(t0 + frac * (t1 - t0))


def final_loss(loss: np.ndarray) -> float:
    return float(np.asarray(loss)[-1])


def max_speeds(record: RunRecord) -> dict[str, float | None]:
    """Largest |u_i| each agent used over the run; None for an agent never active."""
    out: dict[str, float | None] = {}
    for i, agent_id in enumerate(record.agent_ids):
        s = record.speeds[:, i]
        s = s[np.isfinite(s)]
        out[agent_id] = float(s.max()) if s.size else None
    return out


def final_positions(record: RunRecord) -> np.ndarray:
    """Each agent's last active position, (m, 2); NaN for an agent never active."""
    m = len(record.agent_ids)
    out = np.full((m, 2), np.nan)
    for i in range(m):
        idx = np.flatnonzero(record.active[:, i])
        if idx.size:
            out[i] = record.positions[idx[-1], i]
    return out


def _fast_mask(record: RunRecord, i: int, ratio: float) -> np.ndarray:
    """Samples at which agent i is at least `ratio` times faster than the slowest other
    active agent of its own layer."""
    layer = record.agent_layers[i]
    others = [j for j, lay in enumerate(record.agent_layers) if lay == layer and j != i]
    if not others:
        return np.zeros(len(record.t), dtype=bool)
    limits = np.where(record.active[:, others], record.speed_limits[others][None, :], np.inf)
    slowest = limits.min(axis=1)
    return record.speed_limits[i] >= ratio * slowest


def _intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of True as (first, last) inclusive sample indices."""
    padded = np.concatenate(([False], mask, [False])).astype(np.int8)
    edges = np.diff(padded)
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def trapping_events(record: RunRecord, rule: TrappingRule = TrappingRule()) -> list[TrappingEvent]:
    """Agent-trapping events by `rule`, in time order per agent."""
    finals = final_positions(record)
    events: list[TrappingEvent] = []
    for i, agent_id in enumerate(record.agent_ids):
        limit = float(record.speed_limits[i])
        with np.errstate(invalid="ignore"):
            dist = np.linalg.norm(record.positions[:, i] - finals[i], axis=1)
            slow = record.speeds[:, i] < rule.slow_fraction * limit
            far = dist > rule.min_distance_m
        held = record.active[:, i] & slow & far & _fast_mask(record, i, rule.speed_ratio)
        for a, b in _intervals(held):
            if record.t[b] - record.t[a] < rule.min_duration_s:
                continue
            frac = float(np.mean(record.speeds[a : b + 1, i]) / limit)
            events.append(TrappingEvent(agent_id, float(record.t[a]), float(record.t[b]),
                                        frac, float(dist[a])))
    events.sort(key=lambda e: (e.t_start, e.agent_id))
    return events
