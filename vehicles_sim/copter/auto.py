"""AUTO mode of the simulated copter: runs the uploaded mission the way ArduCopter does.

- DO items (DO_CHANGE_SPEED, DO_GRIPPER, DO_SET_SERVO) run when the mission advances past
  them, i.e. once the NAV item before them is complete; MISSION_CURRENT names NAV items only.
  A DO item whose handler fails is logged and skipped: the mission goes on.
- MISSION_ITEM_REACHED (and STATUSTEXT "Reached command #N") is sent for NAV items only, when
  they complete: a waypoint after its hold time, a takeoff at its altitude, RTL and LAND
  after touching down (just before "Disarming motors").
- After the last item the mission is complete and MISSION_CURRENT falls back to 0; a copter
  still in the air holds its position.

`ReturnHome` and `LandHere` are shared with the RTL and LAND modes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Protocol

from protocol.mavlink import mavlink
from protocol.mission_item import MissionItem
from vehicles_sim.copter.flight import Kinematics
from vehicles_sim.copter.outbox import Outbox
from vehicles_sim.copter.position import Positioning
from vehicles_sim.copter.state import AUTO, CopterState
from vehicles_sim.mission_store import MissionStore
from vehicles_sim.param_table import ParamTable

M = mavlink
log = logging.getLogger(__name__)
ALT_REACHED_M = 0.1
BELOW_GROUND = -1.0  # a landing target under the ground: descend until touchdown


class LandHere:
    """Descend at (east, north) until touchdown."""

    def __init__(self, kin: Kinematics, state: CopterState, radius_m: float,
                 east: float | None = None, north: float | None = None,
                 *, overhead: bool = False) -> None:
        self._kin = kin
        self._state = state
        self._radius = radius_m
        self.east = kin.east if east is None else east
        self.north = kin.north if north is None else north
        # Landing at another point flies there first, unless already `overhead`.
        self._descending = east is None or overhead

    def step(self, t: float) -> bool:
        k = self._kin
        if not self._descending:
            k.target = (self.east, self.north, k.up)
            if k.distance_to(k.target)[0] <= self._radius:
                self._descending = True
            return False
        k.target = (self.east, self.north, BELOW_GROUND)
        return self._state.landed


def rtl_speed(params: ParamTable) -> float:
    """RTL_SPEED in m/s, WPNAV_SPEED when it is 0."""
    rtl = params.get("RTL_SPEED")
    return (rtl if rtl > 0 else params.get("WPNAV_SPEED")) / 100.0


class ReturnHome:
    """ArduCopter RTL: climb to RTL_ALT, fly home, loiter RTL_LOIT_TIME, land."""

    def __init__(self, kin: Kinematics, state: CopterState, params: ParamTable,
                 radius_m: float, t: float) -> None:
        self._kin = kin
        self._state = state
        self._params = params
        self._radius = radius_m
        self.alt = max(params.get("RTL_ALT") / 100.0, kin.up)
        self.phase = "land" if state.landed else "climb"
        self._loiter_until = 0.0
        self._land: LandHere | None = None
        kin.set_speed(rtl_speed(params))

    def step(self, t: float) -> bool:
        k = self._kin
        he, hn, _ = self._state.home_enu
        if self.phase == "climb":
            k.target = (k.east, k.north, self.alt)
            if k.up >= self.alt - ALT_REACHED_M:
                self.phase = "return"
        if self.phase == "return":
            k.target = (he, hn, self.alt)
            if k.distance_to(k.target)[0] <= self._radius:
                self.phase = "loiter"
                self._loiter_until = t + self._params.get("RTL_LOIT_TIME") / 1000.0
        if self.phase == "loiter":
            k.target = (he, hn, self.alt)
            if t >= self._loiter_until:
                self.phase = "land"
        if self.phase == "land":
            if self._land is None:
                self._land = LandHere(k, self._state, self._radius, he, hn, overhead=True)
            return self._land.step(t)
        return False


class AutoVehicle(Protocol):
    """What the mission engine asks of the vehicle it runs on."""

    def disarm(self, reason: str = "", force: bool = False) -> bool: ...

    def run_do_item(self, item: MissionItem, t: float) -> None: ...

    def place_release(self, t: float) -> bool: ...  # False: no gripper to open

    def releasing(self) -> bool: ...  # the gripper is still opening


LOAD_HANG_M = 0.5  # the load's bottom below the vehicle's reference point
HOVER_CALIBRATION_S = 1.0
PLACED_CHECK_S = 0.5  # the thrust stays low this long before the load counts as placed
HOVER_THROTTLE = 0.4646944  # SITL's quad: its threshold line reads 0.418225
PLACE_THRESHOLD = 0.9  # PLDP_THRESH: release below this fraction of the hover thrust


class PayloadPlace:
    """ArduCopter's NAV_PAYLOAD_PLACE: fly to the point, calibrate the hover thrust,
    descend at most param1 metres until the thrust drops (the hanging load rests on the
    ground) or the vehicle lands, open the gripper, climb back to where the descent began.
    Without a touch-down within the maximum descent it climbs back without releasing."""

    def __init__(self, kin: Kinematics, state: CopterState, vehicle: AutoVehicle,
                 say: Callable[..., None], target: tuple[float, float, float],
                 max_descent_m: float, radius_m: float) -> None:
        self._kin = kin
        self._state = state
        self._vehicle = vehicle
        self._say = say
        self._target = target
        self._max_descent = max_descent_m if max_descent_m > 0 else float("inf")
        self._radius = radius_m
        self.phase = "fly"
        self._since = 0.0
        self._start_up = 0.0
        self.released = False

    def step(self, t: float) -> bool:
        k = self._kin
        if self.phase == "fly":
            k.target = self._target
            horizontal, vertical = k.distance_to(self._target)
            if horizontal <= self._radius and vertical <= max(self._radius, 0.5):
                self.phase, self._since = "calibrate", t
        if self.phase == "calibrate":
            k.target = (k.east, k.north, k.up)
            if t - self._since >= HOVER_CALIBRATION_S:
                self._say("PayloadPlace: payload release thrust threshold: "
                          f"{HOVER_THROTTLE * PLACE_THRESHOLD:f}")
                self.phase, self._start_up = "descend", k.up
        if self.phase == "descend":
            if self._state.landed or k.up <= LOAD_HANG_M:
                k.target = (k.east, k.north, k.up)  # the thrust drops: stop and check
                self.phase, self._since = "placed?", t
                if self._state.landed:
                    self._say("PayloadPlace: landed")
            elif self._start_up - k.up >= self._max_descent:
                self._say("PayloadPlace: Reached maximum descent")
                self.phase = "ascend"
            else:
                k.target = (k.east, k.north, BELOW_GROUND)
        if self.phase == "placed?" and t - self._since >= PLACED_CHECK_S:
            self._say("PayloadPlace: Releasing the gripper")
            self.released = self._vehicle.place_release(t)
            self.phase = "releasing" if self.released else "ascend"
        if self.phase == "releasing" and not self._vehicle.releasing():
            self.phase = "ascend"
        if self.phase == "ascend":
            k.target = (k.east, k.north, self._start_up)
            if k.up >= self._start_up - ALT_REACHED_M:
                self.phase = "done"
        return self.phase == "done"


class AutoEngine:
    def __init__(self, *, missions: MissionStore, kin: Kinematics, state: CopterState,
                 position: Positioning, params: ParamTable, radius_m: float, outbox: Outbox,
                 say: Callable[..., None], vehicle: AutoVehicle, sysid: int) -> None:
        self._missions = missions
        self._kin = kin
        self._state = state
        self._position = position
        self._params = params
        self._radius = radius_m
        self._out = outbox
        self._say = say
        self._vehicle = vehicle
        self._sysid = sysid
        self.running = False
        self.complete = False
        self.current = 0
        self._nav: MissionItem | None = None
        self._reached_at: float | None = None
        self._behaviour: ReturnHome | LandHere | PayloadPlace | None = None

    # Mission facts -----------------------------------------------------------------
    def _items(self) -> list[MissionItem]:
        return self._missions.mission

    def has_nav(self) -> bool:
        return any(i.is_nav for i in self._items()[1:])

    def first_nav_is_takeoff(self) -> bool:
        first = next((i for i in self._items()[1:] if i.is_nav), None)
        return first is not None and first.command == M.MAV_CMD_NAV_TAKEOFF

    def progress(self) -> tuple[int, int, int]:
        """(seq, total, MISSION_STATE) for MISSION_CURRENT."""
        total = len(self._items()) - 1
        if total <= 0:
            state = M.MISSION_STATE_NO_MISSION
        elif self.complete:
            state = M.MISSION_STATE_COMPLETE
        elif self.running and self._state.mode == AUTO:
            state = M.MISSION_STATE_ACTIVE
        elif self.current > 0:
            state = M.MISSION_STATE_PAUSED
        else:
            state = M.MISSION_STATE_NOT_STARTED
        return self.current, total, state

    def mission_current(self):
        """MISSION_CURRENT now."""
        seq, total, state = self.progress()
        return self._out.mav.mission_current_encode(seq, total, state, 0)

    def send_mission_current(self) -> None:
        self._out.emit(self.mission_current())

    def _item_reached(self, seq: int) -> None:
        self._say(f"Reached command #{seq}")
        self._out.emit(self._out.mav.mission_item_reached_encode(seq))

    # Control -----------------------------------------------------------------------
    def start(self, t: float, *, from_start: bool = False) -> None:
        """Start (or resume at the current item) executing the mission."""
        if from_start or self.current == 0 or self.complete:
            self.current = 1
        self.complete = False
        self.running = True
        self._begin(self.current, t)

    def pause(self) -> None:
        self.running = False

    def set_current(self, seq: int, t: float) -> bool:
        """DO_SET_MISSION_CURRENT / MISSION_SET_CURRENT: jump (or set where to resume)."""
        if not 0 < seq < len(self._items()):
            return False
        self.complete = False
        if self.running:
            self._begin(seq, t)
        else:
            self.current = seq
            self.send_mission_current()
        return True

    def mission_changed(self, t: float) -> None:
        """A new mission replaced the old one: restart the current item or finish."""
        if self.current >= len(self._items()):
            self.current = 0
            if self.running:
                self._finish(t)
        elif self.running:
            # ArduCopter SITL says so (CRITICAL, once per changed item; once here).
            self._say("Auto mission changed, restarted command", M.MAV_SEVERITY_CRITICAL)
            self._begin(self.current, t)

    # Execution ---------------------------------------------------------------------
    def _begin(self, index: int, t: float) -> None:
        items = self._items()
        while index < len(items) and not items[index].is_nav:
            try:
                self._vehicle.run_do_item(items[index], t)
            except Exception:  # noqa: BLE001 - a failing DO item is skipped, never retried
                log.exception("sysid %d: mission item %d (command %d) failed; skipped",
                              self._sysid, index, items[index].command)
            index += 1
        if index >= len(items):
            self._finish(t)
            return
        self.current = index
        self._nav = items[index]
        self._reached_at = None
        self._behaviour = None
        cmd = self._nav.command
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._behaviour = ReturnHome(self._kin, self._state, self._params, self._radius, t)
        elif cmd == M.MAV_CMD_NAV_LAND:
            e, n, _ = self._position.item_enu(self._nav)
            here = self._nav.x == 0 and self._nav.y == 0
            self._behaviour = (LandHere(self._kin, self._state, self._radius) if here
                               else LandHere(self._kin, self._state, self._radius, e, n))
        elif cmd == M.MAV_CMD_NAV_PAYLOAD_PLACE:
            self._behaviour = PayloadPlace(self._kin, self._state, self._vehicle, self._say,
                                           self._position.item_enu(self._nav),
                                           self._nav.param1, self._radius)
        self.send_mission_current()

    def _finish(self, t: float) -> None:
        self.running = False
        self.complete = True
        self.current = 0
        self._nav = None
        k = self._kin
        if self._state.landed:
            self._vehicle.disarm("mission complete")
        else:
            k.target = (k.east, k.north, k.up)
        self.send_mission_current()

    def step(self, t: float) -> None:
        if not self.running or self._nav is None or not self._state.armed:
            return
        item = self._nav
        if self._verify(item, t):
            seq = self.current
            self._item_reached(seq)
            if item.command in (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LAND):
                self._vehicle.disarm("landed")
            if self.running:
                self._begin(seq + 1, t)

    def _verify(self, item: MissionItem, t: float) -> bool:
        k = self._kin
        cmd = item.command
        if self._behaviour is not None:
            return self._behaviour.step(t)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = self._position.item_enu(item)[2]
            k.target = (k.east, k.north, alt)
            return k.up >= alt - ALT_REACHED_M
        # NAV_WAYPOINT and NAV_LOITER_TIME: reach the point, then wait.
        target = self._position.item_enu(item)
        k.target = target
        if self._reached_at is None:
            radius = item.param2 if cmd == M.MAV_CMD_NAV_WAYPOINT and item.param2 > 0 else (
                self._radius)
            horizontal, vertical = k.distance_to(target)
            if horizontal <= radius and vertical <= max(radius, 0.5):
                self._reached_at = t
        if self._reached_at is None:
            return False
        return t - self._reached_at >= max(0.0, item.param1)
