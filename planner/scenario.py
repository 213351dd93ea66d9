"""Scenario files: load, validate, and describe one incident.

A scenario is the single source of truth shared by the offline planner, the simulated
vehicles and the live GCS. Validation errors are raised as `ScenarioError` with one line
naming the file, the field, the value and what was expected, so every CLI can print it and
exit 2 without a traceback.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

AgentType = Literal["drone", "ground_robot", "firefighter", "dropped_sensor"]
GROUND_TYPES: tuple[str, ...] = ("ground_robot", "firefighter", "dropped_sensor")

# The paper's firefighters walk at 1-2 m/s in protective suits.
FIREFIGHTER_SPEED_RANGE = (1.0, 2.0)

Point = tuple[float, float]
PositiveFloat = Annotated[float, Field(gt=0)]
Identifier = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")]  # one Zenoh key chunk

# Sanity limits: beyond them a value is a typo, and it would hang or exhaust the planner.
MAX_SPEED_MPS = 100.0
MAX_GAIN = 100.0
MAX_T_FINAL_S = 86_400.0
MAX_REGION_SIDE_M = 100_000.0


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message is one line meant for the user."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Origin(_Model):
    """Geodetic origin of the local ENU frame (WGS84)."""

    lat: Annotated[float, Field(ge=-90, le=90)]
    lon: Annotated[float, Field(ge=-180, le=180)]
    alt_m: float = 0.0


class Region(_Model):
    """The rectangle Q = [xmin, xmax] x [ymin, ymax] in ENU metres."""

    xmin: float
    xmax: float
    ymin: float
    ymax: float

    @model_validator(mode="after")
    def _ordered(self) -> Region:
        if not self.xmin < self.xmax:
            raise ValueError(f"xmin ({self.xmin}) must be below xmax ({self.xmax})")
        if not self.ymin < self.ymax:
            raise ValueError(f"ymin ({self.ymin}) must be below ymax ({self.ymax})")
        if max(self.xmax - self.xmin, self.ymax - self.ymin) > MAX_REGION_SIDE_M:
            raise ValueError(f"a side longer than {MAX_REGION_SIDE_M:g} m is not a local frame")
        return self

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return (self.xmin, self.xmax, self.ymin, self.ymax)

    def contains(self, p: Point) -> bool:
        return self.xmin <= p[0] <= self.xmax and self.ymin <= p[1] <= self.ymax


class Wind(_Model):
    """Logistic wind term 1 / (1 + exp(-k (y - y0))): wind blows from -y toward +y."""

    k: PositiveFloat = 0.1
    y0: float = 20.0


class Importance(_Model):
    """Importance function phi over Q (normalised to integrate to 1 by planner.importance).

    kind `plume`: Gaussian plume (times the wind term when `wind` is given) + attraction
    (when `attraction`) + offset, the paper's composite function.
    kind `gaussian`: the plain Gaussian of the paper's velocity-limit experiments.
    """

    kind: Literal["plume", "gaussian"] = "plume"
    spill: Point
    sigma_x: PositiveFloat
    sigma_y: PositiveFloat
    wind: Wind | None = None
    attraction: bool = True
    offset: Annotated[float, Field(ge=0)] = 1e-12
    # False: the paper's plain sum. True: plume and attraction each integrate to 1 over Q
    # before they are added (see planner.importance).
    normalise_terms: bool = False


class Control(_Model):
    """Control law and run horizon (paper sections 3.3, 4.6, 7.2)."""

    gain: Annotated[float, Field(gt=0, le=MAX_GAIN)] = 1.0
    deadband_m: Annotated[float, Field(ge=0)] = 0.02
    t_final_s: Annotated[float, Field(gt=0, le=MAX_T_FINAL_S)] = 600.0
    drop_tolerance_m: PositiveFloat = 0.1


class Payload(_Model):
    """The sensor robot a drone carries and drops; it joins the ground layer."""

    id: Identifier | None = None
    speed_mps: Annotated[float, Field(gt=0, le=MAX_SPEED_MPS)] = 1.25
    gain: Annotated[float, Field(gt=0, le=MAX_GAIN)] | None = None


class Agent(_Model):
    id: Identifier
    type: AgentType
    speed_mps: Annotated[float, Field(gt=0, le=MAX_SPEED_MPS)]
    gain: Annotated[float, Field(gt=0, le=MAX_GAIN)] | None = None
    start: Point | None = None
    # Drones only.
    sysid: Annotated[int, Field(ge=1, le=254)] | None = None
    altitude_m: Annotated[float, Field(gt=0, le=500)] = 30.0
    payload: Payload | None = None

    @model_validator(mode="after")
    def _type_rules(self) -> Agent:
        if self.type != "drone":
            if self.sysid is not None:
                raise ValueError(f"sysid is only for drones, not a {self.type}")
            if self.payload is not None:
                raise ValueError(f"payload is only for drones, not a {self.type}")
        if self.type == "firefighter":
            lo, hi = FIREFIGHTER_SPEED_RANGE
            if not lo <= self.speed_mps <= hi:
                raise ValueError(
                    f"speed_mps = {self.speed_mps}: a firefighter on foot moves {lo}-{hi} m/s"
                )
        return self


class Flight(_Model):
    """Kinematics shared by the simulated drones and the uploaded missions."""

    climb_mps: PositiveFloat = 2.5
    descent_mps: PositiveFloat = 1.5
    accel_mps2: PositiveFloat = 5.0
    acceptance_radius_m: PositiveFloat = 0.5
    hold_s: Annotated[float, Field(ge=0)] = 1.0
    # A release farther than this from its planned point is not believed (gcs drop checks).
    release_radius_m: PositiveFloat = 25.0


class Ground(_Model):
    """Zenoh ground-robot settings."""

    pose_rate_hz: Annotated[float, Field(gt=0, le=100)] = 5.0
    replan_period_s: Annotated[float, Field(gt=0, le=10)] = 0.2


class Scenario(_Model):
    name: str
    incident: Annotated[str, Field(pattern=r"^[a-z0-9_-]{1,64}$")]
    description: str = ""
    origin: Origin
    region: Region
    importance: Importance
    control: Control = Control()
    staging: Point
    agents: Annotated[list[Agent], Field(min_length=1)]
    flight: Flight = Flight()
    ground: Ground = Ground()

    @field_validator("agents")
    @classmethod
    def _unique_ids(cls, agents: list[Agent]) -> list[Agent]:
        # Payload sensors become ground robots with their own Zenoh keys: their ids share
        # the agents' name space.
        seen: set[str] = set()
        for i, a in enumerate(agents):
            names = [a.id]
            if a.type == "drone":
                names.append(a.payload.id if a.payload and a.payload.id else f"{a.id}-sensor")
            for name in names:
                if name in seen:
                    what = "agent" if name == a.id else f"agents[{i}] payload"
                    raise ValueError(f"{what} id {name!r} is used twice (agents and their "
                                     "payload sensors share one name space)")
                seen.add(name)
        return agents

    @model_validator(mode="after")
    def _inside_region(self) -> Scenario:
        r = self.region
        if not r.contains(self.staging):
            raise ValueError(f"staging {list(self.staging)} lies outside the region {r.bounds}")
        if not r.contains(self.importance.spill):
            spill = list(self.importance.spill)
            raise ValueError(f"importance.spill {spill} lies outside {r.bounds}")
        for a in self.agents:
            if a.start is not None and not r.contains(a.start):
                raise ValueError(f"agent {a.id!r} start {list(a.start)} lies outside {r.bounds}")
        sysids = [s for s in (d.sysid for d in self.drones) if s is not None]
        if len(sysids) != len(set(sysids)):
            raise ValueError(f"drone sysids {sysids} are not unique")
        return self

    # Derived views -------------------------------------------------------------------
    @property
    def drones(self) -> list[Agent]:
        return [a for a in self.agents if a.type == "drone"]

    @property
    def ground_agents(self) -> list[Agent]:
        return [a for a in self.agents if a.type in GROUND_TYPES]

    def start_of(self, agent: Agent) -> Point:
        return agent.start if agent.start is not None else self.staging

    def gain_of(self, agent: Agent) -> float:
        return agent.gain if agent.gain is not None else self.control.gain

    def sysid_of(self, drone: Agent) -> int:
        """Scenario sysid, else i+1 in drone order (as ArduPilot SITL instance i)."""
        if drone.sysid is not None:
            return drone.sysid
        return self.drones.index(drone) + 1

    def payload_of(self, drone: Agent) -> Payload:
        return drone.payload if drone.payload is not None else Payload()

    def payload_id(self, drone: Agent) -> str:
        p = self.payload_of(drone)
        return p.id if p.id is not None else f"{drone.id}-sensor"


# Loading -------------------------------------------------------------------------------

def _field_path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", str(part)):
            out += ("." if out else "") + str(part)
        # pydantic adds the names of union members / validators; they mean nothing to users.
    return out or "(top level)"


def _describe(err: dict[str, Any]) -> str:
    path = _field_path(tuple(err.get("loc", ())))
    msg = str(err.get("msg", "invalid"))
    msg = msg.removeprefix("Value error, ")
    if err.get("type") == "missing":
        return f"{path}: missing (required field)"
    if err.get("type") == "extra_forbidden":
        return f"{path}: unknown field"
    value = err.get("input")
    if isinstance(value, dict):
        shown = "{...}"
    elif isinstance(value, list) and len(json.dumps(value, default=str)) > 60:
        shown = "[...]"
    else:
        shown = json.dumps(value, default=str)
    if len(shown) > 60:
        shown = shown[:57] + "..."
    return f"{path} = {shown}: {msg}"


def from_dict(data: Any, source: str = "<scenario>") -> Scenario:
    """Validate a parsed mapping; raise ScenarioError with one line naming the field."""
    if not isinstance(data, dict):
        got = type(data).__name__
        raise ScenarioError(f"{source}: expected a mapping at the top level, got {got}")
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        more = len(exc.errors()) - 1
        tail = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
        raise ScenarioError(f"{source}: {_describe(first)}{tail}") from None


def read_mapping(path: str | Path) -> Any:
    """Parse a YAML or JSON file into Python objects; ScenarioError on I/O or syntax errors."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{p}: cannot read: {exc}") from None
    try:
        return yaml.safe_load(text)  # YAML is a superset of JSON
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise ScenarioError(f"{p}: not valid YAML{where}: {problem}") from None


def load(path: str | Path) -> Scenario:
    """Load and validate a scenario file (YAML or JSON)."""
    return from_dict(read_mapping(path), str(path))
