"""Command line of the GCS: `gcs plan`, the two-layer mission end to end.

Errors in what the user typed (a flag, a file, a URL) are one line on stderr and exit 2; a
run that fails is one line and exit 1, with the report written; Ctrl-C ends the run cleanly
with the report written.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import tempfile
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NoReturn

from gcs.app.command import add_command_parser, run_command
from gcs.app.keys import add_keys_parser, run_keys
from gcs.app.plan_flags import signing_key_of, web_options_of
from gcs.app.router import add_router_parser, run_router
from gcs.app.zones import add_zones_parser, run_zones
from gcs.core.options import FIGURE_DPI, FIGURE_KINDS
from gcs.errors import (
    EXIT_USER_ERROR,
    Interrupted,
    UserError,
    exit_code_of,
)
from planner.dpi_flag import parse_dpi

MAIN_JOB = "gcs plan --scenario configs/sarasota.yaml --speedup 20 --yes"


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump) and exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message}\n")


def _positive_float(flag: str):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag} {text!r}: expected a number") from None
        if not math.isfinite(value) or value <= 0:
            raise argparse.ArgumentTypeError(f"{flag} {text!r}: expected a number above 0")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="gcs", description="Ground control for hybrid aerial-ground HazMat response teams."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    plan = sub.add_parser(
        "plan",
        help="plan the two-layer mission and fly it",
        description=(
            "Plan the air layer's drops, fly the drones (embedded simulators by default, or "
            "MAVLink endpoints with --connect), steer the ground layer over Zenoh, and report."
        ),
    )
    plan.add_argument("--scenario", metavar="FILE", help="scenario YAML/JSON (required)")
    plan.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="URL",
        help="pymavlink connection string (repeatable); default: embedded simulated drones",
    )
    plan.add_argument(
        "--zenoh",
        metavar="ENDPOINT",
        help="join this Zenoh peer/router (e.g. tcp/10.0.0.5:7447); default: simulated "
        "ground robots on a loopback session at tcp/127.0.0.1:7447",
    )
    plan.add_argument(
        "--zenoh-config",
        metavar="FILE.json5",
        help="Zenoh JSON5 configuration to join with (TLS, access control, leases); with "
        "--zenoh as well, its connect endpoints are replaced by ENDPOINT",
    )
    plan.add_argument(
        "--zenoh-listen",
        metavar="ENDPOINT",
        help="where the embedded simulated ground robots listen (default tcp/127.0.0.1:7447; "
        "a loopback endpoint)",
    )
    plan.add_argument(
        "--speedup",
        type=_positive_float("--speedup"),
        default=1.0,
        metavar="N",
        help="clock rate of every simulated vehicle; against SITL at N x, pass the same N",
    )
    plan.add_argument(
        "--events", metavar="FILE.jsonl", help="events file (default RUN_DIR/events.jsonl)"
    )
    plan.add_argument(
        "--report", metavar="FILE.json", help="report file (default RUN_DIR/report.json)"
    )
    plan.add_argument(
        "--plan-out", metavar="FILE.plan", help="write each drone's mission as a QGC .plan"
    )
    plan.add_argument(
        "--geojson", metavar="FILE", help="write the run on a map as GeoJSON (WGS84 lon/lat)"
    )
    plan.add_argument("--kml", metavar="FILE", help="write the run on a map as KML")
    plan.add_argument("--run-dir", metavar="DIR", help="run folder (default runs/<timestamp>/)")
    plan.add_argument(
        "--t-final",
        type=_positive_float("--t-final"),
        metavar="S",
        help="end the run after S s of vehicle time (default: the scenario's control.t_final_s)",
    )
    plan.add_argument(
        "--accept-unknown-robots",
        action="store_true",
        help="give goals to ground robots that are not in the scenario too (default: report "
        "them as unknown_robot and leave them out of the layer)",
    )
    plan.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key (from `gcs keys new FILE`): sign everything sent, refuse "
        "what arrives unsigned or badly signed (but RADIO_STATUS / RADIO); the embedded "
        "simulators sign with it from boot",
    )
    plan.add_argument(
        "--setup-signing",
        action="store_true",
        help="first send each vehicle the key (SETUP_SIGNING to its sysid, refused while "
        "armed) over the links given, which must be trusted; needs --signing-key",
    )
    plan.add_argument(
        "--require-signing",
        action="store_true",
        help="refuse to fly a vehicle whose link is not signed (a pre-flight fail naming the "
        "link; give the key with --signing-key); without it an unsigned --connect link is "
        "said once, as anyone on it can command the vehicle",
    )
    plan.add_argument(
        "--force",
        action="append",
        default=[],
        metavar="CHECK",
        help="arm although pre-flight check CHECK failed (repeatable; gps, home, battery, "
        "payload_release, failsafe, altitude, drop_region, payload_loaded, fence)",
    )
    plan.add_argument(
        "--require-all",
        action="store_true",
        help="refuse to fly unless every scenario drone answers (default: fly the drones "
        "that answered, re-planned for them)",
    )
    plan.add_argument(
        "--web",
        metavar="[HOST:]PORT",
        help="serve the live map at http://HOST:PORT/ (HOST default 127.0.0.1; any other "
        "interface needs the token printed on the console)",
    )
    plan.add_argument(
        "--tiles", metavar="DIR", help="a local folder of z/x/y map tiles for --web"
    )
    plan.add_argument(
        "--simulate-ground",
        action="store_true",
        help="with --connect and no --zenoh: simulate the ground robots, as asked for (without "
        "it they are simulated too, with a warning on the console and in the report)",
    )
    plan.add_argument("--dry-run", action="store_true", help="plan and write, do not connect")
    plan.add_argument("--yes", action="store_true", help="arm real vehicles without asking")
    plan.add_argument("--format", choices=FIGURE_KINDS, default="png",
                      help="the loss figure's file format: RUN_DIR/loss.png, .pdf or .svg")
    plan.add_argument("--dpi", type=parse_dpi, default=FIGURE_DPI, metavar="N",
                      help=f"the loss figure's resolution in dots per inch (default {FIGURE_DPI})")
    plan.add_argument(
        "--resume",
        metavar="RUN_DIR",
        help="take over the run a crashed GCS left in RUN_DIR: no upload, no arming; its own "
        "settings, --connect / --zenoh only to name new addresses",
    )
    add_keys_parser(sub)
    add_router_parser(sub)
    add_zones_parser(sub)
    add_command_parser(sub)
    return parser


def plan_defaults() -> dict[str, Any]:
    """Every `gcs plan` flag's default, by argparse dest (what "not given" means)."""
    return vars(build_parser().parse_args(["plan"]))


def default_run_dir() -> Path:
    return Path("runs") / datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")


def options_from_args(args: argparse.Namespace, scenario: Any, default_run_dir: Path) -> Any:
    """Check every flag of `gcs plan` against the scenario; RunOptions, or UserError."""
    from gcs.core.options import LOCAL_ZENOH_ENDPOINT, RunOptions
    from gcs.mavlink.link import LinkError, parse_url
    from protocol.zenoh_session import (
        ZenohConfigError,
        config_from_args,
        loopback_config,
        parse_endpoint,
    )

    for url in args.connect:
        try:
            parse_url(url)
        except LinkError as exc:
            raise UserError(f"--connect {exc}") from None
    zenoh_config = args.zenoh_config
    if args.zenoh is not None:
        try:
            parse_endpoint(args.zenoh, what="--zenoh")
        except ZenohConfigError as exc:
            raise UserError(str(exc)) from None
    if zenoh_config is not None:
        try:
            config_from_args(args.zenoh, zenoh_config)
        except ZenohConfigError as exc:
            raise UserError(f"--zenoh-config {exc}") from None
    if (args.zenoh is not None or zenoh_config) and args.zenoh_listen:
        raise UserError("--zenoh-listen is where the embedded robots listen; with --zenoh "
                        "or --zenoh-config the GCS steers the robots there instead")
    listen = args.zenoh_listen or LOCAL_ZENOH_ENDPOINT
    try:
        loopback_config(listen=[listen])
    except ZenohConfigError as exc:
        raise UserError(f"--zenoh-listen: {exc}") from None
    if args.simulate_ground and (args.zenoh is not None or zenoh_config):
        raise UserError("--simulate-ground: the ground robots are on --zenoh / --zenoh-config; "
                        "pass one or the other")
    if args.connect and not args.yes and not args.dry_run and not sys.stdin.isatty():
        raise UserError(
            "--connect: arming real vehicles needs the operator's confirmation and there "
            "is no terminal to ask on; pass --yes to arm without asking"
        )
    from gcs.modules.preflight import FORCEABLE

    for check in args.force:
        if check not in FORCEABLE:
            raise UserError(f"--force {check}: not a pre-flight check "
                            f"({', '.join(FORCEABLE)})")
    signing_key = signing_key_of(args)
    web, tiles = web_options_of(args)
    run_dir = Path(args.run_dir) if args.run_dir else default_run_dir
    options = RunOptions(
        scenario=scenario,
        scenario_path=str(args.scenario),
        connect=list(args.connect),
        zenoh=args.zenoh,
        zenoh_listen=listen,
        speedup=float(args.speedup),
        run_dir=run_dir,
        events_path=Path(args.events) if args.events else run_dir / "events.jsonl",
        report_path=Path(args.report) if args.report else run_dir / "report.json",
        plan_out=Path(args.plan_out) if args.plan_out else None,
        dry_run=bool(args.dry_run),
        yes=bool(args.yes),
        t_final=float(args.t_final or scenario.control.t_final_s),
        zenoh_config=zenoh_config,
        accept_unknown_robots=bool(args.accept_unknown_robots),
        geojson_path=Path(args.geojson) if args.geojson else None,
        kml_path=Path(args.kml) if args.kml else None,
        signing_key=signing_key,
        setup_signing=bool(args.setup_signing),
        require_signing=bool(getattr(args, "require_signing", False)),
        force=tuple(args.force),
        require_all=bool(args.require_all),
        web=web,
        tiles=tiles,
        simulate_ground=bool(args.simulate_ground),
        figure_format=args.format,
        figure_dpi=args.dpi,
    )
    _check_writable(options)
    return options


def _check_writable(options: Any) -> None:
    """Every output can be written: a bad path is the user's error, found before flying."""
    outputs = [("--events", options.events_path), ("--report", options.report_path),
               ("--plan-out", options.plan_out), ("--geojson", options.geojson_path),
               ("--kml", options.kml_path)]
    for flag, p in outputs[3:]:
        if p is not None and p.is_dir():
            raise UserError(f"{flag} {p}: is a directory")
    dirs = [("--run-dir", options.run_dir)] if not options.dry_run else []
    dirs += [(flag, p.parent) for flag, p in outputs if p is not None]
    for flag, folder in dirs:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"{flag} {folder}: cannot create: {exc.strerror}") from None
        try:  # os.access says yes to root everywhere: try for real
            tempfile.TemporaryFile(dir=folder).close()
        except OSError as exc:
            raise UserError(f"{flag} {folder}: not writable: {exc.strerror}") from None


def _report_refused_run(args: argparse.Namespace, run_dir: Path, reason: str) -> None:
    """A run refused for its flags still leaves a report saying that nothing happened."""
    from gcs.output.report import RunReport

    path = Path(args.report) if args.report else Path(args.run_dir or run_dir) / "report.json"
    mode = "dry-run" if args.dry_run else ("connect" if args.connect else "embedded")
    report = RunReport(scenario=str(args.scenario), mode=mode)
    report.fail(reason)
    with contextlib.suppress(OSError):  # an unwritable --report is the refusal itself
        report.write(path)


def _plan_command(args: argparse.Namespace) -> int:
    # Imported here so `gcs --help` and flag errors stay fast.
    from gcs.run.orchestrator import execute
    from planner.scenario import ScenarioError, load, origin_warnings

    if args.resume is not None:
        from gcs.app.resume import run_resume

        return run_resume(args, plan_defaults())
    if args.scenario is None:
        print("gcs plan: error: the following arguments are required: --scenario",
              file=sys.stderr)
        return EXIT_USER_ERROR
    try:
        scenario = load(args.scenario)
    except ScenarioError as exc:
        print(f"gcs plan: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    for warning in origin_warnings(scenario):
        print(f"gcs plan: warning: {args.scenario}: {warning}", file=sys.stderr)
    run_dir = default_run_dir()
    try:
        options = options_from_args(args, scenario, run_dir)
    except UserError as exc:
        print(f"gcs plan: {exc}", file=sys.stderr)
        _report_refused_run(args, run_dir, str(exc))
        return EXIT_USER_ERROR
    return exit_code_of(lambda: execute(options),
                        interrupted="interrupted before the run started")


def _stop_on(signame: str):
    def handler(_signum: int, _frame: object) -> None:
        raise Interrupted(f"by {signame}")

    return handler


def main(argv: list[str] | None = None) -> int:
    # SIGTERM and SIGHUP end a run as Ctrl-C does: report written, `done` logged.
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _stop_on(sig.name))
    # A shell starts a background job (`cmd &` without job control) with SIGINT ignored,
    # and Python then leaves it ignored: Ctrl-C must still stop the run, not be lost.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        print(f"\nthe main job: {MAIN_JOB}")
        return EXIT_USER_ERROR
    if args.command == "keys":
        return run_keys(args)
    if args.command == "router":
        return run_router(args)
    if args.command == "command":
        return run_command(args)
    if args.command == "zones":
        return _announcing_compiles(lambda: run_zones(args))
    return _announcing_compiles(lambda: _plan_command(args))


def _announcing_compiles(run: Callable[[], int]) -> int:
    """Run a command that plans, saying so when the planner's kernels compile (a cold
    cache: about a minute with no other output otherwise)."""
    from planner.jit import COMPILING_NOTICE, notify_first_compile

    with notify_first_compile(lambda: print(COMPILING_NOTICE, file=sys.stderr, flush=True)):
        return run()


if __name__ == "__main__":
    sys.exit(main())
