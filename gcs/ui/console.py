"""The operator's view of a run: vehicles, coverage and events.

On a terminal: a rich Live view with a table of vehicles (id, sysid, type, mode, armed,
position, speed, battery, link age), the current sensor loss with a sparkline, and a
scrolling event log in which drops stand out. Off a terminal (a pipe, CI, a log file): plain
lines, one per event, plus a periodic status line. A drop is written the moment its event
arrives in both modes; the live view refreshes at once for it rather than at its next tick.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from gcs.output.events import Event

SPARK_CHARS = "▁▂▃▄▅▆▇█"
# Events that would flood the log; they stay in the events file.
QUIET_EVENT_TYPES = frozenset({"ground_goal"})
EVENT_LOG_LINES = 12
SPARK_WIDTH = 40
MAX_GROUND_ROWS = 12  # a fleet of 100 robots is summarised, not listed
STATUS_EVERY_S = 10.0  # vehicle time between plain status lines


@dataclass
class VehicleStatus:
    """What the console shows of one vehicle; None is shown as '-'."""

    id: str
    type: str
    sysid: int | None = None
    mode: str | None = None
    armed: bool | None = None
    lat: float | None = None
    lon: float | None = None
    alt: float | None = None
    enu: tuple[float, float] | None = None
    speed: float | None = None
    battery_pct: float | None = None
    last_seen: float | None = None  # time.monotonic() of the last message
    lost: bool = False
    ppm: float | None = None  # its last concentration reading (sensing robots)
    held: bool = False  # held by the operator: shown as HELD (mode)
    landed: bool = False  # down after its flight: LANDED (the mode it ends in says nothing)

    @property
    def mode_shown(self) -> str:
        if self.lost:
            return "LOST"
        if self.landed:
            return "LANDED"
        return f"HELD ({self.mode or '-'})" if self.held else (self.mode or "-")


def sparkline(values: Sequence[float], width: int = SPARK_WIDTH) -> str:
    """Unicode block sparkline of the last `width` values, scaled to their own range."""
    vals = [v for v in values[-width:] if v == v]  # drop NaN
    if not vals:
        return ""
    lo, hi = min(vals), max(vals)
    span = hi - lo
    top = len(SPARK_CHARS) - 1
    if span <= 0:
        return SPARK_CHARS[0] * len(vals)
    return "".join(SPARK_CHARS[round((v - lo) / span * top)] for v in vals)


def _fmt(value: float | None, spec: str, unit: str = "") -> str:
    return "-" if value is None else f"{value:{spec}}{unit}"


def event_line(ev: Event) -> str:
    """One plain line for an event, e.g. `[  41.2s] DROP drone-1 at 27.338010,-82.525311 ...`."""
    parts = [f"[{ev.get('t', 0.0):7.1f}s]", str(ev.get("type", "?")).upper()]
    if ev.get("vehicle"):
        parts.append(str(ev["vehicle"]))
    if ev.get("type") == "level_exceeded" and ev.get("level"):
        parts.append(str(ev["level"]))  # LEVEL_EXCEEDED sensor-1 AEGL-2 at ...
    if ev.get("seq") is not None:
        parts.append(f"#{ev['seq']}")
    if "lat" in ev and "lon" in ev:
        parts.append(f"at {ev['lat']:.6f},{ev['lon']:.6f}")
    if "enu" in ev:
        e, n = ev["enu"]
        parts.append(f"enu ({e:.1f}, {n:.1f})")
    if "alt" in ev:
        parts.append(f"alt {ev['alt']:.1f} m")
    if ev.get("type") == "statustext":
        parts.append(f"{ev.get('severity_name', ev.get('severity'))}: {ev.get('text', '')}")
    if ev.get("type") == "operator_command":
        parts.append(f"{ev.get('command')} {'acked' if ev.get('acked') else 'NOT ACKED'}")
        if ev.get("detail"):
            parts.append(f"({ev['detail']})")
    if ev.get("type") == "unexpected_change":
        parts.append(f"{ev.get('what')}: expected {ev.get('expected')}, seen {ev.get('seen')}")
    if ev.get("error_m") is not None:
        parts.append(f"error {ev['error_m']:.2f} m")
    if ev.get("message"):
        parts.append(f"- {ev['message']}")
    return " ".join(parts)


DROP_STYLE = "bold black on yellow"
ALARM_STYLE = "bold white on red"


def is_alarm(ev: Event) -> bool:
    """A change on board nobody here commanded (gcs.modules.authority_watch), or its
    comparison finding the mission replaced: the operator must see it and decide."""
    return ev.get("type") == "unexpected_change" or (
        ev.get("type") == "mission_compared" and ev.get("same") is not True)


def event_style(ev: Event) -> str | None:
    """How an event stands out in the live log: drops highlighted, autopilot messages by
    severity (EMERGENCY..ERROR red, WARNING yellow, NOTICE and INFO plain, DEBUG dim)."""
    if ev.get("type") == "drop":
        return DROP_STYLE
    if is_alarm(ev):
        return ALARM_STYLE
    if ev.get("type") == "statustext":
        severity = ev.get("severity", 6)
        if severity <= 3:
            return "bold red"
        if severity == 4:
            return "yellow"
        return "dim" if severity >= 7 else None
    if ev.get("type") == "operator_command":
        return "bold cyan" if ev.get("acked") else "bold red"
    if ev.get("type") == "level_exceeded":
        return "bold red"
    return None


class RunConsole:
    """Live view on a terminal, plain lines elsewhere. Safe to feed from several threads."""

    def __init__(self, console: Console | None = None, *, live: bool | None = None) -> None:
        self.console = console if console is not None else Console()
        self.live_mode = self.console.is_terminal if live is None else live
        self._lock = threading.RLock()
        self._vehicles: dict[str, VehicleStatus] = {}
        self._log: deque[tuple[str, str | None]] = deque(maxlen=EVENT_LOG_LINES)
        self._keys_help: str | None = None
        self._loss: deque[float] = deque(maxlen=SPARK_WIDTH)
        self._loss_t: float | None = None
        self._last_status_t: float | None = None
        self._title = ""
        self._live: Live | None = None

    # Lifecycle -------------------------------------------------------------------------
    def start(self, title: str = "") -> None:
        self._title = title
        if self.live_mode and self._live is None:
            self._live = Live(
                console=self.console,
                get_renderable=self.render,
                refresh_per_second=4,
                redirect_stderr=False,
            )
            self._live.start()
        elif title:
            self.console.print(title, highlight=False, markup=False)

    def stop(self) -> None:
        if self._live is not None:
            self._live.refresh()
            self._live.stop()
            self._live = None

    # Feeding ---------------------------------------------------------------------------
    def info(self, message: str) -> None:
        """A line for the operator that is not an event (e.g. where Zenoh listens)."""
        self.console.print(message, highlight=False, markup=False, soft_wrap=True)

    def update_vehicle(self, status: VehicleStatus) -> None:
        with self._lock:
            self._vehicles[status.id] = status

    def update_vehicles(self, statuses: list[VehicleStatus]) -> None:
        with self._lock:
            for status in statuses:
                self._vehicles[status.id] = status

    def vehicle(self, vehicle_id: str) -> VehicleStatus | None:
        with self._lock:
            return self._vehicles.get(vehicle_id)

    def update_loss(self, t: float, loss: float) -> None:
        with self._lock:
            self._loss.append(float(loss))
            self._loss_t = t
            due = self._last_status_t is None or t - self._last_status_t >= STATUS_EVERY_S
            if due:
                self._last_status_t = t
        if due and not self.live_mode:
            self.console.print(self.status_line(), highlight=False, markup=False, soft_wrap=True)

    def on_event(self, ev: Event) -> None:
        """EventLog listener. Drops are printed at once, highlighted."""
        if ev.get("type") in QUIET_EVENT_TYPES:
            return
        line = event_line(ev)
        is_drop = ev.get("type") == "drop"
        alarm = is_alarm(ev)
        with self._lock:
            self._log.append((line, event_style(ev)))
        if not self.live_mode:
            if is_drop:
                line = "*** " + line + " ***"
            elif alarm:
                line = "!!! ALARM " + line + " !!!"
            self.console.print(line, highlight=False, markup=False, soft_wrap=True)
            return
        if (is_drop or alarm) and self._live is not None:
            style = DROP_STYLE if is_drop else ALARM_STYLE
            self._live.console.print(Text(("ALARM " if alarm else "") + line, style=style))
            self._live.refresh()

    # Rendering -------------------------------------------------------------------------
    def status_line(self) -> str:
        with self._lock:
            loss = self._loss[-1] if self._loss else None
            parts = [f"[{_fmt(self._loss_t, '7.1f', 's')}] STATUS loss {_fmt(loss, '.4f')}"]
            ground = 0
            for v in self._vehicles.values():
                if v.type != "drone":
                    ground += 0 if v.lost else 1
                    continue
                alt = "" if v.landed else f" alt {_fmt(v.alt, '.1f', 'm')}"
                parts.append(f"| {v.id} {v.mode_shown}{alt}")
            parts.append(f"| {ground} ground robots")
        return " ".join(parts)

    def vehicle_table(self) -> Table:
        table = Table(expand=True, title=self._title or None, title_justify="left")
        for col in ("id", "sysid", "type", "mode", "armed", "position", "alt", "speed", "batt",
                    "link", "ppm"):
            table.add_column(col, no_wrap=True)
        now = time.monotonic()
        with self._lock:
            vehicles = list(self._vehicles.values())
        drones = sorted((v for v in vehicles if v.type == "drone"), key=lambda v: v.id)
        # Lost robots first: they are what the operator must see.
        ground = sorted((v for v in vehicles if v.type != "drone"),
                        key=lambda v: (not v.lost, v.id))
        hidden = ground[MAX_GROUND_ROWS:]
        for v in drones + ground[:MAX_GROUND_ROWS]:
            if v.lat is not None and v.lon is not None:
                pos = f"{v.lat:.6f},{v.lon:.6f}"
            elif v.enu is not None:
                pos = f"({v.enu[0]:.1f}, {v.enu[1]:.1f})"
            else:
                pos = "-"
            age = None if v.last_seen is None else now - v.last_seen
            armed = "-" if v.armed is None else ("ARMED" if v.armed else "disarmed")
            table.add_row(
                v.id,
                "-" if v.sysid is None else str(v.sysid),
                v.type,
                v.mode_shown,
                armed,
                pos,
                _fmt(v.alt, ".1f", " m"),
                _fmt(v.speed, ".2f", " m/s"),
                _fmt(v.battery_pct, ".0f", " %"),
                _fmt(age, ".1f", " s"),
                _fmt(v.ppm, ".3g"),
                style="red" if v.lost else None,
            )
        if hidden:
            lost = sum(v.lost for v in hidden)
            table.add_row(f"+{len(hidden)} more", "", "ground", "", "", f"{lost} lost", "", "",
                          "", "", "", style="dim")
        return table

    def loss_panel(self) -> Panel:
        with self._lock:
            values = list(self._loss)
            t = self._loss_t
        current = values[-1] if values else None
        text = Text()
        text.append(f"sensor loss {_fmt(current, '.4f')}", style="bold")
        text.append(f"  t {_fmt(t, '.1f', ' s')}  ")
        text.append(sparkline(values), style="cyan")
        return Panel(text, title="coverage", title_align="left")

    def log_panel(self) -> Panel:
        with self._lock:
            lines = list(self._log)
        text = Text()
        for i, (line, style) in enumerate(lines):
            if i:
                text.append("\n")
            text.append(line, style=style)
        return Panel(text, title="events", title_align="left")

    def set_keys_help(self, text: str | None) -> None:
        """The operator's keys, shown under the event log (None: no keys)."""
        with self._lock:
            self._keys_help = text

    def render(self) -> RenderableType:
        parts: list[RenderableType] = [self.vehicle_table(), self.loss_panel(), self.log_panel()]
        with self._lock:
            keys = self._keys_help
        if keys:
            parts.append(Text(keys, style="bold"))
        return Group(*parts)
