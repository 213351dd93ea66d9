"""Numba kernels of the source-term estimator: the plume forward model and the readings'
log-likelihood for every particle (planner.estimation prepares the numbers).

particles (n, 5): source x, source y, log rate (g/s), wind from (degrees), log spread.
model (9,): sigma crosswind, sigma downwind (at spread 1), logistic k (<= 0: none), front
upwind (m), wind speed (m/s), noise (ppm, 1 sigma), relative noise, detection threshold
(ppm), ppm per (g/s per m/s per m^2).
"""

from __future__ import annotations

import math

from planner.jit import njit

M_SC, M_SD, M_K, M_FRONT, M_SPEED, M_NOISE, M_REL, M_THRESHOLD, M_PPM = range(9)
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@njit(cache=True)
def concentration(sx, sy, log_rate, from_deg, log_spread, x, y, model):
    """Ground-level ppm at (x, y) from one source (the importance's plume shape, scaled)."""
    a = math.radians(from_deg)
    dx = -math.sin(a)
    dy = -math.cos(a)
    ex = x - sx
    ey = y - sy
    down = dx * ex + dy * ey
    cross = dy * ex - dx * ey
    spread = math.exp(log_spread)
    sc = model[M_SC] * spread
    sd = model[M_SD] * spread
    z = 0.5 * ((cross / sc) ** 2 + (down / sd) ** 2)
    if z > 700.0:
        return 0.0
    g = math.exp(-z)
    if model[M_K] > 0.0:
        g /= 1.0 + math.exp(min(700.0, -model[M_K] * (down + model[M_FRONT])))
    peak = model[M_PPM] * math.exp(log_rate) / (model[M_SPEED] * sc * sc)
    return peak * g


@njit(cache=True)
def _log_normal_cdf(u):
    """log Phi(u), accurate far into the lower tail."""
    if u > -30.0:
        return math.log(max(0.5 * math.erfc(-u / math.sqrt(2.0)), 1e-300))
    return -0.5 * u * u - math.log(-u) - _LOG_SQRT_2PI


@njit(cache=True)
def log_likelihoods(particles, rx, ry, ppm, model, out):
    """out[i] = sum over readings of log p(reading | particle i); readings below the
    detection threshold are censored (only 'below the threshold' is used)."""
    n = particles.shape[0]
    m = rx.shape[0]
    threshold = model[M_THRESHOLD]
    noise = model[M_NOISE]
    rel = model[M_REL]
    for i in range(n):
        total = 0.0
        p = particles[i]
        for j in range(m):
            c = concentration(p[0], p[1], p[2], p[3], p[4], rx[j], ry[j], model)
            sigma = math.sqrt(noise * noise + (rel * c) ** 2) + 1e-12
            if ppm[j] >= threshold:
                r = (ppm[j] - c) / sigma
                total += -0.5 * r * r - math.log(sigma) - _LOG_SQRT_2PI
            else:
                total += _log_normal_cdf((threshold - c) / sigma)
        out[i] = total


@njit(cache=True)
def field(sources, x, y, model, out):
    """Sum of several sources' ppm at the points (sources (k, 5) as the particles)."""
    for j in range(x.shape[0]):
        total = 0.0
        for s in range(sources.shape[0]):
            p = sources[s]
            total += concentration(p[0], p[1], p[2], p[3], p[4], x[j], y[j], model)
        out[j] = total
