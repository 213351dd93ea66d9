"""The air-layer plan: where each drone drops its sensor robot, and where it takes off.

The drop points come from planner.drop_points: the converged air-layer centroids of the
drones' own Voronoi layer (paper section 7, phase 1) in the offline two-layer simulation. Here
they become missions: converted from ENU to WGS84 around the scenario origin, with each
drone's sensor, altitude and speed.

No-fly zones (scenario `no_fly`, planner.no_fly): a drop goal inside one (or within
flight.no_fly_margin_m of it) moves to the nearest admissible point, said in the drop's
`no_fly_note`; the mission flies the shortest route that keeps the margin, from the drone's
planned start to the drop and back, its turns NAV waypoints at the drop altitude before the
drop waypoint and after the release. The route starts at the planned start, not the
vehicle's reported home: the plan, the .plan file and the flown mission are the same, and
pre-flight refuses a vehicle far from its planned start.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from planner.delivery import ballistic_drift, wind_vector
from planner.drop_points import DropPoints, drop_points
from planner.geo import enu2_to_latlon
from planner.record import RunRecord
from planner.scenario import Agent, Scenario

LOAD_HANG_M = 0.5  # the payload's bottom below the drone's reference point (its altitude)


@dataclass(frozen=True)
class Home:
    """A vehicle's planned start: ENU, WGS84 and altitude AMSL (the scenario origin's)."""

    vehicle_id: str
    enu: tuple[float, float]
    lat: float
    lon: float
    alt_m: float

    def as_dict(self) -> dict[str, float]:
        return {"lat": self.lat, "lon": self.lon, "alt": self.alt_m}


@dataclass(frozen=True)
class PlannedDrop:
    drone_id: str
    sysid: int
    sensor_id: str
    sensor_speed_mps: float
    sensor_gain: float
    enu: tuple[float, float]
    lat: float
    lon: float
    altitude_m: float  # flight altitude above home at the release
    cruise_speed_mps: float
    no_fly_note: str | None = None  # the goal was in a no-fly zone: where it moved and why
    method: str = "release"  # scenario delivery.method: "place" or "release"
    max_descent_m: float = 40.0  # place: ArduPilot's NAV_PAYLOAD_PLACE param1
    release_height_m: float = 1.5  # place on PX4: the release height above home
    # release: the payload's predicted fall drift (east, north); the drone releases this
    # far upwind of the planned point (planner.delivery), so it lands on `enu`.
    drift: tuple[float, float] = (0.0, 0.0)
    max_release_height_m: float = 35.0  # a release higher is a failure (the method's limit)
    wind_limit_mps: float = 12.0  # pre-drop: the vehicle's wind estimate at most this
    wind_var_limit: float = 4.0  # ... and its variance (m2/s2) where it reports one

    @property
    def release_enu(self) -> tuple[float, float]:
        """Where the drone releases: upwind of the planned point by the drift."""
        return (self.enu[0] - self.drift[0], self.enu[1] - self.drift[1])


@dataclass(frozen=True)
class AirPlan:
    drops: list[PlannedDrop]
    homes: dict[str, Home]  # every agent of the scenario, by id
    offline: RunRecord  # the offline two-layer simulation the plan comes from
    converged: bool  # False if the air layer did not reach its centroids before t_final

    def drop_of(self, drone_id: str) -> PlannedDrop:
        return next(d for d in self.drops if d.drone_id == drone_id)


def home_of(scenario: Scenario, agent: Agent) -> Home:
    enu = scenario.start_of(agent)
    lat, lon = enu2_to_latlon(enu, scenario.origin)
    return Home(agent.id, (float(enu[0]), float(enu[1])), lat, lon, scenario.origin.alt_m)


def fence_box(scenario: Scenario) -> tuple[float, float, float, float]:
    """The inclusion fence in ENU (region grown by flight.fence_margin_m): the route's box."""
    r, m = scenario.region, scenario.flight.fence_margin_m
    return (r.xmin - m, r.xmax + m, r.ymin - m, r.ymax + m)


@dataclass(frozen=True)
class Route:
    """A drone's way round the no-fly zones, ENU turns strictly between its ends."""

    out: list[tuple[float, float]]  # planned start -> drop
    back: list[tuple[float, float]]  # drop -> planned start

    def latlon(self, scenario: Scenario) -> tuple[list[tuple[float, float]],
                                                  list[tuple[float, float]]]:
        o = scenario.origin
        return ([enu2_to_latlon(p, o) for p in self.out],
                [enu2_to_latlon(p, o) for p in self.back])


def drop_route(drop: PlannedDrop, scenario: Scenario,
               start: tuple[float, float] | None = None) -> Route:
    """The route of `drop`'s drone (no turns without zones): out from its planned start, or
    from `start` (ENU: where a re-targeted drone is now), back to its planned start.
    no_fly.NoFlyError without one."""
    if not scenario.no_fly:
        return Route([], [])
    from planner import no_fly  # shapely: only for scenarios with zones

    zone_list = no_fly.zones(scenario)
    drone = next(a for a in scenario.drones if a.id == drop.drone_id)
    home = scenario.start_of(drone)
    margin, fence = scenario.flight.no_fly_margin_m, fence_box(scenario)
    what = f"{drop.drone_id} route"
    back = no_fly.route(home, drop.enu, zone_list, margin, fence, what=what)
    # The shortest path is the same both ways: the way back is the way out reversed.
    out = back if start is None else no_fly.route(start, drop.enu, zone_list, margin, fence,
                                                  what=what)
    return Route(out, back[::-1])


def first_leg_seq(items: Sequence[Any]) -> int | None:
    """Seq of the first navigation item after the take-off: the first turn of the route, or
    the drop waypoint itself without turns (None without a take-off)."""
    from gcs.mavlink.mission import MAV_CMD_NAV_TAKEOFF

    takeoff = next((it.seq for it in items if it.command == MAV_CMD_NAV_TAKEOFF), None)
    if takeoff is None:
        return None
    return next((it.seq for it in items if it.seq > takeoff and not it.is_do), None)


def mission_items(drop: PlannedDrop, scenario: Scenario, autopilot: Any,
                  home_alt_m: float | None = None,
                  home_latlon: tuple[float, float] | None = None,
                  route_from: tuple[float, float] | None = None) -> list[Any]:
    """The drop mission of one drone, shaped for `autopilot` (gcs.mavlink.mission items): take off
    to its altitude, set its speed, fly to the drop point, release, return to launch.

    `home_alt_m` is the vehicle's own home altitude AMSL (HOME_POSITION) where it is known;
    a PX4 take-off altitude is AMSL, so it must be built from that, not from the scenario
    origin (a vehicle whose home is higher would be sent to take off below the ground).
    `home_latlon` likewise: PX4 flies to the take-off item's position, so it is the
    vehicle's home, not the scenario's staging point, where it is known.
    `route_from` (ENU): the route round no-fly zones starts there, not at the planned start
    (a drone re-targeted in flight).
    """
    # pymavlink: only when missions are built
    from gcs.mavlink.mission import Place, drop_mission

    drone = next(a for a in scenario.drones if a.id == drop.drone_id)
    home = home_of(scenario, drone)
    alt = home.alt_m if home_alt_m is None else home_alt_m
    lat, lon = (home.lat, home.lon) if home_latlon is None else home_latlon
    via_out, via_back = drop_route(drop, scenario, route_from).latlon(scenario)
    drop_lat, drop_lon = enu2_to_latlon(drop.release_enu, scenario.origin)
    if drop.drift == (0.0, 0.0):
        drop_lat, drop_lon = drop.lat, drop.lon
    place = (Place(drop.max_descent_m, drop.release_height_m) if drop.method == "place"
             else None)
    return drop_mission(
        autopilot,
        home=(lat, lon, alt),
        takeoff_alt_m=drop.altitude_m,
        drop_lat=drop_lat,
        drop_lon=drop_lon,
        drop_alt_m=drop.altitude_m,
        speed_mps=drop.cruise_speed_mps,
        hold_s=scenario.flight.hold_s,
        acceptance_radius_m=scenario.flight.acceptance_radius_m,
        via_out=via_out,
        via_back=via_back,
        place=place,
    )


def drop_waypoint_seq(items: Sequence[Any]) -> int | None:
    """Seq of the drop waypoint: the NAV_PAYLOAD_PLACE item of an ArduPilot place, else
    the last navigation item before the gripper release.

    The autopilot runs the DO_GRIPPER item as soon as the navigation item before it
    completes, so that item is where the drone must be to release; DO items in between
    (DO_CHANGE_SPEED) move nothing. Holds for ArduPilot's and PX4's shapes alike: ArduPilot's
    seq 0 home item and PX4's take-off (a NAV item) count only when nothing else navigates
    before the gripper. None without a release item or without a navigation item before it.
    """
    from gcs.mavlink.mission import gripper_seq, place_seq  # pymavlink: only when used

    place = place_seq(items)
    if place is not None:
        return place
    gripper = gripper_seq(items)
    if gripper is None:
        return None
    navs = [it.seq for it in items if it.seq < gripper and not it.is_do]
    return max(navs) if navs else None


def place_drop(scenario: Scenario, drone_id: str, goal: tuple[float, float]
               ) -> tuple[tuple[float, float], str | None]:
    """Where a drop goal may go: itself, or the nearest admissible point out of a no-fly
    zone, with the note saying so (no_fly.NoFlyError when the region has none)."""
    if not scenario.no_fly:
        return (float(goal[0]), float(goal[1])), None
    from planner import no_fly  # shapely: only for scenarios with zones

    zone_list = no_fly.zones(scenario)
    placed = no_fly.admissible_drop(goal, zone_list, scenario.flight.no_fly_margin_m,
                                    scenario.region.bounds, drone_id)
    return placed.enu, (placed.note(drone_id, goal) if placed.zone else None)
def release_drift(scenario: Scenario, drone: Agent, altitude_m: float,
                  wind: tuple[float, float] | None = None) -> tuple[float, float]:
    """The payload's fall drift (east, north) from a release at `altitude_m` above home in
    `wind` (default: the scenario importance's wind); zero for a place."""
    if scenario.delivery_of(drone).method != "release":
        return (0.0, 0.0)
    payload = scenario.payload_of(drone)
    air = wind_vector(scenario.importance) if wind is None else wind
    fall = ballistic_drift(altitude_m, payload.mass_kg, payload.drag_area_m2, air)
    return (float(fall.drift[0]), float(fall.drift[1]))


def plan_from_drop_points(scenario: Scenario, points: DropPoints) -> AirPlan:
    """The drops at the method's points (moved out of no-fly zones, routed round them);
    UserError for a drop the zones refuse (no admissible point, no route)."""
    from gcs.errors import UserError

    refused: tuple[type[Exception], ...] = ()
    if scenario.no_fly:
        from planner.no_fly import NoFlyError

        refused = (NoFlyError,)
    centroids = points.points
    drops: list[PlannedDrop] = []
    for drone in scenario.drones:
        try:
            enu, note = place_drop(scenario, drone.id, centroids[drone.id])
        except refused as exc:
            raise UserError(f"scenario no_fly: {exc}") from None
        lat, lon = enu2_to_latlon(enu, scenario.origin)
        payload = scenario.payload_of(drone)
        delivery = scenario.delivery_of(drone)
        altitude = scenario.flight_altitude_of(drone)
        drops.append(
            PlannedDrop(
                drone_id=drone.id,
                sysid=scenario.sysid_of(drone),
                sensor_id=scenario.payload_id(drone),
                sensor_speed_mps=payload.speed_mps,
                sensor_gain=payload.gain if payload.gain is not None else scenario.control.gain,
                enu=enu,
                lat=lat,
                lon=lon,
                altitude_m=altitude,
                cruise_speed_mps=drone.speed_mps,
                no_fly_note=note,
                method=delivery.method,
                max_descent_m=delivery.max_descent_m,
                release_height_m=delivery.release_height_m,
                # the load hangs LOAD_HANG_M below the gripper: it falls from there
                drift=release_drift(scenario, drone, altitude - LOAD_HANG_M),
                max_release_height_m=scenario.max_release_height_of(drone),
                wind_limit_mps=delivery.wind_limit_mps,
                wind_var_limit=delivery.max_wind_var_m2s2,
            )
        )
        try:
            drop_route(drops[-1], scenario)
        except refused as exc:
            raise UserError(f"scenario no_fly: {exc}: drop refused") from None
    homes = {a.id: home_of(scenario, a) for a in scenario.agents}
    return AirPlan(drops=drops, homes=homes, offline=points.record,
                   converged=points.converged)


def plan_air_layer(scenario: Scenario) -> AirPlan:
    """Run the offline two-layer simulation and take the drop points from it; UserError
    for a scenario the simulation cannot run (no ground agents: no loss H(0))."""
    from gcs.errors import UserError
    from planner.strategies import StrategyError

    try:
        points = drop_points(scenario)
    except StrategyError as exc:
        raise UserError(f"scenario agents: {exc}") from None
    return plan_from_drop_points(scenario, points)
