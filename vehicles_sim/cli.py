"""`vehicles-sim`: serve a scenario's drones like ArduPilot SITL until interrupted.

    vehicles-sim --scenario FILE [--speedup N] [--base-port P] [--out URL ...]
                 [--zenoh ENDPOINT | --zenoh-listen ENDPOINT] [--zenoh-config FILE]
                 [--zenoh-identities DIR] [--no-ground] [--gps-delay S] [--gcs-sysid N]
                 [--signing-key FILE] [--procs N]

Drone i listens on tcp:127.0.0.1:(P + 10*i) (P = 5760 by default); every drone also talks
to each `--out udpout:HOST:PORT`. The scenario's ground robots run on Zenoh with the same
simulated clock, listening on tcp/127.0.0.1:7447 (or joining `--zenoh ENDPOINT` as a
client); a drop spawns the drone's sensor robot where it landed (all of it is
`vehicles_sim.team.SimTeam`, the launcher `gcs plan` embeds too). While a drone is armed it
obeys commands and mission writes only from the GCS sysid that armed it and from
`--gcs-sysid N` (others get DENIED). SIGINT / SIGTERM end the
run cleanly (exit 0); a bad scenario or flag is one line on stderr and exit 2. With
`--zenoh-identities DIR` each robot joins as itself, with DIR/<robot>.json5. With
`--signing-key FILE` every drone signs MAVLink 2 from boot and refuses unsigned packets
(but RADIO_STATUS / RADIO), as ArduPilot does on a telemetry radio; without it a GCS may
still give a drone a key with SETUP_SIGNING. With `--procs N` the drones are served by N
child processes (contiguous shares in scenario order, the same ports and sysids), the
ground robots by this one; a child that dies is said and ends the whole run, exit 1
(vehicles_sim.procs).
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading

from planner.scenario import Scenario, ScenarioError, load
from protocol.signing import SigningKeyError, load_key
from protocol.zenoh_session import LOCAL_ENDPOINT, ZenohConfigError, config_from_args
from vehicles_sim.drone import DEFAULT_GPS_FIX_DELAY_S, DropReport
from vehicles_sim.drone_fleet import FleetStartError
from vehicles_sim.mavlink_server import parse_output
from vehicles_sim.procs import DroneOptions, ProcessTeam
from vehicles_sim.team import SimTeam


class _ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        print(f"vehicles-sim: {message}", file=sys.stderr)
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    p = _ArgumentParser(prog="vehicles-sim",
                        description="Serve a scenario's drones like ArduPilot SITL.")
    p.add_argument("--scenario", required=True, help="scenario file (YAML or JSON)")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated-time rate (1-50+)")
    p.add_argument("--base-port", type=int, default=5760,
                   help="drone i listens on tcp:127.0.0.1:(P + 10*i); 0 picks free ports")
    p.add_argument("--out", action="append", default=[], metavar="URL",
                   help="extra output for every drone, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--zenoh", default=None, metavar="ENDPOINT",
                   help=f"join this Zenoh router or peer as a client (default: listen on "
                        f"{LOCAL_ENDPOINT}, loopback only)")
    p.add_argument("--zenoh-listen", default=None, metavar="ENDPOINT",
                   help=f"loopback endpoint to listen on instead of {LOCAL_ENDPOINT}")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="Zenoh JSON5 configuration file for the ground robots")
    p.add_argument("--zenoh-identities", default=None, metavar="DIR",
                   help="one Zenoh session per robot with DIR/<robot>.json5 (from gcs keys "
                        "zenoh), so the router's access control sees each robot as itself")
    p.add_argument("--no-ground", action="store_true",
                   help="serve the drones only; no ground robots on Zenoh")
    p.add_argument("--gps-delay", type=float, default=DEFAULT_GPS_FIX_DELAY_S, metavar="S",
                   help="vehicle seconds after boot until the EKF uses GPS (arming allowed)")
    p.add_argument("--gcs-sysid", type=int, default=None, metavar="N",
                   help="while armed, a drone obeys the sysid that armed it and this one "
                        "(default: only the one that armed it)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key (from `gcs keys new FILE`): every drone "
                        "signs from boot and refuses unsigned packets")
    p.add_argument("--procs", type=int, default=1, metavar="N",
                   help="serve the drones from N processes (a large team at 1x); drone i "
                        "keeps its port and sysid, the ground robots stay in this process")
    return p


def _zenoh_failure(description: str, exc: Exception) -> str:
    """One line; the description only once (open_session's errors already start with it)."""
    reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    if reason.startswith(f"{description}: "):
        return f"zenoh ({description}): {reason[len(description) + 2:]}"
    return f"zenoh ({description}): {reason}"


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    # inf and nan parse as floats: a clock at inf x would spin and flood stderr.
    if not (math.isfinite(args.speedup) and args.speedup > 0):
        print(f"vehicles-sim: --speedup must be a finite number > 0, got {args.speedup}",
              file=sys.stderr)
        return 2
    if not (args.base_port == 0 or 1 <= args.base_port <= 65535):
        print(f"vehicles-sim: --base-port {args.base_port} is not a port", file=sys.stderr)
        return 2
    if not (math.isfinite(args.gps_delay) and args.gps_delay >= 0):
        print(f"vehicles-sim: --gps-delay must be a finite number >= 0, got {args.gps_delay}",
              file=sys.stderr)
        return 2
    if args.gcs_sysid is not None and not 1 <= args.gcs_sysid <= 255:
        print(f"vehicles-sim: --gcs-sysid {args.gcs_sysid}: a MAVLink sysid is 1-255",
              file=sys.stderr)
        return 2
    if args.procs < 1:
        print(f"vehicles-sim: --procs {args.procs}: give 1 or more processes", file=sys.stderr)
        return 2
    signing_key = None
    if args.signing_key is not None:
        try:
            signing_key = load_key(args.signing_key)
        except SigningKeyError as exc:
            print(f"vehicles-sim: --signing-key {exc}", file=sys.stderr)
            return 2
    try:
        scenario = load(args.scenario)
        for url in args.out:
            parse_output(url)
        if args.zenoh_listen is not None and (args.zenoh or args.zenoh_config):
            raise ZenohConfigError("--zenoh-listen is for the loopback default, not with "
                                   "--zenoh or --zenoh-config")
        listen = (args.zenoh_listen,) if args.zenoh_listen else (LOCAL_ENDPOINT,)
        zenoh_settings = config_from_args(args.zenoh, args.zenoh_config, default_listen=listen)
        if args.zenoh_identities is not None:
            if args.zenoh or args.zenoh_config or args.zenoh_listen:
                raise ZenohConfigError("--zenoh-identities: not with --zenoh, --zenoh-config "
                                       "or --zenoh-listen (each robot uses its own file)")
            zenoh_settings = None
    except (ScenarioError, ValueError) as exc:
        print(f"vehicles-sim: {exc}", file=sys.stderr)
        return 2
    last_port = args.base_port + 10 * (len(scenario.drones) - 1)
    if args.base_port != 0 and last_port > 65535:
        print(f"vehicles-sim: --base-port {args.base_port}: {len(scenario.drones)} drones need "
              f"ports up to {last_port}, above 65535", file=sys.stderr)
        return 2

    def on_drop(drop: DropReport) -> None:
        print(f"drop: {drop.drone_id} released {drop.sensor_id} at t={drop.t_sim:.1f} s "
              f"lat={drop.lat:.7f} lon={drop.lon:.7f} enu=({drop.enu[0]:.1f}, "
              f"{drop.enu[1]:.1f})", flush=True)

    procs = None
    if args.procs > 1 and scenario.drones:
        procs = ProcessTeam(scenario, DroneOptions(
            scenario_path=str(args.scenario), speedup=args.speedup, base_port=args.base_port,
            outputs=tuple(args.out), gps_fix_delay_s=args.gps_delay, gcs_sysid=args.gcs_sysid,
            signing_key_path=args.signing_key), args.procs, ground=None, on_drop=on_drop)
    try:
        team = SimTeam(scenario, speedup=args.speedup, base_port=args.base_port,
                       outputs=args.out, gps_fix_delay_s=args.gps_delay,
                       zenoh=None if args.no_ground else zenoh_settings,
                       zenoh_identities=None if args.no_ground else args.zenoh_identities,
                       gcs_sysid=args.gcs_sysid, on_drop=on_drop, signing_key=signing_key,
                       drone_ids=() if procs is not None else None)
    except ValueError as exc:
        print(f"vehicles-sim: {args.scenario}: {exc}", file=sys.stderr)
        return 2
    try:
        team.start()
    except FleetStartError as exc:  # names the port or --out URL that failed
        print(f"vehicles-sim: {exc}", file=sys.stderr)
        return 2
    except (ZenohConfigError, ValueError, RuntimeError) as exc:
        where = (zenoh_settings.describe() if zenoh_settings is not None
                 else f"identities in {args.zenoh_identities}")
        print(f"vehicles-sim: {_zenoh_failure(where, exc)}", file=sys.stderr)
        return 2

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if procs is not None:
        return _serve_in_processes(procs, team, scenario, args, signing_key is not None, stop)
    try:
        print(f"vehicles-sim: {scenario.name} at {args.speedup:g}x", flush=True)
        for agent_id, sysid, url in team.endpoints:
            print(f"  drone {agent_id} sysid {sysid}: {url}", flush=True)
        for url in args.out:
            print(f"  every drone also sends to {url}", flush=True)
        if signing_key is not None:
            print("  MAVLink 2 signing on from boot: unsigned packets refused", flush=True)
        if team.ground is not None:
            print(f"  ground robots {', '.join(team.ground.robot_ids()) or '(none yet)'} on zenoh "
                  f"({team.ground.describe_zenoh()}), incident {scenario.incident}", flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        team.stop()
    print("vehicles-sim: stopped", flush=True)
    return 0


def _serve_in_processes(procs: ProcessTeam, team: SimTeam, scenario: Scenario,
                        args: argparse.Namespace, signed: bool, stop: threading.Event) -> int:
    """The drones in child processes, the ground robots in `team` here; ends them all."""
    procs.ground = team if team.ground is not None else None
    code = 0
    try:
        failure = procs.start(team.clock.wall0, stop)
        if failure is not None:
            print(f"vehicles-sim: {failure}", file=sys.stderr, flush=True)
            return 2
        if stop.is_set():
            return 0
        print(f"vehicles-sim: {scenario.name} at {args.speedup:g}x, drones in "
              f"{len(procs.shares)} process(es)", flush=True)
        for k in range(len(procs.shares)):
            print(f"  {procs.describe(k)}", flush=True)
        for agent_id, sysid, url in procs.endpoints:
            print(f"  drone {agent_id} sysid {sysid}: {url}", flush=True)
        for url in args.out:
            print(f"  every drone also sends to {url}", flush=True)
        if signed:
            print("  MAVLink 2 signing on from boot: unsigned packets refused", flush=True)
        if team.ground is not None:
            print(f"  ground robots {', '.join(team.ground.robot_ids()) or '(none yet)'} on zenoh "
                  f"({team.ground.describe_zenoh()}), incident {scenario.incident}", flush=True)
        failure = procs.watch(stop)
        if failure is not None:
            print(f"vehicles-sim: {failure}", file=sys.stderr, flush=True)
            code = 1
    finally:
        procs.stop()
        team.stop()
    print("vehicles-sim: stopped", flush=True)
    return code


def entry() -> None:
    """The console script: main(), then out without the interpreter's finalisation.

    By then every socket and Zenoh session is closed and the output flushed; what is left
    is zenoh's native threads, which can abort the finalisation ("exception not rethrown",
    exit -6) when a robot's session is torn down while they unwind.
    """
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
