"""The live map's web server without a run: a stand-in state behind the real WebServer, and a
small HTTP client that keeps to 127.0.0.1 (the map's unit tests and the web limits tests)."""

from __future__ import annotations

import contextlib
import json
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from typing import Any

from gcs.modules.web.server import WebServer


def http(url: str, *, data: dict | None = None, headers: dict | None = None
         ) -> tuple[int, Any]:
    body = json.dumps(data).encode() if data is not None else None
    req = urllib.request.Request(url, data=body, headers={
        **({"Content-Type": "application/json"} if data is not None else {}), **(headers or {})})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            raw = r.read()
            return r.status, json.loads(raw) if r.headers.get_content_type().endswith(
                "json") else raw
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"null")



STATIC = {"name": "Stand-in incident", "incident": "stand-in",
          "origin": {"lat": 27.338, "lon": -82.528},
          "region": {"type": "Feature", "properties": {}, "geometry": {"type": "Polygon",
                     "coordinates": [[[-82.529, 27.337], [-82.527, 27.337], [-82.527, 27.339],
                                      [-82.529, 27.339], [-82.529, 27.337]]]}},
          "importance": {"url": "api/importance.png",
                         "bounds": [[27.337, -82.529], [27.339, -82.527]]},
          "planned_drops": [], "offline_loss": {"t": [0, 10], "loss": [1, 0.5]},
          "tiles": None}
STATIC["fence"] = STATIC["region"]


def static_with_no_fly() -> dict[str, Any]:
    """STATIC with the no-fly layers the real snapshot gives for the small incident with a
    school across its drone's way and a circular tank farm (a drop planned at [8.4, 2.4])."""
    from gcs.modules.web.snapshot import json_safe, no_fly_layers
    from gcs.plan.air_plan import plan_from_drop_points
    from planner.drop_points import DropPoints
    from planner.scenario import from_dict
    from tests.support.incidents import small_incident

    zones = [{"name": "school", "polygon_enu": [[-30, -70], [0, -70], [0, -20], [-30, -20]]},
             {"name": "tank farm", "center_enu": [40, 60], "radius_m": 20}]
    scenario = from_dict(small_incident(no_fly=zones))
    plan = plan_from_drop_points(scenario, DropPoints({"drone-1": (8.4, 2.4)}, True, None))
    return {**STATIC, **json_safe(no_fly_layers(scenario, plan))}


ONE_PIXEL_PNG = bytes.fromhex(
    "89504e470d0a1a0a0000000d4948445200000001000000010806000000"
    "1f15c4890000000d49444154789c6360000002000001e221bc330000000049454e44ae426082")


def stand_in_state(with_events: bool = False,
                   trails_from: dict[str, int] | None = None) -> dict[str, Any]:
    state = {"t": 1.0, "loss": 0.9, "drops": [], "trails": {}, "launched": True,
             "finished": False, "failures": [], "loss_curve": {"t": [0, 1], "loss": [1, 0.9]},
             "cells": {"type": "FeatureCollection", "features": []},
             "operator": {"available": False, "commands": ["hold"]},
             "vehicles": [{"id": "drone-1", "type": "drone", "status": "airborne", "mode": "AUTO",
                           "armed": True, "lat": 27.338, "lon": -82.528, "heading_deg": 90,
                           "battery_pct": 80, "link_age_s": 0.2, "alt": 10}]}
    if with_events:
        state["events"] = []
    return state


@contextlib.contextmanager
def stand_in_server(token: str | None = None, commands: list | None = None, *,
                    state: Callable[..., dict[str, Any]] = stand_in_state,
                    importance_png: Callable[[], bytes] = lambda: ONE_PIXEL_PNG,
                    static: dict[str, Any] | None = None) -> Iterator[WebServer]:
    def command(name: str, vehicle: str | None) -> tuple[int, dict[str, Any]]:
        if commands is not None:
            commands.append((name, vehicle))
        return 200, {"results": []}

    server = WebServer(host="127.0.0.1", port=0, token=token,
                       static=lambda: json.dumps(static or STATIC).encode(),
                       importance_png=importance_png, state=state,
                       events_since=lambda seq: (seq, []), command=command)
    server.start()
    try:
        yield server
    finally:
        server.stop()
