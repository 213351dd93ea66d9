"""Source-term estimation from the sensors' concentration readings: a particle filter.

The state of one particle is a single release: source position (x, y), log release rate,
the direction the wind blows from and a log spread (a factor on both plume widths). The
forward model is the importance's own Gaussian plume (planner.importance.PlumeSource:
Gaussian crosswind and downwind of the source, times the logistic front), scaled to ppm as
a ground-level release with ground reflection, C = rate / (pi u sigma_c^2) (sigma_z taken
equal to sigma_c), so the estimate and the importance function it becomes are one family.

Readings: ppm at a point. Noise is Gaussian, sigma = sqrt(noise_ppm^2 + (noise_rel c)^2).
A reading below the detection threshold is censored: only P(reading < threshold) is used,
which is what a sensor at its floor tells us (Hutchinson, Oh and Chen 2017, section 4).

Update: the readings' likelihood is brought in by adaptive tempering (the largest step of
the exponent that keeps the effective sample size at half the particles, Smidl and Hofman
2013 use a similar adaptive scheme), each step followed by systematic resampling and a
Liu-West jitter (shrink towards the mean by a, spread by sqrt(1 - a^2) times the particles'
standard deviation) and random-walk Metropolis moves on every reading so far (resample-move,
Gilks and Berzuini 2001), so a burst of informative readings does not collapse the cloud onto
one wrong particle.

API: `ParticleFilter(prior, config, rng).update(x, y, ppm) -> Estimate`;
`Estimate.importance() -> planner.importance.Importance` (the posterior as a mixture of
`config.components` plumes, the same interface the partition takes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner import importance as importance_mod
from planner.scenario import Estimation
from planner.scenario import Importance as ImportanceSection

# ppm per (g/s) / (m/s * m^2): mg/m^3 -> ppm at 25 C for chlorine (molar mass 70.9 g/mol),
# times 1000 mg/g, over pi.
PPM_FACTOR = 1000.0 * 24.45 / 70.9 / math.pi
JITTER_SHRINK = 0.95  # Liu-West a
MIN_JITTER = np.array([0.5, 0.5, 0.01, 0.25, 0.005])  # m, m, log, degrees, log
MAX_TEMPER_STEPS = 40
MOVE_STEPS = 3  # Metropolis moves after each resampling
MOVE_SCALE = 0.5  # proposal sd / the particles' sd


@dataclass(frozen=True)
class PlumePrior:
    """What the scenario says about the release: the centre of the filter's prior and the
    parts of the plume it does not estimate (its shape and the wind speed)."""

    section: ImportanceSection
    bounds: tuple[float, float, float, float]
    x: float
    y: float
    rate_gps: float
    from_deg: float
    sigma_c: float
    sigma_d: float
    k: float | None
    front_upwind_m: float
    speed_mps: float

    @classmethod
    def from_section(cls, section: ImportanceSection,
                     bounds: tuple[float, float, float, float]) -> PlumePrior:
        """The first source's position, all sources' rate, the wind and the plume shape."""
        srcs = section.source_list
        w = section.wind
        first = srcs[0].position
        if w is None:
            k, front, from_deg, speed = None, 0.0, 180.0, 3.0
        elif w.from_deg is None:
            k, front, from_deg, speed = w.k, first[1] - w.y0, 180.0, w.speed_mps
        else:
            k, front, from_deg, speed = w.k, w.front_upwind_m, w.from_deg, w.speed_mps
        return cls(section=section, bounds=tuple(bounds), x=float(first[0]),
                   y=float(first[1]), rate_gps=float(sum(s.rate_gps for s in srcs)),
                   from_deg=float(from_deg), sigma_c=section.sigma_x, sigma_d=section.sigma_y,
                   k=k, front_upwind_m=float(front), speed_mps=float(speed))

    def model(self, config: Estimation) -> np.ndarray:
        """The forward model's constants (planner._estimation_kernels layout)."""
        return np.array([self.sigma_c, self.sigma_d, self.k or 0.0, self.front_upwind_m,
                         self.speed_mps, config.noise_ppm, config.noise_rel,
                         config.threshold_ppm, PPM_FACTOR])

    def sources(self) -> np.ndarray:
        """Every source of the section as particle rows (for a true field)."""
        rows = []
        for s in self.section.source_list:
            rows.append([s.position[0], s.position[1], math.log(s.rate_gps), self.from_deg,
                         0.0])
        return np.array(rows, dtype=np.float64)


def true_field(prior: PlumePrior, config: Estimation, x: np.ndarray,
               y: np.ndarray) -> np.ndarray:
    """The ppm the plume described by `prior` (every source) puts at the points."""
    from planner._estimation_kernels import field

    x = np.ascontiguousarray(x, dtype=np.float64).ravel()
    y = np.ascontiguousarray(y, dtype=np.float64).ravel()
    out = np.empty(x.size)
    field(prior.sources(), x, y, prior.model(config), out)
    return out


def simulate_readings(prior: PlumePrior, config: Estimation, x: np.ndarray, y: np.ndarray,
                      rng: np.random.Generator) -> np.ndarray:
    """Noisy readings (ppm, never negative) of the plume `prior` describes."""
    c = true_field(prior, config, x, y)
    noisy = c + config.noise_ppm * rng.standard_normal(c.size) \
        + config.noise_rel * c * rng.standard_normal(c.size)
    return np.maximum(noisy, 0.0)


def _angle_diff(a: np.ndarray | float, b: float) -> np.ndarray | float:
    return (np.asarray(a) - b + 180.0) % 360.0 - 180.0


@dataclass(frozen=True)
class Estimate:
    """The posterior after some readings."""

    prior: PlumePrior
    particles: np.ndarray  # (n, 5)
    weights: np.ndarray  # (n,), sum 1
    readings: int  # used so far
    above_threshold: int  # of them, at or above the detection threshold
    components: int

    @property
    def source(self) -> tuple[float, float]:
        m = self.weights @ self.particles[:, :2]
        return float(m[0]), float(m[1])

    @property
    def source_cov(self) -> np.ndarray:
        d = self.particles[:, :2] - np.array(self.source)
        return (self.weights[:, None] * d).T @ d

    def ellipse(self, level: float = 2.0) -> tuple[float, float, float]:
        """(semi-major m, semi-minor m, major axis bearing deg) at `level` sigma."""
        vals, vecs = np.linalg.eigh(self.source_cov)
        vals = np.maximum(vals, 0.0)
        major = vecs[:, 1]
        bearing = math.degrees(math.atan2(major[0], major[1])) % 180.0
        return (level * math.sqrt(vals[1]), level * math.sqrt(vals[0]), bearing)

    @property
    def wind_from_deg(self) -> float:
        a = np.radians(self.particles[:, 3])
        s, c = self.weights @ np.sin(a), self.weights @ np.cos(a)
        return float(math.degrees(math.atan2(s, c)) % 360.0)

    @property
    def rate_gps(self) -> float:
        return float(math.exp(self.weights @ self.particles[:, 2]))

    @property
    def spread(self) -> float:
        return float(math.exp(self.weights @ self.particles[:, 4]))

    @property
    def share_above_threshold(self) -> float:
        return self.above_threshold / self.readings if self.readings else 0.0

    def source_error_m(self, truth: PlumePrior) -> float:
        return float(math.dist(self.source, (truth.x, truth.y)))

    def wind_error_deg(self, truth: PlumePrior) -> float:
        return float(abs(_angle_diff(self.wind_from_deg, truth.from_deg)))

    def summary(self, truth: PlumePrior | None = None) -> dict[str, float | list[float]]:
        major, minor, bearing = self.ellipse()
        out: dict[str, float | list[float]] = {
            "source_enu": list(self.source), "ellipse_2sigma_m": [major, minor, bearing],
            "wind_from_deg": self.wind_from_deg, "rate_gps": self.rate_gps,
            "readings": self.readings, "share_above_threshold": self.share_above_threshold}
        if truth is not None:
            out["source_error_m"] = self.source_error_m(truth)
            out["wind_error_deg"] = self.wind_error_deg(truth)
        return out

    def importance(self) -> importance_mod.Importance:
        """The posterior's plume as phi: `components` plumes drawn from the particles
        (systematic, fixed offset: deterministic), each weighted by its count times its
        rate, plus the prior section's attraction (about the posterior mean) and offset."""
        p = self.prior
        k = self.components
        cum = np.cumsum(self.weights)
        picks = np.searchsorted(cum, (np.arange(k) + 0.5) / k)
        picks = np.minimum(picks, len(self.weights) - 1)
        idx, counts = np.unique(picks, return_counts=True)
        rates = counts * np.exp(self.particles[idx, 2])
        shares = rates / rates.sum()
        xmin, xmax, ymin, ymax = p.bounds
        sources = []
        for i, share in zip(idx.tolist(), shares.tolist(), strict=True):
            x, y, _, from_deg, log_spread = self.particles[i]
            spread = math.exp(log_spread)
            sources.append(importance_mod.PlumeSource(
                x=float(min(max(x, xmin), xmax)), y=float(min(max(y, ymin), ymax)),
                weight=float(share), from_deg=float(from_deg % 360.0),
                sigma_x=p.sigma_c * spread, sigma_y=p.sigma_d * spread, k=p.k,
                front_upwind_m=p.front_upwind_m))
        sx, sy = self.source
        spill = (min(max(sx, xmin), xmax), min(max(sy, ymin), ymax))
        sec = p.section
        use_attraction = sec.attraction if sec.kind == "plume" else (
            "attraction" in sec.model_fields_set and sec.attraction)
        w = sec.weights
        return importance_mod.Importance(
            bounds=p.bounds, spill=spill, sigma_x=p.sigma_c, sigma_y=p.sigma_d, wind=None,
            attraction=use_attraction, offset=sec.offset, kind=sec.kind,
            normalise_terms=sec.normalise_terms, sources=tuple(sources),
            weights=(w.plume, w.attraction, w.offset))


class ParticleFilter:
    """Particles over (source x, y, log rate, wind from, log spread); see the module note."""

    def __init__(self, prior: PlumePrior, config: Estimation, rng: np.random.Generator,
                 ) -> None:
        self.prior = prior
        self.config = config
        self.rng = rng
        self.model = prior.model(config)
        n = config.particles
        xmin, xmax, ymin, ymax = prior.bounds
        parts = np.empty((n, 5))
        parts[:, 0] = np.clip(prior.x + config.source_sd_m * rng.standard_normal(n), xmin, xmax)
        parts[:, 1] = np.clip(prior.y + config.source_sd_m * rng.standard_normal(n), ymin, ymax)
        parts[:, 2] = math.log(prior.rate_gps) + config.rate_log_sd * rng.standard_normal(n)
        parts[:, 3] = prior.from_deg + config.wind_sd_deg * rng.standard_normal(n)
        parts[:, 4] = config.spread_log_sd * rng.standard_normal(n)
        self.particles = parts
        self.weights = np.full(n, 1.0 / n)
        self.readings = 0
        self.above = 0
        empty = np.zeros(0)
        self._seen: tuple[np.ndarray, np.ndarray, np.ndarray] = (empty, empty, empty)

    def estimate(self) -> Estimate:
        return Estimate(self.prior, self.particles.copy(), self.weights.copy(), self.readings,
                        self.above, self.config.components)

    def _loglik(self, x: np.ndarray, y: np.ndarray, ppm: np.ndarray) -> np.ndarray:
        from planner._estimation_kernels import log_likelihoods

        out = np.empty(self.particles.shape[0])
        log_likelihoods(self.particles, x, y, ppm, self.model, out)
        return out

    def update(self, x: np.ndarray, y: np.ndarray, ppm: np.ndarray) -> Estimate:
        """Bring in readings (ENU metres, ppm); NaN or negative ppm must be dropped before."""
        x = np.ascontiguousarray(x, dtype=np.float64).ravel()
        y = np.ascontiguousarray(y, dtype=np.float64).ravel()
        ppm = np.ascontiguousarray(ppm, dtype=np.float64).ravel()
        if not (x.size == y.size == ppm.size):
            raise ValueError("update: x, y and ppm must have the same length")
        if x.size == 0:
            return self.estimate()
        old = self._seen
        self.readings += x.size
        self.above += int((ppm >= self.config.threshold_ppm).sum())
        n = self.particles.shape[0]
        beta = 0.0
        loglik = self._loglik(x, y, ppm)
        for _ in range(MAX_TEMPER_STEPS):
            step = self._temper_step(loglik, 1.0 - beta, 0.5 * n)
            with np.errstate(divide="ignore"):
                logw = np.log(self.weights) + step * loglik
            logw -= logw.max()
            w = np.exp(logw)
            self.weights = w / w.sum()
            beta += step
            done = beta >= 1.0 - 1e-12
            if done and 1.0 / np.sum(self.weights**2) >= 0.5 * n:
                break
            self._resample_and_jitter()
            loglik = self._move(old, (x, y, ppm), 1.0 if done else beta)
            if done:
                break
        self._seen = tuple(np.concatenate([a, b]) for a, b in zip(old, (x, y, ppm),
                                                                  strict=True))
        return self.estimate()

    def _log_prior(self, parts: np.ndarray) -> np.ndarray:
        c = self.config
        p = self.prior
        z = (((parts[:, 0] - p.x) / c.source_sd_m) ** 2 + ((parts[:, 1] - p.y) / c.source_sd_m) ** 2
             + ((parts[:, 2] - math.log(p.rate_gps)) / c.rate_log_sd) ** 2
             + ((parts[:, 3] - p.from_deg) / c.wind_sd_deg) ** 2
             + (parts[:, 4] / c.spread_log_sd) ** 2)
        return -0.5 * z

    def _target(self, old, new, beta: float) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
        """(log prior + log lik of the earlier readings + beta log lik of the new, log lik
        of the new) for the current particles."""
        new_ll = self._loglik(*new)
        old_ll = self._loglik(*old) if old[0].size else 0.0
        return self._log_prior(self.particles) + old_ll + beta * new_ll, new_ll

    def _move(self, old, new, beta: float) -> np.ndarray:  # noqa: ANN001
        """Random-walk Metropolis moves at the current tempered target (resample-move), so
        the resampled duplicates spread out again; returns the new readings' log lik."""
        target, new_ll = self._target(old, new, beta)
        sd = np.maximum(np.sqrt(np.var(self.particles, axis=0)), MIN_JITTER)
        xmin, xmax, ymin, ymax = self.prior.bounds
        for _ in range(MOVE_STEPS):
            keep = self.particles
            prop = keep + MOVE_SCALE * sd * self.rng.standard_normal(keep.shape)
            inside = ((prop[:, 0] >= xmin) & (prop[:, 0] <= xmax) & (prop[:, 1] >= ymin)
                      & (prop[:, 1] <= ymax))
            self.particles = prop
            t_prop, ll_prop = self._target(old, new, beta)
            accept = inside & (np.log(self.rng.random(len(prop))) < t_prop - target)
            self.particles = np.where(accept[:, None], prop, keep)
            target = np.where(accept, t_prop, target)
            new_ll = np.where(accept, ll_prop, new_ll)
        return new_ll

    def _temper_step(self, loglik: np.ndarray, remaining: float, target: float) -> float:
        """The largest exponent step <= remaining with ESS >= target (bisection)."""
        with np.errstate(divide="ignore"):
            logw0 = np.log(self.weights)

        def ess(step: float) -> float:
            lw = logw0 + step * loglik
            lw -= lw.max()
            w = np.exp(lw)
            w /= w.sum()
            return 1.0 / float(np.sum(w * w))

        if ess(remaining) >= target:
            return remaining
        lo, hi = 0.0, remaining
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            if ess(mid) >= target:
                lo = mid
            else:
                hi = mid
        return max(lo, 1e-6 * remaining)

    def _resample_and_jitter(self) -> None:
        n = self.particles.shape[0]
        positions = (self.rng.random() + np.arange(n)) / n
        idx = np.minimum(np.searchsorted(np.cumsum(self.weights), positions), n - 1)
        mean = self.weights @ self.particles
        var = self.weights @ (self.particles - mean) ** 2
        sd = np.maximum(np.sqrt(var), MIN_JITTER)
        a = JITTER_SHRINK
        parts = a * self.particles[idx] + (1.0 - a) * mean
        parts += math.sqrt(1.0 - a * a) * sd * self.rng.standard_normal(parts.shape)
        xmin, xmax, ymin, ymax = self.prior.bounds
        parts[:, 0] = np.clip(parts[:, 0], xmin, xmax)
        parts[:, 1] = np.clip(parts[:, 1], ymin, ymax)
        self.particles = parts
        self.weights = np.full(n, 1.0 / n)
