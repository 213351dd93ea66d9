"""Benchmark of the threat zones (planner.threat_zones) on configs/sarasota_chlorine.yaml.

    python bench/bench_zones.py [--repeats N]

Prints the medians of:
- the deterministic footprint of the scenario's own values (3 levels, one parameter set):
  the baseline, measured in the same run;
- the zones at p >= 0.5 and p >= 0.05 for 3 levels from 1,000 particles: the estimator's
  prior (the widest cloud, every particle a different plume) and a posterior after 3
  updates of 99 readings (tests/test_zone_sets.py's set-up, 1,000 particles), each as a
  ratio to the footprint;
- the posterior's zones from 1,000 particles systematically thinned to 250, for scale.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from planner import estimation, scenario, zone_sets  # noqa: E402
from planner import threat_zones as tz  # noqa: E402


def _median(fn, repeats: int) -> float:  # noqa: ANN001
    fn()  # compile / warm
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _posterior(n: int) -> tuple[scenario.Scenario, estimation.Estimate]:
    d = copy.deepcopy(scenario.read_mapping(ROOT / "configs/sarasota_chlorine.yaml"))
    d["truth"] = {"kind": "gaussian_plume",
                  "sources": [{"position": [-60, -20], "rate_g_s": 250, "height_m": 1}],
                  "wind": {"from_deg": 240, "speed_mps": 4},
                  "atmosphere": {"stability": "E", "terrain": "rural"}}
    d["estimation"] = {"particles": n, "seed": 4}
    sc = scenario.from_dict(d)
    truth = estimation.truth_of(sc)
    rng = np.random.default_rng(0)
    pf = estimation.ParticleFilter(estimation.prior_of(sc), sc.estimation,
                                   np.random.default_rng(4))
    gx, gy = np.meshgrid(np.linspace(-200, 300, 11), np.linspace(-200, 200, 9))
    x, y = gx.ravel(), gy.ravel()
    for _ in range(3):
        est = pf.update(x, y, estimation.simulate_readings(truth, sc.estimation, x, y, rng))
    return sc, est


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=3)  # about a minute in all
    args = parser.parse_args()
    sc, post = _posterior(1000)
    prior = zone_sets.prior_estimate(sc, 1000)
    t_foot = _median(lambda: zone_sets.footprint(sc), args.repeats)
    t_prior = _median(lambda: zone_sets.estimate_zones(prior, sc), args.repeats)
    t_post = _median(lambda: zone_sets.estimate_zones(post, sc), args.repeats)
    picks = np.searchsorted(np.cumsum(post.weights), (np.arange(250) + 0.5) / 250)
    rows = zone_sets.estimate_rows(post)[np.minimum(picks, len(post.weights) - 1)]
    levels = zone_sets.levels(sc)
    t_thin = _median(lambda: tz.probability_zones(tz.DispersionEnsemble(rows), np.ones(250),
                                                  levels), args.repeats)
    print(f"footprint, 3 levels, one parameter set:           {1e3 * t_foot:8.1f} ms (baseline)")
    print(f"zones p >= .5/.05, 3 levels, 1,000 prior draws:   {1e3 * t_prior:8.1f} ms "
          f"({t_prior / t_foot:.1f}x)")
    print(f"zones p >= .5/.05, 3 levels, 1,000 posterior:     {1e3 * t_post:8.1f} ms "
          f"({t_post / t_foot:.1f}x)")
    print(f"zones p >= .5/.05, 3 levels, 250 of the posterior: {1e3 * t_thin:7.1f} ms "
          f"({t_thin / t_foot:.1f}x)")


if __name__ == "__main__":
    main()
