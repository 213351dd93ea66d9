"""Reader of the paper's JSON experiment format (`{"all_experiments": {name: {...}}}`).

Each experiment is mapped onto a validated `planner.scenario.Scenario` so the paper's users
can run their existing files through the same planner. What the format does not say is
filled in with stated assumptions (docs/results.md, "Paper JSON format"):

- importance: the plain Gaussian (`kind: gaussian`) at (mu_x, mu_y) with sigma_x, sigma_y,
  unless the experiment carries wind (`wind_k`, `wind_y0`) or `attraction` fields, in which
  case it is the composite plume; `offset` is optional (default 1e-12).
- agents: `agent_type` "ground" -> ground_robot, "drone" -> drone (the project's own type
  names are accepted too); ids are `drone-1`, `ugv-1`, ... in file order.
- a drone's dropped sensor moves at `vel_dropped` when given, else at the slowest ground
  agent's speed (the paper: S_dropped ~ S_ground), else at the payload default.
- gain `K` (default 1), drop tolerance `drop_tolerance` (default 0.1 m).
- origin: the geodetic origin of configs/sarasota.yaml (the planner itself never needs it).
- `timesteps` and `function_to_run` are accepted and not used: the planner samples its
  record far more finely than the paper's output grid, and the strategy is chosen on the
  command line. Other unknown keys are ignored.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from planner.scenario import Payload, Scenario, ScenarioError, from_dict

DEFAULT_ORIGIN = {"lat": 27.3380, "lon": -82.5280, "alt_m": 5.0}
TYPE_NAMES = {
    "ground": "ground_robot",
    "drone": "drone",
    "ground_robot": "ground_robot",
    "firefighter": "firefighter",
    "dropped_sensor": "dropped_sensor",
}
TYPE_PREFIX = {"drone": "drone", "ground_robot": "ugv", "firefighter": "ff",
               "dropped_sensor": "sensor"}


@dataclass(frozen=True)
class Experiment:
    name: str
    scenario: Scenario
    function_to_run: str | None


def is_paper_format(data: Any) -> bool:
    return isinstance(data, dict) and "all_experiments" in data


class _Fields:
    """Typed access to one experiment's fields, raising one-line errors that name them."""

    def __init__(self, source: str, name: str, raw: dict[str, Any]) -> None:
        self.source, self.name, self.raw = source, name, raw

    def fail(self, field: str, value: Any, expected: str) -> ScenarioError:
        shown = repr(value)
        if len(shown) > 60:
            shown = shown[:57] + "..."
        where = f"all_experiments.{self.name}.{field}"
        return ScenarioError(f"{self.source}: {where} = {shown}: expected {expected}")

    def missing(self, field: str) -> ScenarioError:
        return ScenarioError(
            f"{self.source}: all_experiments.{self.name}.{field}: missing (required field)"
        )

    def number(self, field: str, *, positive: bool = False, default: float | None = None,
               index: int | None = None, value: Any = None) -> float:
        label = field if index is None else f"{field}[{index}]"
        if value is None:
            if field not in self.raw:
                if default is None:
                    raise self.missing(field)
                return default
            value = self.raw[field]
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not ok or not math.isfinite(value):
            raise self.fail(label, value, "a finite number")
        if positive and not value > 0:
            raise self.fail(label, value, "a number > 0")
        return float(value)

    def array(self, field: str) -> list[Any]:
        if field not in self.raw:
            raise self.missing(field)
        value = self.raw[field]
        if not isinstance(value, list) or not value:
            raise self.fail(field, value, "a non-empty list")
        return value


def _experiment_to_dict(f: _Fields) -> dict[str, Any]:
    bounds_raw = f.array("boundaries")
    if len(bounds_raw) != 4:
        raise f.fail("boundaries", bounds_raw, "[xmin, xmax, ymin, ymax]")
    xmin, xmax, ymin, ymax = (
        f.number("boundaries", index=i, value=v) for i, v in enumerate(bounds_raw)
    )
    if not (xmin < xmax and ymin < ymax):
        raise f.fail("boundaries", bounds_raw, "xmin < xmax and ymin < ymax")

    def inside(field: str, p: tuple[float, float]) -> None:
        if not (xmin <= p[0] <= xmax and ymin <= p[1] <= ymax):
            raise f.fail(field, list(p), f"a point inside boundaries {bounds_raw}")

    mu = (f.number("mu_x"), f.number("mu_y"))
    inside("mu_x/mu_y", mu)
    importance: dict[str, Any] = {
        "kind": "gaussian",
        "spill": list(mu),
        "sigma_x": f.number("sigma_x", positive=True),
        "sigma_y": f.number("sigma_y", positive=True),
        "attraction": False,
        "offset": f.number("offset", default=1e-12),
    }
    if importance["offset"] < 0:
        raise f.fail("offset", f.raw["offset"], "a number >= 0")
    if "wind_k" in f.raw or "wind_y0" in f.raw:
        importance["kind"] = "plume"
        importance["wind"] = {
            "k": f.number("wind_k", positive=True, default=0.1),
            "y0": f.number("wind_y0", default=20.0),
        }
    if "attraction" in f.raw:
        if not isinstance(f.raw["attraction"], bool):
            raise f.fail("attraction", f.raw["attraction"], "true or false")
        importance["kind"] = "plume"
        importance["attraction"] = f.raw["attraction"]

    positions = f.array("x_i")
    types = f.array("agent_type")
    speeds = f.array("vel_max")
    if not (len(positions) == len(types) == len(speeds)):
        raise f.fail(
            "x_i/agent_type/vel_max",
            [len(positions), len(types), len(speeds)],
            "three lists of the same length",
        )
    agents: list[dict[str, Any]] = []
    counts: dict[str, int] = {}
    for i, (p, kind, v) in enumerate(zip(positions, types, speeds, strict=True)):
        if not (isinstance(p, list) and len(p) == 2):
            raise f.fail(f"x_i[{i}]", p, "a point [x, y]")
        point = (f.number("x_i", index=i, value=p[0]), f.number("x_i", index=i, value=p[1]))
        inside(f"x_i[{i}]", point)
        if kind not in TYPE_NAMES:
            raise f.fail(f"agent_type[{i}]", kind, f"one of {sorted(TYPE_NAMES)}")
        agent_type = TYPE_NAMES[kind]
        counts[agent_type] = counts.get(agent_type, 0) + 1
        agents.append({
            "id": f"{TYPE_PREFIX[agent_type]}-{counts[agent_type]}",
            "type": agent_type,
            "speed_mps": f.number("vel_max", index=i, value=v, positive=True),
            "start": list(point),
        })
    ground_speeds = [a["speed_mps"] for a in agents if a["type"] != "drone"]
    fallback = min(ground_speeds) if ground_speeds else Payload().speed_mps
    dropped_speed = f.number("vel_dropped", positive=True, default=fallback)
    for a in agents:
        if a["type"] == "drone":
            a["payload"] = {"id": f"{a['id']}-sensor", "speed_mps": dropped_speed}

    label = str(f.raw.get("scenario_name") or f.name)
    slug = re.sub(r"[^a-z0-9_-]+", "-", f.name.lower()).strip("-")[:64] or "experiment"
    return {
        "name": label,
        "incident": slug,
        "description": f"experiment {f.name!r} of a paper-format file",
        "origin": DEFAULT_ORIGIN,
        "region": {"xmin": xmin, "xmax": xmax, "ymin": ymin, "ymax": ymax},
        "importance": importance,
        "control": {
            "gain": f.number("K", positive=True, default=1.0),
            "deadband_m": f.number("deadband_distance", default=0.02),
            "t_final_s": f.number("t_final", positive=True),
            "drop_tolerance_m": f.number("drop_tolerance", positive=True, default=0.1),
        },
        "staging": list(agents[0]["start"]),
        "agents": agents,
    }


def from_data(data: Any, source: str = "<paper json>") -> list[Experiment]:
    """Every experiment of a parsed paper-format file, in file order."""
    if not is_paper_format(data):
        raise ScenarioError(f"{source}: all_experiments: missing (required field)")
    experiments = data["all_experiments"]
    if not isinstance(experiments, dict) or not experiments:
        raise ScenarioError(
            f"{source}: all_experiments: expected a non-empty mapping of experiment name -> "
            "experiment"
        )
    out: list[Experiment] = []
    for name, raw in experiments.items():
        if not isinstance(raw, dict):
            shown = type(raw).__name__
            raise ScenarioError(
                f"{source}: all_experiments.{name}: expected a mapping of fields, got {shown}"
            )
        fields = _Fields(source, str(name), raw)
        scenario = from_dict(_experiment_to_dict(fields), f"{source} (experiment {name})")
        fn = raw.get("function_to_run")
        out.append(Experiment(str(name), scenario, fn if isinstance(fn, str) else None))
    return out


def load(path: str | Path) -> list[Experiment]:
    from planner.scenario import read_mapping

    return from_data(read_mapping(path), str(path))
