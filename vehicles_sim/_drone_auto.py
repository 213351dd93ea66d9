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
from typing import TYPE_CHECKING

from protocol.mavlink import mavlink
from vehicles_sim.mission_store import MissionItem

if TYPE_CHECKING:
    from vehicles_sim.drone import SimDrone

M = mavlink
log = logging.getLogger(__name__)
ALT_REACHED_M = 0.1
BELOW_GROUND = -1.0  # a landing target under the ground: descend until touchdown


class LandHere:
    """Descend at (east, north) until touchdown."""

    def __init__(self, d: SimDrone, east: float | None = None, north: float | None = None,
                 *, overhead: bool = False) -> None:
        self.d = d
        self.east = d.kin.east if east is None else east
        self.north = d.kin.north if north is None else north
        # Landing at another point flies there first, unless already `overhead`.
        self._descending = east is None or overhead

    def step(self, t: float) -> bool:
        k = self.d.kin
        if not self._descending:
            k.target = (self.east, self.north, k.up)
            if k.distance_to(k.target)[0] <= self.d.acceptance_radius:
                self._descending = True
            return False
        k.target = (self.east, self.north, BELOW_GROUND)
        return self.d.landed


class ReturnHome:
    """ArduCopter RTL: climb to RTL_ALT, fly home, loiter RTL_LOIT_TIME, land."""

    def __init__(self, d: SimDrone, t: float) -> None:
        self.d = d
        self.alt = max(d.params.get("RTL_ALT") / 100.0, d.kin.up)
        self.phase = "land" if d.landed else "climb"
        self._loiter_until = 0.0
        self._land: LandHere | None = None
        d.kin.set_speed(d.rtl_speed())

    def step(self, t: float) -> bool:
        d, k = self.d, self.d.kin
        he, hn, _ = d.home_enu
        if self.phase == "climb":
            k.target = (k.east, k.north, self.alt)
            if k.up >= self.alt - ALT_REACHED_M:
                self.phase = "return"
        if self.phase == "return":
            k.target = (he, hn, self.alt)
            if k.distance_to(k.target)[0] <= d.acceptance_radius:
                self.phase = "loiter"
                self._loiter_until = t + d.params.get("RTL_LOIT_TIME") / 1000.0
        if self.phase == "loiter":
            k.target = (he, hn, self.alt)
            if t >= self._loiter_until:
                self.phase = "land"
        if self.phase == "land":
            if self._land is None:
                self._land = LandHere(d, he, hn, overhead=True)
            return self._land.step(t)
        return False


class AutoEngine:
    def __init__(self, drone: SimDrone) -> None:
        self.d = drone
        self.running = False
        self.complete = False
        self.current = 0
        self._nav: MissionItem | None = None
        self._reached_at: float | None = None
        self._behaviour: ReturnHome | LandHere | None = None

    # Mission facts -----------------------------------------------------------------
    def _items(self) -> list[MissionItem]:
        return self.d.missions.mission

    def has_nav(self) -> bool:
        return any(i.is_nav for i in self._items()[1:])

    def first_nav_is_takeoff(self) -> bool:
        first = next((i for i in self._items()[1:] if i.is_nav), None)
        return first is not None and first.command == M.MAV_CMD_NAV_TAKEOFF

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
            self.d.send_mission_current()
        return True

    def mission_changed(self, t: float) -> None:
        """A new mission replaced the old one: restart the current item or finish."""
        if self.current >= len(self._items()):
            self.current = 0
            if self.running:
                self._finish(t)
        elif self.running:
            # ArduCopter SITL says so (CRITICAL, once per changed item; once here).
            self.d.statustext("Auto mission changed, restarted command",
                              M.MAV_SEVERITY_CRITICAL)
            self._begin(self.current, t)

    # Execution ---------------------------------------------------------------------
    def _begin(self, index: int, t: float) -> None:
        items = self._items()
        while index < len(items) and not items[index].is_nav:
            try:
                self.d.run_do_item(items[index], t)
            except Exception:  # noqa: BLE001 - a failing DO item is skipped, never retried
                log.exception("sysid %d: mission item %d (command %d) failed; skipped",
                              self.d.sysid, index, items[index].command)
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
            self._behaviour = ReturnHome(self.d, t)
        elif cmd == M.MAV_CMD_NAV_LAND:
            e, n, _ = self._location(self._nav)
            here = self._nav.x == 0 and self._nav.y == 0
            self._behaviour = LandHere(self.d) if here else LandHere(self.d, e, n)
        self.d.send_mission_current()

    def _finish(self, t: float) -> None:
        self.running = False
        self.complete = True
        self.current = 0
        self._nav = None
        k = self.d.kin
        if self.d.landed:
            self.d.disarm("mission complete")
        else:
            k.target = (k.east, k.north, k.up)
        self.d.send_mission_current()

    def _location(self, item: MissionItem) -> tuple[float, float, float]:
        return self.d.item_enu(item)

    def step(self, t: float) -> None:
        if not self.running or self._nav is None or not self.d.armed:
            return
        item = self._nav
        if self._verify(item, t):
            seq = self.current
            self.d.mission_item_reached(seq)
            if item.command in (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LAND):
                self.d.disarm("landed")
            if self.running:
                self._begin(seq + 1, t)

    def _verify(self, item: MissionItem, t: float) -> bool:
        d, k = self.d, self.d.kin
        cmd = item.command
        if self._behaviour is not None:
            return self._behaviour.step(t)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = self._location(item)[2]
            k.target = (k.east, k.north, alt)
            return k.up >= alt - ALT_REACHED_M
        # NAV_WAYPOINT and NAV_LOITER_TIME: reach the point, then wait.
        target = self._location(item)
        k.target = target
        if self._reached_at is None:
            radius = item.param2 if cmd == M.MAV_CMD_NAV_WAYPOINT and item.param2 > 0 else (
                d.acceptance_radius)
            horizontal, vertical = k.distance_to(target)
            if horizontal <= radius and vertical <= max(radius, 0.5):
                self._reached_at = t
        if self._reached_at is None:
            return False
        return t - self._reached_at >= max(0.0, item.param1)
