"""Benchmark of the source-term estimator and of the general (rotated, several-source)
importance, beside the partition's cost measured in the same run.

    python bench/bench_estimator.py [--models | --live]

Prints:
- one particle-filter update, 1,000 particles and 100 readings (planner.estimation), and
  its cost per GCS step (ground.replan_period_s = 0.2 s, one update per
  estimation.period_s), as a ratio to one partition of the Sarasota ground layer;
- the partition under the paper's fast path, under the general path with one rotated
  source and with the estimate's mixture, and the general path's accuracy against the
  independent fine reference (tests/support/reference_integrator.py);
- one update with the Gaussian dispersion model (configs/sarasota_chlorine.yaml, the
  stability class a discrete parameter), 1,000 particles x 100 readings, beside the
  paper-shape update measured above in the same run (ratio), and the partition of the
  dispersion estimate's mixture;
- with `--live`: a real `gcs plan` (embedded simulators, the re-target scenario of
  tests/test_plume_live.py at 20x): the estimator worker's CPU per vehicle second (thread
  CPU, from the report), beside the ground layer's partitions per vehicle second (one per
  ground.replan_period_s, timed here on the same scenario's layer).
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from planner import estimation, importance, integrals, scenario  # noqa: E402


def _median(fn, repeats: int) -> float:  # noqa: ANN001
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    sarasota = scenario.load(ROOT / "configs/sarasota.yaml")
    paper = importance.from_scenario(sarasota)
    pos = np.array([[262.0, 30.0], [200.0, 50.0], [0.0, 0.0], [-100.0, -100.0]])
    b = paper.bounds
    t_paper = _median(lambda: integrals.partition(pos, b, paper), 300)

    tank = scenario.load(ROOT / "configs/chlorine_tank.yaml")
    rotated = importance.from_scenario(tank)
    tb = rotated.bounds
    tpos = np.array([[-150.0, -100.0], [0.0, 0.0], [200.0, 100.0], [-300.0, 200.0]])
    t_rot = _median(lambda: integrals.partition(tpos, tb, rotated), 300)
    south = importance.Importance(bounds=tb, spill=(-150.0, -100.0), sigma_x=25,
                                  sigma_y=150, wind=(0.1, -110.0))
    t_tank_paper = _median(lambda: integrals.partition(tpos, tb, south), 300)

    prior = estimation.PlumePrior.from_section(tank.importance, tb)
    truth = estimation.PlumePrior.from_section(tank.true_importance, tb)
    cfg = tank.estimation.model_copy(update={"particles": 1000})
    rng = np.random.default_rng(0)
    x = rng.uniform(tb[0], tb[1], 100)
    y = rng.uniform(tb[2], tb[3], 100)
    ppm = estimation.simulate_readings(truth, cfg, x, y, rng)

    def one_update() -> None:
        estimation.ParticleFilter(prior, cfg, np.random.default_rng(1)).update(x, y, ppm)

    t_init = _median(lambda: estimation.ParticleFilter(prior, cfg, np.random.default_rng(1)),
                     20)
    t_update = _median(one_update, 5) - t_init
    pf = estimation.ParticleFilter(prior, cfg, np.random.default_rng(1))
    est = pf.update(x, y, ppm)
    mixture = est.importance()
    t_mix_build = _median(lambda: est.importance(), 5)
    t_mix = _median(lambda: integrals.partition(tpos, tb, mixture), 100)

    steps_per_update = tank.estimation.period_s / tank.ground.replan_period_s
    print(f"partition, Sarasota, paper fast path, 4 agents:   {1e6 * t_paper:9.1f} us  (1.00)")
    print(f"partition, tank, paper form (from the south):     {1e6 * t_tank_paper:9.1f} us  "
          f"({t_tank_paper / t_paper:.2f})")
    print(f"partition, tank, general path, 1 rotated source:  {1e6 * t_rot:9.1f} us  "
          f"({t_rot / t_paper:.2f})")
    print(f"partition, tank, estimate ({len(mixture.sources)} plumes):          "
          f"{1e6 * t_mix:9.1f} us  ({t_mix / t_paper:.2f})")
    print(f"estimator update, 1000 particles, 100 readings:   {1e3 * t_update:9.2f} ms  "
          f"({t_update / t_paper:.0f} partitions)")
    print(f"  estimate -> importance ({len(mixture.sources)} plumes):             "
          f"{1e3 * t_mix_build:9.2f} ms")
    per_step = (t_update + t_mix_build) / steps_per_update
    print(f"  per GCS step (one update per {tank.estimation.period_s:g} s, steps of "
          f"{tank.ground.replan_period_s:g} s): {1e3 * per_step:9.3f} ms  "
          f"({per_step / t_mix:.1f}x the estimate's partition)")
    dispersion_model(t_update)

    # A long sortie: 100 updates of 100 readings each (10,000 in all), sensors that sit still
    # (100 spots, pooled) against sensors that never read twice in one place; the updates'
    # cost over the last 50 (most need no resampling; a resample-move costs more).
    def sortie(spots: int | None) -> tuple[float, float, int]:
        srng = np.random.default_rng(2)
        spx = srng.uniform(tb[0], tb[1], spots or 1)
        spy = srng.uniform(tb[2], tb[3], spots or 1)
        lpf = estimation.ParticleFilter(prior, cfg, np.random.default_rng(1))
        times = []
        for _ in range(100):
            if spots is None:
                bx, by = srng.uniform(tb[0], tb[1], 100), srng.uniform(tb[2], tb[3], 100)
            else:
                pick = srng.integers(0, spots, 100)
                bx, by = spx[pick], spy[pick]
            bppm = estimation.simulate_readings(truth, cfg, bx, by, srng)
            t0 = time.perf_counter()
            lpf.update(bx, by, bppm)
            times.append(time.perf_counter() - t0)
        return statistics.median(times[50:]), max(times[50:]), len(lpf.pool)

    for label, spots in (("100 spots", 100), ("all apart", None)):
        med, worst, n_spots = sortie(spots)
        print(f"estimator, a 10,000-reading sortie, {label} ({n_spots} pooled spots): "
              f"update median {1e3 * med:.1f} ms, max {1e3 * worst:.0f} ms (last 50 of 100)")

    from tests.support.reference_integrator import polygon_moments

    part = integrals.partition(tpos, tb, rotated)
    xmin, xmax, ymin, ymax = tb
    rect = np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]])
    z = polygon_moments(rect, rotated.raw, np.zeros(2), levels=7)[0]
    worst_m = worst_c = 0.0
    for i, cell in enumerate(part.cells):
        m = polygon_moments(cell, rotated.raw, tpos[i], levels=6)
        worst_m = max(worst_m, abs(part.masses[i] - m[0] / z) / max(m[0] / z, 1e-300))
        worst_c = max(worst_c, float(np.linalg.norm(part.centroids[i] - m[1:3] / m[0])))
    print(f"general path vs fine reference (levels 6): masses within {worst_m:.1e} relative, "
          f"centroids within {worst_c:.1e} m")


def paper_update() -> float:
    """One paper-shape update, as main() times it (configs/chlorine_tank.yaml)."""
    tank = scenario.load(ROOT / "configs/chlorine_tank.yaml")
    tb = tank.region.bounds
    prior = estimation.PlumePrior.from_section(tank.importance, tb)
    truth = estimation.PlumePrior.from_section(tank.true_importance, tb)
    cfg = tank.estimation.model_copy(update={"particles": 1000})
    rng = np.random.default_rng(0)
    x = rng.uniform(tb[0], tb[1], 100)
    y = rng.uniform(tb[2], tb[3], 100)
    ppm = estimation.simulate_readings(truth, cfg, x, y, rng)
    t_init = _median(lambda: estimation.ParticleFilter(prior, cfg, np.random.default_rng(1)),
                     20)
    return _median(lambda: estimation.ParticleFilter(prior, cfg, np.random.default_rng(1))
                   .update(x, y, ppm), 5) - t_init


def dispersion_model(t_paper_update: float) -> None:
    """One estimator update on the Gaussian dispersion model, beside the paper shape's."""
    chlorine = scenario.load(ROOT / "configs/sarasota_chlorine.yaml")
    b = chlorine.region.bounds
    prior = estimation.prior_of(chlorine)
    truth = estimation.truth_of(chlorine)
    cfg = chlorine.estimation.model_copy(update={"particles": 1000})
    rng = np.random.default_rng(0)
    x = rng.uniform(b[0], b[1], 100)
    y = rng.uniform(b[2], b[3], 100)
    ppm = estimation.simulate_readings(truth, cfg, x, y, rng)

    def one_update() -> None:
        estimation.ParticleFilter(prior, cfg, np.random.default_rng(1)).update(x, y, ppm)

    t_init = _median(lambda: estimation.ParticleFilter(prior, cfg, np.random.default_rng(1)),
                     20)
    t_update = _median(one_update, 5) - t_init
    est = estimation.ParticleFilter(prior, cfg, np.random.default_rng(1)).update(x, y, ppm)
    t_build = _median(lambda: est.importance(), 5)
    mixture = est.importance()
    pos = np.array([[-150.0, -100.0], [0.0, 0.0], [200.0, 100.0], [-200.0, 200.0]])
    t_part = _median(lambda: integrals.partition(pos, b, mixture), 20)
    print(f"estimator update, Gaussian dispersion, 1000 particles, 100 readings: "
          f"{1e3 * t_update:9.2f} ms  ({t_update / t_paper_update:.2f}x the paper shape's "
          f"{1e3 * t_paper_update:.2f} ms, same run)")
    print(f"  estimate -> importance ({len(mixture.dispersion)} releases): "
          f"{1e3 * t_build:9.2f} ms; its partition, 4 agents: {1e3 * t_part:9.2f} ms")


def live() -> None:
    """The estimator's cost in a live run, per vehicle second, beside the partition's."""
    import json
    import subprocess
    import tempfile

    import yaml

    from tests.support.incidents import RETARGET_INCIDENT as SCENARIO
    from tests.support.ports import free_port as _free_port

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "live.yaml"
        path.write_text(yaml.safe_dump(json.loads(json.dumps(SCENARIO))), encoding="utf-8")
        argv = [sys.executable, "-m", "gcs.app.cli", "plan", "--scenario", str(path),
                "--speedup", "20", "--run-dir", f"{tmp}/run", "--report", f"{tmp}/r.json",
                "--zenoh-listen", f"tcp/127.0.0.1:{_free_port()}"]
        env = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(ROOT))
        subprocess.run(argv, check=True, capture_output=True, timeout=600, env=env,
                       stdin=subprocess.DEVNULL)
        report = json.loads(Path(f"{tmp}/r.json").read_text())
    est = report["estimation"]
    sc = scenario.Scenario.model_validate(SCENARIO)
    phi = importance.from_scenario(sc)
    pos = np.array([sc.start_of(a) for a in sc.ground_agents] + [[25.0, -5.0]], dtype=float)
    t_part = _median(lambda: integrals.partition(pos, sc.region.bounds, phi), 20)
    part_per_s = t_part / sc.ground.replan_period_s
    print(f"live run, estimator worker: {est['cpu_s']:.2f} s CPU over {est['updates']} "
          f"updates ({est['skipped_periods']} periods skipped), "
          f"{1e3 * est['cpu_s_per_vehicle_s']:.1f} ms CPU per vehicle second")
    print(f"  ground-layer partitions ({len(pos)} robots, every "
          f"{sc.ground.replan_period_s:g} s): {1e3 * part_per_s:.2f} ms per vehicle second "
          f"(estimator / partition = {est['cpu_s_per_vehicle_s'] / part_per_s:.1f})")


if __name__ == "__main__":
    if "--models" in sys.argv[1:]:  # the two forward models' updates only (under a minute)
        dispersion_model(paper_update())
        sys.exit(0)
    main()
    if "--live" in sys.argv[1:]:
        live()
