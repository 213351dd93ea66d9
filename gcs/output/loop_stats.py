"""How the live loop kept up: step durations against the replan period (report `loop`).

A step is one round of every module's on_tick; a late step took longer (wall) than the
replan period lasts in wall time at the run's speedup, so the next one started late.
"""

from __future__ import annotations

from collections import deque

import numpy as np

KEPT_STEPS = 100_000  # the percentiles are of the latest this many steps


class LoopStats:
    def __init__(self, period_wall_s: float) -> None:
        self.period_wall_s = float(period_wall_s)
        self.steps = 0
        self.late_steps = 0
        self._durations: deque[float] = deque(maxlen=KEPT_STEPS)

    def record(self, duration_s: float) -> bool:
        """Count one step; True for the first late one (the one to warn about)."""
        self.steps += 1
        self._durations.append(float(duration_s))
        if duration_s <= self.period_wall_s:
            return False
        self.late_steps += 1
        return self.late_steps == 1

    def summary(self) -> dict[str, float | int | None]:
        """The report's `loop` object (medians and p99 in wall milliseconds)."""
        if not self._durations:
            median = p99 = None
        else:
            ms = 1e3 * np.fromiter(self._durations, dtype=float)
            median, p99 = round(float(np.median(ms)), 3), round(float(np.percentile(ms, 99)), 3)
        return {"step_ms_median": median, "step_ms_p99": p99, "steps": self.steps,
                "late_steps": self.late_steps,
                "period_ms": round(1e3 * self.period_wall_s, 3)}

    def warning(self, duration_s: float, rate: float) -> str:
        return (f"gcs plan: warning: a loop step took {1e3 * duration_s:.1f} ms, longer than "
                f"the replan period ({1e3 * self.period_wall_s:.1f} ms of wall time at "
                f"{rate:g}x): the ground layer is replanned late; report.json `loop` counts "
                "the late steps (said once)")
