"""Compile and cache every numba kernel of the planner once: `python -m planner.warmup`.

`--if-cold` returns at once when the cache already holds the whole-run integrator.

A cold numba cache costs about half a minute of compiling on the first run; set-up pays it
here, so the first `gcs plan` or `planner compare` starts at once. The kernels are typed by
array dtypes and dimensions only, so a small scenario compiles what the real ones use.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from planner.jit import CACHE_DIR, COMPILING_NOTICE  # keys NUMBA_CACHE_DIR on the compiled sources

_SMALL = {
    "name": "warm-up", "incident": "warm-up",
    "origin": {"lat": 27.338, "lon": -82.528, "alt_m": 5.0},
    "region": {"xmin": -100, "xmax": 100, "ymin": -60, "ymax": 60},
    "importance": {"spill": [60.0, 10.0], "sigma_x": 5, "sigma_y": 30,
                   "wind": {"k": 0.1, "y0": 0.0}},
    "control": {"t_final_s": 4.0},
    "staging": [-90.0, -50.0],
    "agents": [
        {"id": "drone-1", "type": "drone", "speed_mps": 10.0},
        {"id": "ugv-1", "type": "ground_robot", "speed_mps": 1.0},
        {"id": "ugv-2", "type": "ground_robot", "speed_mps": 1.0},
    ],
}


def _is_warm() -> bool:
    return any(CACHE_DIR.rglob("dynamics.integrate-*.nbi"))


def _estimators(from_dict) -> None:  # type: ignore[no-untyped-def]
    """The readings and the estimator's likelihoods, on the paper's shape and, from the
    repository's chlorine scenario, the dispersion model: a live run compiles them otherwise,
    in each process that first reads a sensor."""
    import numpy as np

    from planner import estimation, scenario

    data = dict(_SMALL, estimation={"particles": 20, "seed": 1})
    chlorine = Path(__file__).resolve().parents[1] / "configs" / "sarasota_chlorine.yaml"
    models = [from_dict(data, "warm-up")]
    if chlorine.exists():
        models.append(scenario.from_dict(dict(scenario.read_mapping(chlorine),
                                              estimation={"particles": 20, "seed": 1})))
    rng = np.random.default_rng(0)
    for sc in models:
        prior = estimation.prior_of(sc)
        pf = estimation.ParticleFilter(prior, sc.estimation, rng)
        x, y = np.array([0.0, 20.0]), np.array([0.0, 5.0])
        pf.update(x, y, estimation.simulate_readings(estimation.truth_of(sc), sc.estimation,
                                                     x, y, rng))


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args not in ([], ["--if-cold"]):
        print("usage: python -m planner.warmup [--if-cold]", file=sys.stderr)
        return 2
    if args == ["--if-cold"] and _is_warm():
        return 0
    import numpy as np

    from planner.importance import from_scenario
    from planner.integrals import partition
    from planner.scenario import from_dict
    from planner.strategies import STRATEGIES, simulate

    print(COMPILING_NOTICE, file=sys.stderr, flush=True)
    start = time.perf_counter()
    scenario = from_dict(_SMALL, "warm-up")
    for strategy in STRATEGIES:
        simulate(scenario, strategy)
    importance = from_scenario(scenario)
    partition(np.array([[0.0, 0.0], [10.0, 5.0]]), scenario.region.bounds, importance)
    _estimators(from_dict)
    elapsed = time.perf_counter() - start
    print(f"planner: numba kernels ready in {elapsed:.1f} s "
          f"(cache {CACHE_DIR})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
