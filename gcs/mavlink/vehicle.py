"""One vehicle as the GCS addresses it: a handle in the style of MAVSDK's `System`.

A vehicle is its (link, sysid, compid) from its first HEARTBEAT, and the autopilot that
HEARTBEAT names. Every command and mission transfer is addressed to exactly that identity and
every reply taken from it; `.state()` is the latest copy of what it reported, or None while
the link knows nothing of it (closed, or before its first HEARTBEAT).

    vehicle = Vehicle(link, sysid=1, compid=1, autopilot=Autopilot.ARDUPILOT)
    vehicle.mission.upload(items); back = vehicle.mission.download()
    vehicle.commands.start_mission(arm_retry_until_s=60)
    state = vehicle.state()
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from gcs.mavlink import commands as _commands
from gcs.mavlink import mission as _mission
from gcs.mavlink.autopilot import Autopilot
from gcs.mavlink.vehicle_state import VehicleState

CANCELLED_RETRIES = 2  # whole uploads again after the vehicle cancelled one


class Vehicle:
    def __init__(self, link: Any, sysid: int, compid: int, autopilot: Autopilot) -> None:
        self.link = link
        self.sysid = sysid
        self.compid = compid
        self.autopilot = autopilot
        self.mission = MissionClient(self)
        self.commands = CommandClient(self)

    def describe(self) -> str:
        return f"sysid {self.sysid} on {self.link.url}"

    def owns(self, link: Any, sender: tuple[int, int]) -> bool:
        """A message from `sender` on `link` is this vehicle's (and no other component's)."""
        return link is self.link and sender == (self.sysid, self.compid)

    def state(self) -> VehicleState | None:
        try:
            return self.link.vehicle(self.sysid, self.compid)
        except Exception:  # the link has closed, or has not heard this vehicle yet
            return None

    def clock_rate(self) -> float:
        return self.link.clock_rate(self.sysid)

    def subscribe(self, callback: Callable[[Any], None]) -> Callable[[], None]:
        """Every message from this vehicle's own (sysid, compid); returns the unsubscriber."""

        def on_message(msg: Any, sender: tuple[int, int]) -> None:
            if sender == (self.sysid, self.compid):
                callback(msg)

        return self.link.subscribe(on_message)

    def subscribe_sent(self, callback: Callable[[Any], None]) -> Callable[[], None]:
        """Every message the GCS sends to this vehicle's sysid on its link."""

        def on_sent(msg: Any) -> None:
            if getattr(msg, "target_system", None) == self.sysid:
                callback(msg)

        return self.link.subscribe_sent(on_sent)


class MissionClient:
    """The mission protocol (gcs.mavlink.mission) for one vehicle."""

    def __init__(self, vehicle: Vehicle) -> None:
        self._v = vehicle

    def upload(self, items: Sequence[_mission.MissionItem], **kwargs: Any) -> Any:
        """The mission protocol's upload; again from the start, up to CANCELLED_RETRIES
        times, when the vehicle itself gave the transfer up (OPERATION_CANCELLED: ArduPilot
        cancels after 8 s of vehicle time without an item, which a stalled link or a busy
        GCS can cost at a high speed factor). Any other refusal is final."""
        v = self._v
        cancelled = 0
        while True:
            try:
                return _mission.upload(v.link, v.sysid, v.compid, items,
                                       autopilot=v.autopilot, **kwargs)
            except _mission.MissionError as exc:
                cancelled += 1
                if exc.result != "MAV_MISSION_OPERATION_CANCELLED" or \
                        cancelled > CANCELLED_RETRIES:
                    raise

    def download(self, **kwargs: Any) -> list[_mission.MissionItem]:
        v = self._v
        return _mission.download(v.link, v.sysid, v.compid, **kwargs)

    def verify(self, uploaded: Sequence[_mission.MissionItem],
               downloaded: Sequence[_mission.MissionItem]) -> list[str]:
        return _mission.verify(uploaded, downloaded, self._v.autopilot)


class CommandClient:
    """ACKed commands (gcs.mavlink.commands) for one vehicle."""

    def __init__(self, vehicle: Vehicle) -> None:
        self._v = vehicle

    def _state(self) -> VehicleState:
        v = self._v
        return v.link.vehicle(v.sysid, v.compid)

    def request_streams(self, **kwargs: Any) -> dict[str, str]:
        """The run's telemetry, with the autopilot's own wind estimate (WIND on
        ArduPilot, WIND_COV on PX4) for the pre-drop checks."""
        v = self._v
        if "rates_hz" not in kwargs:
            wind = _commands.WIND_STREAMS_HZ.get(v.autopilot)
            kwargs["rates_hz"] = {**_commands.DEFAULT_STREAMS_HZ, **(wind or {})}
        return _commands.request_streams(v.link, v.sysid, v.compid, **kwargs)

    def home_position(self, **kwargs: Any) -> tuple[float, float, float]:
        return _commands.home_position(self._v.link, self._state(), **kwargs)

    def gripper(self, *, release: bool, **kwargs: Any) -> _commands.CommandAck:
        v = self._v
        return _commands.gripper(v.link, v.sysid, v.compid, release=release, **kwargs)

    def start_mission(self, **kwargs: Any) -> _commands.CommandAck:
        return _commands.start_mission(self._v.link, self._state(), **kwargs)

    def set_mode(self, mode_name: str, **kwargs: Any) -> _commands.CommandAck:
        return _commands.set_mode(self._v.link, self._state(), mode_name, **kwargs)

    def disarm(self, **kwargs: Any) -> _commands.CommandAck:
        return _commands.disarm(self._v.link, self._state(), **kwargs)
