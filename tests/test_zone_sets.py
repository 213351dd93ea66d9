"""planner.zone_sets: a scenario's zones under the estimator's prior and posterior."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from planner import estimation, scenario, zone_sets


@pytest.fixture(scope="module")
def incident() -> scenario.Scenario:
    """configs/sarasota_chlorine.yaml with the truth 100 m from the prior, class E (the
    estimator's dispersion set-up, tests/test_plume_estimation_models.py)."""
    d = copy.deepcopy(scenario.read_mapping("configs/sarasota_chlorine.yaml"))
    d["truth"] = {"kind": "gaussian_plume",
                  "sources": [{"position": [-60, -20], "rate_g_s": 250, "height_m": 1}],
                  "wind": {"from_deg": 240, "speed_mps": 4},
                  "atmosphere": {"stability": "E", "terrain": "rural"}}
    d["estimation"] = {"particles": 300, "seed": 4}
    return scenario.from_dict(d)


@pytest.mark.extended
def test_the_footprints_shrink_as_readings_accrue(incident: scenario.Scenario) -> None:
    prior = estimation.prior_of(incident)
    truth = estimation.truth_of(incident)
    rng = np.random.default_rng(0)  # the readings' noise
    pf = estimation.ParticleFilter(prior, incident.estimation,
                                   np.random.default_rng(incident.estimation.seed))
    first = zone_sets.prior_zones(incident)
    # the prior's zones are the filter's own starting particles'
    assert first.get("AEGL-2", 0.05).area_m2 == pytest.approx(
        zone_sets.estimate_zones(pf.estimate(), incident).get("AEGL-2", 0.05).area_m2)
    gx, gy = np.meshgrid(np.linspace(-200, 300, 11), np.linspace(-200, 200, 9))
    x, y = gx.ravel(), gy.ravel()
    areas = {lv: [first.get(lv, 0.05).area_m2] for lv in ("AEGL-3", "AEGL-2", "AEGL-1")}
    for _ in range(3):
        est = pf.update(x, y, estimation.simulate_readings(truth, incident.estimation, x, y,
                                                           rng))
        zones = zone_sets.estimate_zones(est, incident)
        for lv in areas:
            areas[lv].append(zones.get(lv, 0.05).area_m2)
    for lv, a in areas.items():
        assert a[-1] < 0.6 * a[0], (lv, a)  # the confidence footprint shrinks
    # ... toward the truth's own footprint, which the best estimate now finds
    truth_zones = zone_sets.tz.footprint(zone_sets.tz.DispersionEnsemble(
        zone_sets.estimate_rows(estimation.Estimate(
            prior, np.array([[truth.x, truth.y, np.log(truth.rate_gps), truth.from_deg,
                              truth.stability]]), np.ones(1), 0, 0, 1))), zone_sets.levels(
        incident))
    for lv in ("AEGL-2", "AEGL-1"):
        best, conf = zones.get(lv, 0.5), zones.get(lv, 0.05)
        exact = truth_zones.get(lv, None)
        assert not best.empty and best.area_m2 <= conf.area_m2
        assert best.area_m2 == pytest.approx(exact.area_m2, rel=0.5)
        assert best.downwind_m == pytest.approx(exact.downwind_m, rel=0.25)


def test_zone_features_name_and_colour() -> None:
    sc = scenario.load("configs/sarasota_chlorine.yaml")
    feats = zone_sets.zone_features(zone_sets.footprint(sc), lambda r: r.tolist(), "footprint")
    assert [f["properties"]["name"] for f in feats] == [
        "AEGL-3 (20 ppm)", "AEGL-2 (2 ppm)", "AEGL-1 (0.5 ppm)"]
    assert [f["properties"]["fill"] for f in feats] == ["#d62728", "#ff7f0e", "#f2c500"]
