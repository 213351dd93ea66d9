"""ENU <-> geodetic (WGS84) around a scenario origin, thin wrappers over pymap3d."""

from __future__ import annotations

import numpy as np
import pymap3d

from planner.scenario import Origin


def enu_to_geodetic(
    east: float | np.ndarray, north: float | np.ndarray, up: float | np.ndarray, origin: Origin
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ENU metres around `origin` -> (lat deg, lon deg, alt m above the ellipsoid)."""
    return pymap3d.enu2geodetic(east, north, up, origin.lat, origin.lon, origin.alt_m)


def geodetic_to_enu(
    lat: float | np.ndarray, lon: float | np.ndarray, alt: float | np.ndarray, origin: Origin
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat deg, lon deg, alt m) -> ENU metres around `origin`."""
    return pymap3d.geodetic2enu(lat, lon, alt, origin.lat, origin.lon, origin.alt_m)


def enu2_to_latlon(point: tuple[float, float], origin: Origin) -> tuple[float, float]:
    """A ground point [east, north] (on the origin's altitude) -> (lat, lon) as floats."""
    lat, lon, _ = enu_to_geodetic(point[0], point[1], 0.0, origin)
    return float(lat), float(lon)


def latlon_to_enu2(lat: float, lon: float, origin: Origin) -> tuple[float, float]:
    """(lat, lon) on the origin's altitude -> [east, north] metres as floats."""
    e, n, _ = geodetic_to_enu(lat, lon, origin.alt_m, origin)
    return float(e), float(n)
