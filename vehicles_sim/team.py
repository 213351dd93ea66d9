"""The one embedded-team launcher: a scenario's drones and ground robots on one clock.

    with SimTeam(scenario, speedup=20, base_port=0, zenoh=loopback_config(...)) as team:
        for agent_id, sysid, url in team.endpoints:
            ...  # a GCS connects with MAVLink to url, and joins the Zenoh session
        team.drops()  # every release so far

Drones are served like ArduPilot SITL (`DroneFleet`), ground robots run on Zenoh
(`GroundFleet`, only when `zenoh` is given), both on `team.clock`. A drop spawns the
drone's sensor robot (payload id, speed and gain from the scenario) where it landed,
inside the team: whoever embeds it sees the sensor only as another robot on Zenoh, exactly
as with SITL and real robots. A second drop of the same sensor is logged, not raised.
`on_drop` is for the embedder's own printing; it runs on the drones' thread after the
spawn and must be quick.

`start()` raises FleetStartError (a drone port or `--out` URL did not open) or
ZenohConfigError / ValueError / RuntimeError (the Zenoh session did not open); nothing is
left running when it raises. `stop()` is idempotent. `drone_ids` serves only those drones
(`drone_ids=()`: the ground robots alone) and `clock` is a clock given by the embedder
(vehicles_sim.procs shares one across processes).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable
from pathlib import Path
from types import TracebackType

from planner.scenario import Scenario
from protocol.signing import SigningKey
from protocol.zenoh_session import ZenohSettings
from vehicles_sim.clock import SimClock
from vehicles_sim.drone import DEFAULT_GPS_FIX_DELAY_S, DropReport
from vehicles_sim.drone_fleet import DroneFleet, FleetStartError
from vehicles_sim.ground_fleet import GroundFleet

__all__ = ["DropReport", "FleetStartError", "SimTeam"]

log = logging.getLogger(__name__)


class SimTeam:
    def __init__(
        self,
        scenario: Scenario,
        *,
        speedup: float = 1.0,
        base_port: int = 5760,
        outputs: Iterable[str] = (),
        gps_fix_delay_s: float = DEFAULT_GPS_FIX_DELAY_S,
        zenoh: ZenohSettings | None = None,
        zenoh_identities: str | Path | None = None,
        gcs_sysid: int | None = None,
        on_drop: Callable[[DropReport], None] | None = None,
        signing_key: SigningKey | None = None,
        clock: SimClock | None = None,
        drone_ids: Iterable[str] | None = None,
    ) -> None:
        self.scenario = scenario
        self.clock = clock if clock is not None else SimClock(speedup)
        self.zenoh = zenoh
        self.zenoh_identities = zenoh_identities  # one Zenoh identity per robot (a folder)
        self.ground: GroundFleet | None = None
        self._on_drop = on_drop
        self._lock = threading.Lock()
        self._drops: list[DropReport] = []
        self._pending: list[DropReport] = []  # released before the ground fleet was up
        self._spawned: set[str] = set()
        self._started = False
        # Raises ValueError for too many drones, bad ports or --out URLs: before any socket.
        self.fleet = DroneFleet(scenario, base_port=base_port, outputs=outputs,
                                on_drop=self.released, clock=self.clock,
                                gps_fix_delay_s=gps_fix_delay_s, gcs_sysid=gcs_sysid,
                                signing_key=signing_key, drone_ids=drone_ids)

    @property
    def simulates_ground(self) -> bool:
        return self.zenoh is not None or self.zenoh_identities is not None

    @property
    def endpoints(self) -> list[tuple[str, int, str]]:
        """(agent_id, sysid, "tcp:127.0.0.1:PORT") per drone; empty before start()."""
        return self.fleet.endpoints

    def drops(self) -> list[DropReport]:
        """Every release so far, in order (a copy)."""
        with self._lock:
            return list(self._drops)

    # Lifecycle -----------------------------------------------------------------------
    def start(self) -> SimTeam:
        if self._started:
            return self
        self.fleet.start()
        if self.simulates_ground:
            ground = GroundFleet(self.scenario, clock=self.clock, zenoh_config=self.zenoh,
                                 identities=self.zenoh_identities)
            try:
                ground.start()
            except BaseException:
                self.fleet.stop()
                raise
            with self._lock:
                self.ground = ground
                pending, self._pending = self._pending, []
            for drop in pending:
                self._spawn(ground, drop)
        self._started = True
        return self

    def stop(self) -> None:
        self.fleet.stop()
        with self._lock:
            ground, self.ground = self.ground, None
        if ground is not None:
            ground.stop()
        self._started = False

    def __enter__(self) -> SimTeam:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    # Drops -----------------------------------------------------------------------------
    def released(self, drop: DropReport) -> None:
        """A drone released its load (on the drones' thread, or relayed from a process of
        vehicles_sim.procs): record, spawn the sensor robot, then tell the embedder."""
        with self._lock:
            self._drops.append(drop)
            ground = self.ground
            if ground is None and self.simulates_ground:
                self._pending.append(drop)
        if ground is not None:
            self._spawn(ground, drop)
        if self._on_drop is not None:
            self._on_drop(drop)

    def _spawn(self, ground: GroundFleet, drop: DropReport) -> None:
        with self._lock:
            again = drop.sensor_id in self._spawned
            self._spawned.add(drop.sensor_id)
        if again:
            log.warning("sensor robot %s already dropped; the second release by %s is not "
                        "spawned", drop.sensor_id, drop.drone_id)
            return
        drone = next((a for a in self.scenario.drones if a.id == drop.drone_id), None)
        payload = self.scenario.payload_of(drone) if drone is not None else None
        speed = payload.speed_mps if payload is not None else 1.25
        gain = payload.gain if payload is not None else None
        try:
            ground.spawn(drop.sensor_id, "dropped_sensor", drop.enu, speed, gain)
        except (ValueError, RuntimeError) as exc:  # the id is taken, or the fleet stopped
            log.warning("sensor robot %s not spawned: %s", drop.sensor_id, exc)
