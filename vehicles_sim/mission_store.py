"""Vehicle side of the MAVLink mission protocol, the way ArduPilot answers it.

`MissionStore(send, home, statustext, mission_running)` keeps the mission, fence and rally
lists and handles MISSION_COUNT / MISSION_ITEM(_INT) / MISSION_REQUEST_LIST /
MISSION_REQUEST(_INT) / MISSION_CLEAR_ALL / MISSION_ACK. ArduPilot behaviours kept:

- uploads are requested item by item with MISSION_REQUEST (never _INT), re-requested after
  1 s of vehicle time without the item and cancelled (MISSION_ACK OPERATION_CANCELLED) after
  8 s; an item out of sequence gets MISSION_ACK INVALID_SEQUENCE and the transfer goes on;
  a second uploader, or a download or clear during an upload, is refused (DENIED / ERROR);
  a bad item (unsupported command or frame, coordinates out of range) ends the upload with
  the matching error ACK. As ArduPilot's AP_Mission::sanity_check_params, a NaN parameter
  (allowed only as param4, the yaw, of WAYPOINT / TAKEOFF / LAND) or an infinite one is
  MAV_MISSION_INVALID_PARAM1..4; a parameter out of the range its command can use (a speed
  type other than 0-3, a gripper action other than 0/1, a servo channel or PWM that is not
  one, a negative hold time) is refused the same way, naming the parameter; NaN or
  infinite coordinates are INVALID_PARAM5_X / PARAM6_Y / PARAM7, so no item that reaches
  the mission can stop the flight loop. Unlike ArduPilot, which overwrites its stored
  mission item by item, a failed upload keeps the previous mission whole;
- seq 0 of a mission is home: it must be uploaded, its content is ignored, and it reads back
  as the actual home (frame 0, altitude AMSL); the list always holds home, so an empty
  mission has count 1;
- frames MISSION / GLOBAL / GLOBAL_INT read back as 0, relative-altitude frames as 3;
- a completed upload is answered by MISSION_ACK ACCEPTED then STATUSTEXT "Flight plan
  received"; a mission cannot be cleared while it runs.

Times are vehicle (simulated) seconds passed in by the caller.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

from protocol import mission_item as mi
from protocol.mavlink import mavlink
from protocol.mission_item import MissionItem

REREQUEST_AFTER_S = 1.0
UPLOAD_TIMEOUT_S = 8.0
MAX_ITEMS = 700
LOCATION_ALT_MAX_M = 83000.0
MAX_SPEED_MPS = 100.0  # no copter flies a DO_CHANGE_SPEED above this
MAX_HOLD_S = 65535.0  # ArduPilot keeps a waypoint's hold time in 16 bits

MISSION = mi.MISSION_TYPE_MISSION
FENCE = mi.MISSION_TYPE_FENCE
RALLY = mi.MISSION_TYPE_RALLY
ALL_TYPES = mi.MISSION_TYPE_ALL

# Mission commands the simulated AUTO mode executes.
NAV_WITH_LOCATION = frozenset({
    mi.MAV_CMD_NAV_WAYPOINT,
    mi.MAV_CMD_NAV_LOITER_TIME,
    mi.MAV_CMD_NAV_LAND,
    mi.MAV_CMD_NAV_TAKEOFF,
    mi.MAV_CMD_NAV_PAYLOAD_PLACE,
})
NAV_COMMANDS = NAV_WITH_LOCATION | {mi.MAV_CMD_NAV_RETURN_TO_LAUNCH}
DO_COMMANDS = frozenset({
    mi.MAV_CMD_DO_CHANGE_SPEED,
    mi.MAV_CMD_DO_GRIPPER,
    mi.MAV_CMD_DO_SET_SERVO,
})
FENCE_COMMANDS = mi.FENCE_COMMANDS
RALLY_COMMANDS = mi.RALLY_COMMANDS

# The frames ArduPilot takes for a stored item (MISSION for items without a position).
ABSOLUTE_FRAMES = mi.AMSL_FRAMES | {mi.MAV_FRAME_MISSION}
RELATIVE_FRAMES = mi.RELATIVE_ALT_FRAMES


def stored_frame(frame: int) -> int:
    """The frame ArduPilot reports on readback for an item uploaded with `frame`."""
    return mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT if frame in RELATIVE_FRAMES else 0


def check_item(item: MissionItem, upload_type: int) -> int:
    """MAV_MISSION_RESULT for an uploaded item (ACCEPTED when usable)."""
    if item.mission_type != upload_type:
        return mavlink.MAV_MISSION_INVALID
    allowed = {MISSION: NAV_COMMANDS | DO_COMMANDS, FENCE: FENCE_COMMANDS,
               RALLY: RALLY_COMMANDS}[upload_type]
    if upload_type == MISSION and item.seq == 0:
        return mavlink.MAV_MISSION_ACCEPTED  # home: content ignored
    if item.command not in allowed:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.frame not in ABSOLUTE_FRAMES | RELATIVE_FRAMES:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    bad_param = _param_error(item)
    if bad_param is not None:
        return bad_param
    if item.command in NAV_WITH_LOCATION or upload_type != MISSION:
        if not -900_000_000 <= item.x <= 900_000_000:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not -1_800_000_000 <= item.y <= 1_800_000_000:
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        if not abs(item.z) < LOCATION_ALT_MAX_M:
            return mavlink.MAV_MISSION_INVALID_PARAM7
    return mavlink.MAV_MISSION_ACCEPTED


_PARAM_ERRORS = (mavlink.MAV_MISSION_INVALID_PARAM1, mavlink.MAV_MISSION_INVALID_PARAM2,
                 mavlink.MAV_MISSION_INVALID_PARAM3, mavlink.MAV_MISSION_INVALID_PARAM4)
_YAW_MAY_BE_NAN = frozenset({mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF,
                             mavlink.MAV_CMD_NAV_LAND})


def _in_range(value: float, lo: float, hi: float, *, integer: bool = False) -> bool:
    return lo <= value <= hi and (not integer or value == int(value))


def _param_error(item: MissionItem) -> int | None:
    """INVALID_PARAMn for the first unusable param1-4, else None."""
    params = (item.param1, item.param2, item.param3, item.param4)
    for n, value in enumerate(params):
        if math.isinf(value) or (math.isnan(value) and not (
                n == 3 and item.command in _YAW_MAY_BE_NAN)):
            return _PARAM_ERRORS[n]
    p1, p2 = item.param1, item.param2
    cmd = item.command
    if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
        if not _in_range(p1, 0, 3, integer=True):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if not _in_range(p2, -2, MAX_SPEED_MPS):  # -1: no change, -2: back to default
            return mavlink.MAV_MISSION_INVALID_PARAM2
    elif cmd == mavlink.MAV_CMD_DO_GRIPPER:
        if not _in_range(p1, 0, 255, integer=True):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if not _in_range(p2, 0, 1, integer=True):
            return mavlink.MAV_MISSION_INVALID_PARAM2
    elif cmd == mavlink.MAV_CMD_DO_SET_SERVO:
        if not _in_range(p1, 1, 32, integer=True):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if not _in_range(p2, 0, 65535, integer=True):
            return mavlink.MAV_MISSION_INVALID_PARAM2
    elif cmd == mavlink.MAV_CMD_NAV_PAYLOAD_PLACE:
        if not _in_range(p1, 0, LOCATION_ALT_MAX_M):  # the maximum descent, metres
            return mavlink.MAV_MISSION_INVALID_PARAM1
    elif cmd in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME):
        if not _in_range(p1, 0, MAX_HOLD_S):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if cmd == mavlink.MAV_CMD_NAV_WAYPOINT and not _in_range(p2, 0, 1e6):
            return mavlink.MAV_MISSION_INVALID_PARAM2  # acceptance radius, metres
    elif cmd in (mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                 mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
        if not _in_range(p1, 3, MAX_ITEMS, integer=True):  # the polygon's vertex count
            return mavlink.MAV_MISSION_INVALID_PARAM1
    elif cmd in (mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                 mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION) and not 0 < p1 <= 1e7:
        return mavlink.MAV_MISSION_INVALID_PARAM1  # the radius, metres
    return None


def _coordinate_error(msg) -> int | None:
    """A float MISSION_ITEM's x / y / z that no int32 or location can hold."""
    for value, error in ((msg.x, mavlink.MAV_MISSION_INVALID_PARAM5_X),
                         (msg.y, mavlink.MAV_MISSION_INVALID_PARAM6_Y),
                         (msg.z, mavlink.MAV_MISSION_INVALID_PARAM7)):
        if not math.isfinite(value):
            return error
    if msg.get_type() == "MISSION_ITEM":
        if not abs(msg.x) < 214.0:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X  # beyond int32 degE7
        if not abs(msg.y) < 214.0:
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    return None


_READS = frozenset({"MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST"})


@dataclass
class _Upload:
    mission_type: int
    count: int
    peer: tuple[int, int]
    items: list[MissionItem]
    last_receive: float
    last_request: float


class MissionStore:
    """Mission, fence and rally lists plus the transfers that change them.

    `send(msg)` sends a pymavlink message object; `home()` returns (lat, lon, alt AMSL);
    `statustext(text)` prints a STATUSTEXT; `mission_running()` tells whether AUTO is
    executing the mission (then it cannot be cleared); `on_change()` runs after the mission
    list was replaced or cleared.
    """

    def __init__(
        self,
        mav: mavlink.MAVLink,
        send: Callable[[object], None],
        home: Callable[[], tuple[float, float, float]],
        statustext: Callable[[str], None],
        mission_running: Callable[[], bool],
        on_change: Callable[[], None],
    ) -> None:
        self._mav = mav
        self._send = send
        self._home = home
        self._statustext = statustext
        self._mission_running = mission_running
        self._on_change = on_change
        self._lists: dict[int, list[MissionItem]] = {
            MISSION: [MissionItem(seq=0, frame=0, command=mavlink.MAV_CMD_NAV_WAYPOINT)],
            FENCE: [],
            RALLY: [],
        }
        self._upload: _Upload | None = None
        self._last_done: tuple[tuple[int, int], int, int] | None = None  # peer, type, count

    # Views used by the mission engine --------------------------------------------------
    @property
    def mission(self) -> list[MissionItem]:
        """The mission list, seq 0 being home."""
        return self._lists[MISSION]

    @property
    def fence(self) -> list[MissionItem]:
        """The fence list (MAV_MISSION_TYPE_FENCE items), kept apart from the mission."""
        return self._lists[FENCE]

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    # Message handling ------------------------------------------------------------------
    def handle(self, msg, now: float) -> bool:
        """Handle a mission-protocol message; False when `msg` is not one."""
        kind = msg.get_type()
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            self._start_upload(peer, msg.count, getattr(msg, "mission_type", MISSION), now)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._receive_item(peer, msg, now)
        elif kind in _READS and self._upload is not None:
            self._ack(peer, mavlink.MAV_MISSION_DENIED, getattr(msg, "mission_type", MISSION))
        elif kind == "MISSION_REQUEST_LIST":
            mtype = getattr(msg, "mission_type", MISSION)
            if mtype in self._lists:
                self._send(self._mav.mission_count_encode(
                    peer[0], peer[1], len(self._lists[mtype]), mtype))
            else:
                self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._send_item(peer, msg.seq, getattr(msg, "mission_type", MISSION),
                            as_int=kind == "MISSION_REQUEST_INT")
        elif kind == "MISSION_CLEAR_ALL":
            self._clear(peer, getattr(msg, "mission_type", MISSION))
        elif kind == "MISSION_ACK":
            pass  # the end of a download: nothing to release
        else:
            return False
        return True

    def update(self, now: float) -> None:
        """Re-request or cancel a stalled upload."""
        up = self._upload
        if up is None:
            return
        if now - up.last_receive > UPLOAD_TIMEOUT_S:
            self._upload = None
            self._ack(up.peer, mavlink.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
        elif now - up.last_request > REREQUEST_AFTER_S:
            self._request(up, now)

    # Upload ----------------------------------------------------------------------------
    def _start_upload(self, peer: tuple[int, int], count: int, mtype: int, now: float) -> None:
        if mtype not in self._lists:
            self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if self._upload is not None and self._upload.peer != peer:
            self._ack(peer, mavlink.MAV_MISSION_DENIED, mtype)  # someone else is uploading
            return
        if count > MAX_ITEMS:
            self._ack(peer, mavlink.MAV_MISSION_NO_SPACE, mtype)
            return
        self._last_done = None
        if count == 0:
            self._upload = None
            self._clear(peer, mtype)
            return
        self._upload = _Upload(mtype, count, peer, [], last_receive=now, last_request=now)
        self._request(self._upload, now)

    def _request(self, up: _Upload, now: float) -> None:
        up.last_request = now
        self._send(self._mav.mission_request_encode(
            up.peer[0], up.peer[1], len(up.items), up.mission_type))

    def _receive_item(self, peer: tuple[int, int], msg, now: float) -> None:
        up = self._upload
        mtype = getattr(msg, "mission_type", MISSION)
        if up is None:
            # A repeated last item means our final ACK was lost: repeat it.
            if self._last_done == (peer, mtype, msg.seq + 1):
                self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype)
            return
        if msg.seq != len(up.items):
            self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, up.mission_type)
            return
        if peer != up.peer:
            self._ack(peer, mavlink.MAV_MISSION_DENIED, up.mission_type)
            return
        result = _coordinate_error(msg)
        if result is not None and not (up.mission_type == MISSION and msg.seq == 0):
            self._upload = None
            self._ack(peer, result, up.mission_type)
            return
        item = (MissionItem.from_message(msg) if result is None else  # home: content ignored
                MissionItem(seq=0, frame=0, command=mavlink.MAV_CMD_NAV_WAYPOINT))
        result = check_item(item, up.mission_type)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            self._upload = None
            self._ack(peer, result, up.mission_type)
            return
        up.items.append(replace(item, frame=stored_frame(item.frame)))
        up.last_receive = now
        if len(up.items) < up.count:
            self._request(up, now)
            return
        self._upload = None
        self._lists[up.mission_type] = up.items
        self._last_done = (peer, up.mission_type, up.count)
        self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, up.mission_type)
        if up.mission_type == MISSION:
            self._statustext("Flight plan received")
            self._on_change()

    # Download and clear ----------------------------------------------------------------
    def _send_item(self, peer: tuple[int, int], seq: int, mtype: int, *, as_int: bool) -> None:
        items = self._lists.get(mtype)
        if items is None or not 0 <= seq < len(items):
            self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        item = items[seq]
        if mtype == MISSION and seq == 0:
            lat, lon, alt = self._home()
            item = MissionItem(seq=0, frame=0, command=mavlink.MAV_CMD_NAV_WAYPOINT,
                               x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=alt)
        args = (peer[0], peer[1], item.seq, item.frame, item.command, 0, item.autocontinue,
                item.param1, item.param2, item.param3, item.param4)
        if as_int:
            self._send(self._mav.mission_item_int_encode(*args, item.x, item.y, item.z, mtype))
        else:
            self._send(self._mav.mission_item_encode(
                *args, item.x / 1e7, item.y / 1e7, item.z, mtype))

    def _clear(self, peer: tuple[int, int], mtype: int) -> None:
        if self._upload is not None:
            self._ack(peer, mavlink.MAV_MISSION_ERROR, mtype)
            return
        types = list(self._lists) if mtype == ALL_TYPES else [mtype]
        if any(t not in self._lists for t in types):
            self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if MISSION in types and self._mission_running():
            self._ack(peer, mavlink.MAV_MISSION_ERROR, mtype)
            return
        for t in types:
            self._lists[t] = self._lists[t][:1] if t == MISSION else []
        self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mtype)
        if MISSION in types:
            self._on_change()

    def _ack(self, peer: tuple[int, int], result: int, mtype: int) -> None:
        self._send(self._mav.mission_ack_encode(peer[0], peer[1], result, mtype))
