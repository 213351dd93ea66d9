"""Latitude/longitude ticks on the lab's map figures (`--geo-axes`), instead of ENU metres.

The figures stay drawn in ENU metres (cells, paths and the heatmap are computed there); only
the ticks move: round degree values, placed where they fall in ENU. Longitudes are read on
the axes' middle northing and latitudes on its middle easting; over a local frame of a few
kilometres the meridians' convergence shifts a tick by centimetres.
"""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from planner.geo import enu2_to_latlon, latlon_to_enu2
from planner.scenario import Scenario

LON_LABEL = "longitude (WGS84)"
LAT_LABEL = "latitude (WGS84)"


def degree_label(value: float, decimals: int, positive: str, negative: str) -> str:
    """27.338 -> '27.338°N'; -82.528 -> '82.528°W'."""
    hemisphere = positive if value >= 0 else negative
    return f"{abs(value):.{decimals}f}°{hemisphere}"


def _decimals(ticks: np.ndarray) -> int:
    """The fewest decimals that write every tick exactly (a 0.0025° step needs 4)."""
    for d in range(0, 9):
        if np.allclose(np.round(ticks, d), ticks, rtol=0.0, atol=1e-9):
            return d
    return 9


def geo_ticks(ax: Axes, scenario: Scenario, nbins: int = 5) -> None:
    """Replace an ENU map axes' ticks by latitude and longitude ticks."""
    origin = scenario.origin
    (xmin, xmax), (ymin, ymax) = ax.get_xlim(), ax.get_ylim()
    xmid, ymid = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
    lat_mid, lon_lo = enu2_to_latlon((xmin, ymid), origin)
    _, lon_hi = enu2_to_latlon((xmax, ymid), origin)
    lat_lo, lon_mid = enu2_to_latlon((xmid, ymin), origin)
    lat_hi, _ = enu2_to_latlon((xmid, ymax), origin)
    locator = MaxNLocator(nbins=nbins, steps=[1, 2, 2.5, 5, 10])
    lons = np.array([v for v in locator.tick_values(lon_lo, lon_hi) if lon_lo <= v <= lon_hi])
    lats = np.array([v for v in locator.tick_values(lat_lo, lat_hi) if lat_lo <= v <= lat_hi])
    xs = [latlon_to_enu2(lat_mid, float(lon), origin)[0] for lon in lons]
    ys = [latlon_to_enu2(float(lat), lon_mid, origin)[1] for lat in lats]
    ax.set_xticks(xs, [degree_label(v, _decimals(lons), "E", "W") for v in lons])
    ax.set_yticks(ys, [degree_label(v, _decimals(lats), "N", "S") for v in lats])
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    if ax.get_xlabel():
        ax.set_xlabel(LON_LABEL)
    if ax.get_ylabel():
        ax.set_ylabel(LAT_LABEL)
    ax.tick_params(axis="x", labelrotation=20)


def apply_geo_axes(fig: Figure, scenario: Scenario) -> Figure:
    """Every map axes of `fig` (those showing the importance heatmap) in degrees."""
    for ax in fig.axes:
        if ax.images and ax.name == "rectilinear":
            geo_ticks(ax, scenario)
    return fig
