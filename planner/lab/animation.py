"""Animation of a recorded run: cells, goals and trajectories over the importance map.

Frames are drawn from the RunRecord's samples (never re-simulated). A GIF is always
written (Pillow); an MP4 as well when matplotlib finds an ffmpeg encoder. A progress bar
(rich, on stderr) shows while frames render.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import animation as mpl_animation  # noqa: E402
from PIL import Image  # noqa: E402

from planner.lab import plotting  # noqa: E402
from planner.record import RunRecord  # noqa: E402
from planner.scenario import Scenario  # noqa: E402

DEFAULT_FRAMES = 90
DEFAULT_FPS = 12


def frame_samples(record: RunRecord, max_frames: int = DEFAULT_FRAMES) -> np.ndarray:
    """Sample indices to draw, always holding the drop instant and the end.

    Frames are evenly spaced in sqrt(t), not in t: the flight, the drop and the regrouping
    after it happen in the first tenth of a run and get about a third of the frames, while
    the slow final convergence still plays through. The title shows t on every frame.
    """
    t = record.t
    n = len(t)
    if n <= max_frames:
        return np.arange(n)
    t0, t1 = float(t[0]), float(t[-1])
    wanted = t0 + (t1 - t0) * np.linspace(0.0, 1.0, max_frames) ** 2
    idx = np.searchsorted(t, wanted, side="left").clip(0, n - 1)
    extra = [n - 1]
    if record.drop_time_s is not None:
        extra += list(plotting.drop_rows(record))
    return np.unique(np.concatenate([idx, extra]))


def write_animation(record: RunRecord, scenario: Scenario, out_stem, *,
                    max_frames: int = DEFAULT_FRAMES, fps: int = DEFAULT_FPS,
                    cache: plotting.CellCache | None = None, progress: bool = True,
                    mp4: bool = True, dpi: int = 90) -> list[Path]:
    """Write `<out_stem>.gif` (and `<out_stem>.mp4` if ffmpeg exists); returns the paths."""
    stem = Path(out_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    cache = cache or plotting.CellCache(record, scenario)
    grid = plotting.importance_grid(scenario, record.bounds, resolution=160)
    samples = frame_samples(record, max_frames)
    colors = plotting.agent_colors(record)

    fig, ax = plt.subplots(figsize=plotting.bounds_figsize(record.bounds, width=7.0))
    plotting.heatmap(ax, grid, alpha=0.85)
    title = ax.set_title(" \n ")
    dynamic: list = []

    def draw(frame: int) -> list:
        for artist in dynamic:
            artist.remove()
        dynamic.clear()
        k = int(samples[frame])
        for layer, members in plotting.layers_at(record, k).items():
            _, cells = cache.cells(k, layer)
            ls = "--" if layer == "air" else "-"
            for i, cell in zip(members, cells, strict=True):
                dynamic.extend(ax.fill(cell[:, 0], cell[:, 1], color=colors[i], alpha=0.2,
                                       lw=0))
                closed = np.vstack([cell, cell[:1]])
                dynamic.extend(ax.plot(closed[:, 0], closed[:, 1], color="white", lw=1.2,
                                       ls=ls))
        for d in record.drops:  # under the agents, so the landed sensor stays visible
            if d.t <= record.t[k]:
                dynamic.append(ax.scatter(*d.position, marker="X", s=90, color="crimson",
                                          edgecolors="white", zorder=4))
        for i in range(len(record.agent_ids)):
            alive = np.flatnonzero(record.active[: k + 1, i])
            if alive.size == 0 or not record.active[k, i]:
                continue
            path = record.positions[alive, i]
            drone = record.agent_types[i] == "drone"
            dynamic.extend(ax.plot(path[:, 0], path[:, 1], color=colors[i], lw=1.2,
                                   alpha=0.9, ls="--" if drone else "-"))
            p = record.positions[k, i]
            dynamic.append(ax.scatter(
                [p[0]], [p[1]], s=70, marker=plotting.TYPE_MARKER.get(record.agent_types[i], "o"),
                color=colors[i], edgecolors="white", linewidths=1.1, zorder=5))
            goal = record.goals[k, i]
            if np.all(np.isfinite(goal)):
                dynamic.append(ax.scatter([goal[0]], [goal[1]], marker="+", s=60,
                                          color=colors[i], zorder=6))
        title.set_text(f"{scenario.name} ({record.strategy})\nt = {record.t[k]:6.1f} s, "
                       f"sensor loss {record.loss[k]:.1%} of H(0); air cells dashed")
        return dynamic

    handles = [*plotting.agent_legend(record, colors),
               plt.Line2D([], [], marker="+", color="grey", ls="none", label="goal (centroid)")]
    ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.85)
    fig.tight_layout()
    # Blitting: the static picture (heatmap, axes, legend) is rendered once, and each frame
    # restores it and draws only the moving artists, about 5x faster than full redraws.
    fig.set_dpi(dpi)
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    gif_path = stem.with_suffix(".gif")
    frames: list[Image.Image] = []
    palette: Image.Image | None = None
    mp4_writer = None
    written = [gif_path]
    if mp4 and mpl_animation.writers.is_available("ffmpeg"):
        mp4_writer = mpl_animation.FFMpegWriter(fps=fps)
        mp4_writer.setup(fig, stem.with_suffix(".mp4"), dpi=dpi)
        written.append(stem.with_suffix(".mp4"))
    try:
        names = ", ".join(p.name for p in written)
        with _Progress(len(samples), f"rendering {names}", progress) as tick:
            for frame in range(len(samples)):
                fig.canvas.restore_region(background)
                for artist in [*draw(frame), title]:
                    fig.draw_artist(artist)
                fig.canvas.blit(fig.bbox)
                rgb = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3])
                if palette is None:
                    palette = _gif_palette(rgb, colors)
                frames.append(rgb.quantize(palette=palette, dither=Image.Dither.NONE))
                if mp4_writer is not None:
                    mp4_writer.grab_frame()
                tick(frame + 1)
        frames[0].save(gif_path, save_all=True, append_images=frames[1:], loop=0,
                       duration=int(round(1000 / fps)), optimize=False)
        if mp4_writer is not None:
            mp4_writer.finish()
    finally:
        plt.close(fig)
    return written


def _gif_palette(first: Image.Image, agent_colors: list) -> Image.Image:
    """One 256-colour palette for every frame: the first frame's colours, plus each agent's
    colour given as much area as the whole frame, so small markers keep their true colour
    (a per-frame adaptive palette spends itself on the heatmap's gradient)."""
    swatches = [*agent_colors, (1.0, 1.0, 1.0), (0.86, 0.08, 0.24), (0.0, 0.0, 0.0)]
    w, h = first.size
    strip = np.zeros((h, w, 3), dtype=np.uint8)
    bands = np.array_split(np.arange(w), len(swatches))
    for band, color in zip(bands, swatches, strict=True):
        strip[:, band] = (np.asarray(color[:3]) * 255).round().astype(np.uint8)
    both = Image.new("RGB", (w * 2, h))
    both.paste(first, (0, 0))
    both.paste(Image.fromarray(strip), (w, 0))
    return both.quantize(colors=256, method=Image.Quantize.MEDIANCUT)


class _Progress:
    """A rich progress bar on stderr while frames render (rich draws nothing when stderr is
    not a terminal); a no-op when disabled."""

    def __init__(self, total: int, description: str, enabled: bool) -> None:
        self.total, self.description, self.enabled = total, description, enabled
        self._bar = None

    def __enter__(self):
        if not self.enabled:
            return lambda done: None
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

        console = Console(file=sys.stderr)
        self._bar = Progress("{task.description}", BarColumn(), MofNCompleteColumn(),
                             TimeRemainingColumn(), console=console, transient=True)
        self._bar.start()
        task = self._bar.add_task(self.description, total=self.total)
        return lambda done: self._bar.update(task, completed=done)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()
