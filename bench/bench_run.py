"""Whole-run benchmark of the planner, and the accuracy study of its integrator.

    python bench/bench_run.py              speed: 600 s Sarasota run of each strategy
    python bench/bench_run.py --accuracy   event-time convergence and solve_ivp comparison

Speed. Numba start-up (import, then the first call, which compiles or loads the cache) is
reported on its own. Each strategy's whole 600 s run is timed warm, median of --repeat
runs. Two baselines, both measured in the same process:
- measured: the paper's integration approach (scipy solve_ivp, RK45 at rtol 1e-6, drop as
  a terminal event) on the planner's right-hand side called from Python through the
  numpy-facing API (planner.integrals.partition, planner.control.velocity), then the
  record's samples from its dense output: the same output over the same 600 s;
- estimated: that run's count of right-hand sides (plus the samples) times the measured
  cost of one paper-style partition (bench/naive_paper.py), i.e. the paper's whole method;
  a full run of it would take minutes, so it is extrapolated, not run.

Accuracy. Event times (drop, time to 50 % and 18.5 % loss) and the final loss for RK4
steps (and sample spacings) of 0.4, 0.2, 0.1 and 0.05 s; then the same events from
solve_ivp (DOP853, rtol 1e-9, atol 1e-9 m) with event location on the Python right-hand
side, up to the time the 18.5 % loss is reached.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from planner import scenario as scenario_mod  # noqa: E402
from planner.strategies import (  # noqa: E402
    AIR,
    DEFAULT_STAGING_SPREAD_M,
    GROUND,
    STRATEGIES,
    Team,
    build_team,
    spread_coincident,
)

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "configs" / "sarasota.yaml"


class PythonDynamics:
    """The planner's right-hand side through the numpy-facing API (baseline/reference)."""

    def __init__(self, scenario: scenario_mod.Scenario, team: Team) -> None:
        from planner import control, importance, integrals

        self.team = team
        self.phi = importance.from_scenario(scenario)
        self.bounds = scenario.region.bounds
        self.deadband = scenario.control.deadband_m
        self.partition = integrals.partition
        self.velocity = control.velocity
        self.active = team.active.copy()
        self.starts = spread_coincident(team.starts, team.active, team.layers,
                                        DEFAULT_STAGING_SPREAD_M, self.bounds)

    def rhs_full(self, pos: np.ndarray):  # noqa: ANN201
        """(velocities, centroids, ground-layer loss) at positions (m, 2)."""
        vel = np.zeros_like(pos)
        goals = np.full_like(pos, np.nan)
        loss = 0.0
        for layer in (AIR, GROUND):
            idx = np.flatnonzero(self.active & (self.team.layers == layer))
            if idx.size == 0:
                continue
            part = self.partition(pos[idx], self.bounds, self.phi)
            vel[idx] = self.velocity(pos[idx], part.centroids, self.team.speed_limits[idx],
                                     self.team.gains[idx], self.deadband)
            goals[idx] = part.centroids
            if layer == GROUND:
                loss = float(part.losses.sum())
        return vel, goals, loss

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        return self.rhs_full(y.reshape(-1, 2))[0].ravel()

    def drop_gap(self, pos: np.ndarray, tol: float) -> float:
        air = np.flatnonzero(self.active & (self.team.layers == AIR))
        if air.size == 0:
            return np.inf
        _, goals, _ = self.rhs_full(pos)
        return float(np.mean(np.hypot(*(goals[air] - pos[air]).T)) - tol)

    def drop(self, pos: np.ndarray) -> np.ndarray:
        pos = pos.copy()
        for d, s in zip(self.team.drop_from, self.team.drop_to, strict=True):
            pos[s] = pos[d]
            self.active[d] = False
            self.active[s] = True
        return pos


def paper_style_run(scenario: scenario_mod.Scenario, strategy: str,
                    sample_dt: float) -> tuple[float, int]:
    """The paper's integration approach producing the same record: solve_ivp (RK45, rtol
    1e-6 as in the paper) on the Python right-hand side with the drop as a terminal event,
    then every sample of the record (loss, shares, goals) from its dense output.
    Returns (wall time, right-hand-side evaluations of the integration)."""
    from scipy.integrate import solve_ivp

    team = build_team(scenario, strategy)
    dyn = PythonDynamics(scenario, team)
    tol = scenario.control.drop_tolerance_m
    t_end = scenario.control.t_final_s
    grid = np.arange(0.0, t_end + 1e-9, sample_dt)
    start = time.perf_counter()
    t0, y0, nfev, pieces = 0.0, dyn.starts.ravel(), 0, []
    while t0 < t_end:
        def gap(t: float, y: np.ndarray) -> float:
            return dyn.drop_gap(y.reshape(-1, 2), tol)
        gap.terminal = True  # type: ignore[attr-defined]
        events = [gap] if team.drop_from.size and dyn.active[team.drop_from].any() else None
        sol = solve_ivp(dyn.rhs, (t0, t_end), y0, method="RK45", rtol=1e-6, atol=1e-6,
                        events=events, dense_output=True)
        nfev += sol.nfev
        pieces.append((t0, float(sol.t[-1]), sol.sol, dyn.active.copy()))
        t0, y0 = float(sol.t[-1]), sol.y[:, -1]
        if sol.status != 1:
            break
        y0 = dyn.drop(y0.reshape(-1, 2)).ravel()
    for a, b, dense, active in pieces:
        dyn.active = active
        for t in grid[(grid >= a) & (grid <= b)]:
            dyn.rhs_full(dense(t).reshape(-1, 2))
    return time.perf_counter() - start, nfev


def naive_partition_time(scenario: scenario_mod.Scenario, n: int) -> float:
    """Median time of one partition of n agents the way the paper computes it
    (bench/naive_paper.py: reflected scipy Voronoi + dblquad), on a spread configuration."""
    from naive_paper import naive_partition

    from planner import importance

    phi = importance.from_scenario(scenario)
    rng = np.random.default_rng(1)
    xmin, xmax, ymin, ymax = scenario.region.bounds
    pos = np.column_stack([rng.uniform(xmin, xmax, n), rng.uniform(ymin, ymax, n)])
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        naive_partition(pos, scenario.region.bounds, phi)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def reference_events(scenario: scenario_mod.Scenario, strategy: str,
                     levels: tuple[float, ...] = (0.5, 0.185)) -> dict[str, float | None]:
    """Drop and loss-threshold times from DOP853 at rtol 1e-9 with event location."""
    from scipy.integrate import solve_ivp

    team = build_team(scenario, strategy)
    dyn = PythonDynamics(scenario, team)
    tol = scenario.control.drop_tolerance_m
    h0 = dyn.rhs_full(dyn.starts)[2]
    out: dict[str, float | None] = {"drop": None, **{str(lv): None for lv in levels}}
    t0, y0 = 0.0, dyn.starts.ravel()
    t_end = scenario.control.t_final_s
    while t0 < t_end and out[str(levels[-1])] is None:
        funcs = []
        names = []
        if team.drop_from.size and dyn.active[team.drop_from].any():
            def gap(t: float, y: np.ndarray) -> float:
                return dyn.drop_gap(y.reshape(-1, 2), tol)
            gap.terminal = True  # type: ignore[attr-defined]
            funcs.append(gap)
            names.append("drop")
        for lv in levels:
            if out[str(lv)] is None:
                def crossing(t: float, y: np.ndarray, lv: float = lv) -> float:
                    return dyn.rhs_full(y.reshape(-1, 2))[2] / h0 - lv
                crossing.terminal = True  # type: ignore[attr-defined]
                funcs.append(crossing)
                names.append(str(lv))
        sol = solve_ivp(dyn.rhs, (t0, t_end), y0, method="DOP853", rtol=1e-9, atol=1e-9,
                        events=funcs)
        out["nfev"] = (out.get("nfev") or 0) + sol.nfev
        t0, y0 = float(sol.t[-1]), sol.y[:, -1]
        if sol.status != 1:
            break
        for name, te in zip(names, sol.t_events, strict=True):
            if te.size and out[name] is None and abs(te[0] - t0) < 1e-9:
                out[name] = float(te[0])
                if name == "drop":
                    y0 = dyn.drop(y0.reshape(-1, 2)).ravel()
                    # the loss jumps at the drop: thresholds it crosses are met right here
                    loss_now = dyn.rhs_full(y0.reshape(-1, 2))[2] / h0
                    for lv in levels:
                        if out[str(lv)] is None and loss_now <= lv:
                            out[str(lv)] = t0
    return out


def run_events(scenario: scenario_mod.Scenario, strategy: str, step: float):  # noqa: ANN201
    from planner.metrics import time_to_loss
    from planner.strategies import simulate

    r = simulate(scenario, strategy, max_step=step, sample_dt=step)
    return r, {"drop": r.drop_time_s, "0.5": time_to_loss(r.t, r.loss, 0.5),
               "0.185": time_to_loss(r.t, r.loss, 0.185), "final": float(r.loss[-1])}


def fmt(x: float | None, digits: int = 4) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def speed(args: argparse.Namespace, scenario: scenario_mod.Scenario) -> None:
    from planner.strategies import DEFAULT_SAMPLE_DT, simulate

    t0 = time.perf_counter()
    import planner.dynamics  # noqa: F401

    t_import = time.perf_counter() - t0
    t0 = time.perf_counter()
    simulate(scenario, "two-layer")  # first call: compile or load the numba cache
    t_first = time.perf_counter() - t0
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"numba start-up (not in the run times below): import planner.dynamics "
          f"{t_import:.2f} s, first run incl. compile or cache load {t_first:.2f} s")
    # Warm the Python path too (its partition kernel compiles or loads on first use).
    warm = scenario.model_copy(update={"control": scenario.control.model_copy(
        update={"t_final_s": 1.0})})
    paper_style_run(warm, "two-layer", DEFAULT_SAMPLE_DT)
    t_naive = naive_partition_time(scenario, 4)
    print(f"paper-style partition of 4 agents (bench/naive_paper.py): {t_naive * 1e3:.0f} ms")
    print(f"\nwhole {scenario.control.t_final_s:.0f} s run, record every {DEFAULT_SAMPLE_DT} s, "
          f"warm, median of {args.repeat} (ratios: baseline / planner)")
    print(f"  {'strategy':12s} {'planner':>10} {'solve_ivp+record':>18} {'ratio':>7}"
          f" {'paper-style est.':>17} {'ratio':>7}")
    for strategy in STRATEGIES:
        walls, cpus = [], []
        for _ in range(args.repeat):
            c0 = time.process_time()
            walls.append(simulate(scenario, strategy).wall_time_s)
            cpus.append(time.process_time() - c0)
        ours = statistics.median(walls)
        c0 = time.process_time()
        base, nfev = paper_style_run(scenario, strategy, DEFAULT_SAMPLE_DT)
        base_cpu = time.process_time() - c0
        # The paper's run: the same right-hand-side count, each at the naive partition's
        # cost (air and ground layers alike), plus the recorded samples.
        n_samples = int(round(scenario.control.t_final_s / DEFAULT_SAMPLE_DT)) + 1
        layers = 2 if strategy == "two-layer" else 1
        est = (nfev + n_samples) * layers * t_naive
        print(f"  {strategy:12s} {ours * 1e3:8.0f} ms {base * 1e3:15.0f} ms {base / ours:6.1f}x"
              f" {est:15.0f} s {est / ours:6.0f}x   (solve_ivp {nfev} right-hand sides;"
              f" planner min {min(walls) * 1e3:.0f} ms, max {max(walls) * 1e3:.0f} ms)")
        print(f"  {'':12s} CPU time: planner {statistics.median(cpus) * 1e3:.0f} ms, "
              f"solve_ivp+record {base_cpu * 1e3:.0f} ms "
              f"({base_cpu / statistics.median(cpus):.1f}x)")


def accuracy(scenario: scenario_mod.Scenario) -> None:
    steps = (0.4, 0.2, 0.1, 0.05)
    for strategy in STRATEGIES:
        print(f"\n{strategy}: event times (s) and final loss by RK4 step")
        print(f"  {'step':>6} {'drop':>9} {'t 50 %':>9} {'t 18.5 %':>9} {'final':>9}")
        for h in steps:
            _, ev = run_events(scenario, strategy, h)
            print(f"  {h:6.3f} {fmt(ev['drop']):>9} {fmt(ev['0.5']):>9} "
                  f"{fmt(ev['0.185']):>9} {fmt(ev['final'], 5):>9}")
        t0 = time.perf_counter()
        ref = reference_events(scenario, strategy)
        print(f"  {'DOP853':>6} {fmt(ref['drop']):>9} {fmt(ref['0.5']):>9} "
              f"{fmt(ref['0.185']):>9}   (rtol 1e-9, {ref['nfev']:.0f} right-hand sides, "
              f"{time.perf_counter() - t0:.1f} s)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(DEFAULT_SCENARIO))
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--accuracy", action="store_true")
    args = ap.parse_args()
    scenario = scenario_mod.load(args.scenario)
    if args.accuracy:
        accuracy(scenario)
    else:
        speed(args, scenario)


if __name__ == "__main__":
    main()
