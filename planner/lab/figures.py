"""The paper's figures, drawn from recorded runs (headless matplotlib, Agg).

Every figure reads a `RunRecord` (and the scenario for the importance map); none re-runs a
simulation. Voronoi cells at a recorded instant come from `planner.integrals.partition` on
the positions recorded then, layer by layer, exactly as the planner partitions Q.

Entry points used by `planner simulate|compare --out DIR` and `planner sweep`:
  write_run_figures(record, scenario, out_dir)        -> list of written paths
  write_comparison_figures(records, scenario, out_dir)
  write_sweep_figures(rows, axes, out_dir)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from planner.lab.plotting import (  # noqa: E402
    HEATMAP_CMAP,
    LOSS_LEVELS,
    STRATEGY_STYLE,
    TYPE_MARKER,
    CellCache,
    FigureFormat,
    ImportanceGrid,
    agent_colors,
    agent_legend,
    agent_marker,
    bounds_figsize,
    draw_cells,
    drop_rows,
    final_sample,
    heatmap,
    importance_grid,
    layers_at,
    mark_drops,
    save,
    snapshot_times,
    title,
    type_legend,
)
from planner.record import RunRecord  # noqa: E402
from planner.scenario import Scenario  # noqa: E402

# Figures -------------------------------------------------------------------------------


def plot_importance(record: RunRecord, scenario: Scenario, cache: CellCache | None = None,
                    grid: ImportanceGrid | None = None) -> Figure:
    """Importance heatmap over Q, final agent positions and final Voronoi cells."""
    grid = grid or importance_grid(scenario, record.bounds)
    cache = cache or CellCache(record, scenario)
    colors = agent_colors(record)
    fig, ax = plt.subplots(figsize=bounds_figsize(record.bounds))
    heatmap(ax, grid)
    k = final_sample(record)
    for layer in layers_at(record, k):
        members, cells = cache.cells(k, layer)
        draw_cells(ax, cells, [colors[i] for i in members])
        for i in members:
            agent_marker(ax, record, i, record.positions[k, i], colors[i])
            ax.annotate(record.agent_ids[i], record.positions[k, i], xytext=(6, 6),
                        textcoords="offset points", color="white", fontsize=8)
    ax.scatter(*scenario.importance.spill, marker="*", s=140, color="red", edgecolors="white",
               zorder=6, label="spill")
    ax.scatter(*scenario.staging, marker="P", s=110, color="white", edgecolors="black",
               zorder=6, label="staging")
    ax.legend(handles=[*ax.get_legend_handles_labels()[0], *type_legend(record)],
              loc="upper left", fontsize=8, framealpha=0.85)
    ax.set_title(title(record, scenario, f"importance and final cells, t = {record.t[k]:.0f} s"))
    return fig


def plot_three_panel(record: RunRecord, scenario: Scenario) -> Figure:
    """The paper's figure: area share per agent, normalised loss, speed per agent vs time."""
    colors = agent_colors(record)
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    share, loss, speed = axes
    for i, agent_id in enumerate(record.agent_ids):
        ls = "--" if record.agent_types[i] == "drone" else "-"
        layer = record.agent_layers[i]
        share.plot(record.t, record.area_share[:, i], color=colors[i], ls=ls,
                   label=f"{agent_id} ({layer})")
        speed.plot(record.t, record.speeds[:, i], color=colors[i], ls=ls, label=agent_id)
    share.set_ylabel("importance-weighted\narea share of its layer")
    share.set_ylim(-0.02, 1.02)
    share.legend(fontsize=8, ncol=2, loc="upper right")
    loss.plot(record.t, record.loss, color="black", lw=2, label="H(t) / H(0)")
    for level in LOSS_LEVELS:
        loss.axhline(level, color="grey", ls="--", lw=1)
        loss.text(record.t[-1], level, f" {level:.1%}", va="bottom", ha="right", fontsize=8,
                  color="grey")
    loss.set_ylabel("normalised sensor loss\nH(t) / H(0)")
    loss.set_ylim(0, max(1.05, float(np.nanmax(record.loss)) * 1.05))
    speed.set_ylabel("speed |u_i| (m/s)")
    speed.set_xlabel("time t (s)")
    top = float(np.nanmax(record.speeds)) if np.any(np.isfinite(record.speeds)) else 0.0
    if top > 4.0 * float(np.nanmin(record.speed_limits)):
        # Drones fly ~10x faster than ground agents move: linear up to 1 m/s, log above,
        # keeps both readable on one axis.
        speed.set_yscale("symlog", linthresh=1.0, linscale=1.0)
        ticks = [t for t in (0, 0.5, 1, 2, 5, 10, 15, 20, 50, 100) if t <= top * 1.2]
        speed.set_yticks(ticks, [f"{t:g}" for t in ticks])
    speed.set_ylim(0, max(top * 1.25, 0.1))
    labelled: set[str] = set()
    for ev in record.trapping:
        # Shade where a fast agent was held back by slower neighbours (planner.metrics rule).
        if ev.agent_id in record.agent_ids:
            color = colors[record.agent_ids.index(ev.agent_id)]
            label = None if ev.agent_id in labelled else f"{ev.agent_id} trapped"
            labelled.add(ev.agent_id)
            speed.axvspan(ev.t_start, ev.t_end, color=color, alpha=0.15, lw=0, label=label)
    for ax in axes:
        mark_drops(ax, record, label=ax is loss)
        ax.grid(alpha=0.3)
    if record.trapping:
        speed.legend(fontsize=8, loc="upper right")
    loss.legend(fontsize=8, loc="upper right")
    axes[0].set_title(title(record, scenario, "coverage over time"))
    fig.tight_layout()
    return fig


def plot_trajectories(record: RunRecord, scenario: Scenario,
                      grid: ImportanceGrid | None = None) -> Figure:
    """Every agent's path over the importance heatmap; drones dashed, ground agents solid."""
    grid = grid or importance_grid(scenario, record.bounds)
    colors = agent_colors(record)
    fig, ax = plt.subplots(figsize=bounds_figsize(record.bounds))
    heatmap(ax, grid, alpha=0.85)
    for i in range(len(record.agent_ids)):
        alive = np.flatnonzero(record.active[:, i])
        if alive.size == 0:
            continue
        path = record.positions[alive, i]
        drone = record.agent_types[i] == "drone"
        ax.plot(path[:, 0], path[:, 1], color="white", lw=3.2 if drone else 2.8, alpha=0.6)
        ax.plot(path[:, 0], path[:, 1], color=colors[i], lw=1.8, ls="--" if drone else "-")
        ax.scatter(*path[0], color=colors[i], marker="o", s=25, edgecolors="white", zorder=5)
        agent_marker(ax, record, i, path[-1], colors[i])
    for d in record.drops:
        ax.scatter(*d.position, marker="X", s=140, color="crimson", edgecolors="white",
                   zorder=6)
        ax.annotate(f"drop {d.t:.1f} s", d.position, xytext=(8, -12), textcoords="offset points",
                    color="white", fontsize=8)
    handles = agent_legend(record, colors)
    if record.drops:
        handles.append(Line2D([], [], marker="X", color="crimson", ls="none", label="drop"))
    ax.legend(handles=handles, fontsize=8, loc="upper left", framealpha=0.85)
    ax.set_title(title(record, scenario, "trajectories (drones dashed)"))
    return fig


def plot_voronoi_evolution(record: RunRecord, scenario: Scenario, cache: CellCache | None = None,
                           grid: ImportanceGrid | None = None,
                           times: Sequence[tuple[str, int]] | None = None) -> Figure:
    """Cells of each layer at start, before drop, after drop and end (rows = layers)."""
    grid = grid or importance_grid(scenario, record.bounds, resolution=140)
    cache = cache or CellCache(record, scenario)
    picks = list(times) if times is not None else snapshot_times(record)
    layer_names = [n for n in ("air", "ground") if n in record.agent_layers]
    layer_names += [n for n in dict.fromkeys(record.agent_layers) if n not in layer_names]
    colors = agent_colors(record)
    w, h = bounds_figsize(record.bounds, width=3.6)
    fig, axes = plt.subplots(len(layer_names), len(picks), figsize=(w * len(picks), h * len(
        layer_names) + 0.8), squeeze=False, sharex=True, sharey=True, layout="constrained")
    for r, layer in enumerate(layer_names):
        for c, (label, k) in enumerate(picks):
            ax = axes[r, c]
            heatmap(ax, grid, with_colorbar=False, alpha=0.8)
            members, cells = cache.cells(k, layer)
            if members:
                draw_cells(ax, cells, [colors[i] for i in members], lw=1.2)
                for i in members:
                    agent_marker(ax, record, i, record.positions[k, i], colors[i], size=45)
                    goal = record.goals[k, i]
                    if np.all(np.isfinite(goal)):
                        ax.scatter(*goal, marker="+", color=colors[i], s=50, zorder=6)
            else:
                ax.text(0.5, 0.5, "no active agents", transform=ax.transAxes, ha="center",
                        va="center", color="white", fontsize=10)
            ax.set_title(f"{layer} layer, {label}", fontsize=9)
            if r < len(layer_names) - 1:
                ax.set_xlabel("")
            if c > 0:
                ax.set_ylabel("")
    fig.legend(handles=[*agent_legend(record, colors),
                        Line2D([], [], marker="+", color="grey", ls="none", label="goal")],
               loc="outside lower center", ncol=min(8, len(record.agent_ids) + 1), fontsize=8)
    fig.suptitle(title(record, scenario, "Voronoi cells per layer over time (+: goal)"))
    return fig


def plot_two_layer_3d(record: RunRecord, scenario: Scenario, cache: CellCache | None = None,
                      grid: ImportanceGrid | None = None) -> Figure:
    """Air layer drawn above the ground layer (mplot3d), cells just before the drop."""
    grid = grid or importance_grid(scenario, record.bounds, resolution=120)
    cache = cache or CellCache(record, scenario)
    colors = agent_colors(record)
    drones = [i for i, t in enumerate(record.agent_types) if t == "drone"]
    altitudes = [a.altitude_m for a in scenario.drones] or [30.0]
    # Draw the air layer well above the ground so the two tessellations read apart; the
    # z axis is the layer, labelled with the drones' real flight altitude.
    z_air = max(60.0, 0.25 * (record.bounds[1] - record.bounds[0]))
    k = drop_rows(record)[0] if record.drop_time_s is not None else len(record.t) // 2
    fig = plt.figure(figsize=(10, 7.5))
    # Draw order = call order (mplot3d's depth sorting would bury the ground cells under
    # the ground heatmap): each layer is painted bottom-up, heatmap, paths, cells, agents.
    ax = fig.add_subplot(projection="3d", computed_zorder=False)
    xx, yy = np.meshgrid(grid.x, grid.y)
    levels = np.linspace(float(grid.phi.min()), float(grid.phi.max()), 14)
    for layer, z, alpha in (("ground", 0.0, 0.9), ("air", z_air, 0.25)):
        ax.contourf(xx, yy, grid.phi, levels=levels, zdir="z", offset=z, cmap=HEATMAP_CMAP,
                    alpha=alpha)
        if layer == "air":
            xmin, xmax, ymin, ymax = record.bounds
            frame = np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax],
                              [xmin, ymin]])
            ax.plot(frame[:, 0], frame[:, 1], z, color="grey", lw=0.8)
        for i in range(len(record.agent_ids)):
            alive = np.flatnonzero(record.active[:, i])
            if alive.size == 0 or record.agent_layers[i] != layer:
                continue
            path = record.positions[alive, i]
            ax.plot(path[:, 0], path[:, 1], np.full(len(path), z), color=colors[i], lw=1.1,
                    ls="--" if i in drones else "-", alpha=0.8)
        members, cells = cache.cells(k, layer)
        for i, cell in zip(members, cells, strict=True):
            closed = np.vstack([cell, cell[:1]])
            ax.plot(closed[:, 0], closed[:, 1], z, color="white", lw=2.8)
            ax.plot(closed[:, 0], closed[:, 1], z, color=colors[i], lw=1.5)
        for i in members:
            p = record.positions[k, i]
            ax.scatter([p[0]], [p[1]], [z], color=colors[i], s=60, depthshade=False,
                       marker=TYPE_MARKER.get(record.agent_types[i], "o"), edgecolors="white")
        if layer == "ground":
            for d in record.drops:
                ax.scatter([d.position[0]], [d.position[1]], [0.0], color="crimson",
                           marker="X", s=80, depthshade=False)
    for d in record.drops:
        ax.plot([d.position[0]] * 2, [d.position[1]] * 2, [z_air, 0.0], color="crimson",
                lw=2, ls=":")
    ax.set_xlabel("east x (m)")
    ax.set_ylabel("north y (m)")
    ax.set_zlim(0.0, z_air * 1.05)
    ax.set_zticks([0.0, z_air])
    ax.set_zticklabels(["ground\nlayer", f"air layer\n({altitudes[0]:.0f} m AGL)"])
    xmin, xmax, ymin, ymax = record.bounds
    ax.set_box_aspect((xmax - xmin, ymax - ymin, 0.6 * max(xmax - xmin, ymax - ymin)))
    ax.view_init(elev=24, azim=-62)
    ax.legend(handles=[*agent_legend(record, colors),
                       Line2D([], [], color="crimson", ls=":", label="airdrop")],
              loc="upper left", fontsize=8)
    ax.set_title(title(record, scenario, f"two layers at t = {record.t[k]:.1f} s"))
    return fig


def plot_comparison(records: Sequence[RunRecord], scenario: Scenario) -> Figure:
    """Normalised loss of each strategy on one plot, the 50 % and 18.5 % levels marked."""
    from planner import metrics

    fig, ax = plt.subplots(figsize=(9, 5.2))
    for rec in records:
        style = STRATEGY_STYLE.get(rec.strategy, {"color": None, "label": rec.strategy})
        t185 = metrics.time_to_loss(rec.t, rec.loss, 0.185)
        tag = f"18.5 % at {t185:.0f} s" if t185 is not None else "18.5 % not reached"
        ax.plot(rec.t, rec.loss, color=style["color"], lw=2, label=f"{style['label']}: {tag}")
        for level in LOSS_LEVELS:
            tl = metrics.time_to_loss(rec.t, rec.loss, level)
            if tl is not None:
                ax.plot([tl], [level], "o", color=style["color"], ms=6, zorder=5)
        if rec.drop_time_s is not None:
            ax.axvline(rec.drop_time_s, color=style["color"], ls=":", lw=1)
    for level in LOSS_LEVELS:
        ax.axhline(level, color="grey", ls="--", lw=1)
        ax.text(1.0, level, f" {level:.1%}", transform=ax.get_yaxis_transform(), va="center",
                fontsize=9, color="grey")
    t_end = max(float(r.t[-1]) for r in records)
    ax.set_xlim(0, t_end)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("normalised sensor loss H(t) / H(0)")
    ax.set_title(f"{scenario.name}: strategies compared (dotted: drop)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right")
    return fig


# Sweep summary ---------------------------------------------------------------------------


def plot_sweep_parameter(rows: Sequence[dict[str, Any]], param: str, labels: Sequence[str],
                         title: str = "") -> Figure:
    """Time to 18.5 % loss against one parameter, one line per strategy.

    With several varied parameters the line is the median over the others and the band
    their min..max. Runs that never reached 18.5 % are drawn as open markers at the top.
    """
    numeric = all(_is_number(v) for v in labels)
    xs = [float(v) for v in labels] if numeric else list(range(len(labels)))
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    t_cap = 0.0
    for r in rows:
        if r.get("time_to_18_5_s") is not None:
            t_cap = max(t_cap, float(r["time_to_18_5_s"]))
    strategies = [s for s in STRATEGY_STYLE if any(r["strategy"] == s for r in rows)]
    any_missing = False
    for s in strategies:
        style = STRATEGY_STYLE[s]
        med, lo, hi, missing = [], [], [], []
        for x, label in zip(xs, labels, strict=True):
            vals = [r.get("time_to_18_5_s") for r in rows
                    if r["strategy"] == s and str(r.get(param)) == str(label)
                    and not r.get("error")]
            reached = [float(v) for v in vals if v is not None]
            if vals and len(reached) < len(vals):
                missing.append(x)
            med.append(float(np.median(reached)) if reached else math.nan)
            lo.append(min(reached) if reached else math.nan)
            hi.append(max(reached) if reached else math.nan)
        ax.plot(xs, med, "o-", color=style["color"], label=style["label"], lw=2)
        if any(a != b for a, b in zip(lo, hi, strict=True) if not math.isnan(a)):
            ax.fill_between(xs, lo, hi, color=style["color"], alpha=0.15)
        if missing:
            any_missing = True
            ax.plot(missing, [t_cap * 1.05 or 1.0] * len(missing), "o", mfc="none",
                    color=style["color"], ms=9)
    if not numeric:
        ax.set_xticks(xs, labels)
    ax.set_xlabel(PARAM_AXIS_LABEL.get(param, param))
    ax.set_ylabel("time to 18.5 % sensor loss (s)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    handles = ax.get_legend_handles_labels()[0]
    if any_missing:
        handles.append(Line2D([], [], marker="o", mfc="none", color="grey", ls="none",
                              label="18.5 % not reached in t_final"))
    ax.legend(handles=handles)
    ax.set_title(title or f"sensitivity to {param}")
    return fig


PARAM_AXIS_LABEL = {
    "drone.speed": "drone speed S_aerial (m/s)",
    "team.drones": "number of drones",
    "team.ground": "number of ground agents",
    "staging_distance": "staging distance from the spill (m)",
    "plume.sigma": "plume σx x σy (m)",
}


def _is_number(text: Any) -> bool:
    try:
        float(text)
    except (TypeError, ValueError):
        return False
    return True


def write_sweep_figures(rows: Sequence[dict[str, Any]], axes: Sequence[Any], out_dir, *,
                        form: FigureFormat | None = None) -> list:
    """One `sweep_<param>.png` (or `form`'s kind) per varied parameter (axes:
    planner.lab.sweep.Axis)."""
    out = Path(out_dir)
    written = []
    for axis in axes:
        others = [a.name for a in axes if a.name != axis.name]
        title = f"sensitivity to {axis.name}"
        if others:
            title += f"\nline: median over {', '.join(others)}; band: min to max"
        fig = plot_sweep_parameter(rows, axis.name, axis.labels(), title=title)
        written.append(save(fig, out / f"sweep_{axis.name.replace('.', '_')}.png", form))
    return written


# Writers ---------------------------------------------------------------------------------


def write_run_figures(record: RunRecord, scenario: Scenario, out_dir, *,
                      animation: bool = True, prefix: str | None = None,
                      geo_axes: bool = False, form: FigureFormat | None = None) -> list[Path]:
    """Every single-run figure (and the animation) of one record into out_dir; `geo_axes`:
    the map figures with latitude/longitude ticks (planner.lab.geo_axes); `form`: the
    figures' kind and dpi (PNG at DPI without one)."""
    from planner.lab.geo_axes import apply_geo_axes

    out = Path(out_dir)
    stem = prefix if prefix is not None else record.strategy
    cache = CellCache(record, scenario)
    grid = importance_grid(scenario, record.bounds)

    def mapped(fig: Figure) -> Figure:
        return apply_geo_axes(fig, scenario) if geo_axes else fig

    written = [
        save(mapped(plot_importance(record, scenario, cache, grid)),
             out / f"{stem}_importance.png", form),
        save(plot_three_panel(record, scenario), out / f"{stem}_three_panel.png", form),
        save(mapped(plot_trajectories(record, scenario, grid)),
             out / f"{stem}_trajectories.png", form),
        save(mapped(plot_voronoi_evolution(record, scenario, cache)),
             out / f"{stem}_voronoi.png", form),
    ]
    if "air" in record.agent_layers:
        written.append(save(plot_two_layer_3d(record, scenario, cache), out / f"{stem}_3d.png",
                            form))
    if animation:
        from planner.lab.animation import write_animation

        written += write_animation(record, scenario, out / f"{stem}_run", cache=cache)
    return written


def write_comparison_figures(records: Sequence[RunRecord], scenario: Scenario, out_dir, *,
                             animation: bool = True, geo_axes: bool = False,
                             form: FigureFormat | None = None) -> list[Path]:
    """The comparison figure, then every record's own figures; with `animation`, the GIF
    (and MP4) of the two-layer run only, the one whose drop is worth watching."""
    out = Path(out_dir)
    written = [save(plot_comparison(records, scenario), out / "comparison.png", form)]
    animated = next((r for r in records if r.strategy == "two-layer"), None)
    for rec in records:
        written += write_run_figures(rec, scenario, out, animation=animation and rec is animated,
                                     geo_axes=geo_axes, form=form)
    return written
