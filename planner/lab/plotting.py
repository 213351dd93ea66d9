"""Drawing helpers shared by the lab's figures and animation (headless matplotlib, Agg).

What a record holds at a sample (layers, cells, drop rows), the importance map on a grid,
and the primitives every figure draws with: heatmap, cells, markers, legends, drop marks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
# One face in every figure, the one matplotlib ships (the same on every machine), and for
# mathematical text too.
FONT_FAMILY = "DejaVu Sans"
FIGURE_STYLE = {"font.family": FONT_FAMILY, "font.sans-serif": [FONT_FAMILY],
                "mathtext.fontset": "dejavusans"}
matplotlib.rcParams.update(FIGURE_STYLE)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from planner.lab.figure_format import DPI, FigureFormat  # noqa: E402
from planner.record import RunRecord  # noqa: E402
from planner.scenario import Scenario  # noqa: E402

LOSS_LEVELS = (0.5, 0.185)
HEATMAP_CMAP = "viridis"
STRATEGY_STYLE = {
    "ground-only": {"color": "tab:blue", "label": "ground-only"},
    "standard": {"color": "tab:orange", "label": "standard (one layer)"},
    "two-layer": {"color": "tab:green", "label": "two-layer"},
}
TYPE_MARKER = {"drone": "^", "ground_robot": "o", "firefighter": "D", "dropped_sensor": "s"}
TYPE_LABEL = {
    "drone": "drone (air)",
    "ground_robot": "ground robot",
    "firefighter": "firefighter",
    "dropped_sensor": "dropped sensor",
}


# Data drawn from a record --------------------------------------------------------------


def agent_colors(record: RunRecord) -> list[Any]:
    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(len(record.agent_ids))]


@dataclass(frozen=True)
class ImportanceGrid:
    x: np.ndarray  # (nx,)
    y: np.ndarray  # (ny,)
    phi: np.ndarray  # (ny, nx), normalised importance, 1/m^2
    bounds: tuple[float, float, float, float]


def importance_grid(scenario: Scenario, bounds=None, resolution: int = 220) -> ImportanceGrid:
    """phi on a regular grid over Q (cell centres), from planner.importance."""
    from planner import importance

    xmin, xmax, ymin, ymax = bounds if bounds is not None else scenario.region.bounds
    aspect = (ymax - ymin) / (xmax - xmin)
    nx = resolution
    ny = max(20, int(round(resolution * aspect)))
    x = xmin + (np.arange(nx) + 0.5) * (xmax - xmin) / nx
    y = ymin + (np.arange(ny) + 0.5) * (ymax - ymin) / ny
    xx, yy = np.meshgrid(x, y)
    phi = np.asarray(importance.from_scenario(scenario).evaluate(xx, yy), dtype=float)
    return ImportanceGrid(x, y, phi.reshape(xx.shape), (xmin, xmax, ymin, ymax))


def layers_at(record: RunRecord, k: int) -> dict[str, list[int]]:
    """Active agent indices at sample k, grouped by the layer they plan in."""
    out: dict[str, list[int]] = {}
    for i, layer in enumerate(record.agent_layers):
        if record.active[k, i] and np.all(np.isfinite(record.positions[k, i])):
            out.setdefault(layer, []).append(i)
    return out


class CellCache:
    """Voronoi cells of each layer at recorded samples, computed once per (sample, layer)."""

    def __init__(self, record: RunRecord, scenario: Scenario) -> None:
        from planner import importance

        self.record = record
        self.importance = importance.from_scenario(scenario)
        self._cells: dict[tuple[int, str], list[np.ndarray]] = {}

    def cells(self, k: int, layer: str) -> tuple[list[int], list[np.ndarray]]:
        members = layers_at(self.record, k).get(layer, [])
        if not members:
            return [], []
        key = (k, layer)
        if key not in self._cells:
            from planner.integrals import partition

            pts = np.ascontiguousarray(self.record.positions[k, members], dtype=float)
            part = partition(pts, tuple(self.record.bounds), self.importance)
            self._cells[key] = [np.asarray(c, dtype=float) for c in part.cells]
        return members, self._cells[key]


def snapshot_times(record: RunRecord) -> list[tuple[str, int]]:
    """(label, sample index): start, before drop, after drop, end (thirds without a drop)."""
    t = record.t
    last = len(t) - 1
    if record.drop_time_s is None:
        picks = [("start", 0), ("t = 1/3", last // 3), ("t = 2/3", 2 * last // 3), ("end", last)]
    else:
        before, after = drop_rows(record)
        picks = [("start", 0), ("before drop", before), ("after drop", after), ("end", last)]
    return [(f"{label} (t = {t[k]:.1f} s)", k) for label, k in picks]


def drop_rows(record: RunRecord) -> tuple[int, int]:
    """(last sample before the first drop, first sample after it); the record holds the drop
    instant twice, once with the drone and once with its sensor on the ground."""
    last = len(record.t) - 1
    if record.drop_time_s is None:
        return last, last
    sensors = [record.agent_ids.index(d.sensor_id) for d in record.drops
               if d.sensor_id in record.agent_ids]
    after = None
    if sensors:
        # The first sample at or after the drop in which a dropped sensor is active.
        live = record.active[:, sensors].any(axis=1) & (record.t >= record.drop_time_s - 1e-9)
        hits = np.flatnonzero(live)
        after = int(hits[0]) if hits.size else None
    if after is None:
        after = min(int(np.searchsorted(record.t, record.drop_time_s, side="right")), last)
    return max(after - 1, 0), after


def final_sample(record: RunRecord) -> int:
    return len(record.t) - 1


# Drawing primitives --------------------------------------------------------------------


def phi_scale(grid: ImportanceGrid) -> tuple[float, str]:
    """A power of ten (a multiple of 3) that brings phi's peak into 1..1000, and its unit."""
    peak = float(np.nanmax(grid.phi))
    exponent = 3 * int(np.floor(np.log10(peak) / 3)) if peak > 0 else 0
    unit = "1/m²" if exponent == 0 else f"10^{exponent} /m²"
    return 10.0**exponent, unit


def heatmap(ax: Axes, grid: ImportanceGrid, with_colorbar: bool = True, alpha: float = 1.0):
    xmin, xmax, ymin, ymax = grid.bounds
    scale, unit = phi_scale(grid)
    im = ax.imshow(
        grid.phi / scale,
        extent=(xmin, xmax, ymin, ymax),
        origin="lower",
        cmap=HEATMAP_CMAP,
        alpha=alpha,
        interpolation="bilinear",
        aspect="equal",
    )
    if with_colorbar:
        cb = ax.figure.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
        cb.set_label(f"importance φ ({unit}), ∫_Q φ = 1")
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_xlabel("east x (m)")
    ax.set_ylabel("north y (m)")
    return im


def draw_cells(ax: Axes, cells: Sequence[np.ndarray], colors: Sequence[Any], lw: float = 1.4):
    """Each cell tinted in its agent's colour, edges in white (shared edges drawn once)."""
    for cell, color in zip(cells, colors, strict=True):
        if len(cell) < 3:
            continue
        ax.fill(cell[:, 0], cell[:, 1], color=color, alpha=0.22, lw=0)
        closed = np.vstack([cell, cell[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color="white", lw=lw)


def agent_marker(ax: Axes, record: RunRecord, i: int, p: np.ndarray, color: Any, size=80):
    ax.scatter(
        [p[0]], [p[1]], s=size, marker=TYPE_MARKER.get(record.agent_types[i], "o"),
        color=color, edgecolors="white", linewidths=1.2, zorder=5,
    )


def type_legend(record: RunRecord) -> list[Line2D]:
    present = list(dict.fromkeys(record.agent_types))
    return [
        Line2D([], [], marker=TYPE_MARKER.get(t, "o"), color="grey", ls="none",
               markeredgecolor="white", markersize=8, label=TYPE_LABEL.get(t, t))
        for t in present
    ]


def agent_legend(record: RunRecord, colors: Sequence[Any]) -> list[Line2D]:
    out = []
    for i, agent_id in enumerate(record.agent_ids):
        kind = record.agent_types[i]
        out.append(Line2D([], [], color=colors[i], marker=TYPE_MARKER.get(kind, "o"),
                          ls="--" if kind == "drone" else "-", label=agent_id))
    return out


def mark_drops(ax: Axes, record: RunRecord, label: bool = True) -> None:
    if record.drop_time_s is None:
        return
    times = sorted({d.t for d in record.drops}) or [record.drop_time_s]
    for n, td in enumerate(times):
        ax.axvline(td, color="crimson", ls=":", lw=1.5,
                   label=f"drop (t = {td:.1f} s)" if label and n == 0 else None)


def title(record: RunRecord, scenario: Scenario, what: str) -> str:
    return f"{scenario.name} ({record.strategy})\n{what}"


def save(fig: Figure, path: str | Path, form: FigureFormat | None = None) -> Path:
    """Write and close `fig`: in `form`'s kind (replacing the suffix) and dpi, or without a
    form in the kind the suffix names, at DPI. Returns the path written."""
    out = form.path(path) if form is not None else Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=form.dpi if form is not None else DPI, bbox_inches="tight")
    plt.close(fig)
    return out


def bounds_figsize(bounds, width: float = 8.0) -> tuple[float, float]:
    xmin, xmax, ymin, ymax = bounds
    return width, max(3.5, width * (ymax - ymin) / (xmax - xmin) * 0.9 + 0.8)
