"""Bounded Voronoi cells: a partition of Q into convex CCW cells, nearest-agent property,
ties at coincident points, boundary and collinear agents, large n."""

from __future__ import annotations

import numpy as np
import pytest

from planner import integrals, voronoi

BOUNDS = (-225.0, 325.0, -225.0, 225.0)
AREA = 550.0 * 450.0


def _samples(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(BOUNDS[0], BOUNDS[1], n),
                            rng.uniform(BOUNDS[2], BOUNDS[3], n)])


def _inside(cell: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points inside (or on) a convex CCW polygon."""
    if len(cell) < 3:
        return np.zeros(len(pts), dtype=bool)
    a = cell
    b = np.roll(cell, -1, axis=0)
    cross = ((b[:, 0] - a[:, 0])[None] * (pts[:, 1, None] - a[:, 1][None])
             - (b[:, 1] - a[:, 1])[None] * (pts[:, 0, None] - a[:, 0][None]))
    return np.all(cross >= 0.0, axis=1)


def _check_partition(positions: np.ndarray, n_samples: int = 4000) -> list[np.ndarray]:
    cells = voronoi.bounded_cells(positions, BOUNDS)
    assert len(cells) == len(positions)
    for cell in cells:
        assert cell.ndim == 2 and cell.shape[1] == 2
        if len(cell) == 0:
            continue
        assert len(cell) >= 3
        assert voronoi.polygon_area(cell) > 0  # counter-clockwise
        # convex: every turn is a left turn (or straight)
        e = np.roll(cell, -1, axis=0) - cell
        turn = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
        assert np.all(turn >= -1e-9 * AREA)
        assert np.all(cell[:, 0] >= BOUNDS[0] - 1e-9) and np.all(cell[:, 0] <= BOUNDS[1] + 1e-9)
        assert np.all(cell[:, 1] >= BOUNDS[2] - 1e-9) and np.all(cell[:, 1] <= BOUNDS[3] + 1e-9)
    total = sum(voronoi.polygon_area(c) for c in cells)
    assert total == pytest.approx(AREA, rel=1e-9)
    pts = _samples(n_samples, seed=len(positions))
    hits = np.zeros(len(pts), dtype=int)
    for cell in cells:
        hits += _inside(cell, pts)
    assert np.all(hits == 1), f"{np.sum(hits != 1)} sample points not in exactly one cell"
    return cells


def _check_nearest(positions: np.ndarray, cells: list[np.ndarray]) -> None:
    pts = _samples(3000, seed=99)
    d2 = ((pts[:, None, :] - positions[None, :, :]) ** 2).sum(axis=2)
    nearest = np.argmin(d2, axis=1)
    for i, cell in enumerate(cells):
        inside = _inside(cell, pts)
        assert np.all(nearest[inside] == i)


def test_single_agent_owns_the_rectangle():
    cells = _check_partition(np.array([[0.0, 0.0]]))
    assert sorted(map(tuple, cells[0])) == sorted(
        [(-225, -225), (325, -225), (325, 225), (-225, 225)])


@pytest.mark.parametrize("n", [2, 3, 7, 50, 400])
def test_random_agents_partition_q(n):
    positions = _samples(n, seed=n + 1000)
    cells = _check_partition(positions)
    _check_nearest(positions, cells)


def test_many_agents_bucket_search_is_exact():
    positions = _samples(1500, seed=5)
    cells = _check_partition(positions, n_samples=2000)
    _check_nearest(positions, cells)


def test_clustered_agents():
    rng = np.random.default_rng(8)
    positions = np.array([-220.0, -140.0]) + rng.normal(0, 1e-3, size=(6, 2))
    cells = _check_partition(positions)
    _check_nearest(positions, cells)


def test_coincident_agents_split_their_point_into_sectors():
    staging = np.array([-220.0, -140.0])
    positions = np.repeat(staging[None], 4, axis=0)
    cells = _check_partition(positions)
    assert all(len(c) >= 3 for c in cells)
    for c in cells:  # every sector has the common point as a vertex
        assert np.min(np.hypot(*(c - staging).T)) < 1e-9
    # deterministic, and each agent gets its own centroid
    again = voronoi.bounded_cells(positions, BOUNDS)
    for a, b in zip(cells, again, strict=True):
        np.testing.assert_array_equal(a, b)


def test_coincident_agents_get_distinct_centroids_and_separate():
    from planner import importance

    imp = importance.Importance(bounds=BOUNDS, spill=(266.5, 30.0), sigma_x=10, sigma_y=120,
                                wind=(0.1, 20.0))
    positions = np.repeat(np.array([[-220.0, -140.0]]), 3, axis=0)
    part = integrals.partition(positions, BOUNDS, imp)
    c = part.centroids
    gaps = [np.linalg.norm(c[i] - c[j]) for i in range(3) for j in range(i + 1, 3)]
    assert min(gaps) > 1.0
    assert part.masses.sum() == pytest.approx(1.0, abs=1e-12)


def test_coincident_group_beside_other_agents():
    positions = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [100.0, 50.0], [-150.0, 20.0],
                          [100.0, 50.0]])
    _check_partition(positions)


def test_coincident_agents_in_a_corner_may_leave_empty_cells():
    positions = np.repeat(np.array([[BOUNDS[0], BOUNDS[2]]]), 5, axis=0)
    cells = _check_partition(positions)
    assert sum(len(c) == 0 for c in cells) >= 1
    imp_free = [len(c) for c in cells]
    assert max(imp_free) >= 3


def test_agents_on_the_boundary_and_corners():
    positions = np.array([[-225.0, 0.0], [325.0, 10.0], [0.0, -225.0], [0.0, 225.0],
                          [325.0, 225.0], [50.0, 50.0]])
    cells = _check_partition(positions)
    _check_nearest(positions, cells)


@pytest.mark.parametrize("positions", [
    np.column_stack([np.linspace(-200, 300, 6), np.zeros(6)]),
    np.column_stack([np.zeros(5), np.linspace(-200, 200, 5)]),
    np.column_stack([np.linspace(-200, 300, 7), np.linspace(-200, 200, 7)]),
])
def test_collinear_agents(positions):
    cells = _check_partition(positions)
    _check_nearest(positions, cells)


def test_bad_positions_are_rejected():
    with pytest.raises(ValueError, match="positions"):
        voronoi.bounded_cells(np.zeros((0, 2)), BOUNDS)
    with pytest.raises(ValueError, match="positions"):
        voronoi.bounded_cells(np.array([[np.nan, 0.0]]), BOUNDS)
    with pytest.raises(ValueError, match="bounds"):
        voronoi.bounded_cells(np.zeros((1, 2)), (1, 0, 0, 1))


def test_tight_cluster_of_many_agents():
    rng = np.random.default_rng(21)
    positions = np.array([-220.0, -140.0]) + rng.uniform(-0.5, 0.5, size=(300, 2))
    positions[:10] = positions[10]  # and a coincident group inside it
    _check_partition(positions, n_samples=1500)


def test_many_collinear_agents():
    positions = np.column_stack([np.linspace(-224, 324, 200), np.full(200, 17.0)])
    cells = _check_partition(positions, n_samples=1500)
    _check_nearest(positions, cells)
