"""Metrics on synthetic records whose answers are known by construction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import coverage, metrics
from planner.lab.summary import summarise
from planner.record import RunRecord


def make_record(t: np.ndarray, speeds: np.ndarray, limits: list[float],
                layers: list[str] | None = None, loss: np.ndarray | None = None,
                start_x: list[float] | None = None) -> RunRecord:
    """Agents moving along +x at the given speeds (positions integrated exactly)."""
    n_t, m = speeds.shape
    dt = np.diff(t, prepend=t[0])
    x = np.cumsum(speeds * dt[:, None], axis=0) + np.array(start_x or [0.0] * m)[None, :]
    pos = np.stack([x, np.zeros_like(x)], axis=2)
    loss = np.linspace(1.0, 0.1, n_t) if loss is None else loss
    return RunRecord(
        strategy="standard",
        agent_ids=[f"a{i}" for i in range(m)],
        agent_types=["ground_robot"] * m,
        agent_layers=layers or ["ground"] * m,
        speed_limits=np.array(limits, dtype=float),
        bounds=(-1000.0, 1000.0, -10.0, 10.0),
        t=t,
        positions=pos,
        goals=pos.copy(),
        speeds=speeds,
        active=np.ones((n_t, m), dtype=bool),
        area_share=np.full((n_t, m), 1.0 / m),
        loss_raw=loss * 7.0,
        loss=loss,
    )


def test_normalised_starts_at_one() -> None:
    curve = coverage.normalised(np.array([4.0, 2.0, 1.0]))
    assert curve.tolist() == [1.0, 0.5, 0.25]
    with pytest.raises(ValueError):
        coverage.normalised(np.array([0.0, 1.0]))


def test_time_to_loss_interpolates_between_samples() -> None:
    t = np.array([0.0, 1.0, 2.0, 3.0])
    loss = np.array([1.0, 0.8, 0.4, 0.2])
    # 0.5 lies 3/4 of the way from 0.8 (t=1) to 0.4 (t=2).
    assert metrics.time_to_loss(t, loss, 0.5) == pytest.approx(1.75)
    assert metrics.time_to_loss(t, loss, 0.2) == pytest.approx(3.0)
    assert metrics.time_to_loss(t, loss, 0.1) is None
    assert metrics.time_to_loss(t, loss, 1.0) == 0.0


def test_time_to_loss_of_a_linear_curve_is_exact() -> None:
    t = np.linspace(0.0, 100.0, 1001)
    loss = 1.0 - 0.009 * t  # reaches 0.185 at t = 90.555...
    assert metrics.time_to_loss(t, loss, 0.185) == pytest.approx(0.815 / 0.009, abs=1e-9)


def test_jump_at_a_drop_crosses_at_the_drop_time() -> None:
    # The record holds the drop instant twice: just before (0.6) and just after (0.1).
    t = np.array([0.0, 10.0, 12.5, 12.5, 20.0])
    loss = np.array([1.0, 0.7, 0.6, 0.1, 0.09])
    assert metrics.time_to_loss(t, loss, 0.185) == 12.5
    assert metrics.time_to_loss(t, loss, 0.5) == 12.5
    assert metrics.time_to_loss(t, loss, 0.65) == pytest.approx(11.25)


def trace(t: np.ndarray, fast: np.ndarray) -> np.ndarray:
    return np.stack([fast, np.full_like(fast, 1.0)], axis=1)


def test_trapping_found_on_a_constructed_speed_trace() -> None:
    t = np.round(np.arange(0.0, 60.0 + 1e-9, 0.1), 10)
    fast = np.full(t.shape, 10.0)
    held = (t >= 5.0) & (t < 8.0)  # 3 s at 20 % of the 10 m/s limit, far from the end
    fast[held] = 2.0
    fast[t >= 40.0] = 0.0  # arrives and rests
    rec = make_record(t, trace(t, fast), limits=[10.0, 1.0])
    events = metrics.trapping_events(rec)
    assert len(events) == 1
    e = events[0]
    assert e.agent_id == "a0"
    assert e.t_start == pytest.approx(5.0)
    assert e.t_end == pytest.approx(7.9)
    assert e.mean_speed_fraction == pytest.approx(0.2)
    final_x = rec.positions[-1, 0, 0]
    assert e.distance_to_final_m == pytest.approx(final_x - rec.positions[50, 0, 0])
    assert e.distance_to_final_m > 300


def test_trapping_needs_duration_distance_and_a_speed_gap() -> None:
    t = np.round(np.arange(0.0, 60.0 + 1e-9, 0.1), 10)
    short = np.full(t.shape, 10.0)
    short[(t >= 5.0) & (t < 6.5)] = 2.0  # only 1.5 s slow
    short[t >= 40.0] = 0.0
    assert metrics.trapping_events(make_record(t, trace(t, short), [10.0, 1.0])) == []

    near = np.full(t.shape, 10.0)
    near[t >= 30.0] = 0.2  # slow only over the last 4 m: a 20 s crawl into place
    near[t >= 50.0] = 0.0
    assert metrics.trapping_events(make_record(t, trace(t, near), [10.0, 1.0])) == []

    slowish = np.full(t.shape, 10.0)
    slowish[(t >= 5.0) & (t < 10.0)] = 6.0  # 60 % of the limit: not held
    slowish[t >= 40.0] = 0.0
    assert metrics.trapping_events(make_record(t, trace(t, slowish), [10.0, 1.0])) == []

    held = np.full(t.shape, 10.0)
    held[(t >= 5.0) & (t < 10.0)] = 1.0
    held[t >= 40.0] = 0.0
    # The same trace with a companion only 1.5x slower: not a fast agent of its layer.
    assert metrics.trapping_events(make_record(t, trace(t, held), [10.0, 1.0 * 10 / 1.5]
                                               )) == []
    # ...and with the slow companion in another layer there is nobody to be trapped by.
    assert metrics.trapping_events(
        make_record(t, trace(t, held), [10.0, 1.0], layers=["air", "ground"])) == []
    # Back in one layer with a slow companion it is trapped.
    assert len(metrics.trapping_events(make_record(t, trace(t, held), [10.0, 1.0]))) == 1


def test_each_maximal_interval_is_one_event() -> None:
    t = np.round(np.arange(0.0, 60.0 + 1e-9, 0.1), 10)
    fast = np.full(t.shape, 10.0)
    fast[(t >= 5.0) & (t < 8.0)] = 1.0
    fast[(t >= 12.0) & (t < 20.0)] = 3.0
    fast[t >= 45.0] = 0.0
    events = metrics.trapping_events(make_record(t, trace(t, fast), [10.0, 1.0]))
    assert [(round(e.t_start, 6), round(e.t_end, 6)) for e in events] == [(5.0, 7.9),
                                                                          (12.0, 19.9)]


def test_summary_is_the_contract_object() -> None:
    t = np.linspace(0.0, 10.0, 101)
    loss = np.exp(-t / 3.0)
    speeds = np.stack([np.full(t.shape, 2.0), np.full(t.shape, 0.5)], axis=1)
    speeds[-1, 1] = np.nan  # an inactive sample does not count toward the maximum
    rec = make_record(t, speeds, [2.0, 0.5], loss=loss)
    s = summarise(rec)
    assert set(s) == {"strategy", "drop_time_s", "time_to_loss_s", "final_loss",
                      "max_speed_mps", "trapping_events", "wall_time_s"}
    assert s["drop_time_s"] is None
    assert s["time_to_loss_s"]["0.5"] == pytest.approx(3.0 * math.log(2.0), abs=2e-3)
    assert s["time_to_loss_s"]["0.185"] == pytest.approx(-3.0 * math.log(0.185), abs=2e-3)
    assert s["final_loss"] == pytest.approx(math.exp(-10.0 / 3.0))
    assert s["max_speed_mps"] == {"a0": 2.0, "a1": 0.5}
    assert s["trapping_events"] == 0
