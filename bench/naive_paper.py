"""Baseline for bench_partition.py: a partition computed the way the paper describes it.

Bounded cells from scipy.spatial.Voronoi on the agents plus their mirror images across
the four sides of Q (the reflection technique); each cell's vertices sorted CCW and split
into top and bottom chains, linearly interpolated, and integrated with scipy dblquad
between the interpolated boundaries (paper section 4.3, algorithm 1; the loss with the
paper's tolerance 0.1). phi is a scalar Python function. Used only as a baseline.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import integrate, spatial


def reflected_cells(positions: np.ndarray, bounds) -> list[np.ndarray]:  # noqa: ANN001
    xmin, xmax, ymin, ymax = bounds
    p = np.asarray(positions, dtype=float)
    mirrors = [p,
               np.column_stack([2 * xmin - p[:, 0], p[:, 1]]),
               np.column_stack([2 * xmax - p[:, 0], p[:, 1]]),
               np.column_stack([p[:, 0], 2 * ymin - p[:, 1]]),
               np.column_stack([p[:, 0], 2 * ymax - p[:, 1]])]
    vor = spatial.Voronoi(np.vstack(mirrors))
    cells = []
    for i in range(len(p)):
        region = vor.regions[vor.point_region[i]]
        verts = vor.vertices[region]
        c = verts.mean(axis=0)
        order = np.argsort(np.arctan2(verts[:, 1] - c[1], verts[:, 0] - c[0]))
        cells.append(verts[order])
    return cells


def _chains(cell: np.ndarray):
    """Linear interpolants of the top and bottom boundary over the cell's x-range."""
    left = int(np.argmin(cell[:, 0]))
    right = int(np.argmax(cell[:, 0]))
    n = len(cell)
    bottom = [cell[(left + k) % n] for k in range((right - left) % n + 1)]
    top = [cell[(right + k) % n] for k in range((left - right) % n + 1)][::-1]
    bx, by = np.array(bottom).T
    tx, ty = np.array(top).T

    def y_bottom(x: float) -> float:
        return float(np.interp(x, bx, by))

    def y_top(x: float) -> float:
        return float(np.interp(x, tx, ty))

    return float(cell[left, 0]), float(cell[right, 0]), y_bottom, y_top


def scalar_phi(imp):  # noqa: ANN001, ANN201 (planner.importance.Importance)
    mx, my = imp.spill
    sx2 = 2 * imp.sigma_x**2
    sy2 = 2 * imp.sigma_y**2
    wind = imp.wind
    attraction = imp.attraction
    d = imp.d
    offset = imp.offset
    z = imp.normaliser

    def phi(y: float, x: float) -> float:
        v = math.exp(-((x - mx) ** 2) / sx2 - ((y - my) ** 2) / sy2)
        if wind is not None:
            v /= 1.0 + math.exp(-wind[0] * (y - wind[1]))
        if attraction:
            v += 1.0 - (math.hypot(x - mx, y - my) / d) ** 6
        return (v + offset) / z

    return phi


def naive_partition(positions: np.ndarray, bounds, imp):  # noqa: ANN001, ANN201
    """(cells, masses, centroids, losses) the paper's way."""
    phi = scalar_phi(imp)
    cells = reflected_cells(positions, bounds)
    n = len(cells)
    masses = np.zeros(n)
    centroids = np.zeros((n, 2))
    losses = np.zeros(n)
    for i, cell in enumerate(cells):
        x0, x1, yb, yt = _chains(cell)
        px, py = positions[i]
        m = integrate.dblquad(phi, x0, x1, yb, yt)[0]
        mx = integrate.dblquad(lambda y, x: x * phi(y, x), x0, x1, yb, yt)[0]
        my = integrate.dblquad(lambda y, x: y * phi(y, x), x0, x1, yb, yt)[0]
        loss = integrate.dblquad(
            lambda y, x, px=px, py=py: 0.5 * ((x - px) ** 2 + (y - py) ** 2) * phi(y, x),
            x0, x1, yb, yt, epsabs=0.1)[0]
        masses[i] = m
        centroids[i] = (mx / m, my / m)
        losses[i] = loss
    return cells, masses, centroids, losses
