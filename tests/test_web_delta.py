"""The live map's increments: what an increment holds, the server's chain of them, and a
real page that applies them on its full state (and asks again when one is missing)."""

from __future__ import annotations

import asyncio
import json
import threading
from typing import Any

from gcs.modules.web.delta import state_delta
from tests.support.browser import browser_page
from tests.support.web_stand_in import stand_in_server, stand_in_state

LAT0, STEP = 27.338, 1e-5


def test_an_increment_holds_only_what_changed() -> None:
    base = {"t": 1.0, "loss": 0.5, "drops": [], "cells": {"features": [1, 2]},
            "vehicles": [{"id": "a", "lat": 1.0, "mode": "AUTO", "alarm": "x"},
                         {"id": "b", "lat": 2.0}, {"id": "c", "lat": 3.0}],
            "trail_counts": {"a": 4}}
    new = {"t": 1.25, "loss": 0.5, "drops": [{"vehicle": "a"}], "cells": {"features": [1, 2]},
           "vehicles": [{"id": "a", "lat": 1.5, "mode": "AUTO"}, {"id": "b", "lat": 2.0},
                        {"id": "d", "lat": 9.0}],
           "trails": {"a": [4, [[0.1, 1.5]]]}, "trail_counts": {"a": 5}}
    assert state_delta(base, new) == {
        "t": 1.25, "drops": [{"vehicle": "a"}],
        "vehicles": [{"id": "a", "lat": 1.5, "unset": ["alarm"]}, {"id": "d", "lat": 9.0}],
        "vehicles_gone": ["c"], "trails": {"a": [4, [[0.1, 1.5]]]}}


class MovingState:
    """A drone one step north per snapshot, with a trail of every position so far."""

    def __init__(self) -> None:
        self.k = 0
        self.lock = threading.Lock()

    def __call__(self, with_events: bool = False,
                 trails_from: dict[str, int] | None = None) -> dict[str, Any]:
        with self.lock:
            self.k += 1
            k = self.k
        state = stand_in_state(with_events)
        state["vehicles"][0].update(lat=LAT0 + STEP * k)
        trail = [[-82.528, round(LAT0 + STEP * i, 7)] for i in range(1, k + 1)]
        state["trail_counts"] = {"drone-1": k}
        if trails_from is None:
            state["trails"] = {"drone-1": trail}
        else:
            have = trails_from.get("drone-1", 0)
            state["trails"] = {"drone-1": [have, trail[have:]]} if k > have else {}
        return state


def test_the_server_chains_increments_and_sends_a_full_state_when_asked() -> None:
    import aiohttp

    with stand_in_server(state=MovingState()) as server:
        async def read() -> list[dict[str, Any]]:
            got: list[dict[str, Any]] = []
            async with aiohttp.ClientSession() as s, s.ws_connect(
                    f"http://127.0.0.1:{server.port}/api/ws") as ws:
                while len(got) < 4:
                    msg = json.loads((await ws.receive(timeout=30)).data)
                    if msg["kind"] in ("state", "delta"):
                        got.append(msg)
                await ws.send_str("state")
                while got[-1]["kind"] != "state":
                    msg = json.loads((await ws.receive(timeout=30)).data)
                    if msg["kind"] in ("state", "delta"):
                        got.append(msg)
            return got

        got = asyncio.run(read())
    first, deltas, again = got[0], got[1:4], got[-1]
    assert first["kind"] == "state" and first["trails"]["drone-1"]
    version = first["version"]
    for d in deltas:  # each on the one before, with the vehicle's move and the new point
        assert d["kind"] == "delta" and d["base"] == version
        version = d["version"]
        assert [v.keys() for v in d["vehicles"]] == [{"id", "lat"}]
        (first_index, points), = d["trails"].values()
        assert points and points[-1][1] == d["vehicles"][0]["lat"]
        assert "operator" not in d and "cells" not in d  # unchanged: not sent
    assert again["kind"] == "state" and again["version"] >= version


def test_the_page_applies_increments_and_asks_again_after_a_gap() -> None:
    with stand_in_server(state=MovingState()) as server, browser_page() as (page, outside):
        page.goto(f"http://127.0.0.1:{server.port}/")
        page.wait_for_function("(window.gcsMap.deltas || 0) >= 6", timeout=60_000)
        held = page.evaluate("""(() => { const t = lastState.trails["drone-1"];
            const v = lastState.vehicles.find((x) => x.id === "drone-1");
            return {n: t.length, count: lastState.trail_counts["drone-1"], lat: v.lat,
                    last: t[t.length - 1][1], mode: v.mode,
                    steps: t.slice(1).map((p, i) => Math.round((p[1] - t[i][1]) / 1e-5)),
                    marker: document.querySelector('.veh[data-vehicle="drone-1"]').dataset.lat,
                    asked: window.gcsMap.fullAsked || 0}; })()""")
        assert held["n"] == held["count"] > 6 and set(held["steps"]) == {1}  # no gap, no twice
        assert held["last"] == held["lat"] and float(held["marker"]) == held["lat"]
        assert held["mode"] == "AUTO" and held["asked"] == 0  # kept from the full state
        # An increment on another version, or with trail points missing in between: none.
        assert page.evaluate("applyDelta(lastState, {kind: 'delta', base: -1, version: 0})") \
            is None
        assert page.evaluate("""applyDelta(lastState, {kind: 'delta', base: lastState.version,
            version: lastState.version + 1, trails: {"drone-1": [1e6, [[0, 0]]]}})""") is None
        # A page that missed one asks for the full state and goes on from it.
        page.evaluate("lastState.version = -5")
        page.wait_for_function("(window.gcsMap.fullAsked || 0) >= 1 && lastState.version >= 0",
                               timeout=30_000)
        deltas = page.evaluate("window.gcsMap.deltas")
        page.wait_for_function(f"window.gcsMap.deltas > {deltas} + 2", timeout=30_000)
        assert page.evaluate("window.gcsMap.fullAsked") == 1
        assert outside == []


def test_a_trails_new_points_carry_the_index_of_the_first_even_past_the_kept_length() -> None:
    from collections import deque
    from types import SimpleNamespace

    from gcs.modules.web.module import WebMap

    trail = deque([(0.0, float(i)) for i in range(10)], maxlen=4)  # 10 added, 4 kept
    held = SimpleNamespace(_trails={"a": trail, "b": deque([(1.0, 1.0)])},
                           _trail_totals={"a": 10, "b": 1})
    assert WebMap._trails_since(held, {"a": 8, "b": 1}) == {"a": [8, [(0.0, 8.0), (0.0, 9.0)]]}
    # A page 7 points behind gets the 4 kept, from index 6: it knows 3 are missing.
    assert WebMap._trails_since(held, {"a": 3}) == {
        "a": [6, [(0.0, 6.0), (0.0, 7.0), (0.0, 8.0), (0.0, 9.0)]], "b": [0, [(1.0, 1.0)]]}
