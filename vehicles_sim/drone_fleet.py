"""All simulated drones of a scenario in one process, served like ArduPilot SITL.

    with DroneFleet(scenario, speedup=10, base_port=0, on_drop=spawn_robot) as fleet:
        for agent_id, sysid, url in fleet.endpoints:
            ...  # connect a GCS with pymavlink to url ("tcp:127.0.0.1:PORT")

`DroneFleet(scenario, *, speedup=1.0, base_port=5760, outputs=(), on_drop=None, clock=None,
gps_fix_delay_s=DEFAULT_GPS_FIX_DELAY_S, gcs_sysid=None, signing_key=None, drone_ids=None)`
serves drone i (scenario order) on tcp:127.0.0.1:(base_port + 10*i); `base_port=0` lets the
OS pick free ports (tests). `drone_ids` serves only those drones (a process's share of a
large team), each still on its own port and sysid from its place in the whole scenario.
`outputs` are extra "udpout:HOST:PORT" destinations every drone also talks to. A `clock`
given by the embedder is used as is (its own speedup wins over `speedup`). More drones than
MAVLink's 254 system ids, or ports past 65535, raise ValueError. `.endpoints`
lists (agent_id, sysid, url); `.clock` is the shared SimClock (ground robots should use the
same one); `.drones` are the SimDrone objects; `.dropped_packets` counts packets a slow
TCP client did not read in time. `start()` opens the sockets and starts the one
thread that runs every drone; `stop()` closes every socket and ends the thread.
`on_drop(DropReport)` is called on that thread once per released load. A socket that does
not open makes `start()` raise FleetStartError (an OSError) naming the drone's port or the
`--out` URL, with nothing left open. With `signing_key` every drone signs from boot and
refuses unsigned packets (vehicles_sim.copter.signing).
"""

from __future__ import annotations

import socket
from collections.abc import Callable, Iterable

from planner.scenario import Scenario
from protocol.signing import SigningKey
from vehicles_sim.clock import SimClock
from vehicles_sim.drone import DEFAULT_GPS_FIX_DELAY_S, DropReport, SimDrone
from vehicles_sim.mavlink_server import ServerLoop, TcpServerLink, UdpOutputLink, parse_output

__all__ = ["DroneFleet", "DropReport", "FleetStartError"]


class FleetStartError(OSError):
    """A socket of the fleet did not open; the message (one line) names the port or URL."""


def _reason(exc: OSError) -> str:
    if isinstance(exc, socket.gaierror):
        return f"cannot resolve the host ({exc.strerror or exc})"
    return exc.strerror or str(exc) or type(exc).__name__


class DroneFleet:
    def __init__(
        self,
        scenario: Scenario,
        *,
        speedup: float = 1.0,
        base_port: int = 5760,
        outputs: Iterable[str] = (),
        on_drop: Callable[[DropReport], None] | None = None,
        clock: SimClock | None = None,
        gps_fix_delay_s: float = DEFAULT_GPS_FIX_DELAY_S,
        gcs_sysid: int | None = None,
        signing_key: SigningKey | None = None,
        drone_ids: Iterable[str] | None = None,
    ) -> None:
        self.scenario = scenario
        self.clock = clock if clock is not None else SimClock(speedup)
        self.base_port = base_port
        self.outputs = list(outputs)
        for url in self.outputs:
            parse_output(url)  # fail before any socket opens
        for agent in scenario.drones:
            if not 1 <= scenario.sysid_of(agent) <= 254:
                raise ValueError(f"drone {agent.id!r} would get sysid "
                                 f"{scenario.sysid_of(agent)}: MAVLink has 1-254 "
                                 f"(give sysids in the scenario or use fewer drones)")
        last_port = base_port + 10 * max(0, len(scenario.drones) - 1)
        if base_port != 0 and not 1 <= base_port <= last_port <= 65535:
            raise ValueError(f"base port {base_port}: {len(scenario.drones)} drones need ports "
                             f"{base_port}-{last_port}, outside 1-65535")
        wanted = None if drone_ids is None else set(drone_ids)
        if wanted is not None and (unknown := wanted - {a.id for a in scenario.drones}):
            raise ValueError(f"no drone {sorted(unknown)[0]!r} in the scenario")
        self._index = {a.id: i for i, a in enumerate(scenario.drones)}
        self.drones = [
            SimDrone(scenario, agent, clock=self.clock, gps_fix_delay_s=gps_fix_delay_s,
                     on_drop=on_drop, gcs_sysid=gcs_sysid, signing_key=signing_key)
            for agent in scenario.drones if wanted is None or agent.id in wanted
        ]
        self._tcp: list[TcpServerLink] = []
        self._loop: ServerLoop | None = None

    @property
    def endpoints(self) -> list[tuple[str, int, str]]:
        """(agent_id, sysid, "tcp:127.0.0.1:PORT") per drone; empty before start()."""
        return [(link.drone.agent_id, link.drone.sysid, link.url) for link in self._tcp]

    @property
    def dropped_packets(self) -> int:
        """Packets the TCP clients did not read in time (dropped whole, never split)."""
        return sum(link.dropped_packets for link in self._tcp)

    def start(self) -> DroneFleet:
        if self._loop is not None:
            return self
        links: list[TcpServerLink | UdpOutputLink] = []
        try:
            for drone in self.drones:
                i = self._index[drone.agent_id]
                port = 0 if self.base_port == 0 else self.base_port + 10 * i
                try:
                    tcp = TcpServerLink(drone, port)
                except OSError as exc:
                    raise FleetStartError(f"drone {drone.agent_id}: cannot listen on "
                                          f"tcp:127.0.0.1:{port}: {_reason(exc)}") from exc
                self._tcp.append(tcp)
                links.append(tcp)
                for url in self.outputs:
                    try:
                        links.append(UdpOutputLink(drone, url))
                    except OSError as exc:
                        raise FleetStartError(f"--out {url}: {_reason(exc)}") from exc
        except FleetStartError:
            for link in links:
                link.close()
            self._tcp.clear()
            raise
        self._loop = ServerLoop(self.clock, self.drones, links)
        self._loop.start()
        return self

    def stop(self) -> None:
        if self._loop is not None:
            self._loop.stop()
            self._loop = None
        self._tcp.clear()

    def __enter__(self) -> DroneFleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
