"""The run's event stream: one JSON object per line, also published on Zenoh.

Every event carries `t` (seconds of vehicle time since the run started), `type` and
`vehicle`, plus `lat`, `lon`, `alt`, `enu` where known. The same object goes to the JSONL
file, to the Zenoh events key (through a publish callback, so no Zenoh type leaks in here)
and to any listener such as the console.
"""

from __future__ import annotations

import json
import math
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

Event = dict[str, Any]
Listener = Callable[[Event], None]

# Goals move a little every replan step; an event per step would drown the log.
GOAL_EVENT_MIN_MOVE_M = 1.0


def json_safe(value: Any) -> Any:
    """JSON-safe copy: numpy scalars/arrays to Python, NaN/inf to null."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if hasattr(value, "tolist"):  # numpy scalar or array
        return json_safe(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def make_event(
    t: float,
    type_: str,
    vehicle: str | None = None,
    *,
    lat: float | None = None,
    lon: float | None = None,
    alt: float | None = None,
    enu: Sequence[float] | None = None,
    **fields: Any,
) -> Event:
    """One event object in the contract's field order; unknown position fields are left out."""
    ev: Event = {"t": round(float(t), 3), "type": type_, "vehicle": vehicle}
    if lat is not None:
        ev["lat"] = float(lat)
    if lon is not None:
        ev["lon"] = float(lon)
    if alt is not None:
        ev["alt"] = round(float(alt), 3)
    if enu is not None:
        ev["enu"] = [round(float(enu[0]), 3), round(float(enu[1]), 3)]
    ev.update(fields)
    return json_safe(ev)


class EventLog:
    """Writes events to a JSONL file and hands each to the publisher and listeners.

    Thread-safe: MAVLink readers, the ground loop and drop callbacks all emit. A failing
    publisher (Zenoh gone) never stops the file from being written.
    """

    def __init__(self, path: Path | None, publish: Listener | None = None, *,
                 append: bool = False) -> None:
        self.path = path
        self._publish = publish
        self._listeners: list[Listener] = []
        self._lock = threading.Lock()
        self._events: list[Event] = []
        self._file: IO[str] | None = None
        self._publish_warned = False
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            cut_short = append and not _ends_a_line(path)
            self._file = path.open("a" if append else "w", encoding="utf-8")
            if cut_short:
                self._file.write("\n")  # a line a crash cut short stays on its own

    def set_publisher(self, publish: Listener | None) -> None:
        self._publish = publish

    def add_listener(self, listener: Listener) -> None:
        self._listeners.append(listener)

    def emit(self, t: float, type_: str, vehicle: str | None = None, **fields: Any) -> Event:
        return self.emit_many([(t, type_, vehicle, fields)])[0]

    def emit_many(self, items: Sequence[tuple[float, str, str | None, dict[str, Any]]]
                  ) -> list[Event]:
        """Several events (t, type, vehicle, fields) in order: one write and one flush of
        the file for all (a replan of 500 robots can give hundreds of ground_goal events)."""
        evs = [make_event(t, type_, vehicle, **fields) for t, type_, vehicle, fields in items]
        with self._lock:
            self._events.extend(evs)
            if self._file is not None and evs:
                self._file.write("".join(json.dumps(ev, separators=(",", ":")) + "\n"
                                         for ev in evs))
                self._file.flush()
        for ev in evs:
            for listener in self._listeners:
                listener(ev)
            if self._publish is not None:
                try:
                    self._publish(ev)
                except Exception as exc:  # a lost Zenoh session is no reason to stop the run
                    if not self._publish_warned:
                        self._publish_warned = True
                        print(f"gcs: warning: cannot publish events on Zenoh: {exc}",
                              file=sys.stderr)
        return evs

    @property
    def events(self) -> list[Event]:
        with self._lock:
            return list(self._events)

    def of_type(self, type_: str) -> list[Event]:
        return [e for e in self.events if e["type"] == type_]

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None


class GoalThrottle:
    """Decides which ground goals deserve an event: the first one, then moves > 1 m."""

    def __init__(self, min_move_m: float = GOAL_EVENT_MIN_MOVE_M) -> None:
        self.min_move_m = min_move_m
        self._last: dict[str, tuple[float, float]] = {}

    def should_emit(self, robot: str, goal: tuple[float, float]) -> bool:
        last = self._last.get(robot)
        if last is not None and math.dist(last, goal) <= self.min_move_m:
            return False
        self._last[robot] = (float(goal[0]), float(goal[1]))
        return True

    def forget(self, robot: str) -> None:
        self._last.pop(robot, None)


def _ends_a_line(path: Path) -> bool:
    """The file is empty, missing, or ends with a newline."""
    try:
        with path.open("rb") as f:
            f.seek(0, 2)
            if f.tell() == 0:
                return True
            f.seek(-1, 2)
            return f.read(1) == b"\n"
    except OSError:
        return True
