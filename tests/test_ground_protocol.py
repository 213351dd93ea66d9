"""Ground protocol keys and payload validation, and the robot's exact motion law."""

from __future__ import annotations

import json
import math

import pytest

from planner.geo import enu2_to_latlon
from planner.scenario import Origin
from protocol import ground as proto
from vehicles_sim.ground_robot import advance

ORIGIN = Origin(lat=27.338, lon=-82.528, alt_m=5.0)


def _goal(**fields) -> bytes:
    return json.dumps(fields).encode()


def test_keys_follow_the_contract():
    assert proto.goal_key("sarasota", "ugv-1") == "hazmat/sarasota/ground/ugv-1/goal"
    assert proto.pose_key("sarasota", "ugv-1") == "hazmat/sarasota/ground/ugv-1/pose"
    assert proto.robot_token_key("sarasota", "ugv-1") == "hazmat/sarasota/ground/ugv-1"
    assert proto.events_key("sarasota") == "hazmat/sarasota/events"
    key = "hazmat/sarasota/ground/ugv-1/pose"
    assert proto.robot_of_key(key, "sarasota", "/pose") == "ugv-1"
    with pytest.raises(proto.ProtocolError):
        proto.robot_of_key("hazmat/other/ground/ugv-1/pose", "sarasota", "/pose")


@pytest.mark.parametrize("bad", ["a/b", "ugv*", "$x", "", "x" * 65, "a?b", "a#b", ".hidden", 7])
def test_robot_ids_that_would_break_keys_are_refused(bad):
    with pytest.raises(proto.ProtocolError, match="robot id"):
        proto.goal_key("sarasota", bad)


def test_goal_with_enu_only_gets_lat_lon_and_with_lat_lon_only_gets_enu():
    g = proto.decode_goal(_goal(enu=[100.0, -50.0], seq=3), ORIGIN)
    assert (g.lat, g.lon) == pytest.approx(enu2_to_latlon((100.0, -50.0), ORIGIN))
    assert g.seq == 3 and g.speed_mps is None
    lat, lon = enu2_to_latlon((100.0, -50.0), ORIGIN)
    gps = proto.decode_goal(_goal(lat=lat, lon=lon, seq=4, speed_mps=0.5, t=1.5), ORIGIN)
    assert gps.enu == pytest.approx((100.0, -50.0), abs=1e-6)
    assert gps.speed_mps == 0.5 and gps.t == 1.5


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"not json", "not JSON"),
        (b"\xff\xfe", "not UTF-8"),
        (b"[1, 2]", "expected a JSON object"),
        (_goal(enu=[1, 2]), "seq: missing"),
        (_goal(enu=[1, 2], seq="7"), "seq .*expected an integer"),
        (_goal(enu=[1, 2], seq=True), "seq .*expected an integer"),
        (_goal(enu=[1, 2], seq=-1), "seq = -1"),
        (_goal(seq=1), "no position"),
        (_goal(enu=[1], seq=1), "expected \\[east, north\\]"),
        (_goal(enu=["1", 2], seq=1), "enu\\[0\\] .*expected a number"),
        (_goal(lat=91.0, lon=0.0, seq=1), "lat = 91.0: outside"),
        (_goal(lat=27.0, lon=-181.0, seq=1), "lon = -181.0: outside"),
        (_goal(lat=27.0, seq=1), "lat and lon must come together"),
        (b'{"enu": [NaN, 0], "seq": 1}', "not a finite number"),
        (b'{"enu": [Infinity, 0], "seq": 1}', "not a finite number"),
        (_goal(enu=[1, 2], seq=1, speed_mps=-0.5), "speed_mps = -0.5: outside"),
        (_goal(enu=[1, 2], seq=1, speed_mps=1e9), "speed_mps .*outside"),
        (_goal(enu=[1e9, 2], seq=1), "enu\\[0\\] .*outside"),
        (b"{" * 5000, "exceeds"),
        (b'{"enu": [1' + b"0" * 400 + b', 0], "seq": 1}', "too large"),
        (b'{"enu": [1e400, 0], "seq": 1}', "not a finite number"),
        (b'{"enu": [0, 0], "seq": 1' + b"0" * 30 + b"}", "seq = "),
    ],
)
def test_malformed_goals_are_protocol_errors_with_a_reason(payload, reason):
    with pytest.raises(proto.ProtocolError, match=reason) as info:
        proto.decode_goal(payload, ORIGIN)
    assert "\n" not in str(info.value)


def test_pose_needs_t_and_round_trips():
    with pytest.raises(proto.ProtocolError, match="t: missing"):
        proto.decode_pose(_goal(enu=[0, 0]), ORIGIN)
    lat, lon = enu2_to_latlon((3.0, 4.0), ORIGIN)
    p = proto.decode_pose(proto.encode_pose((3.0, 4.0), lat, lon, 1.25, 12.5), ORIGIN)
    assert p.enu == (3.0, 4.0) and p.speed_mps == 1.25 and p.t == 12.5
    gps_only = proto.decode_pose(_goal(lat=lat, lon=lon, t=1.0), ORIGIN)
    assert gps_only.enu == pytest.approx((3.0, 4.0), abs=1e-6)


def test_events_must_be_json_objects():
    assert json.loads(proto.encode_event({"type": "drop", "t": 1.0})) == {"type": "drop", "t": 1.0}
    with pytest.raises(proto.ProtocolError):
        proto.encode_event({"t": float("nan")})
    with pytest.raises(proto.ProtocolError):
        proto.encode_event(["not", "an", "object"])  # type: ignore[arg-type]


def _euler(p, g, gain, speed, deadband, dt, h=1e-4):
    x, y = p
    for _ in range(round(dt / h)):
        ex, ey = g[0] - x, g[1] - y
        d = math.hypot(ex, ey)
        if d <= deadband:
            break
        u = min(gain * d, speed)
        x, y = x + u * ex / d * h, y + u * ey / d * h
    return x, y


@pytest.mark.parametrize(
    ("p", "dt"),
    [((0.0, 0.0), 0.5), ((0.0, 0.0), 4.0), ((9.0, 9.5), 0.7), ((0.0, 0.0), 30.0)],
)
def test_exact_step_matches_fine_integration_of_the_control_law(p, dt):
    g, gain, speed, deadband = (10.0, 10.0), 0.8, 1.25, 0.02
    exact, _ = advance(p, g, gain, speed, deadband, dt)
    assert exact == pytest.approx(_euler(p, g, gain, speed, deadband, dt), abs=2e-3)


def test_speed_is_limited_and_the_deadband_stops_the_robot():
    p, u = advance((0.0, 0.0), (100.0, 0.0), 1.0, 1.25, 0.02, 2.0)
    assert p == pytest.approx((2.5, 0.0)) and u == pytest.approx(1.25)
    p, u = advance((0.0, 0.0), (0.01, 0.0), 1.0, 1.25, 0.02, 2.0)
    assert p == (0.0, 0.0) and u == 0.0
    p, u = advance((0.0, 0.0), (1.0, 0.0), 1.0, 1.25, 0.02, 100.0)
    assert math.hypot(1.0 - p[0], p[1]) == pytest.approx(0.02) and u == 0.0
