"""Sensitivity sweeps: parameter grammar, scenario variation, parallel runs, resumable results.

A sweep is a grid of parameter assignments (one `--vary NAME=VALUES` per axis) times a list
of strategies. Each run varies the base scenario, simulates it, and becomes one result row
holding its parameters and every metric. Rows are appended to `results.jsonl` and
`results.csv` the moment a run finishes, so an interrupted sweep keeps what it computed and
a resumed one skips every run whose key (parameter values + strategy) is already there.

Grammar of VALUES (per parameter):
  drone.speed, staging_distance   numbers `2,5,10` or `start:stop:count` (evenly spaced)
                                  (staging_distance in metres, at most MAX_STAGING_DISTANCE_M)
  team.drones, team.ground        integers `1,2` or `lo:hi` (inclusive range)
  plume.sigma                     `SXxSY` pairs in metres, e.g. `5x60,10x120,20x240`

A team without drones (`--vary team.drones=0`, or a base scenario without one) runs only
`ground-only`: with no drone, `two-layer` has an empty air layer and drops nothing, and
`standard` is one layer of ground agents, so both would be the ground-only run under another
name. The sweep rejects such a combination before anything runs (`validate_runs`, a one-line
error naming the value and the strategy); the no-drone baseline is the ground-only strategy,
which every drone count already has. A run given to `execute_run` directly gets an error row.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import multiprocessing
import os
import socket
import struct
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner import scenario as scenario_mod
from planner.scenario import Scenario

STRATEGIES: tuple[str, ...] = ("ground-only", "standard", "two-layer")
# The plume study's two-layer variants (asked for by name, never in the default): the
# estimator in the loop (planner.adaptive), and the oracle planned on the truth. Plain
# "two-layer" is then the prior-only run.
PLUME_STRATEGIES: tuple[str, ...] = ("adaptive", "oracle")
ALL_STRATEGIES: tuple[str, ...] = STRATEGIES + PLUME_STRATEGIES
# Strategies whose result depends on the drones: without one they are ground-only.
DRONE_STRATEGIES: tuple[str, ...] = ("standard", "two-layer", *PLUME_STRATEGIES)

# Metric columns of a result row, in CSV order (flattened from the simulate --json object).
METRIC_COLUMNS: tuple[str, ...] = (
    "time_to_50_s",
    "time_to_18_5_s",
    "final_loss",
    "drop_time_s",
    "max_speed_mps",
    "max_speed_by_agent",
    "trapping_events",
    "sim_wall_time_s",
    "run_wall_time_s",
    # on the true importance (the scenario's truth; the same as above without one)
    "true_time_to_18_5_s",
    "true_final_loss",
    "true_mean_loss",  # the true loss averaged over the run (lower: covered sooner)
    # the estimate at the end (adaptive runs)
    "source_error_m",
    "wind_error_deg",
)


class SweepError(ValueError):
    """A sweep that cannot run as asked; the message is one line meant for the user."""


# Parameter grammar ---------------------------------------------------------------------

Value = float | int | tuple[float, float]


@dataclass(frozen=True)
class Axis:
    """One varied parameter and the values it takes."""

    name: str
    values: tuple[Value, ...]

    def labels(self) -> list[str]:
        return [format_value(v) for v in self.values]


def format_value(value: Value) -> str:
    if isinstance(value, tuple):
        return "x".join(format_value(v) for v in value)
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def _number(name: str, item: str) -> float:
    try:
        v = float(item)
    except ValueError:
        raise SweepError(f"--vary {name}: {item!r} is not a number") from None
    if not math.isfinite(v):
        raise SweepError(f"--vary {name}: {item!r} is not a finite number")
    return v


def _integer(name: str, item: str) -> int:
    try:
        return int(item)
    except ValueError:
        raise SweepError(f"--vary {name}: {item!r} is not an integer") from None


def _floats(name: str, text: str) -> list[float]:
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise SweepError(f"--vary {name}: range {text!r} must be start:stop:count")
        start, stop = _number(name, parts[0]), _number(name, parts[1])
        count = _integer(name, parts[2])
        if count < 1:
            raise SweepError(f"--vary {name}: count in {text!r} must be at least 1")
        return [float(v) for v in np.linspace(start, stop, count)]
    return [_number(name, item) for item in text.split(",")]


def _ints(name: str, text: str) -> list[int]:
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 2:
            raise SweepError(f"--vary {name}: range {text!r} must be lo:hi (inclusive)")
        lo, hi = _integer(name, parts[0]), _integer(name, parts[1])
        if hi < lo:
            raise SweepError(f"--vary {name}: range {text!r} is empty (hi below lo)")
        return list(range(lo, hi + 1))
    return [_integer(name, item) for item in text.split(",")]


def _sigmas(name: str, text: str) -> list[tuple[float, float]]:
    out = []
    for item in text.split(","):
        parts = item.lower().split("x")
        if len(parts) != 2:
            raise SweepError(f"--vary {name}: {item!r} must be SIGMA_XxSIGMA_Y, e.g. 10x120")
        out.append((_number(name, parts[0]), _number(name, parts[1])))
    return out


def _positive(name: str, values: Sequence[Value], minimum: float = 0.0,
              strict: bool = True) -> None:
    for v in values:
        for x in v if isinstance(v, tuple) else (v,):
            if (strict and not x > minimum) or (not strict and not x >= minimum):
                rel = ">" if strict else ">="
                raise SweepError(
                    f"--vary {name}: value {format_value(v)} must be {rel} {format_value(minimum)}"
                )


def _parse_drone_speed(name: str, text: str) -> list[Value]:
    values = _floats(name, text)
    _positive(name, values)
    return values


# Q grows to hold a distant staging point. 20 km lies beyond any HazMat protective-action
# distance (the ERG tables stop near 11 km); a larger value is a unit slip or a stray
# exponent, not a study, and would blow Q up with it.
MAX_STAGING_DISTANCE_M = 20_000.0


def _parse_staging(name: str, text: str) -> list[Value]:
    values = _floats(name, text)
    _positive(name, values)
    for v in values:
        if v > MAX_STAGING_DISTANCE_M:  # type: ignore[operator]
            raise SweepError(
                f"--vary {name}: value {format_value(v)} must be <= "
                f"{format_value(MAX_STAGING_DISTANCE_M)} (metres from the spill)"
            )
    return values


def _parse_drones(name: str, text: str) -> list[Value]:
    values = _ints(name, text)
    _positive(name, values, 0, strict=False)
    return values


def _parse_ground(name: str, text: str) -> list[Value]:
    values = _ints(name, text)
    _positive(name, values, 0, strict=False)
    return values


def _parse_sigma(name: str, text: str) -> list[Value]:
    values = _sigmas(name, text)
    _positive(name, values)
    return values


def _parse_prior_offset(name: str, text: str) -> list[Value]:
    values = _floats(name, text)
    _positive(name, values, 0.0, strict=False)
    return values


def _parse_seed(name: str, text: str) -> list[Value]:
    values = _ints(name, text)
    if any(not 0 <= v <= 2**32 - 1 for v in values):
        raise SweepError(f"--vary {name}: seeds are integers from 0 to 2^32 - 1")
    return values


def _parse_rate_factor(name: str, text: str) -> list[Value]:
    values = _floats(name, text)
    _positive(name, values)
    return values


_PARSERS: dict[str, Callable[[str, str], list[Value]]] = {
    "drone.speed": _parse_drone_speed,
    "team.drones": _parse_drones,
    "team.ground": _parse_ground,
    "staging_distance": _parse_staging,
    "plume.sigma": _parse_sigma,
    "prior.source_off_m": _parse_prior_offset,
    "prior.wind_off_deg": _parse_prior_offset,
    "prior.rate_factor": _parse_rate_factor,
    "estimation.seed": _parse_seed,
}
PARAMETERS: tuple[str, ...] = tuple(_PARSERS)


def parse_vary(text: str) -> Axis:
    """`NAME=VALUES` -> Axis; SweepError (one line, naming the parameter) on a bad string."""
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep:
        raise SweepError(f"--vary {text!r}: expected NAME=VALUES, e.g. drone.speed=2,5,10")
    if name not in _PARSERS:
        known = ", ".join(PARAMETERS)
        raise SweepError(f"--vary {name}: unknown parameter (known: {known})")
    values = values.strip()
    if not values or any(not item.strip() for item in values.split(",")):
        raise SweepError(f"--vary {name}: empty value in {values!r}")
    parsed = _PARSERS[name](name, values.replace(" ", ""))
    if len(set(parsed)) != len(parsed):
        raise SweepError(f"--vary {name}: repeated value in {values!r}")
    return Axis(name, tuple(parsed))


def parse_axes(texts: Iterable[str]) -> list[Axis]:
    axes = [parse_vary(t) for t in texts]
    names = [a.name for a in axes]
    for n in names:
        if names.count(n) > 1:
            raise SweepError(f"--vary {n}: given more than once")
    return axes


# Scenario variation --------------------------------------------------------------------

# When the staging point moves beyond Q, Q grows to hold it with this margin, so the
# agents start inside the region that the Voronoi cells partition.
STAGING_MARGIN_M = 5.0


def _fresh_id(prefix: str, taken: set[str]) -> str:
    k = 1
    while f"{prefix}-{k}" in taken:
        k += 1
    taken.add(f"{prefix}-{k}")
    return f"{prefix}-{k}"


def _set_drone_count(data: dict[str, Any], count: int) -> None:
    agents = data["agents"]
    drones = [a for a in agents if a["type"] == "drone"]
    if count > 0 and not drones:
        raise SweepError("--vary team.drones: the scenario has no drone to copy")
    if count < len(drones):
        drop = {id(a) for a in drones[count:]}
        data["agents"] = [a for a in agents if id(a) not in drop]
        return
    taken = {a["id"] for a in agents}
    payload_ids = {(a.get("payload") or {}).get("id") for a in drones}
    sysids = {a.get("sysid") for a in drones}
    template = drones[-1]
    new = []
    for _ in range(count - len(drones)):
        clone = json.loads(json.dumps(template))
        clone["id"] = _fresh_id("drone", taken)
        if clone.get("sysid") is not None:
            sysid = 1
            while sysid in sysids:
                sysid += 1
            sysids.add(sysid)
            clone["sysid"] = sysid
        if clone.get("payload") is not None and clone["payload"].get("id") is not None:
            clone["payload"]["id"] = _fresh_id("sensor", taken | payload_ids)
            payload_ids.add(clone["payload"]["id"])
        new.append(clone)
    last = max(i for i, a in enumerate(agents) if a["type"] == "drone")
    data["agents"] = agents[: last + 1] + new + agents[last + 1 :]


def _set_ground_count(data: dict[str, Any], count: int) -> None:
    agents = data["agents"]
    ground = [a for a in agents if a["type"] in scenario_mod.GROUND_TYPES]
    if count > 0 and not ground:
        raise SweepError("--vary team.ground: the scenario has no ground agent to copy")
    if count < len(ground):
        drop = {id(a) for a in ground[count:]}
        data["agents"] = [a for a in agents if id(a) not in drop]
        return
    taken = {a["id"] for a in agents}
    template = ground[-1]
    prefix = "ugv" if template["type"] == "ground_robot" else template["type"]
    for _ in range(count - len(ground)):
        clone = json.loads(json.dumps(template))
        clone["id"] = _fresh_id(prefix, taken)
        agents.append(clone)


def _set_staging_distance(data: dict[str, Any], distance: float) -> None:
    """Move staging along the ray spill -> current staging to `distance` from the spill.

    Agents that start at the staging point follow it; agents with their own start move by
    the same offset. Q is enlarged (never shrunk) to hold every start, with a small margin.
    """
    spill = np.asarray(data["importance"]["spill"], dtype=float)
    staging = np.asarray(data["staging"], dtype=float)
    ray = staging - spill
    norm = float(np.hypot(*ray))
    if norm == 0.0:
        raise SweepError("--vary staging_distance: staging coincides with the spill")
    new_staging = spill + ray / norm * distance
    offset = new_staging - staging
    data["staging"] = [float(new_staging[0]), float(new_staging[1])]
    points = [new_staging]
    for a in data["agents"]:
        if a.get("start") is not None:
            moved = np.asarray(a["start"], dtype=float) + offset
            a["start"] = [float(moved[0]), float(moved[1])]
            points.append(moved)
    region = data["region"]
    for p in points:
        if p[0] < region["xmin"]:
            region["xmin"] = float(p[0] - STAGING_MARGIN_M)
        if p[0] > region["xmax"]:
            region["xmax"] = float(p[0] + STAGING_MARGIN_M)
        if p[1] < region["ymin"]:
            region["ymin"] = float(p[1] - STAGING_MARGIN_M)
        if p[1] > region["ymax"]:
            region["ymax"] = float(p[1] + STAGING_MARGIN_M)


def vary_scenario(base: Scenario, assignment: dict[str, Value], t_final_s: float | None = None):
    """A new validated Scenario: `base` with each parameter of `assignment` applied.

    Team sizes: `team.drones` alone keeps the team size (drones replace ground agents from
    the end, or ground agents replace drones), as in the paper's "two drones and two ground
    robots"; `team.ground` sets the number of ground agents; with both, both are exact.
    """
    data = base.model_dump(mode="json")
    for name in assignment:
        if name not in _PARSERS:
            raise SweepError(f"--vary {name}: unknown parameter")
    n_drones = len(base.drones)
    n_ground = len(base.ground_agents)
    if "team.drones" in assignment:
        drones = int(assignment["team.drones"])  # type: ignore[arg-type]
        if "team.ground" not in assignment:
            n_ground = max(0, n_drones + n_ground - drones)
        _set_drone_count(data, drones)
    if "team.ground" in assignment:
        n_ground = int(assignment["team.ground"])  # type: ignore[arg-type]
    _set_ground_count(data, n_ground)
    if "drone.speed" in assignment:
        for a in data["agents"]:
            if a["type"] == "drone":
                a["speed_mps"] = float(assignment["drone.speed"])  # type: ignore[arg-type]
    if "plume.sigma" in assignment:
        sx, sy = assignment["plume.sigma"]  # type: ignore[misc]
        data["importance"]["sigma_x"] = float(sx)
        data["importance"]["sigma_y"] = float(sy)
    if "staging_distance" in assignment:
        _set_staging_distance(data, float(assignment["staging_distance"]))  # type: ignore[arg-type]
    if any(name.startswith("prior.") for name in assignment):
        _set_prior_error(data, assignment)
    if "estimation.seed" in assignment:  # the estimator's and the simulated readings' seed
        data.setdefault("estimation", {})["seed"] = int(assignment["estimation.seed"])  # type: ignore[arg-type]
    if t_final_s is not None:
        data["control"]["t_final_s"] = float(t_final_s)
    if not data["agents"]:
        raise SweepError(f"sweep: {assignment_label(assignment)} leaves no agents")
    try:
        return scenario_mod.from_dict(data, f"{base.name} [{assignment_label(assignment)}]")
    except scenario_mod.ScenarioError as exc:
        raise SweepError(str(exc)) from None


def _set_prior_error(data: dict[str, Any], assignment: dict[str, Value]) -> None:
    """The truth is the base plume; the importance (what the team is told) is off by the
    prior errors: the source moved crosswind by prior.source_off_m, the wind turned by
    prior.wind_off_deg (clockwise), every rate times prior.rate_factor."""
    truth = data.get("truth") or data["importance"]
    told = json.loads(json.dumps(truth))
    if not told.get("sources"):
        told["sources"] = [{"position": list(told["spill"])}]
    wind = dict(told.get("wind") or {"k": 0.1, "front_upwind_m": 0.0})
    if wind.get("from_deg") is None:  # the paper's form: the same wind, said the other way
        wind["from_deg"] = 180.0
        wind["front_upwind_m"] = float(told["sources"][0]["position"][1]) - float(
            wind.pop("y0", 20.0))
    wind.pop("y0", None)
    told.pop("spill", None)
    from_deg = float(wind["from_deg"])
    off = float(assignment.get("prior.source_off_m", 0.0))  # type: ignore[arg-type]
    cross = math.radians(from_deg + 90.0)  # crosswind: 90 degrees from the wind's bearing
    xmin, xmax = data["region"]["xmin"], data["region"]["xmax"]
    ymin, ymax = data["region"]["ymin"], data["region"]["ymax"]
    for src in told["sources"]:
        x, y = src["position"]
        src["position"] = [min(max(x + off * math.sin(cross), xmin), xmax),
                           min(max(y + off * math.cos(cross), ymin), ymax)]
        src["rate_gps"] = float(src.get("rate_gps", scenario_mod.DEFAULT_RATE_GPS)) * float(
            assignment.get("prior.rate_factor", 1.0))  # type: ignore[arg-type]
    wind["from_deg"] = (from_deg + float(
        assignment.get("prior.wind_off_deg", 0.0))) % 360.0  # type: ignore[arg-type]
    told["wind"] = wind
    data["truth"] = truth
    data["importance"] = told


def check_strategy(varied: Scenario, strategy: str, assignment: dict[str, Value]) -> None:
    """SweepError when `strategy` needs a drone that the varied team lacks (module doc)."""
    if strategy not in DRONE_STRATEGIES or varied.drones:
        return
    if "team.drones" in assignment:
        where = f"--vary team.drones={format_value(assignment['team.drones'])}"
        fix = "leave 0 out of --vary team.drones (ground-only is the no-drone baseline)"
    else:
        where = "--scenario"
        fix = "run --strategy ground-only"
    raise SweepError(
        f"{where}: strategy {strategy} needs at least one drone; without one it is the "
        f"ground-only run under another name: {fix}"
    )


def validate_runs(base: Scenario, specs: Sequence[RunSpec]) -> None:
    """Vary every assignment of `specs` once and check its strategies: a bad combination
    is a user error before the sweep starts, not a failed row after minutes of running."""
    varied: dict[tuple[tuple[str, Value], ...], Scenario] = {}
    for spec in specs:
        if spec.assignment not in varied:
            varied[spec.assignment] = vary_scenario(base, dict(spec.assignment), spec.t_final_s)
        check_strategy(varied[spec.assignment], spec.strategy, dict(spec.assignment))


def assignment_label(assignment: dict[str, Value]) -> str:
    return " ".join(f"{k}={format_value(v)}" for k, v in assignment.items()) or "base"


# Runs and their keys -------------------------------------------------------------------


@dataclass(frozen=True)
class RunSpec:
    """One run of the sweep; plain data so it pickles to any worker process or machine."""

    assignment: tuple[tuple[str, Value], ...]
    strategy: str
    t_final_s: float | None = None  # None: the scenario's control.t_final_s

    @property
    def key(self) -> str:
        return run_key(dict(self.assignment), self.strategy, self.t_final_s)

    @property
    def params(self) -> dict[str, str]:
        return {k: format_value(v) for k, v in self.assignment}


def run_key(assignment: dict[str, Value], strategy: str, t_final_s: float | None = None) -> str:
    """Stable key of a run: its parameter values (by name), strategy and any horizon override
    (a resumed sweep with another --t-final reruns rather than reuses)."""
    parts = [f"{k}={format_value(assignment[k])}" for k in sorted(assignment)]
    parts.append(f"strategy={strategy}")
    if t_final_s is not None:
        parts.append(f"t_final_s={format_value(float(t_final_s))}")
    return ";".join(parts)


def plan_runs(axes: Sequence[Axis], strategies: Sequence[str],
              t_final_s: float | None = None) -> list[RunSpec]:
    for s in strategies:
        if s not in ALL_STRATEGIES:
            raise SweepError(f"--strategy {s}: unknown (known: {', '.join(ALL_STRATEGIES)})")
    grid = itertools.product(*(a.values for a in axes)) if axes else [()]
    names = [a.name for a in axes]
    return [
        RunSpec(tuple(zip(names, combo, strict=True)), s, t_final_s)
        for combo in grid
        for s in strategies
    ]


def _seconds(value: Any) -> float | None:
    return None if value is None else float(value)


def summarise_record(record: Any) -> dict[str, Any]:
    """Metric columns of one RunRecord: the `planner simulate --json` object, flattened."""
    from planner.lab.summary import summarise

    return metric_row(summarise(record))


def metric_row(summary: dict[str, Any]) -> dict[str, Any]:
    """Flatten one `planner simulate --json` object into the sweep's metric columns."""
    ttl = summary.get("time_to_loss_s") or {}
    speeds = summary.get("max_speed_mps") or {}
    if isinstance(speeds, dict):
        by_agent = {k: float(v) for k, v in speeds.items() if v is not None}
        top = max(by_agent.values()) if by_agent else None
    else:
        by_agent, top = {}, float(speeds)
    trapping = summary.get("trapping_events")
    return {
        "time_to_50_s": _seconds(ttl.get("0.5")),
        "time_to_18_5_s": _seconds(ttl.get("0.185")),
        "final_loss": _seconds(summary.get("final_loss")),
        "drop_time_s": _seconds(summary.get("drop_time_s")),
        "max_speed_mps": top,
        "max_speed_by_agent": by_agent,
        "trapping_events": len(trapping) if isinstance(trapping, list) else trapping,
        "sim_wall_time_s": _seconds(summary.get("wall_time_s")),
    }


def _plume_run(varied: Scenario, strategy: str) -> dict[str, Any]:
    """A run whose metrics are also taken on the true importance (planner.adaptive)."""
    from planner import adaptive
    from planner.importance import truth_from_scenario
    from planner.strategies import simulate

    truth = truth_from_scenario(varied)
    out: dict[str, Any] = {}
    if strategy == "adaptive":
        run = adaptive.simulate_adaptive(varied)
        record, true_loss = run.record, run.true_loss
        last = run.estimates[-1] if run.estimates else {}
        out["source_error_m"] = last.get("source_error_m")
        out["wind_error_deg"] = last.get("wind_error_deg")
    else:
        planned = adaptive.with_truth_as_importance(varied) if strategy == "oracle" else varied
        record = simulate(planned, "two-layer" if strategy == "oracle" else strategy)
        true_loss = adaptive.true_loss_curve(record, truth)
    metrics = adaptive.truth_metrics(record.t, true_loss)
    return {**summarise_record(record), **out,
            "true_time_to_18_5_s": metrics["time_to_loss_s"]["0.185"],
            "true_final_loss": metrics["final_loss"],
            "true_mean_loss": adaptive.mean_loss(record.t, true_loss)}


def execute_run(base_json: dict[str, Any], spec: RunSpec) -> dict:
    """Worker entry point: vary, simulate, summarise. Returns one result row.

    Takes the base scenario as plain JSON so that it travels to worker processes and Dask
    workers without pickling pydantic classes. A failing run gives a row with `error`.
    """
    t0 = time.perf_counter()
    row: dict[str, Any] = {"key": spec.key, **spec.params, "strategy": spec.strategy}
    try:
        from planner.strategies import simulate

        base = scenario_mod.from_dict(base_json, "sweep base")
        varied = vary_scenario(base, dict(spec.assignment), spec.t_final_s)
        check_strategy(varied, spec.strategy, dict(spec.assignment))
        row.update(_plume_run(varied, spec.strategy) if spec.strategy in PLUME_STRATEGIES
                   or varied.truth is not None else summarise_record(simulate(varied,
                                                                              spec.strategy)))
        row["error"] = ""
    except Exception as exc:  # a failed run is a result row, not a crashed sweep
        row.update(dict.fromkeys(METRIC_COLUMNS))
        row["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0][:300]
    row["run_wall_time_s"] = time.perf_counter() - t0
    return row


# Results store -------------------------------------------------------------------------


class ResultStore:
    """Append-only results: JSONL (the record of truth for --resume) and a CSV mirror."""

    def __init__(self, out_dir: Path, param_names: Sequence[str], resume: bool) -> None:
        self.out_dir = Path(out_dir)
        self.jsonl = self.out_dir / "results.jsonl"
        self.csv = self.out_dir / "results.csv"
        self.columns = ["key", *param_names, "strategy", *METRIC_COLUMNS, "error"]
        self.rows: list[dict[str, Any]] = []
        try:
            self._open(resume)
        except OSError as exc:
            reason = exc.strerror or type(exc).__name__
            named = exc.filename and Path(exc.filename) != self.out_dir
            where = f" ({exc.filename})" if named else ""
            raise SweepError(f"--out {self.out_dir}: cannot write there: {reason}{where}") from None

    def _open(self, resume: bool) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        # Only JSONL rows are results: a sweep that stopped before its first run leaves an
        # empty JSONL and a header-only CSV, which must not block the next sweep.
        if not resume and self._holds_rows():
            raise SweepError(
                f"--out {self.out_dir}: holds results already; pass --resume or another --out"
            )
        if resume and self.jsonl.exists():
            self.rows = self._read_jsonl()
        else:
            self.jsonl.write_text("", encoding="utf-8")
        self._rewrite_csv()

    def _holds_rows(self) -> bool:
        """Whether the JSONL holds any row (a lone torn line from a kill is no row)."""
        if not self.jsonl.exists():
            return False
        lines = [ln for ln in self.jsonl.read_text(encoding="utf-8").splitlines() if ln.strip()]
        for n, line in enumerate(lines, 1):
            try:
                json.loads(line)
            except json.JSONDecodeError:
                if n == len(lines):
                    continue
            return True  # a row, or damage that must not be overwritten unasked
        return False

    def _read_jsonl(self) -> list[dict[str, Any]]:
        rows = []
        lines = self.jsonl.read_text(encoding="utf-8").splitlines()
        for n, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                # A run killed mid-write leaves a torn last line; anything else is damage.
                if n == len(lines):
                    continue
                raise SweepError(f"{self.jsonl}: line {n} is not JSON") from None
        # Keep the last row per key; a failed run is retried on resume.
        latest = {r["key"]: r for r in rows if "key" in r}
        return [r for r in latest.values() if not r.get("error")]

    def _rewrite_csv(self) -> None:
        with self.csv.open("w", newline="", encoding="utf-8") as fh:
            writer = csv.DictWriter(fh, self.columns, extrasaction="ignore")
            writer.writeheader()
            for r in self.rows:
                writer.writerow(_csv_cells(r))
        # The JSONL is rewritten too, so a torn last line from a kill is gone on resume.
        with self.jsonl.open("w", encoding="utf-8") as fh:
            for r in self.rows:
                fh.write(json.dumps(r) + "\n")

    @property
    def done_keys(self) -> set[str]:
        return {r["key"] for r in self.rows if not r.get("error")}

    def add(self, row: dict[str, Any]) -> None:
        with self.jsonl.open("a", encoding="utf-8") as fh:
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        with self.csv.open("a", newline="", encoding="utf-8") as fh:
            csv.DictWriter(fh, self.columns, extrasaction="ignore").writerow(_csv_cells(row))
        self.rows.append(row)


def _csv_cells(row: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in row.items():
        if isinstance(v, dict):
            out[k] = json.dumps(v, sort_keys=True)
        elif v is None:
            out[k] = ""
        else:
            out[k] = v
    return out


# Runners -------------------------------------------------------------------------------

OnResult = Callable[[dict[str, Any]], None]


def warm_up(base_json: dict[str, Any]) -> None:
    """Load the planner's compiled kernels in this process (a 0.5 s run), so that forked
    workers inherit them instead of each loading the numba cache again."""
    types = {a["type"] for a in base_json["agents"]}
    both_layers = "drone" in types and bool(types & set(scenario_mod.GROUND_TYPES))
    row = execute_run(base_json, RunSpec((), "two-layer" if both_layers else "ground-only", 0.5))
    if row["error"]:
        raise SweepError(f"sweep: the base scenario does not run: {row['error']}")


def run_local(
    base_json: dict[str, Any],
    specs: Sequence[RunSpec],
    on_result: OnResult,
    workers: int,
    on_start: Callable[[], None] | None = None,
) -> None:
    """Run specs on local processes (workers <= 1: in this process), results as they end.

    `on_start` is called once the workers exist: start threads (a progress bar) there, not
    before, because the workers are forks of this process, and a fork taken while another
    thread holds a lock can leave that lock held forever in the child.
    """
    if workers <= 1:
        if on_start is not None:
            on_start()
        for spec in specs:
            on_result(execute_run(base_json, spec))
        return
    warm_up(base_json)
    context = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        # With fork, the pool starts every worker at the first submit, before its own thread.
        pending = {pool.submit(execute_run, base_json, s) for s in specs}
        if on_start is not None:
            on_start()
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    on_result(fut.result())
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise


# Connecting to a scheduler: every wait is short, so a wrong address fails in seconds.
DASK_CONNECT_TIMEOUT_S = 3.0  # TCP connect, and again for the scheduler's first bytes
DASK_CLIENT_TIMEOUT_S = 5.0  # the Client's own connect and handshake
# A scheduler's handshake is a small msgpack dict (58 bytes with distributed 2026.11).
# Dask's own reader allocates whatever length the first 8 bytes announce, so another
# service on the port (an SSH or HTTP banner read as a length) must be turned away first.
DASK_HANDSHAKE_MAX_BYTES = 64 * 1024


def _scheduler_host_port(address: str) -> tuple[str, str, int]:
    """(scheme, host, port) of a scheduler address; SweepError naming it when malformed."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, location = parse_address(address, strict=False)
        host, port = parse_host_port(location)
    except (ValueError, TypeError) as exc:
        raise SweepError(
            f"--dask {address}: not a scheduler address ({exc}); expected tcp://HOST:PORT"
        ) from None
    if not 0 < int(port) < 65536:
        raise SweepError(f"--dask {address}: port {port} is out of range (1-65535)")
    return scheme, host, int(port)


def _recv_exactly(sock: socket.socket, n: int, deadline: float) -> bytes:
    """n bytes, or TimeoutError once `deadline` (time.monotonic) passes: a peer that drips
    one byte at a time cannot stretch the wait."""
    data = b""
    while len(data) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError
        sock.settimeout(left)
        chunk = sock.recv(n - len(data))
        if not chunk:
            raise ConnectionResetError("closed before the handshake")
        data += chunk
    return data


def _probe_scheduler(address: str) -> None:
    """Fail fast and cheaply, before the Client tries, on an address with no scheduler.

    A refused or silent port, or a service that is not Dask, is a one-line SweepError
    within a few seconds. Over plain TCP the scheduler speaks first (its handshake), so
    its first frame is read and its announced size checked.
    """
    scheme, host, port = _scheduler_host_port(address)
    if scheme not in ("tcp", "tls", "ws", "wss"):
        return  # in-process or RDMA transports: nothing to probe over a socket
    try:
        sock = socket.create_connection((host, port), timeout=DASK_CONNECT_TIMEOUT_S)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise SweepError(f"--dask {address}: cannot reach the scheduler ({reason})") from None
    with sock:
        if scheme != "tcp":
            return  # TLS and websockets wrap the handshake; the Client's timeout covers them
        not_dask = f"--dask {address}: no Dask scheduler answers there"
        deadline = time.monotonic() + DASK_CONNECT_TIMEOUT_S
        try:
            (size,) = struct.unpack("Q", _recv_exactly(sock, 8, deadline))
            if not 8 <= size <= DASK_HANDSHAKE_MAX_BYTES:
                raise SweepError(f"{not_dask} (its first frame announces {size} bytes)")
            missing = _missing_frame_bytes(_recv_exactly(sock, size, deadline))
        except TimeoutError:
            raise SweepError(
                f"{not_dask} (nothing heard within {DASK_CONNECT_TIMEOUT_S:g} s)"
            ) from None
        except OSError as exc:
            reason = exc.strerror or str(exc) or type(exc).__name__
            raise SweepError(f"{not_dask} ({reason})") from None
        if missing is None or missing > DASK_HANDSHAKE_MAX_BYTES:
            raise SweepError(f"{not_dask} (its first frame is not a Dask handshake)")


def _missing_frame_bytes(frame: bytes) -> int | None:
    """Bytes the Dask reader would allocate after this first frame; None if unreadable."""
    try:
        from distributed.protocol.utils import unpack_frames
    except ImportError:
        return 0  # a layout this check does not know: leave the judgement to the Client
    try:
        _, missing = unpack_frames(frame, partial=True)
    except (struct.error, AssertionError, ValueError, MemoryError, OverflowError):
        return None
    return int(sum(missing))


def connect_dask(address: str) -> Any:
    """A `distributed.Client` of the scheduler at `address`; SweepError if it is not there.

    Called before the sweep writes anything, so that a cluster that is not there leaves no
    trace in --out. The caller closes the client.
    """
    try:
        from distributed import Client
    except ImportError:
        raise SweepError("--dask: dask.distributed is not installed (pip install "
                         "'hazmat-gcs[dask]')") from None
    _probe_scheduler(address)
    try:
        return Client(address, timeout=DASK_CLIENT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise SweepError(f"--dask {address}: cannot reach the scheduler ({reason})") from None


def run_dask(
    base_json: dict[str, Any],
    specs: Sequence[RunSpec],
    on_result: OnResult,
    client: Any,
) -> None:
    """Run specs on the Dask cluster of `client` (from connect_dask), results as they end."""
    from distributed import as_completed

    futures = [
        client.submit(execute_run, base_json, s, key=f"sweep-{s.key}", pure=False)
        for s in specs
    ]
    for fut in as_completed(futures):
        on_result(fut.result())


# Summaries -----------------------------------------------------------------------------


def markdown_table(rows: Sequence[dict[str, Any]], param_names: Sequence[str]) -> str:
    """Every run as one markdown row: parameters, strategy and the headline metrics."""
    head = [*param_names, "strategy", "t 50 % (s)", "t 18.5 % (s)", "final loss", "drop (s)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def sort_key(r: dict[str, Any]) -> tuple:
        return (*(_sortable(r.get(p)) for p in param_names), ALL_STRATEGIES.index(r["strategy"]))

    def cell(v: Any, fmt: str) -> str:
        return "n/r" if v is None else format(v, fmt)

    for r in sorted(rows, key=sort_key):
        if r.get("error"):
            metrics = ["failed: " + r["error"][:60], "", "", ""]
        else:
            metrics = [
                cell(r.get("time_to_50_s"), ".1f"),
                cell(r.get("time_to_18_5_s"), ".1f"),
                cell(r.get("final_loss"), ".3f"),
                cell(r.get("drop_time_s"), ".1f") if r.get("drop_time_s") is not None else "-",
            ]
        lines.append("| " + " | ".join([*(str(r.get(p)) for p in param_names),
                                         r["strategy"], *metrics]) + " |")
    lines.append("")
    lines.append("n/r: the threshold was not reached within the run's t_final.")
    return "\n".join(lines) + "\n"


def _sortable(label: Any) -> tuple:
    """Sort parameter labels numerically where they are numbers ("10" after "5")."""
    text = str(label)
    try:
        return tuple(float(p) for p in text.split("x"))
    except ValueError:
        return (math.inf, text)

