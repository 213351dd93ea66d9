"""Sweep benchmark: the paper's five sensitivity studies together, on the local cores.

    python bench/bench_sweep.py [--workers N] [--repeat N] [--out DIR] [--skip-serial]

The five studies (every one with all three strategies) make one list of runs:
  drone.speed=2,5,10,15,20   team.drones=1,2   staging_distance=250:1500:6 (t_final 2000 s,
  so that ground-only from 1500 m can reach 18.5 %)   plume.sigma=5x60,10x120,20x240
  team.ground=3:6
The list runs once serially in this process (the baseline, measured in the same run)
and then once through the local parallel runner (ProcessPoolExecutor, --workers, default
every core, worker start-up included). Printed: both wall times, their ratio, runs per
second per core, and the median wall time of one run in each mode. Numba start-up (loading
the compiled cache) is timed on its own first. With --out the parallel rows are kept as
results.jsonl/.csv, one sweep_<param>.png per study is drawn, and the findings table (time
to 18.5 % loss per study value and strategy) is printed: the numbers of docs/analysis.md.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner import scenario as scenario_mod  # noqa: E402
from planner.lab import sweep  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STUDIES: tuple[tuple[str, float | None], ...] = (
    ("drone.speed=2,5,10,15,20", None),
    ("team.drones=1,2", None),
    ("staging_distance=250:1500:6", 2000.0),
    ("plume.sigma=5x60,10x120,20x240", None),
    ("team.ground=3:6", None),
)


def study_specs() -> list[tuple[str, sweep.RunSpec]]:
    out = []
    for text, t_final in STUDIES:
        axis = sweep.parse_vary(text)
        for spec in sweep.plan_runs([axis], sweep.STRATEGIES, t_final):
            out.append((axis.name, spec))
    return out


def timed_sweep(base_json: dict, specs: list[sweep.RunSpec], workers: int) -> tuple[float, list]:
    rows: list[dict] = []
    t0 = time.perf_counter()
    sweep.run_local(base_json, specs, rows.append, workers)
    return time.perf_counter() - t0, rows


def findings(rows: list[dict], named: list[tuple[str, sweep.RunSpec]]) -> str:
    by_key = {r["key"]: r for r in rows}
    lines = []
    for text, _ in STUDIES:
        name = text.split("=")[0]
        lines.append(f"\n{name}: time to 18.5 % loss (s) [drop time of two-layer]")
        lines.append(f"  {'value':>10} " + " ".join(f"{s:>12}" for s in sweep.STRATEGIES))
        values = list(dict.fromkeys(spec.params[name] for n, spec in named if n == name))
        for v in values:
            cells = []
            for s in sweep.STRATEGIES:
                r = next(by_key[spec.key] for n, spec in named
                         if n == name and spec.params[name] == v and spec.strategy == s)
                t = r.get("time_to_18_5_s")
                cell = "failed" if r.get("error") else ("n/r" if t is None else f"{t:.1f}")
                if s == "two-layer" and r.get("drop_time_s") is not None:
                    cell += f" [{r['drop_time_s']:.1f}]"
                cells.append(f"{cell:>12}")
            lines.append(f"  {v:>10} " + " ".join(cells))
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "configs" / "sarasota.yaml"))
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", type=Path, help="keep the parallel rows and print the findings")
    ap.add_argument("--skip-serial", action="store_true", help="parallel pass only")
    ap.add_argument("--repeat", type=int, default=1, help="timed passes (medians printed)")
    args = ap.parse_args()

    base = scenario_mod.load(args.scenario)
    base_json = base.model_dump(mode="json")
    named = study_specs()
    specs = [spec for _, spec in named]
    print(f"{len(specs)} runs: the paper's five studies x {len(sweep.STRATEGIES)} strategies")

    t0 = time.perf_counter()
    warm = sweep.execute_run(base_json, sweep.RunSpec((), "two-layer", 5.0))
    assert not warm["error"], warm["error"]
    print(f"numba start-up (import + cached kernels, one 5 s run): "
          f"{time.perf_counter() - t0:.2f} s")

    walls_ser: list[float] = []
    walls_par: list[float] = []
    for rep in range(args.repeat):
        load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
        print(f"[{rep + 1}/{args.repeat}] load average (1, 5, 15 min): {load} on "
              f"{os.cpu_count()} cores")
        if not args.skip_serial:
            wall_ser, serial_rows = timed_sweep(base_json, specs, 1)
            walls_ser.append(wall_ser)
            per_run_ser = statistics.median(r["run_wall_time_s"] for r in serial_rows)
            print(f"  serial baseline (1 process): {wall_ser:.2f} s wall, "
                  f"{len(serial_rows) / wall_ser:.3f} runs/s, median run {per_run_ser:.3f} s")
        wall_par, rows = timed_sweep(base_json, specs, args.workers)
        walls_par.append(wall_par)
        per_run_par = statistics.median(r["run_wall_time_s"] for r in rows)
        print(f"  parallel ({args.workers} workers): {wall_par:.2f} s wall, "
              f"{len(rows) / wall_par / args.workers:.3f} runs/s per core, "
              f"median run {per_run_par:.3f} s")
    failed = [r for r in rows if r["error"]]
    wall_par = statistics.median(walls_par)
    print(f"median over {args.repeat}: parallel {wall_par:.2f} s for {len(rows)} runs = "
          f"{len(rows) / wall_par / args.workers:.3f} runs/s per core, {len(failed)} failed")
    if walls_ser:
        wall_ser = statistics.median(walls_ser)
        print(f"median over {args.repeat}: serial {wall_ser:.2f} s = "
              f"{len(rows) / wall_ser:.3f} runs/s on one core; parallel speed-up "
              f"{wall_ser / wall_par:.2f}x on {args.workers} workers")
    target = "under" if wall_par < 60.0 else "OVER"
    print(f"five studies together: {wall_par:.1f} s ({target} the one-minute target)")

    if args.out is not None:
        store = sweep.ResultStore(args.out, ["study", *[t.split("=")[0] for t, _ in STUDIES]],
                                  resume=False)
        study_of = {spec.key: n for n, spec in named}
        for r in rows:
            store.add({**r, "study": study_of[r["key"]]})
        print(findings(rows, named))
        from planner.lab import figures

        axes = [sweep.parse_vary(text) for text, _ in STUDIES]
        pictures = figures.write_sweep_figures(rows, axes, args.out)
        print(f"\nrows in {store.jsonl}; figures: {', '.join(p.name for p in pictures)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
