"""Cell integrals against the independent reference (tests/support/reference_integrator.py):
random, clustered, plume-cut, staged and converged layouts; the numba kernel API."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from planner import importance, integrals, scenario
from tests.support.reference_integrator import RawPhi, cell_reference, polygon_moments, region_mass

REL = 1e-6  # required: masses and losses within 1e-6 relative, centroids within 1 mm
CENTROID_M = 1e-3


@pytest.fixture(scope="module")
def sarasota():
    return importance.from_scenario(scenario.load("configs/sarasota.yaml"))


@pytest.fixture(scope="module")
def gaussian():
    # the paper's velocity-limit experiment format (sigma 30 x 15 on [-100,100] x [-50,50])
    return importance.Importance(bounds=(-100.0, 100.0, -50.0, 50.0), spill=(0.0, 0.0),
                                 sigma_x=30.0, sigma_y=15.0, wind=None, attraction=False,
                                 kind="gaussian")


def _raw(imp):
    return RawPhi(imp.spill, imp.sigma_x, imp.sigma_y, imp.wind, imp.attraction, imp.offset,
                  imp.bounds, w_plume=imp.w_plume, w_attraction=imp.w_attraction)


_Z_CACHE: dict[int, float] = {}


def _z(imp) -> float:
    key = id(imp)
    if key not in _Z_CACHE:
        _Z_CACHE[key] = region_mass(_raw(imp), levels=7)
    return _Z_CACHE[key]


def _compare(imp, positions, levels=5):
    positions = np.asarray(positions, dtype=float)
    part = integrals.partition(positions, imp.bounds, imp)
    raw = _raw(imp)
    z = _z(imp)
    assert part.masses.sum() == pytest.approx(1.0, abs=1e-12)
    worst = 0.0
    for i, cell in enumerate(part.cells):
        mass, centroid, loss = cell_reference(cell, raw, positions[i], z, levels)
        if mass == 0.0:
            assert part.masses[i] == 0.0
            continue
        assert part.masses[i] == pytest.approx(mass, rel=REL)
        assert part.losses[i] == pytest.approx(loss, rel=REL)
        err = float(np.max(np.abs(part.centroids[i] - centroid)))
        assert err < CENTROID_M
        worst = max(worst, abs(part.masses[i] / mass - 1), abs(part.losses[i] / loss - 1))
    return part, worst


def _lloyd(imp, positions, steps):
    pos = np.asarray(positions, dtype=float)
    for _ in range(steps):
        pos = integrals.partition(pos, imp.bounds, imp).centroids
    return pos


def test_random_layouts(sarasota):
    rng = np.random.default_rng(11)
    for n in (1, 4, 9):
        pos = np.column_stack([rng.uniform(-225, 325, n), rng.uniform(-225, 225, n)])
        _compare(sarasota, pos)


def test_clustered_layout(sarasota):
    rng = np.random.default_rng(12)
    pos = np.array([-220.0, -140.0]) + rng.normal(0.0, 0.5, size=(5, 2))
    _compare(sarasota, pos)


def test_staged_coincident_layout(sarasota):
    part, _ = _compare(sarasota, np.repeat([[-220.0, -140.0]], 4, axis=0))
    assert len({tuple(np.round(c, 6)) for c in part.centroids}) == 4


def test_cells_cutting_the_narrow_plume(sarasota):
    # bisectors crossing the 10 m wide plume at every angle, cells a few sigma wide
    pos = [[262.0, 30.0], [271.0, 35.0], [266.0, -20.0], [290.0, 100.0], [250.0, 150.0],
           [266.5, 80.0], [240.0, 20.0]]
    _, worst = _compare(sarasota, pos)
    assert worst < 1e-9  # converged far below the requirement, not just inside it


def test_nearly_vertical_bisector_through_the_plume(sarasota):
    # two agents side by side: their bisector is a nearly vertical line at the plume centre
    _compare(sarasota, [[256.5, 30.0], [276.5, 30.001], [266.5, -150.0]])


def test_converged_layout_has_kinks_resolved(sarasota):
    pos = _lloyd(sarasota, np.repeat([[-220.0, -140.0]], 4, axis=0), 400)
    part, worst = _compare(sarasota, pos)
    assert worst < 1e-9
    # the converged cells meet along nearly vertical edges
    steep = 0
    for cell in part.cells:
        e = np.roll(cell, -1, axis=0) - cell
        steep += int(np.sum((np.abs(e[:, 0]) < 0.02 * np.abs(e[:, 1])) & (np.abs(e[:, 1]) > 50)))
    assert steep >= 2


def test_plain_gaussian_kind(gaussian):
    rng = np.random.default_rng(13)
    pos = np.column_stack([rng.uniform(-100, 100, 6), rng.uniform(-50, 50, 6)])
    _compare(gaussian, pos)
    _compare(gaussian, np.repeat([[-80.0, -40.0]], 3, axis=0))


def test_plume_without_attraction_or_offset():
    imp = importance.Importance(bounds=(-225.0, 325.0, -225.0, 225.0), spill=(266.5, 30.0),
                                sigma_x=10.0, sigma_y=120.0, wind=(0.1, 20.0),
                                attraction=False, offset=0.0)
    # cells where the plume alone is everything, some of them far down its tails
    _compare(imp, [[262.0, 30.0], [271.0, 60.0], [230.0, -60.0], [200.0, 150.0]])


@pytest.mark.extended
def test_normalised_terms_reading(sarasota):
    """Plume and attraction each normalised to 1 before the sum (planner.importance)."""
    imp = importance.Importance(bounds=sarasota.bounds, spill=sarasota.spill,
                                sigma_x=sarasota.sigma_x, sigma_y=sarasota.sigma_y,
                                wind=sarasota.wind, attraction=True, offset=1e-12,
                                normalise_terms=True)
    # the weights, found independently from the reference's own region integrals
    plume_only = RawPhi(imp.spill, imp.sigma_x, imp.sigma_y, imp.wind, False, 0.0, imp.bounds)
    attr_only = RawPhi(imp.spill, imp.sigma_x, imp.sigma_y, imp.wind, True, 0.0, imp.bounds,
                       w_plume=0.0)
    w_plume = 1.0 / region_mass(plume_only, levels=7)
    w_attr = 1.0 / region_mass(attr_only, levels=7)
    assert imp.w_plume == pytest.approx(w_plume, rel=1e-9)
    assert imp.w_attraction == pytest.approx(w_attr, rel=1e-9)
    raw = RawPhi(imp.spill, imp.sigma_x, imp.sigma_y, imp.wind, True, 1e-12, imp.bounds,
                 w_plume=w_plume, w_attraction=w_attr)
    _Z_CACHE[id(imp)] = region_mass(raw, levels=7)
    assert _Z_CACHE[id(imp)] == pytest.approx(2.0, rel=1e-6)  # two unit terms + tiny offset
    _compare(imp, [[262.0, 30.0], [271.0, 60.0], [230.0, -60.0], [-220.0, -140.0]])
    _compare(imp, _lloyd(imp, [[262.0, 30.0], [271.0, 60.0], [230.0, -60.0], [0.0, 0.0]], 30))


def test_reference_is_converged(sarasota):
    """The reference converges as it refines, far below the 1e-6 being tested."""
    part = integrals.partition(np.array([[262.0, 30.0], [271.0, 35.0], [200.0, 0.0]]),
                               sarasota.bounds, sarasota)
    raw = _raw(sarasota)
    cell = part.cells[0]
    p = np.array([262.0, 30.0])
    ms = [polygon_moments(cell, raw, p, levels=lv, order=6) for lv in (1, 2, 3, 4)]
    diffs = [abs(ms[k + 1][0] - ms[k][0]) / ms[-1][0] for k in range(3)]
    assert diffs[0] > diffs[1] > diffs[2]
    fine = polygon_moments(cell, raw, p, levels=5)
    finer = polygon_moments(cell, raw, p, levels=6)
    np.testing.assert_allclose(fine, finer, rtol=1e-11)


def test_total_loss_matches_reference(sarasota):
    pos = np.array([[0.0, 0.0], [200.0, 50.0], [270.0, 20.0]])
    part = integrals.partition(pos, sarasota.bounds, sarasota)
    raw = _raw(sarasota)
    z = _z(sarasota)
    ref = sum(polygon_moments(c, raw, pos[i])[3] for i, c in enumerate(part.cells)) / z
    assert part.total_loss == pytest.approx(ref, rel=1e-9)


@njit(cache=True)
def _loss_inside_njit(positions, bounds, params):
    masses, centroids, losses = integrals.partition_kernel(positions, bounds, params)
    return losses.sum(), centroids


def test_partition_kernel_callable_from_njit(sarasota):
    pos = np.array([[0.0, 0.0], [200.0, 50.0], [270.0, 20.0], [-100.0, -100.0]])
    bounds = np.array(sarasota.bounds)
    total, centroids = _loss_inside_njit(pos, bounds, sarasota.params)
    part = integrals.partition(pos, sarasota.bounds, sarasota)
    assert total == pytest.approx(part.total_loss, rel=1e-14)
    np.testing.assert_allclose(centroids, part.centroids, rtol=1e-14)


def test_empty_cell_keeps_its_agent_still(sarasota):
    corner = np.repeat([[-225.0, -225.0]], 5, axis=0)
    part = integrals.partition(corner, sarasota.bounds, sarasota)
    empty = [i for i, c in enumerate(part.cells) if len(c) == 0]
    assert empty
    for i in empty:
        assert part.masses[i] == 0.0 and part.losses[i] == 0.0
        np.testing.assert_array_equal(part.centroids[i], corner[i])


def test_bad_input_is_a_clear_error(sarasota):
    with pytest.raises(ValueError, match="positions"):
        integrals.partition(np.zeros((3,)), sarasota.bounds, sarasota)
    with pytest.raises(ValueError, match="bounds"):
        integrals.partition(np.zeros((1, 2)), (0, 1, 0, 1), sarasota)
