"""`planner simulate --adaptive`: the estimator in the offline two-layer loop, metrics on the
true importance (also for prior-only runs)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planner import importance, scenario
from planner.adaptive import simulate_adaptive, true_loss_curve
from planner.lab import cli
from planner.strategies import simulate


def _short(path: str, t_final: float, **extra) -> scenario.Scenario:
    data = scenario.read_mapping(path)
    data["control"] = {**data.get("control", {}), "t_final_s": t_final}
    data.update(extra)
    return scenario.from_dict(data, path)


def test_truth_equal_to_the_prior_gives_the_same_loss():
    s = _short("configs/sarasota.yaml", 60.0)
    record = simulate(s, "two-layer")
    true = true_loss_curve(record, importance.truth_from_scenario(s))
    np.testing.assert_allclose(true, record.loss, rtol=1e-12)


def test_adaptive_run_records_estimates_and_retargets_drones():
    s = _short("configs/chlorine_tank.yaml", 80.0)
    run = simulate_adaptive(s)
    assert len(run.estimates) == 8  # one per 10 s period
    assert run.true_loss[0] == pytest.approx(1.0)
    assert all("source_error_m" in e and "wind_error_deg" in e for e in run.estimates)
    drop_time = run.record.drop_time_s
    assert run.retargets, "the truth is 100 m and 30 degrees off: a drone is re-targeted"
    assert all(drop_time is None or r.t <= drop_time for r in run.retargets)
    assert all(r.moved_m > s.estimation.replan_m for r in run.retargets[:1])


def test_json_adds_truth_and_estimate(tmp_path, capsys):
    data = scenario.read_mapping("configs/chlorine_tank.yaml")
    data["control"]["t_final_s"] = 40.0
    path = tmp_path / "short.yaml"
    path.write_text(json.dumps(data), encoding="utf-8")
    assert cli.main(["simulate", "--scenario", str(path), "--strategy", "two-layer",
                     "--adaptive", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["truth"]) == {"time_to_loss_s", "final_loss"}
    assert {"source_error_m", "wind_error_deg"} <= set(out["estimate"])
    assert cli.main(["simulate", "--scenario", str(path), "--strategy", "two-layer",
                     "--json"]) == 0
    prior_only = json.loads(capsys.readouterr().out)
    assert "truth" in prior_only and "estimate" not in prior_only
    assert cli.main(["simulate", "--scenario", str(path), "--strategy", "standard",
                     "--adaptive"]) == 2
    assert "--adaptive needs --strategy two-layer" in capsys.readouterr().err


def test_no_drone_is_retargeted_before_the_plume_is_detected():
    """estimation.retarget_detections: until that many readings are at or above the
    threshold the drones keep the drop planned on the prior (the ground layer adapts)."""
    s = _short("configs/chlorine_tank.yaml", 80.0)
    never = s.model_copy(update={"estimation": s.estimation.model_copy(
        update={"retarget_detections": 10**9})})
    run = simulate_adaptive(never)
    assert run.retargets == []
    prior_only = simulate(never, "two-layer")
    assert run.record.drop_time_s == pytest.approx(prior_only.drop_time_s, abs=1e-9)
    np.testing.assert_allclose([d.position for d in run.record.drops],
                               [d.position for d in prior_only.drops], atol=1e-6)
    assert any(e["share_above_threshold"] > 0 for e in run.estimates)  # it did see the plume


@pytest.mark.extended
def test_json_estimate_on_the_dispersion_model(tmp_path, capsys):
    data = scenario.read_mapping("configs/sarasota_chlorine.yaml")
    data["control"]["t_final_s"] = 30.0
    data["estimation"] = {"particles": 60}
    data["truth"] = {"kind": "gaussian_plume",
                     "sources": [{"position": [-50, 11.8], "rate_g_s": 300, "height_m": 1}],
                     "wind": {"from_deg": 240, "speed_mps": 4},
                     "atmosphere": {"stability": "D"}}
    path = tmp_path / "gauss.yaml"
    path.write_text(json.dumps(data), encoding="utf-8")
    assert cli.main(["simulate", "--scenario", str(path), "--strategy", "two-layer",
                     "--adaptive", "--json"]) == 0
    est = json.loads(capsys.readouterr().out)["estimate"]
    assert {"source_enu", "rate_g_s", "wind_from_deg", "stability", "source_error_m",
            "rate_ratio", "wind_error_deg"} <= set(est)
    assert est["stability"] in "ABCDEF" and est["model"] == "gaussian_plume"
    # a field-file truth: no true loss, no errors against a source it does not have
    grid = tmp_path / "field.csv"
    grid.write_text("east_m,north_m,c_mg_m3\n-225,-225,0\n325,-225,0\n-225,225,0\n"
                    "325,225,50\n", encoding="utf-8")
    data["truth"] = {"field": str(grid)}
    path.write_text(json.dumps(data), encoding="utf-8")
    assert cli.main(["simulate", "--scenario", str(path), "--strategy", "two-layer",
                     "--adaptive", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["truth"] is None and out["estimate"]["source_error_m"] is None
