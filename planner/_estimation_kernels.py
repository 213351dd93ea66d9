"""Numba kernels of the source-term estimator: the plume forward model and the readings'
log-likelihood for every particle (planner.estimation prepares the numbers).

particles (n, 5): source x, source y, log rate (g/s), wind from (degrees), log spread.
model (9,): sigma crosswind, sigma downwind (at spread 1), logistic k (<= 0: none), front
upwind (m), wind speed (m/s), noise (ppm, 1 sigma), relative noise, detection threshold
(ppm), ppm per (g/s per m/s per m^2).

Readings come pooled (planner.estimation.ReadingPool): per spot, the number of readings at or
above the threshold with the sum and the sum of squares of their ppm, and the number below.
The Gaussian log-likelihood of k readings r_i of one concentration c needs only those:
sum (r_i - c)^2 = S2 - 2 c S1 + k c^2, so a sensor that sits still costs one term however
many readings it sends.
"""

from __future__ import annotations

import math

import numpy as np

from planner.dispersion import frame_mg_m3
from planner.jit import njit, prange

M_SC, M_SD, M_K, M_FRONT, M_SPEED, M_NOISE, M_REL, M_THRESHOLD, M_PPM = range(9)
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@njit(cache=True)
def _plume_at(dx, dy, sc, sd, peak, sx, sy, x, y, model):
    """ppm at (x, y) of a source at (sx, sy) blowing along (dx, dy), widths sc / sd."""
    ex = x - sx
    ey = y - sy
    down = dx * ex + dy * ey
    cross = dy * ex - dx * ey
    z = 0.5 * ((cross / sc) ** 2 + (down / sd) ** 2)
    if z > 700.0:
        return 0.0
    g = math.exp(-z)
    if model[M_K] > 0.0:
        g /= 1.0 + math.exp(min(700.0, -model[M_K] * (down + model[M_FRONT])))
    return peak * g


@njit(cache=True)
def concentration(sx, sy, log_rate, from_deg, log_spread, x, y, model):
    """Ground-level ppm at (x, y) from one source (the importance's plume shape, scaled)."""
    a = math.radians(from_deg)
    spread = math.exp(log_spread)
    sc = model[M_SC] * spread
    peak = model[M_PPM] * math.exp(log_rate) / (model[M_SPEED] * sc * sc)
    return _plume_at(-math.sin(a), -math.cos(a), sc, model[M_SD] * spread, peak, sx, sy, x,
                     y, model)


@njit(cache=True)
def _log_normal_cdf(u):
    """log Phi(u), accurate far into the lower tail."""
    if u > -30.0:
        return math.log(max(0.5 * math.erfc(-u / math.sqrt(2.0)), 1e-300))
    return -0.5 * u * u - math.log(-u) - _LOG_SQRT_2PI


@njit(cache=True)
def _spot_term(c, n_above, s1, s2, n_below, threshold, noise2, rel):
    """log p(one spot's pooled readings | concentration c)."""
    var = noise2 + (rel * c) ** 2 + 1e-24
    total = 0.0
    if n_above > 0.0:
        sq = s2 - 2.0 * c * s1 + n_above * c * c
        total += -0.5 * sq / var - n_above * (0.5 * math.log(var) + _LOG_SQRT_2PI)
    if n_below > 0.0:
        total += n_below * _log_normal_cdf((threshold - c) / math.sqrt(var))
    return total


@njit(cache=True)
def _zero_terms(n_above, s1, s2, n_below, threshold, noise2, rel, out):
    """out[j] = spot j's term where no plume reaches it (c = 0); returns their sum."""
    at_zero = 0.0
    for j in range(out.shape[0]):
        out[j] = _spot_term(0.0, n_above[j], s1[j], s2[j], n_below[j], threshold, noise2, rel)
        at_zero += out[j]
    return at_zero


@njit(cache=True, parallel=True)
def log_likelihoods(particles, px, py, n_above, s1, s2, n_below, model, out):
    """out[i] = sum over the pooled readings of log p(readings | particle i); readings below
    the detection threshold are censored (only 'below the threshold' is used).

    Most spots lie far outside most particles' plumes, where c is 0 to machine precision and
    a spot's term is the same for every particle: those terms are summed once, and for each
    particle only the spots its plume reaches (c above 1e-9 of the noise) are corrected, by a
    cheap distance test before any exp, log or erfc."""
    n = particles.shape[0]
    m = px.shape[0]
    threshold = model[M_THRESHOLD]
    noise2 = model[M_NOISE] * model[M_NOISE]
    rel = model[M_REL]
    zero_terms = np.empty(m)
    at_zero = _zero_terms(n_above, s1, s2, n_below, threshold, noise2, rel, zero_terms)
    floor = 1e-9 * max(math.sqrt(noise2), 1e-12)
    for i in prange(n):
        p = particles[i]
        a = math.radians(p[3])
        dx = -math.sin(a)
        dy = -math.cos(a)
        spread = math.exp(p[4])
        sc = model[M_SC] * spread
        sd = model[M_SD] * spread
        peak = model[M_PPM] * math.exp(p[2]) / (model[M_SPEED] * sc * sc)
        if peak <= floor:
            out[i] = at_zero
            continue
        z_cut = math.log(peak / floor)  # beyond it c < floor: the spot's term is its zero term
        total = at_zero
        for j in range(m):
            ex = px[j] - p[0]
            ey = py[j] - p[1]
            down = dx * ex + dy * ey
            cross = dy * ex - dx * ey
            z = 0.5 * ((cross / sc) ** 2 + (down / sd) ** 2)
            if z > z_cut:
                continue
            c = _plume_at(dx, dy, sc, sd, peak, p[0], p[1], px[j], py[j], model)
            total += _spot_term(c, n_above[j], s1[j], s2[j], n_below[j], threshold, noise2,
                                rel) - zero_terms[j]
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


# The Gaussian dispersion model (planner.dispersion): particles (n, 5) = source x, y, log
# rate (g/s), wind from (degrees), stability class index (0..5 for A..F).
# dmodel (8,): height m, wind speed m/s, urban (0/1), noise ppm, relative noise, threshold
# ppm, ppm per mg/m3, unused.
DM_H, DM_SPEED, DM_URBAN, DM_NOISE, DM_REL, DM_THRESHOLD, DM_PPM = range(7)


@njit(cache=True, parallel=True)
def log_likelihoods_dispersion(particles, px, py, n_above, s1, s2, n_below, dmodel, table,
                               out):
    """As log_likelihoods, with the Gaussian dispersion model's ground-level ppm (spots
    upwind of a particle's source, or where its plume is below 1e-9 of the noise, keep their
    zero term)."""
    n = particles.shape[0]
    m = px.shape[0]
    threshold = dmodel[DM_THRESHOLD]
    noise2 = dmodel[DM_NOISE] * dmodel[DM_NOISE]
    rel = dmodel[DM_REL]
    zero_terms = np.empty(m)
    at_zero = _zero_terms(n_above, s1, s2, n_below, threshold, noise2, rel, zero_terms)
    floor = 1e-9 * max(math.sqrt(noise2), 1e-12)
    urban = int(dmodel[DM_URBAN])
    for i in prange(n):
        p = particles[i]
        cls = min(5, max(0, int(round(p[4]))))
        coef = table[urban, cls]
        rate = math.exp(p[2])
        a = math.radians(p[3])
        dx = -math.sin(a)
        dy = -math.cos(a)
        total = at_zero
        for j in range(m):
            ex = px[j] - p[0]
            ey = py[j] - p[1]
            down = dx * ex + dy * ey
            if down <= 0.0:  # upwind: zero, the spot keeps its zero term
                continue
            c = dmodel[DM_PPM] * frame_mg_m3(down, dy * ex - dx * ey, 0.0, rate,
                                             dmodel[DM_H], dmodel[DM_SPEED], coef)
            if c <= floor:
                continue
            total += _spot_term(c, n_above[j], s1[j], s2[j], n_below[j], threshold, noise2,
                                rel) - zero_terms[j]
        out[i] = total
