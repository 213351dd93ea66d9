"""The plume study's sweep parameters (prior errors, the estimator's seed) and its table."""

from __future__ import annotations

import math

import pytest

from planner import scenario
from planner.lab import plume_study, sweep

BASE = "configs/plume_study.yaml"


@pytest.fixture(scope="module")
def base() -> scenario.Scenario:
    return scenario.load(BASE)


def test_prior_errors_move_the_told_plume_and_keep_the_truth(base):
    varied = sweep.vary_scenario(base, {"prior.source_off_m": 100.0,
                                        "prior.wind_off_deg": 30.0,
                                        "prior.rate_factor": 5.0})
    truth, told = varied.true_importance, varied.importance
    assert truth.model_dump() == base.importance.model_dump()
    (t_src,), (p_src,) = truth.source_list, told.source_list
    dx = p_src.position[0] - t_src.position[0]
    dy = p_src.position[1] - t_src.position[1]
    assert math.hypot(dx, dy) == pytest.approx(100.0)
    # Crosswind: at right angles to the wind's bearing (from 240 deg).
    wind = math.radians(truth.wind.from_deg)
    assert dx * math.sin(wind) + dy * math.cos(wind) == pytest.approx(0.0, abs=1e-9)
    assert told.wind.from_deg == pytest.approx((truth.wind.from_deg + 30.0) % 360.0)
    assert p_src.rate_gps == pytest.approx(5.0 * t_src.rate_gps)


def test_the_seed_axis_sets_the_estimators_seed(base):
    assert sweep.parse_vary("estimation.seed=0:3").values == (0, 1, 2, 3)
    with pytest.raises(sweep.SweepError, match="estimation.seed"):
        sweep.parse_vary("estimation.seed=-1")
    assert sweep.vary_scenario(base, {"estimation.seed": 7}).estimation.seed == 7


@pytest.mark.extended
def test_study_runs_a_group_and_tabulates_median_and_range(tmp_path):
    out = tmp_path / "study"
    code = plume_study.main(["--scenario", BASE, "--out", str(out), "--seeds", "2",
                             "--group", "both", "--t-final", "60", "--workers", "1"])
    assert code == 0
    rows = plume_study.load_rows(out)
    by_strategy = {s: [r for r in rows if r["strategy"] == s] for s in plume_study.STRATEGY_ORDER}
    assert len(by_strategy["two-layer"]) == len(by_strategy["oracle"]) == 1
    assert sorted(int(r["estimation.seed"]) for r in by_strategy["adaptive"]) == [0, 1]
    assert not any(r["error"] for r in rows)
    table = plume_study.aggregate(rows)
    (label,) = table
    assert label == "source 100 m, wind 30 deg"
    finals = table[label]["adaptive"]["true_final_loss"]
    assert len(finals) == 2 and all(0 < v <= 1.5 for v in finals)
    text = (out / "table.md").read_text()
    assert label in text and "of 2" in text
    assert (out / "study.png").stat().st_size > 10_000
    assert (out / "estimate_over_time.png").stat().st_size > 10_000
