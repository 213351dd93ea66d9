"""Benchmark of one partition (cells + mass, centroid, loss of every cell).

    python bench/bench_partition.py            warm timings, start-up cost, scaling table
    python bench/bench_partition.py --cold     also time a cold compile (fresh numba cache)

Baseline, measured in the same run: bench/naive_paper.py, the paper's approach (scipy
Voronoi with reflected points, dblquad between interpolated top and bottom boundaries).
Times are medians of individual calls. Accuracy of both against each other is printed too.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

_STARTUP = """
import time
t0 = time.perf_counter()
import numpy as np
from planner import importance, integrals, scenario
t1 = time.perf_counter()
imp = importance.from_scenario(scenario.load({cfg!r}))
t2 = time.perf_counter()
integrals.partition(np.array([[-220.0, -140.0]] * 4), imp.bounds, imp)
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2)
"""


def _startup(cache_dir: str | None) -> tuple[float, float, float]:
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    code = _STARTUP.format(cfg=str(ROOT / "configs" / "sarasota.yaml"))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.split()
    return float(out[0]), float(out[1]), float(out[2])


def _median_time(fn, repeat: int) -> float:  # noqa: ANN001
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cold", action="store_true", help="also time a cold numba compile")
    ap.add_argument("--baseline-repeat", type=int, default=5)
    args = ap.parse_args()

    print("start-up (fresh process, numba cache as configured):")
    if args.cold:
        with tempfile.TemporaryDirectory() as tmp:
            imp_s, build_s, first_s = _startup(tmp)
        print(f"  cold cache: import {imp_s:.2f} s, importance {build_s * 1e3:.1f} ms, "
              f"first partition (compile) {first_s:.2f} s")
    _startup(None)  # make sure the cache is filled
    imp_s, build_s, first_s = _startup(None)
    print(f"  warm cache: import {imp_s:.2f} s, importance {build_s * 1e3:.1f} ms, "
          f"first partition (cache load) {first_s:.2f} s")

    import numpy as np
    from naive_paper import naive_partition

    from planner import importance, integrals, scenario

    imp = importance.from_scenario(scenario.load(ROOT / "configs" / "sarasota.yaml"))
    layouts = {
        "staged (4 at one point)": np.array([[-220.0, -140.0]] * 4),
        "spread near the plume": np.array([[250.0, 0.0], [280.0, 40.0], [260.0, 100.0],
                                           [200.0, -50.0]]),
        "converged": np.array([[201.16, 111.49], [-65.53, 111.89], [-61.78, -106.46],
                               [195.47, -112.99]]),
    }
    print("\none partition of 4 agents (median per call; 'ours' is partition(), 'kernel' is")
    print("partition_kernel() as the numba integrator calls it):")
    print(f"  {'layout':26s} {'ours us':>8s} {'kernel us':>9s} {'paper-style ms':>15s} "
          f"{'ratio':>7s} {'max rel diff mass/loss':>23s} {'centroid diff m':>16s}")
    b = np.array(imp.bounds)
    for name, pos in layouts.items():
        integrals.partition(pos, imp.bounds, imp)
        ours = _median_time(lambda p=pos: integrals.partition(p, imp.bounds, imp), 2000)
        kern = _median_time(lambda p=pos: integrals.partition_kernel(p, b, imp.params), 2000)
        base = _median_time(lambda p=pos: naive_partition(p, imp.bounds, imp),
                            args.baseline_repeat)
        part = integrals.partition(pos, imp.bounds, imp)
        _, m, c, loss = naive_partition(pos, imp.bounds, imp)
        rel = max(np.max(np.abs(m / part.masses - 1)), np.max(np.abs(loss / part.losses - 1)))
        dc = np.max(np.abs(c - part.centroids))
        print(f"  {name:26s} {ours * 1e6:8.1f} {kern * 1e6:9.1f} {base * 1e3:15.2f} "
              f"{base / ours:7.0f} {rel:23.1e} {dc:16.1e}")
    print("  (diff = paper-style minus ours; ours matches the converged reference of the tests to")
    print("  ~1e-12. The paper-style cells are wrong for coincident agents, which Qhull merges,")
    print("  and its outer integral is not split at the vertices of the converged cells.)")

    print("\nscaling, uniform random agents (median per call):")
    print(f"  {'agents':>7s} {'partition ms':>13s} {'cells only ms':>14s} {'us/agent':>9s}")
    rng = np.random.default_rng(0)
    from planner import voronoi
    for n in (10, 100, 1000, 10000):
        pos = np.column_stack([rng.uniform(b[0], b[1], n), rng.uniform(b[2], b[3], n)])
        repeat = max(5, 20000 // n)
        integrals.partition(pos, imp.bounds, imp)
        t_all = _median_time(lambda p=pos: integrals.partition(p, imp.bounds, imp), repeat)
        t_cells = _median_time(lambda p=pos: voronoi.bounded_cells(p, b), repeat)
        print(f"  {n:7d} {t_all * 1e3:13.3f} {t_cells * 1e3:14.3f} {t_all / n * 1e6:9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
