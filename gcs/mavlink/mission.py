"""Mission protocol client (upload, download, clear, verify) and the drop mission builder.

The protocol follows the MAVLink mission microservice: MISSION_COUNT -> MISSION_REQUEST(_INT)
... -> MISSION_ACK for uploads, MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT
... -> MISSION_ACK for downloads. Every request is answered with MISSION_ITEM_INT, whichever
request type the vehicle uses (ArduPilot always asks with MISSION_REQUEST). Timeouts are
1.5 s of vehicle time (0.25 s more per item for the whole transfer), divided by the
vehicle's clock rate so a simulator at 20x is answered promptly, never below a floor that
absorbs scheduling jitter; up to 5 retries. An error MISSION_ACK raises MissionError
naming the MAV_MISSION_RESULT.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

from gcs.mavlink.autopilot import Autopilot, rules
from gcs.mavlink.link import Inbox, LinkError, MavLink, Message, mavlink
from protocol.mission_item import (  # noqa: F401 - re-exported for the GCS's users
    GRIPPER_GRAB,
    GRIPPER_RELEASE,
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_GRIPPER,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_PAYLOAD_PLACE,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_MISSION,
    MISSION_TYPE_MISSION,
    SPEED_TYPE_GROUND,
    MissionItem,
    command_name,
)

TIMEOUT_S = 1.5  # MAVLink spec default, vehicle time
PER_ITEM_S = 0.25
RETRIES = 5  # on a healthy link; link.retries_for raises it on a measurably lossy one
MIN_WALL_TIMEOUT_S = 0.3  # below this, Python scheduling on a busy machine causes false retries
RELEASE_HOLD_S = 1.0  # over the drop point after the gripper item


class MissionError(RuntimeError):
    """A mission transfer that failed; the message is one line."""

    def __init__(self, message: str, result: str | None = None) -> None:
        super().__init__(message)
        self.result = result  # MAV_MISSION_RESULT name when the vehicle refused


def mission_result_name(result: int) -> str:
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_MISSION_RESULT({result})"


# Builders ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Place:
    """A payload place instead of a release at altitude: ArduPilot descends at most
    `max_descent_m` (NAV_PAYLOAD_PLACE param1); PX4 descends to `release_height_m` above
    home (terrain-free: the ground is taken at home altitude)."""

    max_descent_m: float
    release_height_m: float


def drop_mission(autopilot: Autopilot, *, home: tuple[float, float, float],
                 takeoff_alt_m: float, drop_lat: float, drop_lon: float, drop_alt_m: float,
                 speed_mps: float, gripper_instance: int = 1, hold_s: float = 0.0,
                 acceptance_radius_m: float = 0.0, place: Place | None = None,
                 via_out: Sequence[tuple[float, float]] = (),
                 via_back: Sequence[tuple[float, float]] = ()) -> list[MissionItem]:
    """Take off, set the speed, fly to the drop point, deliver the payload, return.

    `home` is (lat, lon, alt AMSL m); altitudes `takeoff_alt_m` and `drop_alt_m` are above
    home. `via_out` / `via_back` are (lat, lon) turns of a route round no-fly zones: NAV
    waypoints at the drop altitude before the drop waypoint and after the delivery (RTL flies
    straight home, so the way back needs its own turns).
    Shaped for the autopilot: ArduPilot gets a seq 0 home item; PX4 gets none, DO and
    RTL items in MAV_FRAME_MISSION and a take-off altitude AMSL. Without `place` the
    payload is released at the drop point's altitude (DO_GRIPPER after the waypoint); with
    it ArduPilot gets one NAV_PAYLOAD_PLACE item at the point, PX4 the waypoint, a descent
    to the release height there, DO_GRIPPER, and a climb back to `drop_alt_m`.
    """
    r = rules(autopilot)
    home_lat, home_lon, home_alt = home
    body: list[MissionItem] = []
    if r.takeoff_amsl:
        takeoff = MissionItem.at(0, MAV_FRAME_GLOBAL, MAV_CMD_NAV_TAKEOFF, home_lat, home_lon,
                                 home_alt + takeoff_alt_m)
    else:
        takeoff = MissionItem.at(0, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_TAKEOFF,
                                 home_lat, home_lon, takeoff_alt_m)
    body.append(takeoff)
    body.append(_do_item(r.do_frame, MAV_CMD_DO_CHANGE_SPEED,
                         param1=SPEED_TYPE_GROUND, param2=speed_mps, param3=-1.0))

    def turn(lat: float, lon: float) -> MissionItem:
        return MissionItem.at(0, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_WAYPOINT, lat, lon,
                              drop_alt_m, param2=acceptance_radius_m)

    def waypoint(alt: float, hold: float) -> MissionItem:
        return MissionItem.at(0, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_WAYPOINT,
                              drop_lat, drop_lon, alt, param1=hold,
                              param2=acceptance_radius_m)

    body.extend(turn(lat, lon) for lat, lon in via_out)
    release = _do_item(r.do_frame, MAV_CMD_DO_GRIPPER, param1=float(gripper_instance),
                       param2=GRIPPER_RELEASE)
    if place is None:
        # Held over the point while the gripper opens (ArduPilot's servo takes 0.5 s, PX4's
        # PD_GRIPPER_TO): a drone already flying home would throw the payload after it.
        body += [waypoint(drop_alt_m, hold_s), release, waypoint(drop_alt_m, RELEASE_HOLD_S)]
    elif autopilot is Autopilot.PX4:
        body += [waypoint(drop_alt_m, 0.0), waypoint(place.release_height_m, hold_s),
                 release, waypoint(drop_alt_m, 0.0)]
    else:
        body.append(MissionItem.at(0, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_PAYLOAD_PLACE,
                                   drop_lat, drop_lon, drop_alt_m,
                                   param1=place.max_descent_m))
    body.extend(turn(lat, lon) for lat, lon in via_back)
    body.append(_do_item(r.rtl_frame, MAV_CMD_NAV_RETURN_TO_LAUNCH))
    items: list[MissionItem] = []
    if r.home_item:
        items.append(MissionItem.at(0, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, home_lat,
                                    home_lon, home_alt))
    items.extend(body)
    return [replace(item, seq=i) for i, item in enumerate(items)]


def _do_item(frame: int, command: int, **params: float) -> MissionItem:
    return MissionItem(seq=0, frame=frame, command=command, **params)  # type: ignore[arg-type]


def gripper_seq(items: Sequence[MissionItem]) -> int | None:
    """Seq of the first DO_GRIPPER release item, or None."""
    for item in items:
        if item.command == MAV_CMD_DO_GRIPPER and round(item.param2) == GRIPPER_RELEASE:
            return item.seq
    return None


def place_seq(items: Sequence[MissionItem]) -> int | None:
    """Seq of the first NAV_PAYLOAD_PLACE item, or None."""
    return next((it.seq for it in items if it.command == MAV_CMD_NAV_PAYLOAD_PLACE), None)


def delivery_seq(items: Sequence[MissionItem]) -> int | None:
    """The item that delivers the payload: the gripper release, else the payload place."""
    gripper = gripper_seq(items)
    return gripper if gripper is not None else place_seq(items)


# Protocol ------------------------------------------------------------------------------

@dataclass
class TransferStats:
    """What a transfer took: for logs, reports and the lossy-link tests."""

    items: int = 0
    sends: int = 0
    timeouts: int = 0
    duplicate_requests: int = 0
    out_of_order: int = 0
    request_types: set[str] = field(default_factory=set)
    invalid_sequence_acks: int = 0
    ack_lost: bool = False  # completed, confirmed by the stored count instead of the ACK
    wall_s: float = 0.0


class _Timing:
    """Per-step and whole-transfer timeouts in wall seconds, from vehicle-time values."""

    def __init__(self, link: MavLink, sysid: int, n_items: int, scale: float | None,
                 retries: int = RETRIES) -> None:
        rate = scale if scale is not None else link.clock_rate(sysid)
        self.step = max(MIN_WALL_TIMEOUT_S, TIMEOUT_S / rate)
        whole = (TIMEOUT_S + PER_ITEM_S * max(n_items, 1)) * (retries + 1) / rate
        # Only a guard against a vehicle that keeps a transfer alive without progress: the
        # per-step retries end a transfer that fails, so allow every step all its retries.
        worst = self.step * (retries + 1) * (max(n_items, 1) + 1)
        self.deadline = time.monotonic() + max(whole, worst)


def _for_us(link: MavLink, msg: Message, mission_type: int) -> bool:
    return (getattr(msg, "target_system", 0) in (0, link.source_system)
            and getattr(msg, "mission_type", 0) == mission_type)


def _error_ack(msg: Message) -> bool:
    return msg.get_type() == "MISSION_ACK" and msg.type != mavlink.MAV_MISSION_ACCEPTED


def _refused(sysid: int, what: str, ack: Message) -> MissionError:
    name = mission_result_name(ack.type)
    return MissionError(f"vehicle {sysid} refused the {what}: {name}", result=name)


def upload(link: MavLink, sysid: int, compid: int, items: Sequence[MissionItem], *,
           autopilot: Autopilot, mission_type: int = MISSION_TYPE_MISSION,
           retries: int | None = None, time_scale: float | None = None) -> TransferStats:
    """Upload `items` (seq 0..n-1) to one vehicle; MissionError if it cannot be done."""
    items = list(items)
    for i, item in enumerate(items):
        if item.seq != i:
            raise MissionError(f"mission item {i} has seq {item.seq}: items must be 0..n-1")
        if item.mission_type != mission_type:
            raise MissionError(f"mission item {i} has mission_type {item.mission_type}")
    if (mission_type == MISSION_TYPE_MISSION and rules(autopilot).home_item and items
            and items[0].command != MAV_CMD_NAV_WAYPOINT):
        raise MissionError("ArduPilot mission: item 0 must be the home waypoint")
    n = len(items)
    stats = TransferStats(items=n)
    retries = link.retries_for(sysid, RETRIES) if retries is None else retries
    timing = _Timing(link, sysid, n, time_scale, retries)
    t0 = time.monotonic()
    count_msg = mavlink.MAVLink_mission_count_message(sysid, compid, n, mission_type)
    answered: set[int] = set()
    last_sent: Message = count_msg
    failures = 0
    with link.listen(sysid, compid, "MISSION_REQUEST", "MISSION_REQUEST_INT",
                     "MISSION_ACK") as inbox:
        link.send(count_msg)
        stats.sends += 1
        while True:
            now = time.monotonic()
            if now > timing.deadline:
                raise MissionError(f"vehicle {sysid}: mission upload did not finish in time "
                                   f"({len(answered)}/{n} items requested)")
            msg = inbox.get_until(min(now + timing.step, timing.deadline),
                                  lambda m: _for_us(link, m, mission_type))
            if msg is None:
                failures += 1
                stats.timeouts += 1
                if failures > retries and len(answered) == n and _stored_count(
                        link, sysid, compid, mission_type, timing) == n:
                    stats.ack_lost = True  # every item went out; only the final ACK was lost
                    stats.wall_s = time.monotonic() - t0
                    return stats
                if failures > retries:
                    what = "MISSION_COUNT" if not answered else "the next MISSION_REQUEST"
                    raise MissionError(f"vehicle {sysid}: no answer to {what} after "
                                       f"{retries} retries (upload of {n} items)")
                link.send(last_sent)  # COUNT again, or the last item again
                stats.sends += 1
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type == mavlink.MAV_MISSION_INVALID_SEQUENCE:
                    # ArduPilot's answer to a repeated item (our resend crossed its next
                    # request); the transfer goes on with its next request.
                    stats.invalid_sequence_acks += 1
                    continue
                if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                    if (len(answered) == n and failures > 0 and _stored_count(
                            link, sysid, compid, mission_type, timing) == n):
                        # The refusal answers our repeat of the last item: the upload had
                        # completed and only its ACK was lost.
                        stats.ack_lost = True
                        stats.wall_s = time.monotonic() - t0
                        return stats
                    raise _refused(sysid, f"mission upload ({n} items)", msg)
                if not answered and n > 0:
                    continue  # an ACK left over from an earlier transfer: this one runs on
                stats.wall_s = time.monotonic() - t0
                return stats
            failures = 0
            stats.request_types.add(msg.get_type())
            seq = int(msg.seq)
            if not 0 <= seq < n:
                raise MissionError(f"vehicle {sysid} requested item {seq} of a {n}-item upload")
            if seq in answered:
                stats.duplicate_requests += 1
            elif seq != len(answered):
                stats.out_of_order += 1
            answered.add(seq)
            last_sent = items[seq].to_message(sysid, compid)
            link.send(last_sent)
            stats.sends += 1


def _stored_count(link: MavLink, sysid: int, compid: int, mission_type: int,
                  timing: _Timing) -> int | None:
    """How many items the vehicle holds (MISSION_REQUEST_LIST -> MISSION_COUNT), or None."""
    request = mavlink.MAVLink_mission_request_list_message(sysid, compid, mission_type)
    with link.listen(sysid, compid, "MISSION_COUNT") as inbox:
        for _ in range(link.retries_for(sysid, RETRIES) + 1):
            link.send(request)
            reply = inbox.get_until(time.monotonic() + timing.step,
                                    lambda m: _for_us(link, m, mission_type))
            if reply is not None:
                count = int(reply.count)
                # End the download the vehicle just started.
                link.send(mavlink.MAVLink_mission_ack_message(
                    sysid, compid, mavlink.MAV_MISSION_ACCEPTED, mission_type))
                return count
    return None


def download(link: MavLink, sysid: int, compid: int, *,
             mission_type: int = MISSION_TYPE_MISSION, retries: int | None = None,
             time_scale: float | None = None) -> list[MissionItem]:
    """Read the vehicle's mission back (as stored, with the autopilot's rewrites)."""
    retries = link.retries_for(sysid, RETRIES) if retries is None else retries
    timing = _Timing(link, sysid, 0, time_scale, retries)
    list_msg = mavlink.MAVLink_mission_request_list_message(sysid, compid, mission_type)
    with link.listen(sysid, compid, "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
                     "MISSION_ACK") as inbox:
        count_reply = _exchange(link, inbox, list_msg, timing, retries, mission_type,
                                lambda m: m.get_type() == "MISSION_COUNT" or _error_ack(m),
                                f"vehicle {sysid}: no MISSION_COUNT for MISSION_REQUEST_LIST")
        if count_reply.get_type() == "MISSION_ACK":
            raise _refused(sysid, "mission download", count_reply)
        n = int(count_reply.count)
        timing = _Timing(link, sysid, n, time_scale, retries)
        items: list[MissionItem] = []
        for seq in range(n):
            request = mavlink.MAVLink_mission_request_int_message(sysid, compid, seq,
                                                                  mission_type)

            def wanted(m: Message, seq: int = seq) -> bool:
                if m.get_type() == "MISSION_ACK":
                    return _error_ack(m)  # an ACCEPTED one is left over from an upload
                # Anything but the item asked for is out of order: ignored and re-requested.
                return m.get_type() != "MISSION_COUNT" and int(m.seq) == seq

            reply = _exchange(link, inbox, request, timing, retries, mission_type, wanted,
                              f"vehicle {sysid}: no mission item {seq} of {n}")
            if reply.get_type() == "MISSION_ACK":
                raise _refused(sysid, f"mission download at item {seq}", reply)
            items.append(MissionItem.from_message(reply))
        link.send(mavlink.MAVLink_mission_ack_message(sysid, compid,
                                                      mavlink.MAV_MISSION_ACCEPTED,
                                                      mission_type))
    return items


def clear(link: MavLink, sysid: int, compid: int, *, mission_type: int = MISSION_TYPE_MISSION,
          retries: int | None = None, time_scale: float | None = None) -> None:
    """Delete the vehicle's mission (MISSION_CLEAR_ALL -> MISSION_ACK)."""
    retries = link.retries_for(sysid, RETRIES) if retries is None else retries
    timing = _Timing(link, sysid, 0, time_scale, retries)
    msg = mavlink.MAVLink_mission_clear_all_message(sysid, compid, mission_type)
    with link.listen(sysid, compid, "MISSION_ACK") as inbox:
        ack = _exchange(link, inbox, msg, timing, retries, mission_type, None,
                        f"vehicle {sysid}: no MISSION_ACK for MISSION_CLEAR_ALL")
    if ack.type != mavlink.MAV_MISSION_ACCEPTED:
        raise _refused(sysid, "mission clear", ack)


def _exchange(link: MavLink, inbox: Inbox, request: Message, timing: _Timing, retries: int,
              mission_type: int, accept: Callable[[Message], bool] | None,
              failure: str) -> Message:
    """Send `request` until a reply satisfying `accept` arrives (retries on timeout)."""
    for _ in range(retries + 1):
        link.send(request)
        deadline = min(time.monotonic() + timing.step, timing.deadline)
        reply = inbox.get_until(
            deadline, lambda m: _for_us(link, m, mission_type) and (accept is None or accept(m)))
        if reply is not None:
            return reply
        if time.monotonic() >= timing.deadline:
            break
    raise MissionError(f"{failure} after {retries} retries")


# Verification --------------------------------------------------------------------------

# A global frame and its _INT twin name the same coordinates (the _INT ones only say x/y are
# degrees * 1e7, which MISSION_ITEM_INT always is): PX4 reads items uploaded in GLOBAL (0) /
# GLOBAL_RELATIVE_ALT (3) back as GLOBAL_INT (5) / GLOBAL_RELATIVE_ALT_INT (6).
_INT_TWIN = {0: 5, 3: 6, 10: 11}  # GLOBAL, GLOBAL_RELATIVE_ALT, GLOBAL_TERRAIN_ALT


def same_frame(a: int, b: int) -> bool:
    """True when frames `a` and `b` mean the same thing for a mission item."""
    return _INT_TWIN.get(a, a) == _INT_TWIN.get(b, b)


def verify(uploaded: Sequence[MissionItem], downloaded: Sequence[MissionItem],
           autopilot: Autopilot) -> list[str]:
    """Differences between what was sent and what the vehicle stored; [] when they match.

    Allows for the autopilot's known rewrites: ArduPilot replaces item 0 by the actual home
    and reads MAV_FRAME_MISSION back as frame 0; PX4 reads global frames back as their _INT
    twins (`same_frame`); DO items keep only their first params.
    """
    r = rules(autopilot)
    problems: list[str] = []
    if len(uploaded) != len(downloaded):
        problems.append(f"{len(uploaded)} items uploaded, {len(downloaded)} read back")
        return problems
    for up, down in zip(uploaded, downloaded, strict=True):
        if r.home_item and up.seq == 0:
            if down.command != MAV_CMD_NAV_WAYPOINT:
                problems.append(f"item 0 reads back as {command_name(down.command)}, not home")
            continue
        problems.extend(_item_differences(up, down, r.frame_mission_reads_back_as))
    return problems


def _item_differences(up: MissionItem, down: MissionItem, mission_frame_as: int | None
                      ) -> list[str]:
    where = up.describe()
    if down.command != up.command:
        return [f"{where}: reads back as {command_name(down.command)}"]
    out: list[str] = []
    frame = up.frame
    if frame == MAV_FRAME_MISSION and mission_frame_as is not None:
        frame = mission_frame_as
    if not same_frame(down.frame, frame) and not (
            up.is_do or up.command == MAV_CMD_NAV_RETURN_TO_LAUNCH):
        out.append(f"{where}: frame {down.frame}, expected {frame}")
    names = ["param1", "param2"] if up.is_do else []
    if up.command == MAV_CMD_NAV_WAYPOINT:
        names = ["param1", "x", "y", "z"]
    elif up.command == MAV_CMD_NAV_TAKEOFF:
        names = ["z"]
    for name in names:
        a, b = float(getattr(up, name)), float(getattr(down, name))
        tol = 1.5 if name in ("x", "y") else 1e-3 * max(1.0, abs(a))
        if not math.isclose(a, b, abs_tol=tol):
            out.append(f"{where}: {name} = {b:g}, uploaded {a:g}")
    return out


__all__ = [
    "LinkError",
    "MissionError",
    "MissionItem",
    "TransferStats",
    "clear",
    "download",
    "Place",
    "delivery_seq",
    "drop_mission",
    "gripper_seq",
    "place_seq",
    "mission_result_name",
    "upload",
    "verify",
]
