"""Simulated clock shared by every simulated vehicle of one process.

Simulated time runs `speedup` times faster than the wall clock. Every timestamp a
simulated vehicle emits (time_boot_ms, pose `t`) is read from here, so runs at 1x and at
50x are measured the same way.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """What a simulated vehicle reads of its clock."""

    speedup: float

    def now(self) -> float: ...


class SimClock:
    def __init__(self, speedup: float = 1.0, wall0: float | None = None) -> None:
        """`wall0` (a time.monotonic() reading) starts the clock then: CLOCK_MONOTONIC is
        one clock for the whole machine, so processes given one wall0 share vehicle time."""
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.speedup = float(speedup)
        self.wall0 = time.monotonic() if wall0 is None else float(wall0)
        self._lock = threading.Lock()

    def now(self) -> float:
        """Simulated seconds since the clock started."""
        return (time.monotonic() - self.wall0) * self.speedup

    def boot_ms(self) -> int:
        """Simulated milliseconds since boot, as MAVLink's time_boot_ms."""
        return int(self.now() * 1000.0) & 0xFFFFFFFF

    def wall_seconds(self, sim_seconds: float) -> float:
        """How long `sim_seconds` of simulated time take on the wall clock."""
        return sim_seconds / self.speedup



class ManualClock:
    """A clock that moves only when told: drives vehicles step by step, without sockets
    or the wall clock. `speedup` only sizes the telemetry catch-up window."""

    def __init__(self, t0: float = 0.0, speedup: float = 1.0) -> None:
        self.speedup = float(speedup)
        self._t = float(t0)

    def now(self) -> float:
        return self._t

    def advance(self, seconds: float) -> float:
        """Move `seconds` of simulated time on; returns the new time."""
        if not seconds >= 0:
            raise ValueError(f"a clock does not go back ({seconds} s)")
        self._t += seconds
        return self._t

    def set(self, t: float) -> None:
        """Jump to `t` (never backwards)."""
        if t < self._t:
            raise ValueError(f"a clock does not go back ({t} < {self._t})")
        self._t = float(t)
