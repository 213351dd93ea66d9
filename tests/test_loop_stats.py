"""The report's `loop` object and the console's one warning (pure: no clock, no run)."""

from __future__ import annotations

from gcs.output.loop_stats import LoopStats


def test_late_steps_are_counted_and_warned_about_once():
    stats = LoopStats(period_wall_s=0.010)
    first_late = [stats.record(d) for d in [0.004] * 97 + [0.012, 0.030, 0.011]]
    assert first_late.count(True) == 1 and first_late[97] is True
    loop = stats.summary()
    assert loop["steps"] == 100 and loop["late_steps"] == 3
    assert loop["step_ms_median"] == 4.0
    assert 11.0 < loop["step_ms_p99"] <= 30.0
    assert "12.0 ms" in stats.warning(0.012, 20.0) and "20x" in stats.warning(0.012, 20.0)


def test_a_run_without_steps_says_so():
    assert LoopStats(0.2).summary() == {"step_ms_median": None, "step_ms_p99": None,
                                        "steps": 0, "late_steps": 0, "period_ms": 200.0}
