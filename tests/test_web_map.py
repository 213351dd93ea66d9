"""The live map (`gcs plan --web`): its server over real HTTP, and the page in a real browser.

The browser is Debian's chromium driven by Playwright (never a downloaded browser). The
end-to-end test loads the page during an embedded run and watches the drone marker move,
the drop marker appear within a second of the drop's arrival, a command button change the
drone's mode, and that no request leaves 127.0.0.1.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest
import yaml

from gcs.modules.web.address import WebAddress, parse_web_address
from tests.support.browser import browser_page, map_address, need_browser
from tests.support.incidents import retarget_incident, wide_incident
from tests.support.ports import free_port
from tests.support.process_helpers import interrupt_then_kill
from tests.support.web_stand_in import (
    ONE_PIXEL_PNG,
    http,
    stand_in_server,
    stand_in_state,
    static_with_no_fly,
)

HERE = Path(__file__).parent
ROOT = HERE.parent
# Screenshots also go here when set (the ones in docs/ were made so).
SHOTS_ENV = "GCS_WEB_SCREENSHOTS"

# The e2e test's incident: like test_gcs_plan_e2e's small one, with a longer way from the
# staging point to the drop, so that the page sees the flight at a low speedup.
WEB_INCIDENT = wide_incident("Small test incident", "gcs-web-e2e")
SPEEDUP = 4

# Installed before the page's own script: when the drop first arrives over the WebSocket,
# and when its marker first is in the DOM (one clock: performance.now()).
WATCH_JS = """
window.__watch = { wsDropAt: null, domDropAt: null };
const NativeWebSocket = window.WebSocket;
window.WebSocket = function (url, protocols) {
  const ws = new NativeWebSocket(url, protocols);
  ws.addEventListener("message", (m) => {
    if (window.__watch.wsDropAt === null &&
        (m.data.includes('"type":"drop"') || m.data.includes('"actual":{')))
      window.__watch.wsDropAt = performance.now();
  });
  return ws;
};
window.WebSocket.prototype = NativeWebSocket.prototype;
new MutationObserver(() => {
  if (window.__watch.domDropAt === null && document.querySelector("[data-drop]"))
    window.__watch.domDropAt = performance.now();
}).observe(document, { childList: true, subtree: true });
"""


def test_web_address_defaults_to_loopback_and_asks_a_token_everywhere() -> None:
    assert parse_web_address("8080") == WebAddress("127.0.0.1", 8080)
    assert parse_web_address("[::1]:9000") == WebAddress("::1", 9000)
    assert parse_web_address("localhost:80").loopback
    loopback = WebAddress("127.0.0.1", 1).new_token()
    anywhere = WebAddress("0.0.0.0", 1).new_token()
    assert len(loopback) >= 20 and len(anywhere) >= 20 and loopback != anywhere
    for bad in ("", "x", "127.0.0.1:", "1.2.3.4:99999", "host.example:80", "::1:80"):
        with pytest.raises(ValueError):
            parse_web_address(bad)


def test_gcs_plan_refuses_a_bad_web_address_in_one_line(tmp_path: Path) -> None:
    scenario = tmp_path / "s.yaml"
    scenario.write_text(yaml.safe_dump(WEB_INCIDENT), encoding="utf-8")
    for flags, word in ((["--web", "nowhere:80"], "--web"),
                        (["--web", "8080", "--tiles", str(tmp_path / "none")], "--tiles")):
        proc = subprocess.run([sys.executable, "-m", "gcs.app.cli", "plan", "--scenario",
                               str(scenario), "--run-dir", str(tmp_path / "run"), *flags],
                              capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and word in lines[0], proc.stderr


# The server, with stand-in data ------------------------------------------------------------

def test_a_token_is_required_where_one_was_given() -> None:
    with stand_in_server(token="s3cret-token") as server:
        base = f"http://127.0.0.1:{server.port}"
        for path in ("/", "/api/state", "/static/app.js", "/api/static"):
            status, body = http(base + path)
            assert status == 401 and "token" in body["error"], path
        status, body = http(base + "/api/command", data={"command": "hold", "vehicle": None})
        assert status == 403  # a command without the token: forbidden
        assert http(base + "/api/state?token=wrong")[0] == 401
        status, state = http(base + "/api/state?token=s3cret-token")
        assert status == 200 and state["vehicles"][0]["id"] == "drone-1"
        status, _ = http(base + "/api/state", headers={"X-GCS-Token": "s3cret-token"})
        assert status == 200


def test_commands_are_json_from_this_origin_and_abort_is_confirmed() -> None:
    sent: list = []
    with stand_in_server(commands=sent) as server:
        base = f"http://127.0.0.1:{server.port}"
        url = base + "/api/command"
        assert http(url, data={"command": "abort", "vehicle": "drone-1"})[0] == 400
        assert http(url, data={"command": "fly-away", "vehicle": None})[0] == 400
        assert http(url, data={"command": "hold"},
                    headers={"Origin": "http://evil.example"})[0] == 403
        assert http(base + "/api/state", headers={"Host": "evil.example"})[0] == 421
        req = urllib.request.Request(url, data=b"command=hold",
                                     headers={"Content-Type": "text/plain"})
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(req, timeout=10)
        assert err.value.code == 415
        assert sent == []  # nothing above reached the operator
        assert http(url, data={"command": "abort", "vehicle": "drone-1", "confirm": True},
                    headers={"Origin": base})[0] == 200
        assert http(url, data={"command": "hold", "vehicle": None})[0] == 200
        assert sent == [("abort", "drone-1"), ("hold", None)]


EVIL_ID = '<img src=x onerror="window.__xss=1">'
SLOW_PNG_S = 3.0  # the first importance drawing took ~2 s and held the page's state back


def tidy_state(with_events: bool = False,
               trails_from: dict[str, int] | None = None) -> dict[str, Any]:
    """The stand-in state with crowds: a held drone and a landed one (still in AUTO, heading
    0) at one spot, a moving one, six robots 3 m apart (one label each once zoomed in), a
    sensor past a level and a robot named with markup."""
    state = stand_in_state(with_events)
    here = {"lat": 27.338, "lon": -82.528}
    drone = {"type": "drone", "armed": True, "battery_pct": 80, "link_age_s": 0.2, "alt": 10}
    state["vehicles"] = [
        {**drone, **here, "id": "drone-1", "status": "airborne", "mode": "BRAKE", "held": True,
         "heading_deg": 0.0, "speed": 0.0, "alarm": "mode: <b>LAND</b> nobody asked for"},
        {**drone, **here, "id": "drone-2", "status": "landed", "mode": "AUTO", "armed": False,
         "heading_deg": 0.0, "speed": 0.0, "alt": 0.0},
        {**drone, "id": "drone-3", "status": "airborne", "mode": "AUTO", "heading_deg": 90.0,
         "speed": 6.0, "lat": 27.3381, "lon": -82.5279},
        *({"id": f"ugv-{i}", "type": "ground_robot", "status": "covering", "lost": False,
           "lat": 27.338 + 3e-5 * i, "lon": -82.5284, "link_age_s": 0.3} for i in range(6)),
        {"id": "sensor-1", "type": "dropped_sensor", "status": "covering", "lost": False,
         "lat": 27.3379, "lon": -82.5281, "ppm": 3.1, "c_mg_m3": 9.0, "level_alarm": "AEGL-2"},
        {"id": EVIL_ID, "type": "ground_robot", "status": "<i>covering</i>", "lost": False,
         "lat": 27.3382, "lon": -82.5282},
    ]
    if with_events:
        state["events"] = [{"t": 0.5, "type": "robot_lost", "vehicle": EVIL_ID,
                            "message": "<script>window.__xss=2</script>"}]
    return state


# When the page first holds a vehicle marker, and when the importance image has arrived.
LOAD_WATCH_JS = """
window.__load = { markerAt: null };
new MutationObserver(() => {
  if (window.__load.markerAt === null && document.querySelector(".veh[data-vehicle]"))
    window.__load.markerAt = performance.now();
}).observe(document, { childList: true, subtree: true });
"""


def _visible_label_boxes(page: Any) -> list[dict[str, float]]:
    return page.evaluate("""[...document.querySelectorAll('.veh-label')]
      .filter((l) => getComputedStyle(l).visibility === 'visible')
      .map((l) => { const r = l.getBoundingClientRect();
                    return {x: r.x, y: r.y, w: r.width, h: r.height, text: l.textContent}; })""")


def test_the_page_greys_the_commands_reads_tidily_and_draws_no_fly_zones() -> None:
    def slow_png() -> bytes:
        time.sleep(SLOW_PNG_S)
        return ONE_PIXEL_PNG

    token = "t0ken-of-the-stand-in-map"
    with stand_in_server(token=token, state=tidy_state, importance_png=slow_png,
                         static=static_with_no_fly()) as server, \
            browser_page() as (page, outside):
        page.add_init_script(LOAD_WATCH_JS)
        page.goto(f"http://127.0.0.1:{server.port}/?token={token}")
        page.wait_for_selector('[data-card="drone-1"]')
        page.wait_for_selector('[data-card="drone-1"]')
        # The no-fly zones (a square school, a circular tank farm) and the drone's route.
        page.wait_for_selector("path.no-fly")
        zones = page.eval_on_selector_all("path.no-fly", "els => els.map(e => ({"
                                          "stroke: e.getAttribute('stroke'), "
                                          "fill: e.getAttribute('fill'), "
                                          "d: e.getAttribute('d')}))")
        assert len(zones) == 2 and all(z["stroke"] == "#b10026" == z["fill"] for z in zones)
        corners = sorted(z["d"].count("L") + 1 for z in zones)  # Leaflet thins the 64-gon
        assert corners[0] == 4 and corners[1] > 8
        assert page.locator("path.route").count() == 1
        assert "no-fly zone" in page.locator(".map-legend").inner_text()
        # Abort takes no drone: it is in the all-drones row only, even with one card.
        buttons = page.locator('button[data-command][data-vehicle="drone-1"]')
        assert buttons.count() == 4
        assert all(buttons.nth(i).is_disabled() for i in range(4))
        abort = page.locator('#all-commands button[data-command="abort"]')
        assert abort.count() == 1 and abort.is_disabled()
        assert page.locator('button[data-command="abort"][data-vehicle]').count() == 0
        assert page.locator("#operator-note").is_visible()
        assert page.locator('.veh[data-vehicle="drone-1"]').count() == 1  # the marker

        # The last state is drawn at once, not after the importance image (SLOW_PNG_S).
        page.wait_for_function("performance.getEntriesByType('resource')"
                               ".some((e) => e.name.includes('importance.png'))",
                               timeout=30_000)
        png_end = page.evaluate("performance.getEntriesByType('resource')"
                                ".find((e) => e.name.includes('importance.png')).responseEnd")
        marker_at = page.evaluate("window.__load.markerAt")
        assert marker_at is not None and marker_at < png_end, (marker_at, png_end)

        # The words: HELD, LANDED (not AUTO), no heading when stopped, the level and alarm.
        def shown(vid: str) -> str | None:
            return page.locator(f'.veh[data-vehicle="{vid}"]').get_attribute("data-shown")

        assert (shown("drone-1"), shown("drone-2"), shown("drone-3")) == ("HELD", "LANDED", "AUTO")
        assert drone_mode(page) == "HELD"
        card2 = page.locator('[data-card="drone-2"]')
        assert card2.locator('[data-field="mode"]').inner_text() == "LANDED"
        assert card2.locator('[data-field="heading"]').inner_text() == "—"
        assert page.locator('.veh[data-vehicle="drone-2"]').get_attribute("data-heading") == ""
        assert page.locator('.veh[data-vehicle="drone-3"]').get_attribute("data-heading") == "90"
        assert page.locator('[data-card="drone-3"] [data-field="heading"]').inner_text() == "90°"
        assert "nobody asked for" in page.locator('[data-card="drone-1"] .alarm-line').inner_text()
        assert page.locator('[data-robot="sensor-1"] .level').inner_text() == "AEGL-2 exceeded"
        assert shown("sensor-1") == "AEGL-2 exceeded"

        # Every text from a vehicle is text, never markup.
        page.wait_for_selector('#log li[data-type="robot_lost"]')
        assert page.evaluate("window.__xss") is None
        assert page.locator("#robots img, #log img, #log script, .veh-icon img, "
                            "[data-card] b b").count() == 0
        assert EVIL_ID in page.locator("#robots").inner_text()
        assert EVIL_ID in page.locator('#log li[data-type="robot_lost"]').inner_text()

        # The legend names every symbol; the staging point is on the map.
        legend = page.locator(".map-legend").inner_text()
        for word in ("staging point", "goal", "stopped", "dropped sensor", "planned drop",
                     "lost", "level of concern", "trail", "cell (Voronoi)", "region", "fence"):
            assert word in legend, word

        # Labels: none covers another, the drones' are shown; more room on a zoom in.
        boxes = _visible_label_boxes(page)
        legend_box = page.locator(".map-legend").bounding_box()
        boxes_and_legend = [*boxes, {**legend_box, "w": legend_box["width"],
                                     "h": legend_box["height"], "text": "legend"}]
        assert not any(a["x"] < b["x"] + b["w"] and b["x"] < a["x"] + a["w"]
                       and a["y"] < b["y"] + b["h"] and b["y"] < a["y"] + a["h"]
                       for i, a in enumerate(boxes_and_legend)
                       for b in boxes_and_legend[i + 1:]), boxes_and_legend
        texts = " ".join(b["text"] for b in boxes)
        assert "drone-1 · HELD" in texts and "drone-2 · LANDED" in texts
        hidden_before = page.locator('.veh-label[data-placed="hidden"]').count()
        assert hidden_before > 0  # the crowd of robots at one spot
        page.evaluate("document.querySelector('.leaflet-control-zoom-in').click()")
        page.wait_for_timeout(600)
        page.evaluate("document.querySelector('.leaflet-control-zoom-in').click()")
        page.wait_for_function(f"document.querySelectorAll('.veh-label[data-placed=\"hidden\"]')"
                               f".length < {hidden_before}", timeout=10_000)

        # Abort's question says what abort does: every drone goes home (RTL).
        page.evaluate("confirmAbort(null)")
        text = page.locator("#confirm-text").inner_text()
        assert "every drone" in text and "RTL" in text and "comes down" not in text
        page.locator("#confirm-cancel").click()
        assert outside == []


# The page during a real run ---------------------------------------------------------------

def metres_between(a: tuple[float, float], b: tuple[float, float]) -> float:
    dlat = (b[0] - a[0]) * 111_320.0
    dlon = (b[1] - a[1]) * 111_320.0 * math.cos(math.radians(a[0]))
    return math.hypot(dlat, dlon)


def save_shot(page: Any, tmp_path: Path, name: str) -> Path:
    path = tmp_path / name
    page.screenshot(path=str(path))
    assert path.stat().st_size > 10_000  # a drawn page, not a blank one
    if os.environ.get(SHOTS_ENV):
        target = Path(os.environ[SHOTS_ENV])
        target.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(target / name))
    return path


def start_web_gcs(tmp_path: Path, incident: dict, port: int, speedup: float
                  ) -> tuple[subprocess.Popen, Any]:
    """`gcs plan --web` on `incident` with the embedded simulators; output in gcs.log, the
    events and the report in tmp_path. Returns the process and the open log."""
    scenario = tmp_path / "incident.yaml"
    scenario.write_text(yaml.safe_dump(incident), encoding="utf-8")
    log = (tmp_path / "gcs.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcs.app.cli", "plan", "--scenario", str(scenario),
         "--speedup", str(speedup), "--web", f"127.0.0.1:{port}", "--yes",
         "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--run-dir", str(tmp_path / "run"),
         "--events", str(tmp_path / "events.jsonl"), "--report", str(tmp_path / "report.json")],
        stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT,
        env=dict(os.environ, MAVLINK20="1"))
    return proc, log


def drone_mode(page: Any) -> str:
    return page.locator('[data-card="drone-1"] [data-field="mode"]').inner_text()


@pytest.mark.e2e
@pytest.mark.timeout(600)
def test_the_live_map_follows_an_embedded_run(tmp_path: Path) -> None:
    need_browser()
    port = free_port()
    proc, log = start_web_gcs(tmp_path, WEB_INCIDENT, port, SPEEDUP)
    try:
        # The plan (an offline simulation) comes first.
        base, token = map_address(tmp_path / "gcs.log", port, proc, timeout=240)
        assert base == f"http://127.0.0.1:{port}/"
        with browser_page() as (page, outside):
            page.add_init_script(WATCH_JS)
            assert http(base + "api/state")[0] == 401  # loopback needs the token too
            assert http(base + "api/command", data={"command": "abort", "confirm": True},
                        headers={"Content-Type": "application/json"})[0] == 403
            page.goto(f"{base}?token={token}")
            marker = page.locator('.veh[data-vehicle="drone-1"]')

            # The drone marker moves while it flies to its drop point.
            page.wait_for_function(
                "document.querySelector('.veh[data-vehicle=\"drone-1\"]')?.dataset.status"
                " === 'airborne'", timeout=120_000)
            first = (float(marker.get_attribute("data-lat")),
                     float(marker.get_attribute("data-lon")))
            moved = 0.0
            deadline = time.monotonic() + 30
            while moved < 30.0 and time.monotonic() < deadline:
                page.wait_for_timeout(250)
                now = (float(marker.get_attribute("data-lat")),
                       float(marker.get_attribute("data-lon")))
                moved = metres_between(first, now)
            assert moved >= 30.0, f"the drone marker moved only {moved:.1f} m"
            save_shot(page, tmp_path, "live-map-mid-run.png")

            # The drop marker appears within a second of the drop reaching the page.
            page.wait_for_selector("[data-drop='drone-1']", timeout=120_000)
            watch = page.evaluate("window.__watch")
            assert watch["wsDropAt"] is not None and watch["domDropAt"] is not None
            assert watch["domDropAt"] - watch["wsDropAt"] < 1000.0, watch
            assert page.locator("#log li.ev-drop").count() >= 1
            assert page.locator("#log li.ev-statustext").count() >= 1  # "Gripper ..."
            status, state = http(f"{base}api/state?token={token}")
            (drop,) = state["drops"]
            assert drop["actual"] is not None and drop["vehicle"] == "drone-1"
            assert {"t", "loss", "vehicles", "drops"} <= state.keys()

            # A command button reaches the vehicle: its mode changes.
            hold = page.locator('button[data-command="hold"][data-vehicle="drone-1"]')
            page.wait_for_function(
                "!document.querySelector('button[data-command=\"hold\"]"
                "[data-vehicle=\"drone-1\"]').disabled", timeout=10_000)
            hold.click()
            page.wait_for_function(  # held by the operator, in ArduCopter's BRAKE
                "document.querySelector('[data-card=\"drone-1\"] [data-field=\"mode\"]')"
                ".textContent === 'HELD'", timeout=20_000)
            assert marker.get_attribute("data-mode") == "BRAKE"
            assert marker.get_attribute("data-shown") == "HELD"
            status, state = http(f"{base}api/state?token={token}")
            held = next(v for v in state["vehicles"] if v["id"] == "drone-1")
            assert (held["mode"], held["held"]) == ("BRAKE", True)
            save_shot(page, tmp_path, "live-map-after-drop.png")

            # Abort asks first; cancelled, nothing is sent.
            page.locator('#all-commands button[data-command="abort"]').click()
            assert page.locator("#confirm").is_visible()
            page.locator("#confirm-cancel").click()
            assert not page.locator("#confirm").is_visible()
            page.wait_for_timeout(500)
            assert drone_mode(page) == "HELD"

            # Land: the drone comes down where it is and the run ends as usual.
            page.locator('button[data-command="land"][data-vehicle="drone-1"]').click()
            page.wait_for_function(
                "document.querySelector('[data-card=\"drone-1\"] [data-field=\"mode\"]')"
                ".textContent === 'LAND'", timeout=20_000)
            assert outside == [], f"requests left 127.0.0.1: {outside}"
        assert proc.wait(timeout=240) == 0, (tmp_path / "gcs.log").read_text()[-3000:]
        report = json.loads((tmp_path / "report.json").read_text())
        web = report["web"]
        assert (web["host"], web["port"], web["token_required"]) == ("127.0.0.1", port, True)
        assert web["pushes"] > 0 and web["server_cpu_s"] > 0
        assert report["drops"][0]["actual"] is not None
    finally:
        interrupt_then_kill(proc, 20.0)
        log.close()


@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.timeout(600)
def test_the_map_shows_the_live_estimate_and_the_retargeted_drop(tmp_path: Path) -> None:
    """The re-target incident of tests/test_plume_live.py with the map open: the estimated
    source and its ellipse appear where the estimate events put them, the importance image
    is drawn again from the estimate, and the re-targeted drop's new point is marked."""
    need_browser()
    data = retarget_incident(f"web-estimate-{os.getpid()}")
    port = free_port()
    proc, log = start_web_gcs(tmp_path, data, port, 10)
    try:
        base, token = map_address(tmp_path / "gcs.log", port, proc, timeout=240)
        first_png = urllib.request.urlopen(f"{base}api/importance.png?token={token}").read()
        with browser_page() as (page, outside):
            page.goto(f"{base}?token={token}")
            page.wait_for_selector("[data-retargeted='drone-1']", timeout=180_000)
            page.wait_for_selector("path.estimate-ellipse", timeout=10_000)
            shown = page.locator("[data-estimate-t]")
            assert shown.count() == 1
            src = page.locator("img.leaflet-image-layer").first.get_attribute("src")
            assert "?v=" in src
            page.wait_for_timeout(1500)  # the redrawn importance image loads
            save_shot(page, tmp_path, "live-map-estimate.png")
            status, state = http(f"{base}api/state?token={token}")
            est = state["estimate"]
            assert est is not None and state["importance_version"] >= 1
            marker_at = (float(shown.get_attribute("data-lat")),
                         float(shown.get_attribute("data-lon")))
            # the page shows the estimate the server holds (or the one before it)
            assert metres_between(marker_at, (est["source"]["lat"], est["source"]["lon"])) < 60
            drop = next(d for d in state["drops"] if d["vehicle"] == "drone-1")
            moved = page.locator("[data-retargeted='drone-1']")
            assert metres_between((float(moved.get_attribute("data-lat")),
                                   float(moved.get_attribute("data-lon"))),
                                  (drop["planned"]["lat"], drop["planned"]["lon"])) < 1.0
            assert outside == [], f"requests left 127.0.0.1: {outside}"
            version = state["importance_version"]
            second_png = urllib.request.urlopen(
                f"{base}api/importance.png?v={version}&token={token}").read()
        assert second_png[:8] == b"\x89PNG\r\n\x1a\n" and second_png != first_png
    finally:
        interrupt_then_kill(proc, 30.0)
        log.close()
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    estimates = [e for e in events if e["type"] == "estimate"]
    assert estimates, (tmp_path / "gcs.log").read_text()[-3000:]
