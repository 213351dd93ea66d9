"""The live map's pure text and label logic (gcs/modules/web/static/map_text.js), run in
node without a browser: the state word, the heading, HTML escaping and label placement."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

MAP_TEXT = Path(__file__).resolve().parents[1] / "gcs/modules/web/static/map_text.js"
NODE = shutil.which("node") or shutil.which("nodejs")


def js(expression: str) -> Any:
    """The JSON value of `expression`, evaluated with map_text.js's functions in scope."""
    if NODE is None:
        pytest.skip("node is not installed (apt-get install nodejs)")
    code = (f"const {{esc, headingShown, modeShown, placeLabels, overlaps, box}} = "
            f"require({json.dumps(str(MAP_TEXT))});\n"
            f"process.stdout.write(JSON.stringify({expression}));")
    out = subprocess.run([NODE, "-e", code], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_the_state_word_lost_landed_held_then_the_mode() -> None:
    cases = [
        {"status": "landed", "mode": "AUTO"},  # it read AUTO (alt 0.0 m) after landing
        {"status": "airborne", "mode": "BRAKE", "held": True},
        {"status": "airborne", "mode": "AUTO"},
        {"status": "lost", "mode": "AUTO", "held": True},
        {"status": "landed", "mode": "AUTO", "lost": True},
        {"status": "prepared"},
    ]
    assert js(f"{json.dumps(cases)}.map(modeShown)") == [
        "LANDED", "HELD", "AUTO", "LOST", "LOST", ""]


def test_no_heading_when_stopped_or_landed() -> None:
    cases = [
        {"status": "airborne", "heading_deg": 0, "speed": 0.0},  # read 0 today
        {"status": "airborne", "heading_deg": 87.5, "speed": 0.2},
        {"status": "airborne", "heading_deg": 87.5, "speed": 6.0},
        {"status": "airborne", "heading_deg": None, "speed": 6.0},
        {"status": "airborne", "heading_deg": 87.5},  # no speed known
        {"status": "landed", "heading_deg": 87.5, "speed": 1.0},
    ]
    assert js(f"{json.dumps(cases)}.map(headingShown)") == [None, None, 87.5, None, None,
                                                             None]


def test_every_vehicle_text_is_escaped_before_it_is_html() -> None:
    evil = '<img src=x onerror="alert(1)"> & \'q\''
    assert js(f"esc({json.dumps(evil)})") == (
        "&lt;img src=x onerror=&quot;alert(1)&quot;&gt; &amp; &#39;q&#39;")
    assert js("[esc(null), esc(undefined), esc(3.5), esc('AUTO')]") == ["", "", "3.5", "AUTO"]


def _placed(items: list[dict[str, float]]) -> dict[str, Any]:
    return js(f"placeLabels({json.dumps(items)})")


def _rects(items: list[dict[str, float]], placed: dict[str, Any]) -> list[tuple]:
    return [(it["x"] + placed[it["id"]][0], it["y"] + placed[it["id"]][1], it["w"], it["h"])
            for it in items if placed[it["id"]] is not None]


def _overlap(a: tuple, b: tuple) -> bool:
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]


def test_labels_overlap_no_label_and_no_marker_and_the_rest_hide() -> None:
    # A drone over a crowd of robots at one spot (the staging point before launch).
    items = [{"id": "drone-1", "x": 300, "y": 200, "r": 15, "w": 110, "h": 16}]
    items += [{"id": f"ugv-{i}", "x": 300 + 3 * i, "y": 200 + 2 * i, "r": 9, "w": 44, "h": 16}
              for i in range(12)]
    placed = _placed(items)
    assert placed["drone-1"] == [-128, -8]  # the robots' markers are right of it: left
    rects = _rects(items, placed)
    assert 2 <= len(rects) < len(items)  # some found room, the rest are hidden
    assert not any(_overlap(a, b) for i, a in enumerate(rects) for b in rects[i + 1:])
    markers = [(it["x"] - it["r"], it["y"] - it["r"], 2 * it["r"], 2 * it["r"]) for it in items]
    assert not any(_overlap(r, m) for r in rects for m in markers)  # no label hides a marker
    # A drone's label must be read: in the crowd it is stacked beside its marker instead.
    second = {"id": "drone-2", "x": 302, "y": 201, "r": 15, "w": 110, "h": 16, "keep": True}
    crowded = _placed([items[0], second, *items[1:]])
    assert crowded["drone-2"] is not None and crowded["drone-2"] not in ([17, -8], [-128, -8])
    assert not any(_overlap(a, b) for i, a in enumerate(_rects([items[0], second], crowded))
                   for b in _rects([items[0], second], crowded)[i + 1:])
    # Nor under the legend: a box no label may cover.
    legend = {"x0": 310, "y0": 150, "x1": 600, "y1": 400}
    beside = js(f"placeLabels({json.dumps(items[:1])}, [{json.dumps(legend)}])")
    assert beside["drone-1"] == [-128, -8]  # left of its marker, off the legend
    # Spread out (zoomed in), every label finds its first place.
    far = [{**it, "x": 100 + 150 * k, "y": 100} for k, it in enumerate(items[:5])]
    assert all(p is not None and p[0] > 0 for p in _placed(far).values())
