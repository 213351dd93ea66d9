"""The run's loss figure: live normalised sensor loss beside the offline two-layer simulation.

matplotlib is imported here only (Agg, headless), so the CLI starts without it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from gcs.output.report import THRESHOLDS

# The face of every figure, as the lab's (planner.lab.plotting.FIGURE_STYLE), whatever a
# matplotlibrc says.
FIGURE_STYLE = {"font.family": "DejaVu Sans", "font.sans-serif": ["DejaVu Sans"],
                "mathtext.fontset": "dejavusans"}


def write_loss_plot(
    path: str | Path,
    live_t: Sequence[float],
    live_loss: Sequence[float],
    offline_t: Sequence[float] | None = None,
    offline_loss: Sequence[float] | None = None,
    *,
    live_drops: Sequence[float] = (),
    offline_drop: float | None = None,
    title: str = "",
    dpi: int = 110,
) -> Path:
    """Draw both curves (loss vs vehicle time, log scale) and save them at `path`, in the
    kind its suffix names (png, pdf, svg) at `dpi`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    with matplotlib.rc_context(FIGURE_STYLE):  # text takes the face when it is made
        fig, ax = plt.subplots(figsize=(8, 4.5), dpi=dpi)
        try:
            if offline_t is not None and offline_loss is not None and len(offline_t):
                ax.plot(offline_t, offline_loss, color="0.45", lw=1.5, ls="--",
                        label="offline two-layer simulation")
            if len(live_t):
                ax.plot(live_t, live_loss, color="tab:blue", lw=1.8, label="live run")
            for th in THRESHOLDS:
                ax.axhline(th, color="tab:red", lw=0.8, ls=":")
                ax.text(0.995, th, f" {th:g}", color="tab:red", va="bottom", ha="right",
                        transform=ax.get_yaxis_transform(), fontsize=8)
            for i, t in enumerate(live_drops):
                ax.axvline(t, color="tab:orange", lw=1.0, label="live drop" if i == 0 else None)
            if offline_drop is not None:
                ax.axvline(offline_drop, color="tab:orange", lw=1.0, ls="--", label="offline drop")
            offline = [] if offline_loss is None else offline_loss
            values = np.concatenate([np.asarray(live_loss, float), np.asarray(offline, float)])
            if values.size and np.all(values[np.isfinite(values)] > 0):
                ax.set_yscale("log")
            ax.set_xlabel("vehicle time since start (s)")
            ax.set_ylabel("normalised sensor loss H(t) / H(0)")
            ax.set_title(title or "Sensor loss: live run vs offline simulation")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
            fig.tight_layout()
            path.parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(path)
        finally:
            plt.close(fig)
    return path
