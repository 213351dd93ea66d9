"""Bounded Voronoi cells of one layer: convex CCW polygons that partition the rectangle Q.

`bounded_cells(positions, bounds)` returns one (k, 2) vertex array per agent, counter-
clockwise, for any n >= 1 (n = 1 gets the whole rectangle). The work is done by the numba
kernel in planner._cells: each cell is the rectangle clipped by the bisector half-planes of
the agents near enough to cut it (candidates from a bucket grid, stopped by the
twice-the-cell-radius rule), so it scales to thousands of agents without Qhull.

Ties. Agents at exactly the same point (the paper stages the whole team at one point)
share the Voronoi cell of that point, split into equal angular sectors around it: in a
group of m coincident agents, the one of rank r (ranks by ascending agent index) owns the
directions nearest to the angle 2 pi r / m. This is the limit of spreading the group on a
vanishing circle, so every point of Q stays in exactly one cell, the cells stay convex,
and each agent whose sector meets Q gets its own centroid, so the coverage law moves the
agents apart, each in its own direction. A sector that misses Q entirely (only possible
for an agent on the boundary) is an empty (0, 2) cell: that agent holds still until the
others have left the common point, after which it has a cell of its own. Agents that are
merely close (not equal) get ordinary bisectors, computed relative to the agent.
"""

from __future__ import annotations

import numpy as np

from planner._cells import bounded_cells_flat
from planner.integrals import check_inputs


def bounded_cells(positions: np.ndarray, bounds) -> list[np.ndarray]:  # noqa: ANN001
    """Voronoi cell of each agent inside bounds = (xmin, xmax, ymin, ymax), CCW vertices."""
    pos, b = check_inputs(positions, bounds)
    vertices, offsets = bounded_cells_flat(pos, b)
    return [vertices[offsets[i]:offsets[i + 1]] for i in range(pos.shape[0])]


def polygon_area(cell: np.ndarray) -> float:
    """Signed shoelace area (positive for CCW)."""
    if len(cell) < 3:
        return 0.0
    x = cell[:, 0]
    y = cell[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))
