"""The ground-robot protocol on Zenoh: keys, payloads and their validation.

Shared by the robots (vehicles_sim.ground_robot) and the GCS (gcs.zenoh.ground_bridge), so both
sides agree
on what is well formed. Keys:

- `hazmat/{incident}/ground/{robot}/goal`  GCS -> robot
- `hazmat/{incident}/ground/{robot}/pose`  robot -> GCS
- `hazmat/{incident}/ground/{robot}/reading`  robot -> GCS: a concentration reading
  (`ppm`, and since round 3 `c_mg_m3` beside it; either one alone is accepted)
- `hazmat/{incident}/ground/{robot}`       liveliness token, held while the robot runs
- `hazmat/{incident}/events`               GCS -> anyone, the `--events` objects
- `hazmat/{incident}/commands`             operator -> GCS: hold / resume / rtl / land / abort
- `hazmat/{incident}/gcs/{zid}`            liveliness token, held while a GCS runs

Payloads are UTF-8 JSON objects. A position is `enu` ([east, north] metres in the scenario
frame) and/or `lat`/`lon` (WGS84 degrees); either alone is enough, the receiver fills in the
other around the scenario origin. `t` is the sender's clock in simulated seconds (the vehicle
time of the run: a simulated robot's SimClock, the GCS's run clock); it orders samples from
one sender and is never compared across senders. `seq` of goals grows by at least one per goal
and robot (the GCS numbers them by its wall clock in ms); a robot drops a goal whose seq is
not above the last one it took, or further above it than MAX_SEQ_RATE_HZ per wall second
since then (plus MAX_SEQ_BURST; see `seq_verdict`).

Decoding never raises on bad input except ProtocolError, whose message is one line.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from planner.geo import enu2_to_latlon, latlon_to_enu2
from planner.scenario import Origin

ROOT = "hazmat"
# Ids become one key chunk: no '/', and none of Zenoh's wildcard or verbatim characters.
_ID_RE = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}$")
MAX_PAYLOAD_BYTES = 4096
# Ground speeds above this are not a robot or a person on foot; they are a bad value.
MAX_SPEED_MPS = 100.0
# ENU coordinates beyond this are not on an incident site (and would break geodesy).
MAX_ENU_M = 1.0e6
# How far a goal's seq may advance past the last one a robot took: bounded per wall second
# since that goal, not per message, so one forged goal far ahead cannot make the real GCS's
# goals "old" for the rest of the run. The GCS numbers goals by its wall clock in ms (and at
# least one more per goal), so its own seq advances ~1000 per second: a GCS that restarts
# jumps by the ms elapsed, within the bound; a forged jump inside the bound is overtaken by
# the real goals within about a second. A new GCS's liveliness token
# (`hazmat/{incident}/gcs/*`) lets a robot take any seq again.
MAX_SEQ_RATE_HZ = 1000
MAX_SEQ_BURST = 1000  # on top of the rate: several goals in one ms, clock granularity


class ProtocolError(ValueError):
    """A key or payload that breaks the ground protocol; the message is one line."""

    def __init__(self, message: str, reason: str = "malformed") -> None:
        super().__init__(message)
        self.reason = reason  # a short word the receiver counts refusals by


def validate_id(value: str, what: str = "robot id") -> str:
    if not isinstance(value, str) or not _ID_RE.match(value):
        raise ProtocolError(
            f"{what} {value!r}: use 1-64 letters, digits, '_', '-' or '.' "
            "(no '/', '*', '$', '?', '#')"
        )
    return value


# Keys ----------------------------------------------------------------------------------

def robot_token_key(incident: str, robot: str) -> str:
    return f"{ROOT}/{validate_id(incident, 'incident')}/ground/{validate_id(robot)}"


def goal_key(incident: str, robot: str) -> str:
    return robot_token_key(incident, robot) + "/goal"


def pose_key(incident: str, robot: str) -> str:
    return robot_token_key(incident, robot) + "/pose"


def reading_key(incident: str, robot: str) -> str:
    return robot_token_key(incident, robot) + "/reading"


def all_readings_key(incident: str) -> str:
    return all_tokens_key(incident) + "/reading"


def events_key(incident: str) -> str:
    return f"{ROOT}/{validate_id(incident, 'incident')}/events"


def commands_key(incident: str) -> str:
    return f"{ROOT}/{validate_id(incident, 'incident')}/commands"


def all_tokens_key(incident: str) -> str:
    return f"{ROOT}/{validate_id(incident, 'incident')}/ground/*"


def all_poses_key(incident: str) -> str:
    return all_tokens_key(incident) + "/pose"


def gcs_token_key(incident: str, zid: str) -> str:
    return f"{ROOT}/{validate_id(incident, 'incident')}/gcs/{validate_id(zid, 'GCS id')}"


def all_gcs_tokens_key(incident: str) -> str:
    return f"{ROOT}/{validate_id(incident, 'incident')}/gcs/*"


def max_seq_step(elapsed_s: float) -> int:
    """The most a goal's seq may advance `elapsed_s` wall seconds after the last taken."""
    return MAX_SEQ_BURST + int(MAX_SEQ_RATE_HZ * min(max(elapsed_s, 0.0), 1e9))


def seq_verdict(seq: int, last: int | None, elapsed_s: float = 0.0) -> str | None:
    """Why a goal's seq is refused after the robot took `last` (None: none yet, or a new GCS
    since) `elapsed_s` wall seconds ago: None if it is taken, else the reason, `old_seq` or
    `seq_jump` (more than `max_seq_step(elapsed_s)` ahead)."""
    if last is None:
        return None
    if seq <= last:
        return "old_seq"
    if seq - last > max_seq_step(elapsed_s):
        return "seq_jump"
    return None


def robot_of_key(key: str, incident: str, suffix: str = "") -> str:
    """The robot id in `hazmat/{incident}/ground/{robot}{suffix}`; ProtocolError otherwise."""
    prefix = f"{ROOT}/{incident}/ground/"
    if not key.startswith(prefix) or not key.endswith(suffix):
        raise ProtocolError(f"key {key!r} is not under {prefix}*{suffix}")
    robot = key[len(prefix) : len(key) - len(suffix)]
    return validate_id(robot)


# Payloads ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Goal:
    enu: tuple[float, float]
    lat: float
    lon: float
    speed_mps: float | None
    seq: int
    t: float | None


@dataclass(frozen=True)
class Pose:
    enu: tuple[float, float]
    lat: float
    lon: float
    speed_mps: float | None
    t: float


def _number(name: str, value: Any, lo: float, hi: float) -> float:
    # Fast path first: this runs for every goal and pose of a 200-robot fleet.
    if type(value) is float and lo <= value <= hi:  # NaN fails the comparison
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProtocolError(f"{name} = {json.dumps(value)[:40]}: expected a number")
    try:
        value = float(value)
    except OverflowError:
        raise ProtocolError(f"{name}: an integer too large for a number") from None
    if not math.isfinite(value):
        raise ProtocolError(f"{name} = {value}: not a finite number")
    if not lo <= value <= hi:
        raise ProtocolError(f"{name} = {value}: outside [{lo:g}, {hi:g}]")
    return value


def _position(obj: dict[str, Any], origin: Origin) -> tuple[tuple[float, float], float, float]:
    raw = obj.get("enu")
    has_lat, has_lon = "lat" in obj, "lon" in obj
    if has_lat != has_lon:
        raise ProtocolError("lat and lon must come together")
    enu: tuple[float, float] | None = None
    if raw is not None:
        if type(raw) is not list or len(raw) != 2:
            raise ProtocolError(f"enu = {json.dumps(raw)[:40]}: expected [east, north]")
        enu = (
            _number("enu[0]", raw[0], -MAX_ENU_M, MAX_ENU_M),
            _number("enu[1]", raw[1], -MAX_ENU_M, MAX_ENU_M),
        )
    if has_lat:
        lat = _number("lat", obj["lat"], -90.0, 90.0)
        lon = _number("lon", obj["lon"], -180.0, 180.0)
        if enu is None:
            enu = latlon_to_enu2(lat, lon, origin)
            if not all(abs(c) <= MAX_ENU_M for c in enu):
                raise ProtocolError(f"lat/lon ({lat}, {lon}) is too far from the scenario origin")
        return enu, lat, lon
    if enu is None:
        raise ProtocolError("no position: expected enu or lat/lon")
    lat, lon = enu2_to_latlon(enu, origin)
    return enu, lat, lon


_DECODER = json.JSONDecoder()


def _object(payload: bytes) -> dict[str, Any]:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        obj = _DECODER.decode(payload.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ProtocolError(f"not UTF-8 (byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise ProtocolError(f"not JSON: {exc.msg} at char {exc.pos}") from None
    except RecursionError:
        raise ProtocolError("not JSON: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer beyond Python's digit limit
        raise ProtocolError(f"not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"expected a JSON object, got {type(obj).__name__}")
    return obj


def _optional_speed(obj: dict[str, Any]) -> float | None:
    speed = obj.get("speed_mps")
    return None if speed is None else _number("speed_mps", speed, 0.0, MAX_SPEED_MPS)


def decode_goal(payload: bytes, origin: Origin) -> Goal:
    """Validate a goal payload. `seq` is required; `speed_mps` and `t` are optional."""
    obj = _object(payload)
    if "seq" not in obj:
        raise ProtocolError("seq: missing")
    seq = obj["seq"]
    if isinstance(seq, bool) or not isinstance(seq, int):
        raise ProtocolError(f"seq = {json.dumps(seq)[:40]}: expected an integer")
    if not 0 <= seq < 2**63:
        raise ProtocolError(f"seq = {seq}: outside [0, 2^63)")
    enu, lat, lon = _position(obj, origin)
    speed = _optional_speed(obj)
    t = None if obj.get("t") is None else _number("t", obj["t"], -1e12, 1e12)
    return Goal(enu, lat, lon, speed, seq, t)


def decode_pose(payload: bytes, origin: Origin) -> Pose:
    """Validate a pose payload. `t` is required; `speed_mps` is optional."""
    obj = _object(payload)
    if "t" not in obj:
        raise ProtocolError("t: missing")
    t = _number("t", obj["t"], -1e12, 1e12)
    enu, lat, lon = _position(obj, origin)
    return Pose(enu, lat, lon, _optional_speed(obj), t)


def _num(name: str, value: float) -> str:
    # repr of a finite float is valid JSON and round-trips exactly.
    x = float(value)
    if not math.isfinite(x):
        raise ProtocolError(f"{name} = {x}: not a finite number")
    return repr(x)


# Goals and poses go out at fleet scale (200 robots x 5 Hz): formatted directly, which is
# several times faster than json.dumps and yields the same JSON.
def encode_goal(
    enu: tuple[float, float], lat: float, lon: float, speed_mps: float | None, seq: int, t: float
) -> bytes:
    speed = "" if speed_mps is None else f',"speed_mps":{_num("speed_mps", speed_mps)}'
    return (
        f'{{"lat":{_num("lat", lat)},"lon":{_num("lon", lon)},'
        f'"enu":[{_num("enu[0]", enu[0])},{_num("enu[1]", enu[1])}],'
        f'"seq":{int(seq)},"t":{_num("t", t)}{speed}}}'
    ).encode()


def encode_goal_fields(east: float, north: float, lat: float, lon: float,
                       speed_mps: float | None, seq: int, t_text: str) -> bytes:
    """encode_goal's bytes for values already checked finite (a batch checked at once);
    `t_text`: repr(float(t))."""
    speed = "" if speed_mps is None else f',"speed_mps":{speed_mps!r}'
    return (f'{{"lat":{lat!r},"lon":{lon!r},"enu":[{east!r},{north!r}],"seq":{seq},'
            f'"t":{t_text}{speed}}}').encode()


def encode_pose(
    enu: tuple[float, float], lat: float, lon: float, speed_mps: float, t: float
) -> bytes:
    return (
        f'{{"lat":{_num("lat", lat)},"lon":{_num("lon", lon)},'
        f'"enu":[{_num("enu[0]", enu[0])},{_num("enu[1]", enu[1])}],'
        f'"speed_mps":{_num("speed_mps", speed_mps)},"t":{_num("t", t)}}}'
    ).encode()


def encode_event(event: dict[str, Any]) -> bytes:
    """An event object as UTF-8 JSON; ProtocolError if it is not JSON-serialisable."""
    if not isinstance(event, dict):
        raise ProtocolError(f"an event must be a JSON object, got {type(event).__name__}")
    try:
        return json.dumps(event, separators=(",", ":"), allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise ProtocolError(f"event is not JSON-serialisable: {exc}") from None


# Concentration readings -----------------------------------------------------------------

# Above this a reading is not a field sensor's (the IDLH of chlorine is 10 ppm; pure gas is
# 10^6 ppm): a bad value.
MAX_PPM = 1.0e6


# mg/m3 <-> ppm at 25 degC and 1 atm: ppm = mg/m3 x MOLAR_VOLUME_L / molar mass (g/mol).
MOLAR_VOLUME_L = 24.45
MAX_MG_M3 = 1.0e7  # above pure gas of any heavy vapour


@dataclass(frozen=True)
class Reading:
    """One concentration reading at a point, at the sender's time `t`, by a sensor of kind
    `sensor` (free text id, e.g. `pid`, `electrochemical`, `simulated`): `ppm` (by volume)
    and, where the sensor or the chemical's molar mass gives it, `c_mg_m3`."""

    ppm: float
    enu: tuple[float, float]
    lat: float
    lon: float
    t: float
    sensor: str
    c_mg_m3: float | None = None


def encode_reading(ppm: float, enu: tuple[float, float], lat: float, lon: float, t: float,
                   sensor: str, c_mg_m3: float | None = None) -> bytes:
    """The reading's JSON: `ppm` always (the contract's field), `c_mg_m3` beside it when
    given (what a sensor measures; added in round 3)."""
    if not 0.0 <= float(ppm) <= MAX_PPM:
        raise ProtocolError(f"ppm = {ppm}: outside [0, {MAX_PPM:g}]")
    if c_mg_m3 is not None and not 0.0 <= float(c_mg_m3) <= MAX_MG_M3:
        raise ProtocolError(f"c_mg_m3 = {c_mg_m3}: outside [0, {MAX_MG_M3:g}]")
    validate_id(sensor, "sensor kind")
    mass = "" if c_mg_m3 is None else f'"c_mg_m3":{_num("c_mg_m3", c_mg_m3)},'
    return (
        f'{{"ppm":{_num("ppm", ppm)},{mass}"lat":{_num("lat", lat)},"lon":{_num("lon", lon)},'
        f'"enu":[{_num("enu[0]", enu[0])},{_num("enu[1]", enu[1])}],"t":{_num("t", t)},'
        f'"sensor":"{sensor}"}}'
    ).encode()


def _concentration(obj: dict[str, Any], name: str, hi: float) -> float | None:
    """A concentration field: None when absent; ProtocolError (nan_/negative_/bad_ + name's
    unit) when it is not a finite number in [0, hi]."""
    if name not in obj:
        return None
    unit = "ppm" if name == "ppm" else "mg_m3"
    value = obj[name]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProtocolError(f"{name} = {json.dumps(value)[:40]}: expected a number",
                            f"bad_{unit}")
    if isinstance(value, float) and math.isnan(value):
        raise ProtocolError(f"{name} = NaN: not a number", f"nan_{unit}")
    if value < 0:
        raise ProtocolError(f"{name} = {value}: a concentration is never negative",
                            f"negative_{unit}")
    try:
        return _number(name, value, 0.0, hi)
    except ProtocolError as exc:
        raise ProtocolError(str(exc), f"bad_{unit}") from None


def decode_reading(payload: bytes, origin: Origin,
                   molar_mass_g_mol: float | None = None) -> Reading:
    """Validate a reading: `t`, `sensor`, a position (enu and/or lat/lon) and a
    concentration are required: `ppm`, `c_mg_m3`, or both. With the chemical's molar mass
    the one missing is converted from the other (a sensor sending c_mg_m3 alone needs it).
    ProtocolError.reason: `nan_ppm`, `negative_ppm`, `bad_ppm` (or `_mg_m3`),
    `bad_position` or `malformed`."""
    obj = _object(payload)
    for name in ("t", "sensor"):
        if name not in obj:
            raise ProtocolError(f"{name}: missing")
    ppm = _concentration(obj, "ppm", MAX_PPM)
    mg = _concentration(obj, "c_mg_m3", MAX_MG_M3)
    mass = molar_mass_g_mol if molar_mass_g_mol is not None and molar_mass_g_mol > 0 else None
    if ppm is None:
        if mg is None:
            raise ProtocolError("ppm: missing (give ppm or c_mg_m3)")
        if mass is None:
            raise ProtocolError("ppm: missing, and c_mg_m3 alone needs the chemical's molar "
                                "mass (the scenario's chemical)", "bad_mg_m3")
        ppm = mg * MOLAR_VOLUME_L / mass
    elif mg is None and mass is not None:
        mg = ppm * mass / MOLAR_VOLUME_L
    t = _number("t", obj["t"], -1e12, 1e12)
    sensor = obj["sensor"]
    if not isinstance(sensor, str):
        raise ProtocolError(f"sensor = {json.dumps(sensor)[:40]}: expected a string")
    validate_id(sensor, "sensor kind")
    try:
        enu, lat, lon = _position(obj, origin)
    except ProtocolError as exc:
        raise ProtocolError(str(exc), "bad_position") from None
    return Reading(ppm, enu, lat, lon, t, sensor, mg)


# Operator commands -----------------------------------------------------------------------

# hold: stop where it is; resume: go on with the mission where it stopped; rtl: return home
# and land; land: land where it is; abort: every drone returns home at once.
OPERATOR_COMMANDS = ("hold", "resume", "rtl", "land", "abort")


@dataclass(frozen=True)
class OperatorCommand:
    command: str
    vehicle: str | None  # a drone id, or None for every drone
    id: str  # the request id: the GCS's operator_command events carry it back
    t: float  # the sender's wall clock (time.time()), to refuse stale replays
    vehicles: tuple[str, ...] | None = None  # several drone ids (round 3), instead of vehicle


MAX_COMMAND_VEHICLES = 1000


def _command_fields(command: Any, vehicle: Any, request_id: Any,
                    vehicles: Any = None) -> None:
    if command not in OPERATOR_COMMANDS:
        raise ProtocolError(f"command {json.dumps(command)[:40]}: expected one of "
                            f"{', '.join(OPERATOR_COMMANDS)}")
    if vehicles is not None:
        if vehicle is not None:
            raise ProtocolError("vehicles: give vehicle or vehicles, not both")
        if not isinstance(vehicles, list | tuple) or not 1 <= len(vehicles) \
                <= MAX_COMMAND_VEHICLES:
            raise ProtocolError(f"vehicles: expected a list of 1-{MAX_COMMAND_VEHICLES} "
                                "drone ids")
        for v in vehicles:
            validate_id(v, "vehicles[]")
        if command == "abort":
            raise ProtocolError("abort sends every drone home: it takes no vehicle")
    if vehicle is not None:
        validate_id(vehicle, "vehicle")
        if command == "abort":
            raise ProtocolError("abort sends every drone home: it takes no vehicle")
    validate_id(request_id, "id")


def encode_command(command: str, vehicle: str | None, request_id: str, t: float,
                   vehicles: Sequence[str] | None = None) -> bytes:
    """An operator command as UTF-8 JSON; ProtocolError naming a bad field. `vehicles`:
    several drones (instead of one `vehicle`; neither: every drone)."""
    listed = list(vehicles) if vehicles is not None else None
    _command_fields(command, vehicle, request_id, listed)
    obj: dict[str, Any] = {"command": command, "id": request_id, "t": float(_num("t", t))}
    if vehicle is not None:
        obj["vehicle"] = vehicle
    if listed is not None:
        obj["vehicles"] = listed
    return json.dumps(obj, separators=(",", ":")).encode()


def decode_command(payload: bytes) -> OperatorCommand:
    """Validate an operator command: `command`, `id` and `t` required, `vehicle` optional."""
    obj = _object(payload)
    for name in ("command", "id", "t"):
        if name not in obj:
            raise ProtocolError(f"{name}: missing")
    vehicle, vehicles = obj.get("vehicle"), obj.get("vehicles")
    _command_fields(obj["command"], vehicle, obj["id"], vehicles)
    t = _number("t", obj["t"], 0.0, 1e11)
    return OperatorCommand(obj["command"], vehicle, obj["id"], t,
                           tuple(vehicles) if vehicles is not None else None)
