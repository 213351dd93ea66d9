"""A drop the GCS refuses, and a place that finds no ground: the report says so, the
drone comes home with its payload. Whole `gcs plan` runs with the embedded simulators
(real MAVLink over TCP, real Zenoh on loopback)."""

from __future__ import annotations

import json

import pytest

from tests.support.events import read_events
from tests.support.gcs_runs import run_gcs
from tests.support.incidents import small_incident, write_yaml


def _incident(delivery: dict, wind_mps: float) -> dict:
    data = small_incident(control={"t_final_s": 120, "drop_tolerance_m": 0.1})
    data["importance"]["wind"]["speed_mps"] = wind_mps  # the paper's south wind
    data["agents"][0]["delivery"] = delivery
    return data


# slow: a whole sortie at 40x each, ~7 s
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("case", ["release_in_10_mps", "place_without_ground"])
def test_a_delivery_that_cannot_be_made_is_a_failure_and_the_drone_comes_home(tmp_path, case):
    if case == "release_in_10_mps":
        data = _incident({"method": "release"}, wind_mps=10.0)
    else:  # 10 m up, allowed 5 m down: the ground is never found
        data = _incident({"method": "place", "max_descent_m": 5.0}, wind_mps=3.0)
    proc = run_gcs(tmp_path, write_yaml(tmp_path / "s.yaml", data), "--yes", timeout=180)
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads((tmp_path / "report.json").read_text())
    events = read_events(tmp_path / "events.jsonl")
    types = [e["type"] for e in events]
    (entry,) = report["drops"]
    assert not entry.get("actual") and "drop" not in types  # nothing was released
    preflight = {e["check"]: e for e in events if e["type"] == "preflight"}
    (pre,) = [e for e in events if e["type"] == "pre_drop"]
    assert pre["wind"]["speed_mps"] == pytest.approx(data["importance"]["wind"]["speed_mps"])
    assert pre["height"]["source"].startswith("above home")
    if case == "release_in_10_mps":
        assert pre["refused"] is True and entry["delivery"] == "refused"
        assert preflight["delivery"]["result"] == "pass"
        (refused,) = [e for e in events if e["type"] == "drop_refused"]
        assert "wind 10.0 m/s is over the release limit 8 m/s" in refused["reason"]
        assert any("drop refused" in f for f in report["failures"])
    else:
        assert pre["refused"] is False and entry["delivery"] == "no_release"
        # pre-flight saw it coming: 5 m of descent do not reach the ground 9.5 m below
        assert preflight["delivery"]["result"] == "warn"
        assert "ends without releasing" in preflight["delivery"]["evidence"]
        (failed,) = [e for e in events if e["type"] == "place_failed"]
        assert failed["text"] == "PayloadPlace: Reached maximum descent"
        texts = [e.get("text") for e in events if e["type"] == "statustext"]
        # 56 characters: two STATUSTEXT chunks, as ArduCopter sends them, joined again
        assert "PayloadPlace: payload release thrust threshold: 0.418225" in texts
        assert any("ended without releasing" in f for f in report["failures"])
    assert "landed" in types[types.index("pre_drop"):]  # the sortie went on: home, landed
