"""Whole-run benchmark of the planner, and the accuracy study of its integrator.

    python bench/bench_run.py              speed: 600 s Sarasota run of each strategy
    python bench/bench_run.py --accuracy   event-time convergence and solve_ivp comparison

Speed. Numba start-up (import, then the first call, which compiles or loads the cache) is
reported on its own. Each strategy's whole 600 s run is timed warm, median of --repeat
runs. The baseline, measured in the same process, is the same fixed-step RK4 on the same
right-hand side stepped from Python through the numpy-facing API (planner.integrals.
partition, planner.control.velocity), over the first --baseline-horizon seconds; the
numba integrator is timed over that same horizon, and the ratio of the two is printed.
The paper's approach (scipy solve_ivp, RK45 at rtol 1e-6, on that Python right-hand side)
is timed over the same horizon as a second reference.

Accuracy. Event times (drop, time to 50 % and 18.5 % loss) and the final loss for RK4
steps (and sample spacings) of 0.4, 0.2, 0.1 and 0.05 s; then the same events from solve_ivp (DOP853, rtol
1e-9, atol 1e-9 m) with event location on the Python right-hand side, up to the time
the 18.5 % loss is reached.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_CACHE_DIR", "/tmp/numba_cache")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from planner import scenario as scenario_mod  # noqa: E402
from planner.strategies import (  # noqa: E402
    AIR,
    DEFAULT_MAX_STEP,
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


def python_rk4(scenario: scenario_mod.Scenario, strategy: str, horizon: float,
               h: float) -> float:
    """Wall time of the same RK4 stepped from Python over `horizon` seconds (no drop
    location: the baseline only has to do the same amount of right-hand-side work)."""
    team = build_team(scenario, strategy)
    dyn = PythonDynamics(scenario, team)
    pos = dyn.starts.copy()
    tol = scenario.control.drop_tolerance_m
    start = time.perf_counter()
    for _ in range(int(round(horizon / h))):
        k1, goals, _ = dyn.rhs_full(pos)
        k2 = dyn.rhs_full(pos + 0.5 * h * k1)[0]
        k3 = dyn.rhs_full(pos + 0.5 * h * k2)[0]
        k4 = dyn.rhs_full(pos + h * k3)[0]
        pos = pos + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        if team.drop_from.size and dyn.drop_gap(pos, tol) <= 0:
            pos = dyn.drop(pos)
            team = team  # layers unchanged; the active mask moved
    return time.perf_counter() - start


def solve_ivp_time(scenario: scenario_mod.Scenario, strategy: str, horizon: float) -> float:
    """Wall time of the paper's approach (solve_ivp RK45, rtol 1e-6) over `horizon`."""
    from scipy.integrate import solve_ivp

    team = build_team(scenario, strategy)
    dyn = PythonDynamics(scenario, team)
    tol = scenario.control.drop_tolerance_m
    start = time.perf_counter()
    t0, y0 = 0.0, dyn.starts.ravel()
    while t0 < horizon:
        def gap(t: float, y: np.ndarray) -> float:
            return dyn.drop_gap(y.reshape(-1, 2), tol)
        gap.terminal = True  # type: ignore[attr-defined]
        events = [gap] if team.drop_from.size and dyn.active[team.drop_from].any() else None
        sol = solve_ivp(dyn.rhs, (t0, horizon), y0, method="RK45", rtol=1e-6, atol=1e-6,
                        events=events)
        t0, y0 = float(sol.t[-1]), sol.y[:, -1]
        if sol.status == 1:
            y0 = dyn.drop(y0.reshape(-1, 2)).ravel()
    return time.perf_counter() - start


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
    from planner.strategies import simulate

    t0 = time.perf_counter()
    import planner.dynamics  # noqa: F401

    t_import = time.perf_counter() - t0
    t0 = time.perf_counter()
    simulate(scenario, "two-layer", sample_dt=0.1)  # first call: compile or load the cache
    t_first = time.perf_counter() - t0
    print(f"numba start-up: import planner.dynamics {t_import:.2f} s, "
          f"first run (compile or cache load + run) {t_first:.2f} s")
    print(f"\nwhole {scenario.control.t_final_s:.0f} s run, warm, median of {args.repeat}:")
    horizon = args.baseline_horizon
    short = scenario.model_copy(update={"control": scenario.control.model_copy(
        update={"t_final_s": horizon})})
    for strategy in STRATEGIES:
        walls = [simulate(scenario, strategy).wall_time_s for _ in range(args.repeat)]
        numba_short = statistics.median(
            simulate(short, strategy).wall_time_s for _ in range(args.repeat))
        py = statistics.median(python_rk4(scenario, strategy, horizon, DEFAULT_MAX_STEP)
                               for _ in range(args.baseline_repeat))
        ivp = solve_ivp_time(scenario, strategy, horizon)
        print(f"  {strategy:12s} 600 s run {statistics.median(walls) * 1e3:7.1f} ms "
              f"(min {min(walls) * 1e3:.1f}, max {max(walls) * 1e3:.1f}) | first {horizon:.0f} s:"
              f" numba {numba_short * 1e3:6.1f} ms, python RK4 {py * 1e3:7.0f} ms "
              f"(x{py / numba_short:.0f}), solve_ivp RK45 {ivp * 1e3:7.0f} ms "
              f"(x{ivp / numba_short:.0f})")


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
    ap.add_argument("--baseline-horizon", type=float, default=30.0)
    ap.add_argument("--baseline-repeat", type=int, default=1)
    ap.add_argument("--accuracy", action="store_true")
    args = ap.parse_args()
    scenario = scenario_mod.load(args.scenario)
    if args.accuracy:
        accuracy(scenario)
    else:
        speed(args, scenario)


if __name__ == "__main__":
    main()
