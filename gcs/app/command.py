"""`gcs command`: steer the drones of a running `gcs plan` from another process, over Zenoh.

    gcs command --incident ID [--zenoh ENDPOINT] [--zenoh-config FILE] [--vehicle ID[,ID...]]
                [--yes] [--timeout S] hold|resume|rtl|land|abort

Joins as a Zenoh client (loopback, no scouting): at `--zenoh`; without it, where the local
GCS of that incident says it takes commands (its discovery file,
~/.cache/hazmat-gcs/incidents/ID.json, written by gcs.modules.discovery, its pid alive);
else `tcp/127.0.0.1:7447`, where the embedded default listens, and a failure names the file
it looked for. publishes the command on `hazmat/{incident}/commands` with a request
id, and waits on `hazmat/{incident}/events` for the run's `operator_command` results with
that id: one line per drone, then the drones that did not acknowledge, by name. `abort`
(every drone RTL) asks on the terminal unless `--yes`. Exit 0 when every drone acked, 1 when
one did not (or no GCS answered), 2 on bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
import uuid
from typing import Any

from gcs.errors import EXIT_OK, EXIT_RUN_FAILED, EXIT_USER_ERROR

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_TIMEOUT_S = 10.0


def add_command_parser(sub: Any) -> None:
    from protocol.ground import OPERATOR_COMMANDS

    p = sub.add_parser(
        "command", help="hold, resume, rtl, land or abort the drones of a running gcs plan",
        description="Send an operator command to a running `gcs plan` over Zenoh and print "
        "each drone's acknowledgement.")
    p.add_argument("action", choices=OPERATOR_COMMANDS, metavar="hold|resume|rtl|land|abort",
                   help="hold: stop and hold; resume: go on with the mission; rtl: return "
                   "home; land: land where it is; abort: every drone returns home")
    p.add_argument("--incident", required=True, metavar="ID", help="the scenario's incident id")
    p.add_argument("--zenoh", metavar="ENDPOINT",
                   help="Zenoh endpoint to join as a client (default: the one the local GCS "
                   f"of the incident wrote in its discovery file, else {DEFAULT_ENDPOINT})")
    p.add_argument("--zenoh-config", metavar="FILE.json5",
                   help="Zenoh JSON5 configuration to join with (TLS, access control)")
    p.add_argument("--vehicle", metavar="ID[,ID...]",
                   help="one drone, or several separated by commas (default: every drone)")
    p.add_argument("--yes", action="store_true", help="abort without asking")
    p.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                   help=f"seconds to wait for the acknowledgements (default "
                   f"{DEFAULT_TIMEOUT_S:g})")


def _fail(message: str, code: int) -> int:
    print(f"gcs command: {message}", file=sys.stderr)
    return code


def run_command(args: argparse.Namespace, *, ask: Any = None) -> int:
    from protocol.ground import ProtocolError, validate_id
    from protocol.zenoh_session import ZenohConfigError, config_from_args

    command = args.action
    listed = None if args.vehicle is None else args.vehicle.split(",")
    try:
        validate_id(args.incident, "--incident")
        for name in listed or []:
            validate_id(name, "--vehicle")
    except ProtocolError as exc:
        return _fail(str(exc), EXIT_USER_ERROR)
    vehicle = listed[0] if listed is not None and len(listed) == 1 else None
    vehicles = listed if listed is not None and len(listed) > 1 else None
    if command == "abort" and listed is not None:
        return _fail("--vehicle: abort sends every drone home; for one drone use rtl",
                     EXIT_USER_ERROR)
    if not (args.timeout > 0 and args.timeout < 3600):
        return _fail(f"--timeout {args.timeout:g}: expected 0-3600 s", EXIT_USER_ERROR)
    looked = ""
    endpoint = args.zenoh
    if endpoint is None and not args.zenoh_config:
        from gcs.modules.discovery import find

        found, looked = find(args.incident)
        endpoint = found["zenoh"] if found is not None else DEFAULT_ENDPOINT
        if found is not None:
            print(f"gcs command: incident {args.incident}: the GCS (pid {found.get('pid')}, "
                  f"{found.get('run_dir')}) takes commands at {endpoint}", file=sys.stderr)
            looked = ""
        else:
            looked = f"; looked for its discovery file: {looked}"
    try:
        settings = config_from_args(endpoint, args.zenoh_config)
    except ZenohConfigError as exc:
        flag = "--zenoh-config" if args.zenoh_config else "--zenoh"
        return _fail(f"{flag}: {exc}", EXIT_USER_ERROR)
    if command == "abort" and not args.yes:
        if ask is None:
            if not sys.stdin.isatty():
                return _fail("abort sends every drone home and there is no terminal to "
                             "confirm it on; pass --yes", EXIT_USER_ERROR)
            ask = _ask
        if not ask(f"Abort incident {args.incident}: every drone returns home (RTL). "
                   "Send? [y/N] "):
            return _fail("abort not sent", EXIT_RUN_FAILED)
    return _send(settings, args.incident, command, vehicle, args.timeout, looked, vehicles)


def _send(settings: Any, incident: str, command: str, vehicle: str | None,
          timeout: float, looked: str = "", vehicles: list[str] | None = None) -> int:
    from protocol.ground import commands_key, encode_command, events_key
    from protocol.zenoh_session import ZenohConfigError, open_session

    request_id = uuid.uuid4().hex[:16]
    results: list[dict[str, Any]] = []
    expected: list[int] = []
    done = threading.Event()
    lock = threading.Lock()

    def on_event(sample: Any) -> None:
        try:
            ev = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        if not isinstance(ev, dict) or ev.get("type") != "operator_command" \
                or ev.get("id") != request_id:
            return
        with lock:
            results.append(ev)
            if isinstance(ev.get("of"), int):
                expected[:] = [ev["of"]]
            if expected and len(results) >= expected[0]:
                done.set()

    try:
        session = open_session(settings)
    except ZenohConfigError as exc:
        return _fail(f"{exc}{looked}", EXIT_RUN_FAILED)
    deadline = time.monotonic() + timeout
    try:
        session.declare_subscriber(events_key(incident), on_event)
        publisher = session.declare_publisher(commands_key(incident),
                                              encoding="application/json")
        while not publisher.matching_status.matching:
            if time.monotonic() >= deadline:
                return _fail(f"no GCS takes commands for incident {incident} at "
                             f"{settings.describe()} (is gcs plan running?){looked}",
                             EXIT_RUN_FAILED)
            time.sleep(0.02)
        publisher.put(encode_command(command, vehicle, request_id, time.time(), vehicles))
        done.wait(max(0.0, deadline - time.monotonic()))
    finally:
        session.close()
    with lock:
        got = list(results)
        want = expected[0] if expected else None
    for ev in got:
        state = "acked" if ev.get("acked") else "NOT acked"
        print(f"{ev.get('vehicle') or '-'}: {command} {state} ({ev.get('detail', '')})",
              flush=True)
    if want is None or len(got) < want:
        return _fail(f"{len(got)} of {want if want is not None else '?'} acknowledgements "
                     f"within {timeout:g} s", EXIT_RUN_FAILED)
    silent = [str(ev.get("vehicle")) for ev in got if not ev.get("acked")]
    if silent:
        return _fail(f"{command}: {len(got) - len(silent)} of {len(got)} acked; not acked: "
                     f"{', '.join(silent)}", EXIT_RUN_FAILED)
    return EXIT_OK


def _ask(question: str) -> bool:
    try:
        answer = input(question)
    except (EOFError, KeyboardInterrupt):
        print()
        return False
    return answer.strip().lower() in ("y", "yes")
