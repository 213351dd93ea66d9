"""The geometry of no-fly zones: drop points kept out of them, routes round them.

A scenario's `no_fly` list (polygons and circles, in ENU metres or WGS84) becomes `Zone`s,
in both frames so a fence uploads the vertices the file gave (planner.no_fly.zones). This
module imports none of ours, so the scenario's validation can use it. Three rules use
them, each with the same clearance `flight.no_fly_margin_m` round every zone:

- `admissible_drop`: a drop goal inside a zone (or within the margin) moves to the nearest
  admissible point of the region. The drone's loss over its cell is, by the parallel-axis
  theorem, M_i/2 |p_i - C_i|^2 plus a constant, so for its cell the nearest admissible point
  to the centroid C_i is the best admissible drop; the move is reported with the zone's name.
  A goal with no admissible point in the region is refused (`NoFlyError`).
- `route`: the shortest path from a start to a goal on the visibility graph of the zones
  grown by the margin (their vertices, a little farther out, as nodes; an edge where the
  segment does not enter any grown zone; nodes only inside the fence box). Dijkstra with
  ties broken by node order, so the same scenario always gives the same waypoints.
- `zone_at`: the zone a point lies in (or within the margin of), for validation.

Circles are polygons here: the obstacle is the regular 64-gon inscribed in the grown
circle, so a route keeps at least the margin less 0.12 % of (radius + margin).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass

import shapely
from shapely.geometry import LineString, Point, Polygon, box
from shapely.ops import nearest_points, unary_union

XY = tuple[float, float]
CIRCLE_SEGMENTS = 16  # per quarter: the obstacle of a circle is a 64-gon
NODE_SEGMENTS = 4  # per quarter: a grown zone's corner gets 4 nodes
FENCE_INSET_M = 1.0  # route nodes stay this far inside the inclusion fence


class NoFlyError(ValueError):
    """A drop or a route the no-fly zones do not allow; the message is one line."""


@dataclass(frozen=True)
class Zone:
    """One no-fly zone in both frames: a polygon (vertices) or a circle (center, radius)."""

    name: str
    vertices_enu: tuple[XY, ...] = ()
    vertices_latlon: tuple[XY, ...] = ()
    center_enu: XY | None = None
    center_latlon: XY | None = None
    radius_m: float = 0.0

    @property
    def is_circle(self) -> bool:
        return self.center_enu is not None

    def shape(self) -> Polygon:
        """The zone itself (a circle as its inscribed 64-gon)."""
        return self.grown(0.0)

    def grown(self, margin_m: float) -> Polygon:
        """The zone grown by `margin_m`: what a route must not enter."""
        if self.center_enu is not None:
            return Point(self.center_enu).buffer(self.radius_m + margin_m,
                                                 quad_segs=CIRCLE_SEGMENTS)
        poly = Polygon(self.vertices_enu)
        return poly.buffer(margin_m, quad_segs=CIRCLE_SEGMENTS) if margin_m else poly

    def nodes(self, margin_m: float) -> list[XY]:
        """Visibility-graph nodes: the vertices of the zone grown a little beyond the margin,
        so the edges between neighbours clear the grown zone (a chord of a 16-gon lies
        within cos(pi/16) = 0.981 of its radius: the slack covers it)."""
        if self.center_enu is not None:
            reach = (self.radius_m + margin_m) * 1.03 + 1.0
            ring = Point(self.center_enu).buffer(reach, quad_segs=NODE_SEGMENTS)
        else:
            slack = max(1.0, 0.03 * margin_m)
            ring = Polygon(self.vertices_enu).buffer(margin_m + slack, quad_segs=NODE_SEGMENTS)
        coords = list(ring.exterior.coords)[:-1]
        return [(float(x), float(y)) for x, y in coords]

    def as_dict(self) -> dict[str, object]:
        """The zone for reports, exports and the map: WGS84 and ENU, rounded."""
        if self.center_enu is not None and self.center_latlon is not None:
            return {"name": self.name, "kind": "circle", "radius_m": self.radius_m,
                    "center": [round(v, 7) for v in self.center_latlon],
                    "center_enu": [round(v, 2) for v in self.center_enu]}
        return {"name": self.name, "kind": "polygon",
                "polygon": [[round(a, 7), round(b, 7)] for a, b in self.vertices_latlon],
                "polygon_enu": [[round(a, 2), round(b, 2)] for a, b in self.vertices_enu]}


def zone_at(point: Sequence[float], zone_list: Sequence[Zone], margin_m: float = 0.0
            ) -> Zone | None:
    """The first zone whose grown shape holds `point` (boundary included), else None."""
    p = Point(float(point[0]), float(point[1]))
    return next((z for z in zone_list if z.grown(margin_m).covers(p)), None)


@dataclass(frozen=True)
class DropPlacement:
    """Where a drop goes: the goal itself, or moved out of `zone` by `moved_m`."""

    enu: XY
    zone: str | None = None
    moved_m: float = 0.0

    def note(self, drone_id: str, goal: Sequence[float]) -> str:
        return (f"{drone_id}: drop goal [{goal[0]:.1f}, {goal[1]:.1f}] lies in no-fly zone "
                f"{self.zone!r}: moved {self.moved_m:.1f} m to [{self.enu[0]:.1f}, "
                f"{self.enu[1]:.1f}], the nearest admissible point")


def admissible_drop(goal: Sequence[float], zone_list: Sequence[Zone], margin_m: float,
                    region: tuple[float, float, float, float], drone_id: str = "drone"
                    ) -> DropPlacement:
    """The goal, or the nearest point of the region at least the margin outside every zone
    (NoFlyError when there is none)."""
    g = (float(goal[0]), float(goal[1]))
    inside = zone_at(g, zone_list, margin_m)
    if inside is None:
        return DropPlacement(g)
    slack = max(0.5, 0.01 * margin_m)  # off the grown boundary, so the route can reach it
    blocked = unary_union([z.grown(margin_m + slack) for z in zone_list])
    xmin, xmax, ymin, ymax = region
    free = box(xmin, ymin, xmax, ymax).difference(blocked)
    if free.is_empty:
        raise NoFlyError(f"{drone_id}: drop goal [{g[0]:.1f}, {g[1]:.1f}] lies in no-fly "
                         f"zone {inside.name!r} and the zones leave no admissible point in "
                         "the region: drop refused")
    near, _ = nearest_points(free, Point(g))
    moved = (float(near.x), float(near.y))
    return DropPlacement(moved, inside.name, math.dist(g, moved))


def route(start: Sequence[float], goal: Sequence[float], zone_list: Sequence[Zone],
          margin_m: float, fence_box: tuple[float, float, float, float],
          what: str = "route") -> list[XY]:
    """The waypoints strictly between `start` and `goal` of the shortest path that enters no
    zone grown by `margin_m` and whose turns lie inside `fence_box` (xmin, xmax, ymin, ymax)
    less FENCE_INSET_M; [] for the straight line. NoFlyError when no such path exists, or
    when the goal lies within the margin or the start inside a zone.

    A start within the margin (a drone in flight, re-targeted where it cut a corner) leaves
    on an edge that keeps 90 % of the clearance it has; every other edge keeps the margin."""
    a = (float(start[0]), float(start[1]))
    b = (float(goal[0]), float(goal[1]))
    if not zone_list:
        return []
    obstacle = unary_union([z.grown(margin_m) for z in zone_list])
    shapely.prepare(obstacle)
    if obstacle.relate_pattern(Point(b), "T********"):
        z = zone_at(b, zone_list, margin_m)
        raise NoFlyError(f"{what}: the goal [{b[0]:.1f}, {b[1]:.1f}] lies within "
                         f"{margin_m:g} m of no-fly zone {z.name if z else '?'!r}")
    from_start = obstacle
    if obstacle.relate_pattern(Point(a), "T********"):
        inside = zone_at(a, zone_list)
        if inside is not None:
            raise NoFlyError(f"{what}: the start [{a[0]:.1f}, {a[1]:.1f}] lies in no-fly "
                             f"zone {inside.name!r}")
        clearance = min(Point(a).distance(z.shape()) for z in zone_list)
        from_start = unary_union([z.grown(0.9 * clearance) for z in zone_list])
        shapely.prepare(from_start)

    def clear(p: XY, q: XY) -> bool:
        near = from_start if a in (p, q) else obstacle
        return not near.relate_pattern(LineString([p, q]), "T********")

    if clear(a, b):
        return []
    xmin, xmax, ymin, ymax = fence_box
    inset = box(xmin + FENCE_INSET_M, ymin + FENCE_INSET_M,
                xmax - FENCE_INSET_M, ymax - FENCE_INSET_M)
    nodes: list[XY] = [a, b]
    for z in zone_list:
        for p in z.nodes(margin_m):
            if inset.covers(Point(p)) and not obstacle.covers(Point(p)):
                nodes.append(p)
    best = _shortest(nodes, clear)
    if best is None:
        raise NoFlyError(f"{what}: no path from [{a[0]:.1f}, {a[1]:.1f}] to "
                         f"[{b[0]:.1f}, {b[1]:.1f}] stays {margin_m:g} m clear of the no-fly "
                         "zones inside the fence")
    return [nodes[i] for i in best[1:-1]]


def _shortest(nodes: list[XY], clear) -> list[int] | None:  # noqa: ANN001 (XY, XY) -> bool
    """Dijkstra from node 0 to node 1 over the edges `clear` allows; node indices."""
    n = len(nodes)
    dist = [math.inf] * n
    prev = [-1] * n
    dist[0] = 0.0
    heap: list[tuple[float, int]] = [(0.0, 0)]
    done = [False] * n
    edge_ok: dict[tuple[int, int], bool] = {}
    while heap:
        d, i = heapq.heappop(heap)
        if done[i]:
            continue
        done[i] = True
        if i == 1:
            break
        for j in range(n):
            if done[j] or j == i:
                continue
            key = (min(i, j), max(i, j))
            if key not in edge_ok:
                edge_ok[key] = clear(nodes[i], nodes[j])
            if not edge_ok[key]:
                continue
            nd = d + math.dist(nodes[i], nodes[j])
            if nd < dist[j] - 1e-9:
                dist[j], prev[j] = nd, i
                heapq.heappush(heap, (nd, j))
    if not done[1]:
        return None
    path = [1]
    while path[-1] != 0:
        path.append(prev[path[-1]])
    return path[::-1]


def path_clearance_m(points: Sequence[Sequence[float]], zone_list: Sequence[Zone]) -> float:
    """The smallest distance from the polyline through `points` to any zone (inf: none)."""
    if not zone_list or len(points) < 2:
        return math.inf
    line = LineString([(float(p[0]), float(p[1])) for p in points])
    return min(line.distance(z.shape()) for z in zone_list)
