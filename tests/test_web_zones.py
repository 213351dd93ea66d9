"""The live threat zones in a real run: on the map in a real browser (Debian's chromium via
Playwright, tests/test_web_map.py's launcher), in the report and in the GeoJSON export.

The incident is tests/test_plume_live.py's re-target set-up on the dispersion model with a
chemical: the prior's zones are drawn first, then the posterior's as readings arrive.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import yaml

from tests.support.browser import browser_page, map_address, need_browser
from tests.support.incidents import RETARGET_INCIDENT as RETARGET
from tests.support.ports import free_port
from tests.support.process_helpers import interrupt_then_kill

ROOT = Path(__file__).resolve().parents[1]
GAUSSIAN = {"kind": "gaussian_plume", "wind": {"from_deg": 200, "speed_mps": 4},
            "atmosphere": {"stability": "D", "terrain": "rural"},
            "weights": {"plume": 1, "attraction": 0.25, "offset": 1}}
COLOURS = {"AEGL-3": "#d62728", "AEGL-2": "#ff7f0e", "AEGL-1": "#f2c500"}


def _incident() -> dict:
    data = json.loads(json.dumps(RETARGET))
    data.update(incident=f"web-zones-{os.getpid()}",
                importance={**GAUSSIAN, "sources": [{"position": [-100.0, -120.0],
                                                     "rate_g_s": 200, "height_m": 1}]},
                truth={**GAUSSIAN, "sources": [{"position": [40.0, -60.0], "rate_g_s": 200,
                                                "height_m": 1}]},
                chemical={"name": "chlorine", "molar_mass_g_mol": 70.9,
                          "levels_ppm": {"AEGL-3": 20, "AEGL-2": 2, "AEGL-1": 0.5}})
    data["control"] = {**data["control"], "t_final_s": 250}
    return json.loads(json.dumps(data))  # no shared objects: YAML aliases are refused


def _state(base: str, token: str) -> dict:
    with urllib.request.urlopen(f"{base}api/state?token={token}", timeout=10) as r:
        return json.loads(r.read())


@pytest.mark.extended
@pytest.mark.timeout(600)
def test_the_map_draws_the_zones_and_the_report_keeps_them(tmp_path: Path) -> None:
    need_browser()
    scenario = tmp_path / "incident.yaml"
    scenario.write_text(yaml.safe_dump(_incident()), encoding="utf-8")
    port = free_port()
    log = (tmp_path / "gcs.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs.app.cli", "plan", "--scenario", str(scenario),
         "--speedup", "10", "--web", f"127.0.0.1:{port}", "--yes",
         "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--run-dir", str(tmp_path / "run"),
         "--events", str(tmp_path / "events.jsonl"), "--report", str(tmp_path / "report.json"),
         "--geojson", str(tmp_path / "run.geojson")],
        stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT,
        env=dict(os.environ, MAVLINK20="1"))
    try:
        base, token = map_address(tmp_path / "gcs.log", port, proc, timeout=240)
        with browser_page() as (page, outside):
            page.goto(f"{base}?token={token}")
            page.wait_for_selector("path.zone", timeout=120_000)
            page.wait_for_selector("path.wind-arrow", timeout=10_000)
            # then the posterior's zones replace the prior's
            deadline = time.monotonic() + 240
            while _state(base, token)["zones"]["basis"] != "posterior":
                assert time.monotonic() < deadline and proc.poll() is None
                time.sleep(1.0)
            version = _state(base, token)["zones"]["version"]
            page.wait_for_function(
                "v => document.querySelectorAll('path.zone').length > 0 && "
                "window.gcsMap.states > 0", arg=version, timeout=30_000)
            page.wait_for_timeout(1500)  # a push after the new zones
            drawn = page.eval_on_selector_all(
                "path.zone", "els => els.map(e => ({cls: e.getAttribute('class'), "
                "stroke: e.getAttribute('stroke'), fill: e.getAttribute('fill'), "
                "fillOpacity: e.getAttribute('fill-opacity'), "
                "dash: e.getAttribute('stroke-dasharray')}))")
            assert drawn, "no zone drawn"
            for d in drawn:
                level = next(lv for lv in COLOURS if f"zone-{lv} " in d["cls"] + " ")
                assert d["stroke"] == COLOURS[level] and d["fill"] == COLOURS[level], d
                if " p-50" in d["cls"]:
                    assert float(d["fillOpacity"]) > 0.2 and not d["dash"], d
                elif " p-5" in d["cls"]:
                    assert float(d["fillOpacity"]) == 0.0 and d["dash"], d
            assert any(" p-50" in d["cls"] for d in drawn)
            assert any(" p-5" in d["cls"] for d in drawn)
            assert {lv for lv in COLOURS for d in drawn if f"zone-{lv} " in d["cls"] + " "} \
                == set(COLOURS)
            assert page.locator(".wind-head").count() == 1
            # the robots' last readings in ppm, and an exceeded level as an alarm
            shown = page.eval_on_selector_all(".robot-row .ppm", "els => els.map(e => "
                                              "e.textContent)")
            assert any(t.endswith(" ppm") for t in shown), shown
            page.wait_for_selector('li[data-type="level_exceeded"].ev-alarm', timeout=30_000)
            assert page.locator(".level-exceeded").count() >= 1
            # and on that robot's row and marker label, until the run ends
            page.wait_for_selector(".robot-row.level-alarm", timeout=10_000)
            row = page.locator(".robot-row.level-alarm").first
            level = row.locator(".level").get_attribute("data-level")
            assert level.startswith("AEGL-") and row.locator(".level").inner_text() == (
                f"{level} exceeded")
            robot = row.get_attribute("data-robot")
            assert page.locator(f'.veh[data-vehicle="{robot}"]').get_attribute(
                "data-shown") == f"{level} exceeded"
            assert outside == [], f"requests left 127.0.0.1: {outside}"
        proc.wait(timeout=300)
    finally:
        interrupt_then_kill(proc, 30.0)
        log.close()
    report = json.loads((tmp_path / "report.json").read_text())
    zones = report["zones"]
    assert zones["basis"] == "posterior" and zones["recomputes"] >= 2
    by_key = {(z["level"], z["p"]): z for z in zones["zones"]}
    assert set(by_key) == {(lv, p) for lv in COLOURS for p in (0.5, 0.05)}
    best, conf = by_key[("AEGL-2", 0.5)], by_key[("AEGL-2", 0.05)]
    assert 0 < best["area_m2"] <= conf["area_m2"] and best["downwind_m"] > 0
    assert best["polygon"]["type"] == "MultiPolygon"
    assert [z["level"] for z in zones["footprint"]] == ["AEGL-3", "AEGL-2", "AEGL-1"]
    fc = json.loads((tmp_path / "run.geojson").read_text())
    names = {f["properties"]["name"] for f in fc["features"]
             if f["properties"]["kind"] == "threat_zone"}
    assert "AEGL-2 (2 ppm), p >= 0.5" in names
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    drawn_events = [e for e in events if e["type"] == "zones"]
    exceeded = [(e["vehicle"], e["level"]) for e in events if e["type"] == "level_exceeded"]
    assert exceeded and len(exceeded) == len(set(exceeded))  # once per robot per level
    assert drawn_events[0]["basis"] == "prior" and drawn_events[-1]["basis"] == "posterior"
