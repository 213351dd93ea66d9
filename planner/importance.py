"""Importance function phi over the region Q (paper section 6), normalised to integrate to 1.

    phi_plume(x, y)      = exp(-(x-mu_x)^2 / (2 sigma_x^2) - (y-mu_y)^2 / (2 sigma_y^2))
                           * 1 / (1 + exp(-k (y - y0)))            (wind term, when given)
    phi_attraction(x, y) = 1 - (|q - q_spill| / D)^6,  D = farthest corner of Q from the spill
    phi                  = (phi_plume + phi_attraction + phi_offset) / Z,   integral over Q = 1

The paper writes the composite as a plain sum, which is the default. Its offset section
(the offset "contributes only 2.48e-7 of total normalized importance": 1e-12 x |Q| with a
plume that integrates to 1) suggests the terms may have been normalised before they were
added; `normalise_terms=True` reads it that way: plume and attraction each integrate to 1
over Q before the sum, so the plume carries half of the importance instead of ~2 %.

Kind "plume" is the paper's composite function. Kind "gaussian" is the plain Gaussian of the
velocity-limit experiments: the Gaussian plus the offset, with the wind term only when the
scenario gives one and the attraction only when the scenario asks for it explicitly.

`Importance.params` is a flat float64 array read by the numba kernels (planner._quadrature):
the parameters, the normaliser, the plume's x breakpoints, and tables of the plume's y
antiderivatives (so cell integrals of the plume need quadrature in x only). This module does
not import numba; it only prepares numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.special import erf, expit

# Layout of Importance.params (indices into the flat array).
P_MUX, P_MUY, P_SX, P_SY = 0, 1, 2, 3
P_HAS_WIND, P_K, P_Y0 = 4, 5, 6
P_HAS_ATTR, P_D = 7, 8
P_OFFSET, P_SCALE = 9, 10
P_HY = 11  # length scale of the plume's y factor (sigma_y, or 1/k with wind if shorter)
P_NXB, P_XB_START = 12, 13  # x breakpoints of the plume's Gaussian in x
P_TAB_Y0, P_TAB_H, P_TAB_N, P_TAB_START = 14, 15, 16, 17
P_W_PLUME, P_W_ATTR = 18, 19  # weights of the plume and attraction terms in the sum
HEADER_SIZE = 20

# y antiderivative tables: G_k(y) = int_{ymin}^{y} (t - mu_y)^k g(t) dt, k = 0, 1, 2, with
# g the plume's y factor (Gaussian times logistic), their derivatives F_k = (y-mu_y)^k g and
# second derivatives F'_k, for quintic Hermite interpolation (blocks G0-2, F0-2, F'0-2).
TABLE_BLOCKS = 9
# Nodes per plume length scale: quintic Hermite error ~ (h/hy)^6 / 46080, below 1e-13.
TABLE_NODES_PER_SCALE = 32
TABLE_MAX_NODES = 200_001

# Plume x breakpoints in units of sigma_x: a fine core, then steps of at most 6 in the
# exponent z^2/2 so each slab sees a Gaussian that Gauss-Legendre resolves to ~1e-10.
_CORE_Z = (0.0, 1.0, 2.0, 3.0)
_EXPONENT_STEP = 6.0
_Z_MAX = 40.0  # exp(-800) underflows to zero


def plume(x: np.ndarray, y: np.ndarray, spill: tuple[float, float], sigma_x: float,
          sigma_y: float) -> np.ndarray:
    """Unnormalised Gaussian plume, peak 1 at the spill."""
    dx = (np.asarray(x, dtype=float) - spill[0]) / sigma_x
    dy = (np.asarray(y, dtype=float) - spill[1]) / sigma_y
    return np.exp(-0.5 * (dx * dx + dy * dy))


def wind(y: np.ndarray, k: float, y0: float) -> np.ndarray:
    """Logistic wind term 1 / (1 + exp(-k (y - y0))): wind from -y toward +y."""
    return expit(k * (np.asarray(y, dtype=float) - y0))


def attraction_range(spill: tuple[float, float],
                     bounds: tuple[float, float, float, float]) -> float:
    """D: the largest distance from the spill to the boundary of Q (its farthest corner)."""
    xmin, xmax, ymin, ymax = bounds
    dx = max(abs(spill[0] - xmin), abs(spill[0] - xmax))
    dy = max(abs(spill[1] - ymin), abs(spill[1] - ymax))
    return math.hypot(dx, dy)


def attraction(x: np.ndarray, y: np.ndarray, spill: tuple[float, float],
               d: float) -> np.ndarray:
    """Artificial attraction 1 - (|q - q_spill| / D)^6 (1 at the spill, 0 at distance D)."""
    r2 = ((np.asarray(x, dtype=float) - spill[0]) ** 2
          + (np.asarray(y, dtype=float) - spill[1]) ** 2) / (d * d)
    return 1.0 - r2 * r2 * r2


def offset(x: np.ndarray, value: float = 1e-12) -> np.ndarray:
    """The constant offset that keeps far cells from underflowing."""
    return np.full(np.shape(x), value, dtype=float)


@dataclass
class Importance:
    """phi over Q = bounds, normalised; picklable (plain numbers and numpy arrays)."""

    bounds: tuple[float, float, float, float]
    spill: tuple[float, float]
    sigma_x: float
    sigma_y: float
    wind: tuple[float, float] | None = None  # (k, y0)
    attraction: bool = True
    offset: float = 1e-12
    kind: str = "plume"
    normalise_terms: bool = False
    d: float = field(init=False)
    w_plume: float = field(init=False)
    w_attraction: float = field(init=False)
    normaliser: float = field(init=False)
    params: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        xmin, xmax, ymin, ymax = self.bounds
        if not (xmin < xmax and ymin < ymax):
            raise ValueError(f"bounds {self.bounds}: expected xmin < xmax and ymin < ymax")
        if self.sigma_x <= 0 or self.sigma_y <= 0:
            raise ValueError(f"sigma_x, sigma_y = {self.sigma_x}, {self.sigma_y}: must be > 0")
        if self.offset < 0:
            raise ValueError(f"offset = {self.offset}: must be >= 0")
        self.bounds = tuple(float(b) for b in self.bounds)  # type: ignore[assignment]
        self.spill = (float(self.spill[0]), float(self.spill[1]))
        self.d = attraction_range(self.spill, self.bounds)
        self.params = _build_params(self)
        self.normaliser = float(1.0 / self.params[P_SCALE])

    def raw(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """phi before normalisation: plume (x wind) + attraction + offset."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        val = self.w_plume * plume(x, y, self.spill, self.sigma_x, self.sigma_y)
        if self.wind is not None:
            val = val * wind(y, *self.wind)
        if self.attraction:
            val = val + self.w_attraction * attraction(x, y, self.spill, self.d)
        return val + self.offset

    def evaluate(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Normalised phi at the points (x, y); integrates to 1 over the bounds."""
        return self.raw(x, y) / self.normaliser

    __call__ = evaluate


def from_scenario(scenario) -> Importance:  # noqa: ANN001 (planner.scenario.Scenario)
    """The scenario's importance function over its region."""
    imp = scenario.importance
    wind_term = (imp.wind.k, imp.wind.y0) if imp.wind is not None else None
    if imp.kind == "plume":
        use_attraction = imp.attraction
    else:  # the plain Gaussian: attraction only when the file asks for it
        use_attraction = "attraction" in imp.model_fields_set and imp.attraction
    return Importance(
        bounds=scenario.region.bounds, spill=tuple(imp.spill), sigma_x=imp.sigma_x,
        sigma_y=imp.sigma_y, wind=wind_term, attraction=use_attraction, offset=imp.offset,
        kind=imp.kind, normalise_terms=imp.normalise_terms,
    )


# Parameter array ------------------------------------------------------------------------

def _y_factor(imp: Importance, y: np.ndarray) -> np.ndarray:
    g = np.exp(-0.5 * ((y - imp.spill[1]) / imp.sigma_y) ** 2)
    if imp.wind is not None:
        g = g * wind(y, *imp.wind)
    return g


def _y_factor_slope(imp: Importance, y: np.ndarray) -> np.ndarray:
    """d/dy of the plume's y factor."""
    rate = -(y - imp.spill[1]) / imp.sigma_y**2
    if imp.wind is not None:
        k, y0 = imp.wind
        rate = rate + k * expit(-k * (y - y0))  # d/dy log(logistic) = k (1 - logistic)
    return _y_factor(imp, y) * rate


def _y_tables(imp: Importance, hy: float) -> tuple[float, float, np.ndarray]:
    """Nodes and (G0-2, F0-2, F'0-2) tables over [ymin, ymax]."""
    _, _, ymin, ymax = imp.bounds
    n = int(math.ceil((ymax - ymin) / (hy / TABLE_NODES_PER_SCALE))) + 1
    n = max(3, min(n, TABLE_MAX_NODES))
    nodes = np.linspace(ymin, ymax, n)
    h = (ymax - ymin) / (n - 1)
    # Each interval exactly enough for a smooth integrand: 12-point Gauss-Legendre.
    t, w = np.polynomial.legendre.leggauss(12)
    ys = nodes[:-1, None] + 0.5 * h * (t[None, :] + 1.0)
    wy = 0.5 * h * w[None, :]
    g = _y_factor(imp, ys)
    dy = ys - imp.spill[1]
    tables = np.empty((TABLE_BLOCKS, n))
    gn = _y_factor(imp, nodes)
    sn = _y_factor_slope(imp, nodes)
    dn = nodes - imp.spill[1]
    for k in range(3):
        pieces = (wy * g * dy**k).sum(axis=1)
        tables[k, 0] = 0.0
        tables[k, 1:] = np.cumsum(pieces)
        tables[3 + k] = gn * dn**k
        tables[6 + k] = sn * dn**k + (k * dn ** (k - 1) * gn if k > 0 else 0.0)
    return float(ymin), float(h), tables


def _x_breaks(imp: Importance) -> np.ndarray:
    z = list(_CORE_Z)
    while z[-1] < _Z_MAX:
        z.append(math.sqrt(z[-1] ** 2 + 2.0 * _EXPONENT_STEP))
    zs = np.array(sorted({-v for v in z} | set(z)))
    xs = imp.spill[0] + imp.sigma_x * zs
    xmin, xmax, _, _ = imp.bounds
    return xs[(xs > xmin) & (xs < xmax)]


def _attraction_integral(imp: Importance) -> float:
    """Exact integral over Q of the degree-6 polynomial attraction (Gauss-Legendre 5x5)."""
    xmin, xmax, ymin, ymax = imp.bounds
    t, w = np.polynomial.legendre.leggauss(5)
    xs = 0.5 * (xmin + xmax) + 0.5 * (xmax - xmin) * t
    ys = 0.5 * (ymin + ymax) + 0.5 * (ymax - ymin) * t
    vals = attraction(xs[:, None], ys[None, :], imp.spill, imp.d)
    return float(0.25 * (xmax - xmin) * (ymax - ymin) * (w[:, None] * w[None, :] * vals).sum())


def _build_params(imp: Importance) -> np.ndarray:
    xmin, xmax, ymin, ymax = imp.bounds
    hy = imp.sigma_y
    if imp.wind is not None:
        hy = min(hy, 1.0 / imp.wind[0])
    tab_y0, tab_h, tables = _y_tables(imp, hy)
    xb = _x_breaks(imp)
    # Z: plume integral is separable (erf in x times the tabulated y integral).
    sx2 = math.sqrt(2.0) * imp.sigma_x
    gx_int = 0.5 * math.sqrt(math.pi) * sx2 * (
        erf((xmax - imp.spill[0]) / sx2) - erf((xmin - imp.spill[0]) / sx2))
    plume_int = gx_int * tables[0, -1]
    attr_int = _attraction_integral(imp) if imp.attraction else 0.0
    imp.w_plume = 1.0 / plume_int if imp.normalise_terms and plume_int > 0 else 1.0
    imp.w_attraction = 1.0 / attr_int if imp.normalise_terms and attr_int > 0 else 1.0
    z_total = (imp.w_plume * plume_int + imp.w_attraction * attr_int
               + imp.offset * (xmax - xmin) * (ymax - ymin))
    if not z_total > 0:
        raise ValueError("importance integrates to zero over the region")

    header = np.zeros(HEADER_SIZE)
    header[P_MUX], header[P_MUY] = imp.spill
    header[P_SX], header[P_SY] = imp.sigma_x, imp.sigma_y
    if imp.wind is not None:
        header[P_HAS_WIND], header[P_K], header[P_Y0] = 1.0, imp.wind[0], imp.wind[1]
    header[P_HAS_ATTR] = 1.0 if imp.attraction else 0.0
    header[P_D] = imp.d
    header[P_OFFSET] = imp.offset
    header[P_SCALE] = 1.0 / z_total
    header[P_HY] = hy
    header[P_NXB] = len(xb)
    header[P_XB_START] = HEADER_SIZE
    header[P_TAB_Y0], header[P_TAB_H], header[P_TAB_N] = tab_y0, tab_h, tables.shape[1]
    header[P_TAB_START] = HEADER_SIZE + len(xb)
    header[P_W_PLUME], header[P_W_ATTR] = imp.w_plume, imp.w_attraction
    return np.concatenate([header, xb, tables.ravel()])
