"""Scenario files: load, validate, and describe one incident.

A scenario is the single source of truth shared by the offline planner, the simulated
vehicles and the live GCS. Validation errors are raised as `ScenarioError` with one line
naming the file, the field, the value and what was expected, so every CLI can print it and
exit 2 without a traceback.

A scenario file is untrusted input, so the loader has limits (all checked before any
arithmetic on the values): a regular file (not a FIFO or device) of at most
MAX_FILE_BYTES (1 MiB); no YAML aliases (a scenario never needs them, and their expansion
is the "billion laughs"); nesting at most MAX_DEPTH (32) deep; integers of at most
MAX_INT_DIGITS (18) digits; at most MAX_AGENTS (4000) agents; and every number inside the
range of its field (see the Field bounds below and the README's scenario section).
"""

from __future__ import annotations

import difflib
import json
import os
import re
import stat
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, get_args

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    field_validator,
    model_validator,
)

if TYPE_CHECKING:
    from planner.airspace import Zone

AgentType = Literal["drone", "ground_robot", "firefighter", "dropped_sensor"]
GROUND_TYPES: tuple[str, ...] = ("ground_robot", "firefighter", "dropped_sensor")

# The paper's firefighters walk at 1-2 m/s in protective suits.
FIREFIGHTER_SPEED_RANGE = (1.0, 2.0)


# Sanity limits: beyond them a value is a typo, and it would hang or exhaust the planner.
MAX_SPEED_MPS = 100.0
MAX_GAIN = 100.0
MAX_T_FINAL_S = 86_400.0
MAX_REGION_SIDE_M = 100_000.0
MAX_COORD_M = 1_000_000.0  # ENU coordinates: a local frame, not the solar system
MAX_ALT_M = 10_000.0  # origin.alt_m: above Everest is not a ground incident
MIN_ALT_M = -500.0  # the Dead Sea shore is -430 m
MAX_WIND_K = 100.0  # 1/m: a wind front 1 cm wide is already a step
MAX_WIND_SPEED_MPS = 60.0  # above a category-4 hurricane nobody flies
MAX_RATE_GPS = 1e6  # a tonne per second
DEFAULT_RATE_GPS = 100.0
DEFAULT_HEIGHT_M = 1.0  # a release from a railcar's valve, about a metre up
MAX_SOURCES = 16
MIN_SIGMA_M = 1e-3
MAX_RATE_MPS = 50.0  # climb / descent
MAX_ACCEL_MPS2 = 100.0
MAX_DISTANCE_M = 10_000.0  # deadband, tolerance, acceptance radius
MAX_HOLD_S = 3600.0
MAX_FLIGHT_ALT_M = 500.0  # above home: no HazMat sortie flies higher
MAX_STAGGER_S = 600.0
MAX_AGENTS = 4000  # a fleet: 250 drones and 2,000 robots fit, with room
MAX_FILE_BYTES = 1 << 20
MAX_DEPTH = 32
MAX_INT_DIGITS = 18
MAX_TEXT = 10_000  # name and description characters
MAX_NO_FLY_ZONES = 32
MAX_ZONE_VERTICES = 100  # AC_Fence stores a few hundred fence points in all
MAX_PAYLOAD_KG = 50.0  # a sensor robot a multicopter can carry
MAX_DRAG_AREA_M2 = 10.0  # a drag area larger than a parachute's is a typo
PLACE_MAX_WIND_MPS = 12.0  # a hovering place holds its point in a strong breeze
RELEASE_MAX_WIND_MPS = 8.0  # above it a free fall's drift is too uncertain to offset
PLACE_HEIGHT_MARGIN_M = 3.0  # a place releases near the ground: this much above the plan
RELEASE_HEIGHT_MARGIN_M = 5.0  # a release at altitude: this much above the flight altitude

Coord = Annotated[float, Field(ge=-MAX_COORD_M, le=MAX_COORD_M)]
Point = tuple[Coord, Coord]
Distance = Annotated[float, Field(gt=0, le=MAX_DISTANCE_M)]
Identifier = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")]  # one Zenoh key chunk


class ScenarioError(ValueError):
    """A scenario that cannot be used; the message is one line meant for the user."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Origin(_Model):
    """Geodetic origin of the local ENU frame (WGS84)."""

    lat: Annotated[float, Field(ge=-90, le=90)]
    lon: Annotated[float, Field(ge=-180, le=180)]
    alt_m: Annotated[float, Field(ge=MIN_ALT_M, le=MAX_ALT_M)] = 0.0


class Region(_Model):
    """The rectangle Q = [xmin, xmax] x [ymin, ymax] in ENU metres."""

    xmin: Coord
    xmax: Coord
    ymin: Coord
    ymax: Coord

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
    """The wind, in one of two forms.

    Paper form (`k`, `y0`): the logistic wind term 1 / (1 + exp(-k (y - y0))), wind from -y
    toward +y (from the south), y0 an absolute north coordinate.
    Responders' form (`from_deg`, `speed_mps`): the direction the wind blows FROM, degrees
    clockwise from true north (meteorological: 240 = from the south-west, blowing toward
    060); the plume lies downwind of each source, its logistic front `front_upwind_m` metres
    upwind of the source with steepness `k`. `speed_mps` scales the concentration readings
    (ppm ~ rate / speed); phi is normalised, so it does not change phi's shape.
    """

    k: Annotated[float, Field(gt=0, le=MAX_WIND_K)] = 0.1
    y0: Coord = 20.0
    from_deg: Annotated[float, Field(ge=0, le=360)] | None = None
    speed_mps: Annotated[float, Field(gt=0, le=MAX_WIND_SPEED_MPS)] = 3.0
    front_upwind_m: Annotated[float, Field(ge=-MAX_DISTANCE_M, le=MAX_DISTANCE_M)] = 10.0

    @model_validator(mode="after")
    def _one_form(self) -> Wind:
        # (y0 at its default passes: a dumped and reloaded scenario carries every field)
        if self.from_deg is not None and self.y0 != Wind.model_fields["y0"].default:
            raise ValueError("y0 is the paper's south-wind form; with from_deg give "
                             "front_upwind_m (the front's distance upwind of the source)")
        return self


class Source(_Model):
    """One release: where it is (ENU metres), how much it releases (grams per second:
    `rate_gps`, or `rate_g_s` as the gaussian_plume kind writes it; the same number) and,
    for the Gaussian dispersion model, its height above the ground (`height_m`, > 0: the
    ground-level concentration of a release at exactly 0 m has no finite integral)."""

    position: Point
    rate_gps: Annotated[float, Field(gt=0, le=MAX_RATE_GPS)] = DEFAULT_RATE_GPS
    height_m: Annotated[float, Field(gt=0, le=MAX_FLIGHT_ALT_M)] = DEFAULT_HEIGHT_M

    @model_validator(mode="before")
    @classmethod
    def _rate_g_s(cls, data: Any) -> Any:
        if isinstance(data, dict) and "rate_g_s" in data:
            data = dict(data)
            rate = data.pop("rate_g_s")
            if "rate_gps" in data and data["rate_gps"] != rate:
                raise ValueError("rate_g_s and rate_gps are one number: give one of them")
            data["rate_gps"] = rate
        return data

    @property
    def rate_g_s(self) -> float:
        return self.rate_gps


class Insolation(_Model):
    """Pasquill's conditions: the day's insolation or the night's cloud (with the wind's
    speed at 10 m they give the class, planner.dispersion.stability_class)."""

    insolation: Literal["strong", "moderate", "slight", "night_clear", "night_cloudy"]


StabilityField = Annotated[
    Annotated[Literal["A", "B", "C", "D", "E", "F"], Tag("class-letter")]
    | Annotated[Insolation, Tag("pasquill-table")],
    Discriminator(lambda v: "pasquill-table" if isinstance(v, dict | Insolation)
                  else "class-letter")]


class Atmosphere(_Model):
    """The Gaussian dispersion model's atmosphere: the Pasquill-Gifford stability class A-F
    (or {insolation: ...} for Pasquill's table) and the terrain of Briggs' sigmas, `rural`
    (open country) or `urban`, or the ground's `roughness_m` (urban above 0.20 m, as ALOHA);
    neither: rural."""

    stability: StabilityField = "D"
    terrain: Literal["rural", "urban"] | None = None
    roughness_m: Annotated[float, Field(gt=0, le=10)] | None = None

    @model_validator(mode="after")
    def _one_terrain(self) -> Atmosphere:
        if self.terrain is not None and self.roughness_m is not None:
            raise ValueError("give terrain or roughness_m, not both")
        return self


class Chemical(_Model):
    """What is released: its name, molar mass (g/mol: mg/m3 <-> ppm at 25 degC, 1 atm) and
    its levels of concern in ppm, any names (e.g. AEGL-3 / AEGL-2 / AEGL-1, ERPG, PAC)."""

    name: Annotated[str, Field(min_length=1, max_length=200)]
    molar_mass_g_mol: Annotated[float, Field(gt=0, le=10_000)]
    levels_ppm: Annotated[dict[Annotated[str, Field(min_length=1, max_length=64)],
                               Annotated[float, Field(gt=0, le=1e6)]],
                          Field(max_length=16)] = {}


class Weights(_Model):
    """Multipliers of phi's three terms before it is normalised (1, 1, 1: the paper)."""

    plume: Annotated[float, Field(ge=0, le=1e6)] = 1.0
    attraction: Annotated[float, Field(ge=0, le=1e6)] = 1.0
    offset: Annotated[float, Field(ge=0, le=1e6)] = 1.0


ImportanceKind = Literal["plume", "gaussian", "gaussian_plume"]


class Importance(_Model):
    """Importance function phi over Q (normalised to integrate to 1 by planner.importance).

    kind `plume`: Gaussian plume (times the wind term when `wind` is given) + attraction
    (when `attraction`) + offset, the paper's composite function.
    kind `gaussian`: the plain Gaussian of the paper's velocity-limit experiments.
    kind `gaussian_plume`: the responders' dispersion model (planner.dispersion): the
    ground-level concentration of `sources` (rate_g_s, height_m) in the `wind` (from_deg,
    speed_mps) and the `atmosphere` (stability, terrain), normalised to integrate to 1 over
    Q, + the attraction (also integrating to 1) + offset, each times its `weights`.
    sigma_x / sigma_y are not used by it (they default to 1).
    """

    kind: ImportanceKind = "plume"
    spill: Point
    sigma_x: Annotated[float, Field(ge=MIN_SIGMA_M, le=MAX_COORD_M)]
    sigma_y: Annotated[float, Field(ge=MIN_SIGMA_M, le=MAX_COORD_M)]
    wind: Wind | None = None
    attraction: bool = True
    offset: Annotated[float, Field(ge=0, le=1e6)] = 1e-12
    # False: the paper's plain sum. True: plume and attraction each integrate to 1 over Q
    # before they are added (see planner.importance).
    normalise_terms: bool = False
    # One or more releases; absent: one source at `spill`. `spill` (the attraction's centre)
    # defaults to the first source's position.
    sources: Annotated[list[Source], Field(min_length=1, max_length=MAX_SOURCES)] | None = None
    weights: Weights = Weights()
    atmosphere: Atmosphere | None = None  # kind gaussian_plume (default: class D, rural)

    @model_validator(mode="before")
    @classmethod
    def _spill_from_sources(cls, data: Any) -> Any:
        if isinstance(data, dict) and "spill" not in data and isinstance(
                data.get("sources"), list) and data["sources"]:
            first = data["sources"][0]
            if isinstance(first, dict) and "position" in first:
                data = {**data, "spill": first["position"]}
        if isinstance(data, dict) and data.get("kind") == "gaussian_plume":
            data = {"sigma_x": 1.0, "sigma_y": 1.0, **data}
        return data

    @model_validator(mode="after")
    def _dispersion_needs(self) -> Importance:
        if self.kind == "gaussian_plume":
            if self.wind is None or self.wind.from_deg is None:
                raise ValueError("kind gaussian_plume needs wind: {from_deg, speed_mps}")
        elif self.atmosphere is not None:
            raise ValueError(f"atmosphere is for kind gaussian_plume, not {self.kind}")
        return self

    @property
    def atmosphere_or_default(self) -> Atmosphere:
        return self.atmosphere if self.atmosphere is not None else Atmosphere()

    @property
    def source_list(self) -> list[Source]:
        """The releases: `sources`, or one source at `spill`."""
        return list(self.sources) if self.sources else [Source(position=self.spill)]


class Control(_Model):
    """Control law and run horizon (paper sections 3.3, 4.6, 7.2)."""

    gain: Annotated[float, Field(gt=0, le=MAX_GAIN)] = 1.0
    deadband_m: Annotated[float, Field(ge=0, le=MAX_DISTANCE_M)] = 0.02
    t_final_s: Annotated[float, Field(gt=0, le=MAX_T_FINAL_S)] = 600.0
    drop_tolerance_m: Distance = 0.1


class Payload(_Model):
    """The sensor robot a drone carries and drops; it joins the ground layer. Its mass and
    drag area (drag coefficient times frontal area) are what a free fall from a `release`
    drifts with in the wind (planner.delivery)."""

    id: Identifier | None = None
    speed_mps: Annotated[float, Field(gt=0, le=MAX_SPEED_MPS)] = 1.25
    gain: Annotated[float, Field(gt=0, le=MAX_GAIN)] | None = None
    mass_kg: Annotated[float, Field(gt=0, le=MAX_PAYLOAD_KG)] = 2.5
    drag_area_m2: Annotated[float, Field(gt=0, le=MAX_DRAG_AREA_M2)] = 0.04


DeliveryMethod = Literal["place", "release"]


class Delivery(_Model):
    """How a drone delivers its payload.

    `place` (the default: a sensor robot does not survive a fall from cruise altitude):
    ArduPilot's MAV_CMD_NAV_PAYLOAD_PLACE (descend at most `max_descent_m` until the load
    touches down, release, climb back); on PX4 a descent to `release_height_m` above the
    ground, a DO_GRIPPER release and a climb back. `release`: a release at cruise altitude
    from a point offset upwind by the ballistic fall, so the payload lands on the plan.
    Pre-drop limits: the vehicle's wind estimate at most `max_wind_mps` (default 12 m/s for
    place, 8 m/s for release) and its variance at most `max_wind_var_m2s2` (where the
    vehicle reports one); a release at most `max_release_height_m` above the ground
    (default: release_height_m + 3 m for place, the flight altitude + 5 m for release).
    """

    method: DeliveryMethod = "place"
    max_descent_m: Annotated[float, Field(gt=0, le=MAX_FLIGHT_ALT_M)] = 40.0
    release_height_m: Annotated[float, Field(ge=0, le=MAX_FLIGHT_ALT_M)] = 1.5
    max_wind_mps: Annotated[float, Field(gt=0, le=MAX_WIND_SPEED_MPS)] | None = None
    max_wind_var_m2s2: Annotated[float, Field(gt=0, le=1e4)] = 4.0
    max_release_height_m: Annotated[float, Field(gt=0, le=MAX_FLIGHT_ALT_M)] | None = None

    @property
    def wind_limit_mps(self) -> float:
        if self.max_wind_mps is not None:
            return self.max_wind_mps
        return PLACE_MAX_WIND_MPS if self.method == "place" else RELEASE_MAX_WIND_MPS


class Agent(_Model):
    id: Identifier
    type: AgentType
    speed_mps: Annotated[float, Field(gt=0, le=MAX_SPEED_MPS)]
    gain: Annotated[float, Field(gt=0, le=MAX_GAIN)] | None = None
    start: Point | None = None
    # Drones only.
    sysid: Annotated[int, Field(ge=1, le=254)] | None = None
    altitude_m: Annotated[float, Field(gt=0, le=MAX_FLIGHT_ALT_M)] = 30.0
    payload: Payload | None = None
    delivery: Delivery | None = None  # drones only; default: Delivery() (place)

    @model_validator(mode="after")
    def _type_rules(self) -> Agent:
        if self.type != "drone":
            if self.sysid is not None:
                raise ValueError(f"sysid is only for drones, not a {self.type}")
            if self.payload is not None:
                raise ValueError(f"payload is only for drones, not a {self.type}")
            if self.delivery is not None:
                raise ValueError(f"delivery is only for drones, not a {self.type}")
        d = self.delivery
        if d is not None and d.method == "place":
            if d.release_height_m >= self.altitude_m:
                raise ValueError(f"delivery.release_height_m {d.release_height_m:g} must be "
                                 f"below altitude_m ({self.altitude_m:g}) for a place")
            if d.max_release_height_m is not None and (
                    d.max_release_height_m < d.release_height_m):
                raise ValueError(f"delivery.max_release_height_m {d.max_release_height_m:g} "
                                 f"is below release_height_m ({d.release_height_m:g})")
        if self.type == "firefighter":
            lo, hi = FIREFIGHTER_SPEED_RANGE
            if not lo <= self.speed_mps <= hi:
                raise ValueError(
                    f"speed_mps = {self.speed_mps}: a firefighter on foot moves {lo}-{hi} m/s"
                )
        return self


class Flight(_Model):
    """Kinematics shared by the simulated drones and the uploaded missions."""

    climb_mps: Annotated[float, Field(gt=0, le=MAX_RATE_MPS)] = 2.5
    descent_mps: Annotated[float, Field(gt=0, le=MAX_RATE_MPS)] = 1.5
    accel_mps2: Annotated[float, Field(gt=0, le=MAX_ACCEL_MPS2)] = 5.0
    acceptance_radius_m: Distance = 0.5
    hold_s: Annotated[float, Field(ge=0, le=MAX_HOLD_S)] = 1.0
    # A release farther than this from its planned point is not believed (gcs drop checks).
    release_radius_m: Distance = 25.0
    # Field operations: pre-flight, geofence and separated take-offs (gcs.modules.preflight,
    # gcs.modules.fence, gcs.run.launch).
    min_battery_pct: Annotated[float, Field(ge=0, le=100)] = 30.0
    max_altitude_m: Annotated[float, Field(gt=0, le=MAX_FLIGHT_ALT_M)] = 120.0  # above home
    fence_margin_m: Annotated[float, Field(ge=0, le=MAX_DISTANCE_M)] = 20.0
    altitude_step_m: Annotated[float, Field(ge=0, le=100)] = 5.0  # drone i: + i * step
    start_stagger_s: Annotated[float, Field(ge=0, le=MAX_STAGGER_S)] = 3.0  # vehicle time
    # A vehicle whose home is farther from its start in the scenario is refused (pre-flight).
    max_home_distance_m: Annotated[float, Field(gt=0, le=MAX_COORD_M)] = 1000.0
    # The clearance drops and routes keep from every no-fly zone (planner.no_fly).
    no_fly_margin_m: Annotated[float, Field(ge=0, le=MAX_DISTANCE_M)] = 10.0


Latitude = Annotated[float, Field(ge=-90, le=90)]
Longitude = Annotated[float, Field(ge=-180, le=180)]
LatLon = tuple[Latitude, Longitude]


class NoFlyZone(_Model):
    """Airspace no drone may enter: a polygon or a circle, in ENU metres or WGS84 (exactly
    one of polygon_enu, polygon, center_enu, center; a center needs radius_m). Uploaded as
    exclusion fences; drops and routes keep flight.no_fly_margin_m from it (planner.no_fly)."""

    name: Annotated[str, Field(min_length=1, max_length=64)]
    polygon_enu: Annotated[list[Point], Field(min_length=3, max_length=MAX_ZONE_VERTICES)] \
        | None = None
    polygon: Annotated[list[LatLon], Field(min_length=3, max_length=MAX_ZONE_VERTICES)] \
        | None = None
    center_enu: Point | None = None
    center: LatLon | None = None
    radius_m: Annotated[float, Field(gt=0, le=MAX_REGION_SIDE_M)] | None = None

    @field_validator("polygon_enu", "polygon")
    @classmethod
    def _open_ring(cls, vertices: list[Any] | None) -> list[Any] | None:
        # A closed ring as QGC and GeoJSON write it: the repeated first vertex is dropped.
        if vertices is not None and len(vertices) > 3 and vertices[0] == vertices[-1]:
            return vertices[:-1]
        return vertices

    @model_validator(mode="after")
    def _one_shape(self) -> NoFlyZone:
        given = [f for f in ("polygon_enu", "polygon", "center_enu", "center")
                 if getattr(self, f) is not None]
        if len(given) != 1:
            raise ValueError(f"zone {self.name!r}: give exactly one of polygon_enu, polygon, "
                             f"center_enu, center (got {', '.join(given) or 'none'})")
        if given[0].startswith("center") and self.radius_m is None:
            raise ValueError(f"zone {self.name!r}: a circle needs radius_m")
        if given[0].startswith("polygon"):
            if self.radius_m is not None:
                raise ValueError(f"zone {self.name!r}: radius_m is only for a circle")
            self._check_polygon(given[0], getattr(self, given[0]))
        return self

    def zone(self, origin: Origin) -> Zone:
        """The zone in both frames around `origin`."""
        import pymap3d

        from planner.airspace import Zone  # shapely: only for scenarios with zones

        def to_latlon(p: tuple[float, float]) -> tuple[float, float]:
            lat, lon, _ = pymap3d.enu2geodetic(p[0], p[1], 0.0, origin.lat, origin.lon,
                                               origin.alt_m)
            return float(lat), float(lon)

        def to_enu(p: tuple[float, float]) -> tuple[float, float]:
            e, n, _ = pymap3d.geodetic2enu(p[0], p[1], origin.alt_m, origin.lat, origin.lon,
                                           origin.alt_m)
            return float(e), float(n)

        if self.polygon_enu is not None:
            enu = tuple((float(x), float(y)) for x, y in self.polygon_enu)
            return Zone(self.name, enu, tuple(to_latlon(p) for p in enu))
        if self.polygon is not None:
            ll = tuple((float(a), float(b)) for a, b in self.polygon)
            return Zone(self.name, tuple(to_enu(p) for p in ll), ll)
        radius = float(self.radius_m or 0.0)
        if self.center_enu is not None:
            c = (float(self.center_enu[0]), float(self.center_enu[1]))
            return Zone(self.name, center_enu=c, center_latlon=to_latlon(c), radius_m=radius)
        assert self.center is not None  # _one_shape: exactly one form
        ll_c = (float(self.center[0]), float(self.center[1]))
        return Zone(self.name, center_enu=to_enu(ll_c), center_latlon=ll_c, radius_m=radius)

    def _check_polygon(self, field: str, vertices: list[tuple[float, float]]) -> None:
        from shapely.geometry import Polygon  # shapely: only for scenarios with zones
        from shapely.validation import explain_validity

        pts = list(vertices)
        poly = Polygon(pts)
        if len(set(pts)) < 3 or poly.convex_hull.area == 0:
            raise ValueError(f"zone {self.name!r}: {field} encloses no area")
        if not poly.is_valid:
            raise ValueError(f"zone {self.name!r}: {field} is not a simple polygon "
                             f"({explain_validity(poly)})")


class MapOrigin(_Model):
    """A ROS 2 robot's map frame in WGS84: its origin, and the heading of its x axis in
    degrees counterclockwise from east (REP-103: yaw 0 is a map frame aligned with ENU)."""

    lat: Annotated[float, Field(ge=-90, le=90)]
    lon: Annotated[float, Field(ge=-180, le=180)]
    alt_m: Annotated[float, Field(ge=MIN_ALT_M, le=MAX_ALT_M)] = 0.0
    yaw_deg: Annotated[float, Field(ge=-360, le=360)] = 0.0


class Ros2Robot(_Model):
    """How a ROS 2 robot is reached (docs/ros2.md): rmw_zenoh keys or zenoh-bridge-ros2dds
    keys, its ROS domain and namespace, a Nav2 goal topic or action, its pose source."""

    flavour: Literal["rmw_zenoh", "bridge"] = "rmw_zenoh"
    domain_id: Annotated[int, Field(ge=0, le=232)] = 0
    # A ROS namespace: '/'-separated names of letters, digits and '_' ('' or '/': none).
    namespace: Annotated[str, Field(pattern=r"^(/[A-Za-z][A-Za-z0-9_]{0,62}){0,8}/?$")] = ""
    goal: Literal["goal_pose", "navigate_to_pose"] = "goal_pose"
    pose: Literal["odom", "navsatfix"] = "odom"
    map_origin: MapOrigin | None = None  # default: the scenario origin, yaw 0


class GroundRobot(_Model):
    """Per-robot interface of a ground agent (or payload sensor) named by `id`."""

    id: Identifier
    interface: Literal["hazmat", "ros2"] = "hazmat"
    ros2: Ros2Robot | None = None

    @model_validator(mode="after")
    def _ros2_settings(self) -> GroundRobot:
        if self.interface == "ros2" and self.ros2 is None:
            raise ValueError(f"robot {self.id!r}: interface ros2 needs a ros2 section")
        if self.interface == "hazmat" and self.ros2 is not None:
            raise ValueError(f"robot {self.id!r}: a ros2 section needs interface: ros2")
        return self


class Ground(_Model):
    """Zenoh ground-robot settings."""

    pose_rate_hz: Annotated[float, Field(gt=0, le=100)] = 5.0
    replan_period_s: Annotated[float, Field(gt=0, le=10)] = 0.2
    # Robots not listed speak the hazmat interface (protocol.ground).
    robots: Annotated[list[GroundRobot], Field(max_length=MAX_AGENTS)] = []

    def ros2_robots(self) -> dict[str, Ros2Robot]:
        """The robots on the ROS 2 interface, by id."""
        return {r.id: r.ros2 for r in self.robots if r.ros2 is not None}


class Estimation(_Model):
    """The source-term estimate from the sensors' readings (planner.estimation)."""

    period_s: Annotated[float, Field(gt=0, le=MAX_T_FINAL_S)] = 10.0  # importance update
    replan_m: Distance = 20.0  # re-target a drone when its drop point moves farther
    # ... and only once the readings have seen the plume: this many at or above the
    # threshold (a drop is one-shot; a guess from censored readings alone does not move it).
    retarget_detections: Annotated[int, Field(ge=0, le=10**9)] = 1
    reading_rate_hz: Annotated[float, Field(gt=0, le=100)] = 1.0  # per sensing agent
    noise_ppm: Annotated[float, Field(ge=0, le=1e6)] = 0.05  # additive noise, 1 sigma
    noise_rel: Annotated[float, Field(ge=0, le=10)] = 0.1  # multiplicative noise, 1 sigma
    threshold_ppm: Annotated[float, Field(ge=0, le=1e6)] = 0.1  # detection threshold
    particles: Annotated[int, Field(ge=10, le=100_000)] = 1000
    components: Annotated[int, Field(ge=1, le=MAX_SOURCES)] = 8  # plumes in the estimate
    source_sd_m: Annotated[float, Field(gt=0, le=MAX_REGION_SIDE_M)] = 100.0  # prior
    wind_sd_deg: Annotated[float, Field(gt=0, le=180)] = 30.0  # prior
    rate_log_sd: Annotated[float, Field(gt=0, le=10)] = 1.0  # prior, natural log
    spread_log_sd: Annotated[float, Field(gt=0, le=10)] = 0.3  # prior, natural log
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    # The estimator's forward model (default: the importance's kind); with gaussian_plume the
    # stability class is estimated too, its prior a discrete Gaussian of this many classes
    # (1 sigma) about the importance's class.
    model: ImportanceKind | None = None
    stability_sd_classes: Annotated[float, Field(gt=0, le=6)] = 1.0


class FieldTruth(_Model):
    """A concentration field as the truth: a CSV file with the header `east_m,north_m,c_mg_m3`
    (a regular grid in the scenario's ENU frame) or `lat,lon,c_mg_m3`; bilinear between the
    nodes, zero outside (planner.field). A relative path is taken from the scenario's folder."""

    field: Annotated[str, Field(min_length=1, max_length=4096)]


def _truth_tag(value: Any) -> str:
    if isinstance(value, dict) and "field" in value:
        return "field-file"
    if isinstance(value, FieldTruth):
        return "field-file"
    return "model-section"


TruthSection = Annotated[
    Annotated[Importance, Tag("model-section")] | Annotated[FieldTruth, Tag("field-file")],
    Discriminator(_truth_tag)]


class Scenario(_Model):
    name: Annotated[str, Field(max_length=MAX_TEXT)]
    incident: Annotated[str, Field(pattern=r"^[a-z0-9_-]{1,64}$")]
    description: Annotated[str, Field(max_length=MAX_TEXT)] = ""
    origin: Origin
    region: Region
    importance: Importance
    control: Control = Control()
    staging: Point
    agents: Annotated[list[Agent], Field(min_length=1, max_length=MAX_AGENTS)]
    flight: Flight = Flight()
    ground: Ground = Ground()
    # The plume the simulated sensors measure (default: the importance itself), and the
    # estimator that learns it from their readings.
    truth: TruthSection | None = None
    estimation: Estimation = Estimation()
    # What is released (units of the readings, levels of concern for the zones).
    chemical: Chemical | None = None
    # Airspace closed to the drones (uploaded as exclusion fences).
    no_fly: Annotated[list[NoFlyZone], Field(max_length=MAX_NO_FLY_ZONES)] = []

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
        for section, imp in (("importance", self.importance), ("truth", self.truth)):
            if imp is None or isinstance(imp, FieldTruth):
                continue
            if not r.contains(imp.spill):
                raise ValueError(f"{section}.spill {list(imp.spill)} lies outside {r.bounds}")
            for i, src in enumerate(imp.sources or []):
                if not r.contains(src.position):
                    raise ValueError(f"{section}.sources[{i}].position "
                                     f"{list(src.position)} lies outside {r.bounds}")
        for a in self.agents:
            if a.start is not None and not r.contains(a.start):
                raise ValueError(f"agent {a.id!r} start {list(a.start)} lies outside {r.bounds}")
        sysids = [s for s in (d.sysid for d in self.drones) if s is not None]
        if len(sysids) != len(set(sysids)):
            raise ValueError(f"drone sysids {sysids} are not unique")
        self._check_ground_robots()
        self._check_no_fly()
        ceiling = self.flight.max_altitude_m
        for d in self.drones:
            if d.altitude_m > ceiling:
                raise ValueError(f"agent {d.id!r} altitude_m {d.altitude_m:g} is above "
                                 f"flight.max_altitude_m ({ceiling:g} m above home)")
        return self

    def _check_no_fly(self) -> None:
        """Unique zone names; the staging point and every drone's start at least
        flight.no_fly_margin_m outside every zone (a drone takes off there)."""
        if not self.no_fly:
            return
        from planner.airspace import zone_at  # shapely: only for scenarios with zones

        names = [z.name for z in self.no_fly]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ValueError(f"no_fly[{i}].name {name!r} is used twice")
        zone_list = [z.zone(self.origin) for z in self.no_fly]
        margin = self.flight.no_fly_margin_m
        places = [("staging", self.staging)] + [
            (f"agent {d.id!r} start", d.start) for d in self.drones if d.start is not None]
        for what, p in places:
            z = zone_at(p, zone_list, margin)
            if z is not None:
                raise ValueError(f"{what} {list(p)} lies within flight.no_fly_margin_m "
                                 f"({margin:g} m) of no-fly zone {z.name!r}: a drone takes "
                                 "off there")

    def _check_ground_robots(self) -> None:
        names = {a.id for a in self.ground_agents} | {self.payload_id(d) for d in self.drones}
        seen: set[str] = set()
        places: set[tuple[str, int, str]] = set()
        for i, robot in enumerate(self.ground.robots):
            if robot.id not in names:
                raise ValueError(f"ground.robots[{i}].id {robot.id!r} is neither a ground "
                                 "agent nor a payload sensor")
            if robot.id in seen:
                raise ValueError(f"ground.robots[{i}].id {robot.id!r} is listed twice")
            seen.add(robot.id)
            if robot.ros2 is not None:
                place = (robot.ros2.flavour, robot.ros2.domain_id,
                         robot.ros2.namespace.strip("/"))
                if place in places:
                    raise ValueError(f"ground.robots[{i}].ros2: namespace "
                                     f"{robot.ros2.namespace!r} in domain "
                                     f"{robot.ros2.domain_id} is another robot's")
                places.add(place)

    # Derived views -------------------------------------------------------------------
    @property
    def true_importance(self) -> Importance:
        """The plume the sensors measure: `truth`, else the importance itself (also for a
        field-file truth, which has no importance section: see `truth_field`)."""
        if self.truth is None or isinstance(self.truth, FieldTruth):
            return self.importance
        return self.truth

    @property
    def truth_field(self) -> FieldTruth | None:
        """The truth when it is a concentration field from a file."""
        return self.truth if isinstance(self.truth, FieldTruth) else None

    @property
    def estimation_model(self) -> str:
        """The estimator's forward model: estimation.model, else the importance's kind."""
        return self.estimation.model or self.importance.kind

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

    def flight_altitude_of(self, drone: Agent) -> float:
        """Drone i's own altitude band: altitude_m + i * flight.altitude_step_m, so no two
        drones fly one altitude; its own altitude_m where the band would break
        flight.max_altitude_m (the staggered start still separates them)."""
        banded = drone.altitude_m + self.drones.index(drone) * self.flight.altitude_step_m
        return banded if banded <= self.flight.max_altitude_m else drone.altitude_m

    def payload_of(self, drone: Agent) -> Payload:
        return drone.payload if drone.payload is not None else Payload()

    def delivery_of(self, drone: Agent) -> Delivery:
        return drone.delivery if drone.delivery is not None else Delivery()

    def max_release_height_of(self, drone: Agent) -> float:
        """The highest release above the ground the drone's method allows."""
        d = self.delivery_of(drone)
        if d.max_release_height_m is not None:
            return d.max_release_height_m
        if d.method == "place":
            return d.release_height_m + PLACE_HEIGHT_MARGIN_M
        return self.flight_altitude_of(drone) + RELEASE_HEIGHT_MARGIN_M

    def payload_id(self, drone: Agent) -> str:
        p = self.payload_of(drone)
        return p.id if p.id is not None else f"{drone.id}-sensor"


# Checks that warn -------------------------------------------------------------------------

SWAP_LAT_DEG = 60.0  # few incidents are this far north or south; a swapped pair often is


def origin_warnings(scenario: Scenario) -> list[str]:
    """What looks wrong in a valid scenario's origin: a latitude beyond SWAP_LAT_DEG whose
    swap with the longitude would be a valid position (lat: -81.8, lon: 33.6 for a spill at
    33.6 N, 81.8 W). Warnings, not errors: an Arctic incident is real; pre-flight refuses a
    vehicle far from the origin (flight.max_home_distance_m)."""
    lat, lon = scenario.origin.lat, scenario.origin.lon
    if abs(lat) > SWAP_LAT_DEG and abs(lon) <= 90.0:
        return [f"origin lat {lat:g}, lon {lon:g}: latitude and longitude look swapped "
                f"(lat {lon:g}, lon {lat:g} is a place too); check origin in the scenario"]
    return []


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


def _model_in(annotation: Any) -> type[BaseModel] | None:
    """The model a field holds, through Annotated, X | None and list[X]."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in get_args(annotation):
        found = _model_in(arg)
        if found is not None:
            return found
    return None


def known_fields(loc: tuple[Any, ...], model: type[BaseModel] | None = None) -> list[str]:
    """The field names valid at `loc` (a pydantic error location) in a scenario."""
    model = Scenario if model is None else model
    for part in loc:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(str(part))
        inner = _model_in(field.annotation) if field is not None else None
        if inner is None:
            return []
        model = inner
    return list(model.model_fields)


def _describe(err: dict[str, Any]) -> str:
    path = _field_path(tuple(err.get("loc", ())))
    msg = str(err.get("msg", "invalid"))
    msg = msg.removeprefix("Value error, ")
    if err.get("type") == "missing":
        return f"{path}: missing (required field)"
    if err.get("type") == "extra_forbidden":
        loc = tuple(err.get("loc", ()))
        close = difflib.get_close_matches(str(loc[-1]) if loc else "",
                                          known_fields(loc[:-1]), n=1)
        return f"{path}: unknown field" + (f" (did you mean {close[0]}?)" if close else "")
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
    agents = data.get("agents")
    if isinstance(agents, list) and len(agents) > MAX_AGENTS:  # before validating each one
        raise ScenarioError(f"{source}: agents: {len(agents)} agents, at most {MAX_AGENTS}")
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        # An unknown field first: a typo (`sigma_yy`) is the cause of the missing field
        # (`sigma_y`) that pydantic may list before it.
        errors = sorted(exc.errors(), key=lambda e: e.get("type") != "extra_forbidden")
        first = errors[0]
        more = len(errors) - 1
        tail = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
        raise ScenarioError(f"{source}: {_describe(first)}{tail}") from None


class HugeInteger:
    """An integer literal too long for any field: kept as text, refused by validation
    (pydantic and the paper format name the field) instead of converted."""

    def __init__(self, digits: int) -> None:
        self.digits = digits

    def __str__(self) -> str:
        return f"<an integer of {self.digits} digits>"


class _LimitedLoader(yaml.SafeLoader):
    """SafeLoader without aliases, with a nesting limit and no giant integers."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, "YAML aliases (*name) are not allowed in a scenario",
                event.start_mark)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                event = self.peek_event()
                raise yaml.composer.ComposerError(
                    None, None, f"nested more than {MAX_DEPTH} levels deep", event.start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_yaml_int(self, node: yaml.ScalarNode) -> Any:
        digits = sum(c.isalnum() for c in str(node.value))
        if digits > MAX_INT_DIGITS:
            return HugeInteger(digits)
        return super().construct_yaml_int(node)

    def construct_yaml_float(self, node: yaml.ScalarNode) -> Any:
        if len(str(node.value)) > 64:  # a float literal longer than this is not a typo
            return HugeInteger(len(str(node.value)))
        return super().construct_yaml_float(node)


_LimitedLoader.add_constructor("tag:yaml.org,2002:int", _LimitedLoader.construct_yaml_int)
_LimitedLoader.add_constructor("tag:yaml.org,2002:float", _LimitedLoader.construct_yaml_float)


def _read_text(p: Path) -> str:
    """The file's text: a regular file of at most MAX_FILE_BYTES, never a FIFO or device
    (opened non-blocking and checked before reading, so a FIFO cannot hang the loader)."""
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise ScenarioError(f"{p}: no such file") from None
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read: {exc.strerror or exc}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file"
            raise ScenarioError(f"{p}: {kind} (a scenario is a YAML or JSON file)")
        if info.st_size > MAX_FILE_BYTES:
            raise ScenarioError(f"{p}: {info.st_size} bytes; a scenario is at most "
                                f"{MAX_FILE_BYTES} bytes (1 MiB)")
        chunks, size = [], 0
        while size <= MAX_FILE_BYTES:
            chunk = os.read(fd, MAX_FILE_BYTES + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        data = b"".join(chunks)
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    if len(data) > MAX_FILE_BYTES:  # grew while we read it
        raise ScenarioError(f"{p}: more than {MAX_FILE_BYTES} bytes; a scenario is at most "
                            "1 MiB")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{p}: cannot read: not UTF-8 text ({exc.reason} at byte "
                            f"{exc.start})") from None


def read_mapping(path: str | Path) -> Any:
    """Parse a YAML or JSON file into Python objects; ScenarioError on I/O or syntax errors
    and on input past the loader's limits (see the module note)."""
    p = Path(path)
    text = _read_text(p)
    try:
        return yaml.load(text, Loader=_LimitedLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        raise ScenarioError(f"{p}: not valid YAML{where}: {problem}") from None
    except (RecursionError, MemoryError, ValueError, OverflowError) as exc:
        # Left for a form of input the limits above did not foresee: still one line.
        raise ScenarioError(f"{p}: cannot parse: {type(exc).__name__}") from None


def load(path: str | Path) -> Scenario:
    """Load and validate a scenario file (YAML or JSON); a relative `truth.field` path is
    taken from the file's folder."""
    data = read_mapping(path)
    truth = data.get("truth") if isinstance(data, dict) else None
    if isinstance(truth, dict) and isinstance(truth.get("field"), str):
        f = Path(truth["field"])
        if not f.is_absolute():
            data = {**data, "truth": {**truth, "field": str(Path(path).parent / f)}}
    return from_dict(data, str(path))
