"""The contract summary of a run (`planner simulate --json`) and the CSV of its curves."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from planner.metrics import LOSS_LEVELS, final_loss, max_speeds, time_to_loss
from planner.record import RunRecord


def _clean(x: float | None) -> float | None:
    """JSON has no NaN or infinity: they become null."""
    if x is None or not math.isfinite(x):
        return None
    return float(x)


def summarise(record: RunRecord) -> dict[str, Any]:
    """The contract object: strategy, drop_time_s, time_to_loss_s, final_loss,
    max_speed_mps (agent id -> m/s), trapping_events (count), wall_time_s."""
    return {
        "strategy": record.strategy,
        "drop_time_s": _clean(record.drop_time_s),
        "time_to_loss_s": {
            str(level): _clean(time_to_loss(record.t, record.loss, level))
            for level in LOSS_LEVELS
        },
        "final_loss": _clean(final_loss(record.loss)),
        "max_speed_mps": {k: _clean(v) for k, v in max_speeds(record).items()},
        "trapping_events": len(record.trapping),
        "wall_time_s": float(record.wall_time_s),
    }


def details(record: RunRecord) -> dict[str, Any]:
    """What summary.json adds to the contract object: the drops and trapping intervals."""
    return {
        "drops": [
            {"t": d.t, "drone": d.drone_id, "sensor": d.sensor_id, "enu": list(d.position)}
            for d in record.drops
        ],
        "trapping": [
            {"agent": e.agent_id, "t_start": e.t_start, "t_end": e.t_end,
             "mean_speed_fraction": e.mean_speed_fraction,
             "distance_to_final_m": e.distance_to_final_m}
            for e in record.trapping
        ],
    }


def curve_columns(record: RunRecord) -> list[str]:
    cols = ["t", "loss", "loss_raw"]
    for a in record.agent_ids:
        cols += [f"speed_{a}", f"area_share_{a}", f"x_{a}", f"y_{a}"]
    return cols


def write_curves_csv(record: RunRecord, path: Path) -> None:
    """One row per sample: t, loss, raw loss, and per agent speed, area share, x, y (empty
    where the agent is inactive). A drop appears as two rows at the same t."""
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(curve_columns(record))
        for k in range(len(record.t)):
            row: list[Any] = [f"{record.t[k]:.6f}", f"{record.loss[k]:.9g}",
                              f"{record.loss_raw[k]:.9g}"]
            for i in range(len(record.agent_ids)):
                vals = (record.speeds[k, i], record.area_share[k, i],
                        record.positions[k, i, 0], record.positions[k, i, 1])
                row += ["" if not np.isfinite(v) else f"{v:.9g}" for v in vals]
            w.writerow(row)
