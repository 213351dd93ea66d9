"""The particle filter over source position, rate, wind direction and spread: seeded runs
against a known source (readings from the same forward model, noise and a threshold)."""

from __future__ import annotations

import numpy as np
import pytest

from planner import estimation, integrals, scenario

# Stated accuracy: with 1,000 particles, 400 readings (4 batches of 100, sensors scattered
# over Q), the source is found within 15 m and the wind within 10 degrees, from a prior
# 100 m and 30 degrees off.
SOURCE_ERROR_M = 15.0
WIND_ERROR_DEG = 10.0
BATCHES, PER_BATCH = 4, 100


def _scenario() -> scenario.Scenario:
    s = scenario.load("configs/chlorine_tank.yaml")
    return s


def _prior_and_truth(s):
    b = s.region.bounds
    return (estimation.PlumePrior.from_section(s.importance, b),
            estimation.PlumePrior.from_section(s.true_importance, b))


def test_recovers_a_known_source():
    s = _scenario()
    prior, truth = _prior_and_truth(s)
    assert np.hypot(prior.x - truth.x, prior.y - truth.y) > 90  # the prior is far off
    rng = np.random.default_rng(7)
    pf = estimation.ParticleFilter(prior, s.estimation, rng)
    xmin, xmax, ymin, ymax = s.region.bounds
    for _ in range(BATCHES):
        x = rng.uniform(xmin, xmax, PER_BATCH)
        y = rng.uniform(ymin, ymax, PER_BATCH)
        est = pf.update(x, y, estimation.simulate_readings(truth, s.estimation, x, y, rng))
    assert est.readings == BATCHES * PER_BATCH
    assert 0 < est.share_above_threshold < 1  # some readings are censored
    assert est.source_error_m(truth) < SOURCE_ERROR_M
    assert est.wind_error_deg(truth) < WIND_ERROR_DEG
    major, minor, _ = est.ellipse()
    assert 0 <= minor <= major < 100


def test_censored_readings_alone_push_the_source_away():
    """Readings all below the threshold around the reported source move the estimate off it."""
    s = _scenario()
    prior, _ = _prior_and_truth(s)
    rng = np.random.default_rng(1)
    pf = estimation.ParticleFilter(prior, s.estimation, rng)
    angles = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    x = prior.x + 60 * np.cos(angles)
    y = prior.y + 60 * np.sin(angles)
    before = pf.estimate().source
    est = pf.update(x, y, np.zeros_like(x))
    assert est.share_above_threshold == 0
    moved = np.hypot(est.source[0] - before[0], est.source[1] - before[1])
    dist_prior = np.hypot(est.source[0] - prior.x, est.source[1] - prior.y)
    assert moved > 0 and dist_prior > 20


def test_estimate_is_an_importance_the_partition_takes():
    s = _scenario()
    prior, truth = _prior_and_truth(s)
    rng = np.random.default_rng(3)
    pf = estimation.ParticleFilter(prior, s.estimation, rng)
    x = rng.uniform(-500, 500, 50)
    y = rng.uniform(-400, 400, 50)
    est = pf.update(x, y, estimation.simulate_readings(truth, s.estimation, x, y, rng))
    phi = est.importance()
    assert phi.general and 1 <= len(phi.sources) <= s.estimation.components
    assert sum(src.weight for src in phi.sources) == pytest.approx(1.0)
    part = integrals.partition(np.array([[0.0, 0.0], [100.0, 50.0], [-200.0, -100.0]]),
                               phi.bounds, phi)
    assert part.masses.sum() == pytest.approx(1.0, rel=1e-9)
    assert np.all(np.isfinite(part.centroids))


def test_update_rejects_mismatched_readings():
    s = _scenario()
    prior, _ = _prior_and_truth(s)
    pf = estimation.ParticleFilter(prior, s.estimation, np.random.default_rng(0))
    with pytest.raises(ValueError, match="same length"):
        pf.update(np.zeros(3), np.zeros(2), np.zeros(3))


def test_pooled_readings_give_the_unpooled_likelihood():
    """Readings repeated at one spot are pooled into counts and sums: the likelihood is the
    sum over the single readings (to rounding)."""
    s = _scenario()
    prior, truth = _prior_and_truth(s)
    rng = np.random.default_rng(5)
    spots_x = np.array([-80.0, -40.0, 10.0, 200.0])
    spots_y = np.array([-30.0, -20.0, -35.0, 100.0])
    x = np.repeat(spots_x, 25)
    y = np.repeat(spots_y, 25)
    ppm = estimation.simulate_readings(truth, s.estimation, x, y, rng)
    assert 0 < (ppm >= s.estimation.threshold_ppm).sum() < ppm.size
    pf = estimation.ParticleFilter(prior, s.estimation, rng)
    pooled = estimation.ReadingPool(s.estimation.threshold_ppm)
    pooled.add(x, y, ppm)
    assert len(pooled) == 4
    total = pf._loglik(pf.particles, pooled)
    one_by_one = np.zeros_like(total)
    for i in range(x.size):
        single = estimation.ReadingPool(s.estimation.threshold_ppm)
        single.add(x[i:i + 1], y[i:i + 1], ppm[i:i + 1])
        one_by_one += pf._loglik(pf.particles, single)
    np.testing.assert_allclose(total, one_by_one, rtol=1e-9, atol=1e-6)


def _log_target(pf, rows: np.ndarray) -> np.ndarray:
    return pf._log_prior(rows) + pf._loglik(rows, pf.pool)


@pytest.mark.extended
def test_no_better_mode_is_left_without_particles():
    """The closed loop that once locked the cloud onto a wrong wind (truth's posterior
    density e^165 times the best particle's): sensors that sit where the coverage sends them,
    readings every 5 s for 400 s, the prior equal to the truth. Now the truth is typical of
    the particles: its log posterior is below the best particle's and above the lowest
    tenth of theirs."""
    from planner.adaptive import simulate_adaptive
    from planner.scenario import load

    captured = {}
    original = estimation.ParticleFilter.__init__

    def keep(self, *args, **kwargs):
        original(self, *args, **kwargs)
        captured["pf"] = self

    sc = load("configs/plume_study_even.yaml")
    estimation.ParticleFilter.__init__ = keep
    try:
        simulate_adaptive(sc)
    finally:
        estimation.ParticleFilter.__init__ = original
    pf = captured["pf"]
    truth = estimation.PlumePrior.from_section(sc.true_importance, sc.region.bounds)
    at_truth = _log_target(pf, np.array([[truth.x, truth.y, np.log(truth.rate_gps),
                                          truth.from_deg, 0.0]]))[0]
    particles = _log_target(pf, pf.particles)
    assert pf.readings > 300 and len(pf.pool) <= pf.readings
    assert at_truth <= particles.max() + 1.0
    assert at_truth >= np.quantile(particles, 0.1) - 1.0
