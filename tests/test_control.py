"""The velocity-limited, deadbanded centroid-seeking law (numpy and numba forms)."""

from __future__ import annotations

import numpy as np
import pytest

from planner.control import seek_centroids_kernel, velocity


def _both(p, c, s, k, delta):
    p = np.asarray(p, dtype=float)
    c = np.asarray(c, dtype=float)
    s = np.asarray(s, dtype=float)
    k = np.asarray(k, dtype=float)
    u_np = velocity(p, c, s, k, delta)
    u_nb = seek_centroids_kernel(p, c, s, k, delta)
    np.testing.assert_allclose(u_nb, u_np, rtol=1e-15, atol=0)
    return u_np


def test_saturates_at_the_speed_limit_far_from_the_centroid():
    u = _both([[0.0, 0.0]], [[300.0, 400.0]], [15.0], [1.0], 0.02)
    assert np.hypot(*u[0]) == pytest.approx(15.0)
    np.testing.assert_allclose(u[0] / 15.0, [0.6, 0.8])  # along C - P


def test_proportional_below_the_limit():
    u = _both([[1.0, 1.0]], [[1.3, 1.4]], [1.25], [2.0], 0.02)
    np.testing.assert_allclose(u[0], [0.6, 0.8])  # K (C - P), |.| = 1.0 < 1.25


def test_gain_scales_speed_until_saturation():
    p = np.zeros((3, 2))
    c = np.tile([[0.0, 1.0]], (3, 1))
    u = _both(p, c, [10.0, 10.0, 10.0], [0.5, 1.0, 20.0], 0.02)
    np.testing.assert_allclose(u[:, 1], [0.5, 1.0, 10.0])
    np.testing.assert_allclose(u[:, 0], 0.0)


def test_deadband_stops_the_agent():
    p = np.zeros((3, 2))
    c = np.array([[0.02, 0.0], [0.0, 0.019], [0.0201, 0.0]])
    u = _both(p, c, [1.0] * 3, [1.0] * 3, 0.02)
    np.testing.assert_array_equal(u[:2], 0.0)  # |C - P| <= delta: u = 0
    assert u[2, 0] == pytest.approx(0.0201)


def test_agent_on_its_centroid_without_deadband_does_not_divide_by_zero():
    u = _both([[5.0, 5.0]], [[5.0, 5.0]], [1.0], [1.0], 0.0)
    np.testing.assert_array_equal(u, 0.0)


def test_per_agent_limits_in_one_call():
    rng = np.random.default_rng(4)
    p = rng.uniform(-200, 200, (20, 2))
    c = rng.uniform(-200, 200, (20, 2))
    s = rng.uniform(0.5, 15, 20)
    k = rng.uniform(0.1, 3, 20)
    u = _both(p, c, s, k, 0.02)
    d = c - p
    expect = np.minimum(k * np.hypot(*d.T), s)
    np.testing.assert_allclose(np.hypot(*u.T), expect)
    cos = (u * d).sum(axis=1) / (np.hypot(*u.T) * np.hypot(*d.T))
    np.testing.assert_allclose(cos, 1.0)
