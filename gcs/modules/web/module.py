"""The live map as a run module: `gcs plan --web [HOST:]PORT`.

Keeps what the page needs that the run does not keep itself (trails, a numbered feed of the
events, the autopilots' STATUSTEXT lines) and serves it with gcs.modules.web.server. Reads the run's
state only through copies (Vehicle.state(), the bridge's poses, the controller's last
step), so the page never holds a lock the run needs.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from typing import Any

from gcs.core.module import DroneTrack, RunModule
from gcs.mavlink.link import statustext
from gcs.modules.operator import is_held
from gcs.modules.web.address import WebAddress
from gcs.modules.web.server import COMMANDS, WebServer
from gcs.modules.web.snapshot import (
    cells_geojson,
    decimate,
    estimate_layer,
    finite_or_none,
    importance_png,
    safe_copy,
    static_layer,
    zones_layer,
)
from gcs.output.events import Event, json_safe, make_event

TRAIL_MAX_POINTS = 600  # per vehicle
TRAIL_MIN_MOVE_DEG = 2e-6  # ~0.2 m: a vehicle standing still adds no point
TRAIL_SAMPLE_WALL_S = 0.1
EVENT_FEED_MAX = 1000
RECENT_EVENTS = 200  # what a page that has just opened gets
# Events the page must show at once rather than at the next push.
URGENT_EVENTS = {"drop", "statustext", "lost", "link_lost", "robot_lost", "rejected_release",
                 "armed", "takeoff", "landed", "done", "error", "aborted", "operator_command",
                 "unexpected_change", "mission_compared", "level_exceeded"}
QUIET_EVENTS = {"ground_goal"}  # many per second on a big layer; the map shows the goals


class WebMap(RunModule):
    def __init__(self, ctx: Any, address: WebAddress, *,
                 tiles: Any = None, push_hz: float = 4.0) -> None:
        super().__init__(ctx)
        self._lock = threading.Lock()
        self._feed: deque[tuple[int, Event]] = deque(maxlen=EVENT_FEED_MAX)
        self._seq = 0
        self._trails: dict[str, deque[tuple[float, float]]] = {}
        self._trail_totals: dict[str, int] = {}  # points ever added (a point's index)
        self._last_sample_wall = 0.0
        self._statustext_from_log = False  # another module logs them: do not twice
        self._types = {a.id: a.type for a in ctx.scenario.agents}
        self._types.update({d.sensor_id: "dropped_sensor" for d in ctx.plan.drops})
        self._static_json = json.dumps(static_layer(ctx.scenario, ctx.plan,
                                                    tiles=tiles is not None)).encode()
        self._importance: bytes | None = None
        self._importance_version = 0  # +1 when the live estimate replaces phi
        self._estimate: dict[str, Any] | None = None
        self._cells_cache: tuple[Any, dict[str, Any]] | None = None
        self._curve_cache: tuple[int, dict[str, Any]] | None = None
        self._zones_cache: tuple[int, dict[str, Any] | None] = (-1, None)
        self._level_alarms: dict[str, str] = {}  # robot -> the last level it exceeded
        self.token = address.new_token()
        self.server = WebServer(host=address.host, port=address.port, token=self.token,
                                static=lambda: self._static_json,
                                importance_png=self._importance_bytes, state=self.state,
                                events_since=self.events_since, command=self.command,
                                tiles=tiles, push_hz=push_hz)
        self.server.start()
        # The importance image drawn now, before a page asks: its first drawing (matplotlib's
        # import, phi on a grid) took 1.25 s on Sarasota, in the page's first second.
        threading.Thread(target=self._importance_bytes, name="web-importance",
                         daemon=True).start()
        ctx.events.add_listener(self._on_event)
        self.url = self._url(address)
        # The token is the page's key: printed once here, never logged or reported.
        ctx.console.info(f"web: the live map is at {self.url}")
        ctx.report.extra["web"] = {"host": address.host, "port": self.server.port,
                                   "token_required": self.token is not None}

    def _url(self, address: WebAddress) -> str:
        host = address.host if ":" not in address.host else f"[{address.host}]"
        shown = "127.0.0.1" if host in ("0.0.0.0", "[::]") else host
        url = f"http://{shown}:{self.server.port}/"
        return url + (f"?token={self.token}" if self.token else "")

    # Feeding -----------------------------------------------------------------------------
    def _on_event(self, ev: Event) -> None:
        kind = ev.get("type")
        if kind == "statustext":
            self._statustext_from_log = True
        elif kind == "level_exceeded" and ev.get("vehicle"):
            with self._lock:
                self._level_alarms[str(ev["vehicle"])] = str(ev.get("level") or "level")
        elif kind == "estimate":
            layer = estimate_layer(ev, self.ctx.scenario)
            with self._lock:
                self._estimate = layer
                self._importance = None  # drawn again from the importance now covered
                self._importance_version += 1
        self._append(ev)

    def _append(self, ev: Event) -> None:
        if ev.get("type") in QUIET_EVENTS:
            return
        with self._lock:
            self._seq += 1
            self._feed.append((self._seq, ev))
        if ev.get("type") in URGENT_EVENTS:
            self.server.urgent()

    def on_message(self, track: DroneTrack, msg: Any) -> None:
        if self._statustext_from_log or msg.get_type() != "STATUSTEXT":
            return
        self._append(make_event(self.ctx.now(), "statustext", track.name,
                                text=statustext(msg), severity=int(msg.severity)))

    def on_tick(self, t: float) -> None:
        now = time.monotonic()
        if now - self._last_sample_wall < TRAIL_SAMPLE_WALL_S:
            return
        self._last_sample_wall = now
        points: dict[str, tuple[float, float]] = {}
        for track in list(self.ctx.drones):
            state = track.vehicle.state()
            if state is not None and state.position is not None:
                points[track.name] = (state.position.lon, state.position.lat)
        bridge = self.ctx.bridge
        if bridge is not None:
            alive = bridge.alive()
            for rid, pose in bridge.poses().items():
                if rid in alive:
                    points[rid] = (pose.lon, pose.lat)
        with self._lock:
            for vid, p in points.items():
                trail = self._trails.setdefault(vid, deque(maxlen=TRAIL_MAX_POINTS))
                if not trail or max(abs(trail[-1][0] - p[0]),
                                    abs(trail[-1][1] - p[1])) > TRAIL_MIN_MOVE_DEG:
                    trail.append((round(p[0], 7), round(p[1], 7)))
                    self._trail_totals[vid] = self._trail_totals.get(vid, 0) + 1

    # What the server serves -------------------------------------------------------------
    def events_since(self, seq: int) -> tuple[int, list[Event]]:
        with self._lock:
            return self._seq, [ev for s, ev in self._feed if s > seq]

    def _importance_bytes(self) -> bytes:
        with self._lock:
            png, version = self._importance, self._importance_version
        if png is None:
            phi = self.ctx.ground.importance() if version and self.ctx.ground else None
            png = importance_png(self.ctx.scenario, phi_of=phi)
            with self._lock:
                if self._importance_version == version:
                    self._importance = png
        return png

    def state(self, with_events: bool = False,
              trails_from: dict[str, int] | None = None) -> dict[str, Any]:
        """The live snapshot: `t`, `loss`, `vehicles`, `drops` in the report's form, and more.

        `trail_counts` is how many points each trail has had; with `trails_from` (the counts
        a page has) `trails` holds only the points added since, as [index of the first,
        points] per vehicle that has new ones (gcs.modules.web.delta)."""
        ctx = self.ctx
        loss = self.ctx.ground.final_loss() if self.ctx.ground is not None else None
        out: dict[str, Any] = {
            "t": round(ctx.now(), 3),
            "loss": finite_or_none(loss, 5),
            "vehicles": self._vehicles(),
            "drops": safe_copy(ctx.report.drops),
            "cells": self._cells(),
            "loss_curve": self._curve(),
            "launched": ctx.launch_t is not None,
            "finished": ctx.finished,
            "failures": list(ctx.report.failures),
            "operator": {"available": ctx.operator is not None, "commands": list(COMMANDS)},
            # Where `gcs command` reaches this run (gcs.modules.discovery).
            "find": ctx.report.extra.get("find") or {"incident": ctx.scenario.incident,
                                                      "zenoh": None, "command": None},
            "zones": self._zones(),
        }
        with self._lock:
            out["trail_counts"] = dict(self._trail_totals)
            if trails_from is None:
                out["trails"] = {vid: list(tr) for vid, tr in self._trails.items()}
            else:
                out["trails"] = self._trails_since(trails_from)
            out["estimate"] = self._estimate
            out["importance_version"] = self._importance_version
            if with_events:
                out["events"] = [ev for _, ev in list(self._feed)[-RECENT_EVENTS:]]
                out["event_seq"] = self._seq
        return json_safe(out)

    def _trails_since(self, counts: dict[str, int]) -> dict[str, list[Any]]:
        """Under the lock: [first index, new points] per trail with points past `counts`."""
        out: dict[str, list[Any]] = {}
        for vid, trail in self._trails.items():
            total = self._trail_totals.get(vid, 0)
            new = min(len(trail), total - counts.get(vid, 0))
            if new > 0:
                out[vid] = [total - new, [trail[i] for i in range(len(trail) - new, len(trail))]]
        return out

    def _vehicles(self) -> list[dict[str, Any]]:
        ctx = self.ctx
        entries = {v["id"]: v for v in safe_copy(ctx.report.vehicles)}
        tracks = {d.name: d for d in list(ctx.drones)}
        bridge, ground = self.ctx.bridge, self.ctx.ground
        poses = bridge.poses() if bridge is not None else {}
        alive = bridge.alive() if bridge is not None else set()
        layer = ground.layer_ids() if ground is not None else set()
        wall = time.time()
        readings = ctx.last_readings()
        with self._lock:
            level_alarms = dict(self._level_alarms)
        out = []
        for vid, entry in entries.items():
            live: dict[str, Any] = {}
            track = tracks.get(vid)
            if track is not None:
                live = self._drone_fields(track)
            elif vid in poses:
                pose = poses[vid]
                live = {"lat": pose.lat, "lon": pose.lon, "speed": finite_or_none(
                    pose.speed_mps), "link_age_s": round(max(0.0, wall - pose.received_wall), 2),
                    "lost": vid not in alive, "in_layer": vid in layer,
                    "status": "lost" if vid not in alive else
                    ("covering" if vid in layer else "waiting")}
                if vid in readings:
                    ppm, mg, _t = readings[vid]
                    live.update(ppm=round(ppm, 4), c_mg_m3=round(mg, 4))
                if vid in level_alarms:
                    live["level_alarm"] = level_alarms[vid]
            elif entry.get("type") == "drone":
                live = {"status": "not connected"}
            else:
                live = {"status": "carried" if entry.get("type") == "dropped_sensor"
                        else "no pose"}
            out.append({**entry, **live})
        return out

    def _drone_fields(self, track: DroneTrack) -> dict[str, Any]:
        state = track.vehicle.state()
        with track.lock:
            m = track.machine
            phase = m.phase.name.lower()
            lost, aborted, dropped = m.lost, m.aborted, m.has_dropped
        status = "lost" if lost else ("aborted" if aborted else phase)
        fields: dict[str, Any] = {"status": status, "phase": phase, "lost": lost,
                                  "dropped": dropped}
        if state is None:
            return fields
        fields.update(mode=state.mode, armed=state.armed, battery_pct=state.battery_pct,
                      held=is_held(track, state.mode),
                      heading_deg=finite_or_none(state.heading_deg, 1),
                      speed=finite_or_none(state.ground_speed_mps, 2),
                      link_age_s=round(state.heartbeat_age_s, 2))
        p = state.position
        if p is not None:
            fields.update(lat=p.lat, lon=p.lon, alt=round(p.relative_alt_m, 2))
        return fields

    def _cells(self) -> dict[str, Any]:
        step = self.ctx.ground.last_step() if self.ctx.ground is not None else None
        cached = self._cells_cache
        if cached is not None and cached[0] is step:
            return cached[1]
        cells = cells_geojson(step, self.ctx.scenario)
        self._cells_cache = (step, cells)
        return cells

    def _zones(self) -> dict[str, Any] | None:
        """The live threat zones (gcs.modules.zones), converted once per new drawing."""
        live = self.ctx.zones
        if live is None:
            return None
        version, zones, basis, t = live.snapshot()
        if self._zones_cache[0] != version:
            self._zones_cache = (version, zones_layer(zones, basis, t, version,
                                                      self.ctx.scenario))
        return self._zones_cache[1]

    def _curve(self) -> dict[str, Any]:
        all_t, all_loss = self.ctx.ground.curve() if self.ctx.ground is not None else ([], [])
        n = min(len(all_t), len(all_loss))
        cached = self._curve_cache
        if cached is not None and cached[0] == n:
            return cached[1]
        t, loss = decimate(all_t[:n], all_loss[:n])
        curve = {"t": t, "loss": loss}
        self._curve_cache = (n, curve)
        return curve

    def command(self, command: str, vehicle: str | None) -> tuple[int, dict[str, Any]]:
        """POST /api/command: the operator's command, on a worker thread of the server."""
        operator = self.ctx.operator
        if operator is None:
            return 503, {"error": "operator commands are not available in this run"}
        if vehicle is not None and vehicle not in {d.name for d in self.ctx.drones}:
            return 404, {"error": f"no connected drone {vehicle!r}"}
        try:
            results = operator.execute(command, vehicle)
        except Exception as exc:  # the operator's refusal, one line for the page
            return 409, {"error": f"{command}: {exc}"}
        return 200, {"command": command, "vehicle": vehicle, "results": json_safe(results)}

    def close(self) -> None:
        self.server.stop()
        web = self.ctx.report.extra.get("web", {})
        web["pushes"] = self.server.pushes
        web["push_bytes"] = self.server.push_bytes
        if self.server.cpu_s is not None:
            web["server_cpu_s"] = round(self.server.cpu_s, 3)
