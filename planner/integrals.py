"""Mass, centroid and sensor loss of every agent's Voronoi cell under phi (paper eqs. 3-4, 9).

For agent i with cell V_i:
    M_i = int_{V_i} phi,   C_i = int_{V_i} phi q / M_i,   H_i = 1/2 int_{V_i} |q - P_i|^2 phi

Python API: `partition(positions, bounds, importance) -> Partition`.

Numba API, for time integrators compiled with numba (call it inside your own @njit code):

    partition_kernel(positions, bounds, params) -> (masses, centroids, losses)
        positions  (n, 2) float64, agent positions (ENU metres); n = 0 gives empty arrays
        bounds     (4,) float64, (xmin, xmax, ymin, ymax); must be the region that
                   `params` was built for (the importance function's bounds)
        params     (k,) float64, `Importance.params` (planner.importance)
        masses     (n,) float64, normalised phi mass of each cell (sums to 1)
        centroids  (n, 2) float64, phi-weighted centroid of each cell
        losses     (n,) float64, 1/2 int |q - p_i|^2 phi over each cell

    partition_cells_kernel(positions, bounds, params)
        -> (vertices (V, 2), offsets (n+1,), masses, centroids, losses), with cell i as
        vertices[offsets[i]:offsets[i+1]] (CCW).

A cell of zero mass (an empty cell of a coincident agent, see planner.voronoi, or phi
underflowing to zero) has its agent's own position as centroid, so the agent holds still.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner._cells import bounded_cells_flat
from planner._quadrature import polygon_integrals
from planner.importance import P_SCALE, Importance
from planner.jit import njit


@njit(cache=True)
def _integrate_cells(positions, params, vertices, offsets):
    n = positions.shape[0]
    masses = np.zeros(n)
    centroids = np.empty((n, 2))
    losses = np.zeros(n)
    acc = np.zeros(4)
    scale = params[P_SCALE]
    for i in range(n):
        a = offsets[i]
        b = offsets[i + 1]
        px = positions[i, 0]
        py = positions[i, 1]
        polygon_integrals(vertices[a:b, 0], vertices[a:b, 1], b - a, px, py, params, acc)
        mass = acc[0] * scale
        masses[i] = mass
        losses[i] = acc[3] * scale
        if acc[0] > 0.0:
            centroids[i, 0] = px + acc[1] / acc[0]
            centroids[i, 1] = py + acc[2] / acc[0]
        else:
            centroids[i, 0] = px
            centroids[i, 1] = py
    return masses, centroids, losses


@njit(cache=True)
def partition_cells_kernel(positions, bounds, params):
    """Cells (flat), masses, centroids and losses; see the module docstring."""
    vertices, offsets = bounded_cells_flat(positions, bounds)
    masses, centroids, losses = _integrate_cells(positions, params, vertices, offsets)
    return vertices, offsets, masses, centroids, losses


@njit(cache=True)
def partition_kernel(positions, bounds, params):
    """(masses, centroids, losses) of the bounded Voronoi partition; see the module docstring."""
    _, _, masses, centroids, losses = partition_cells_kernel(positions, bounds, params)
    return masses, centroids, losses


@dataclass(frozen=True)
class Partition:
    """The partition of Q among n agents and its integrals under phi."""

    cells: list[np.ndarray]  # (k, 2) CCW vertex arrays; (0, 2) for an empty cell
    masses: np.ndarray  # (n,)
    centroids: np.ndarray  # (n, 2)
    losses: np.ndarray  # (n,)

    @property
    def total_loss(self) -> float:
        """H(P) = sum of the cells' losses."""
        return float(self.losses.sum())


def check_inputs(positions: np.ndarray, bounds) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """Positions as (n, 2) finite float64 with n >= 1, bounds as (4,) float64 ordered."""
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1:
        raise ValueError(f"positions: expected shape (n, 2) with n >= 1, got {pos.shape}")
    if not np.all(np.isfinite(pos)):
        raise ValueError("positions: every coordinate must be finite")
    b = np.ascontiguousarray(bounds, dtype=np.float64).reshape(-1)
    if b.shape != (4,) or not (b[0] < b[1] and b[2] < b[3]):
        raise ValueError(f"bounds: expected (xmin, xmax, ymin, ymax) ordered, got {bounds}")
    return pos, b


def partition(positions: np.ndarray, bounds, importance: Importance) -> Partition:  # noqa: ANN001
    """Bounded Voronoi cells of the agents and each cell's mass, centroid and loss."""
    pos, b = check_inputs(positions, bounds)
    if tuple(b) != importance.bounds:
        raise ValueError(f"bounds {tuple(b)} differ from the importance's {importance.bounds}")
    vertices, offsets, masses, centroids, losses = partition_cells_kernel(
        pos, b, importance.params)
    cells = [vertices[offsets[i]:offsets[i + 1]] for i in range(pos.shape[0])]
    return Partition(cells=cells, masses=masses, centroids=centroids, losses=losses)
