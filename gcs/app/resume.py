"""`gcs plan --resume RUN_DIR`: the command line side of gcs.run.resume.

Which `gcs plan` flags a resume keeps, takes or refuses is RunOptions' own list
(gcs.core.options.Resume): a flag the run has its own value for, or that means nothing for
a run already flying, is refused in one line; --connect / --zenoh name new addresses;
--signing-key must be given again for a signed run (keys are never written), --web /
--tiles / --yes are the resume's own.

Exit 0 when the resumed run completes; 2 for a RUN_DIR that cannot be resumed or vehicles
that fly another mission (nothing written); 1 for vehicles that cannot be reached (nothing
written) or a resumed run that fails (report completed).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from gcs.core.options import Resume, RunOptions
from gcs.errors import EXIT_OK, UserError, exit_code_of


def run_resume(args: argparse.Namespace, defaults: dict[str, Any]) -> int:
    """`defaults`: the `gcs plan` parser's own, by dest (what "not given" means)."""
    return exit_code_of(lambda: _resume(args, defaults),
                        interrupted="interrupted before the run was taken over")


def refuse_flags(args: argparse.Namespace, defaults: dict[str, Any]) -> None:
    """Every flag given that RunOptions says a resume keeps from run.json or refuses: one line.

    `defaults`: the `gcs plan` parser's own (a flag is given when its value differs)."""
    for f in dataclasses.fields(RunOptions):
        flag, policy = f.metadata["flag"], f.metadata["resume"]
        if flag is None or getattr(args, dest_of(flag)) == defaults[dest_of(flag)]:
            continue
        if policy is Resume.KEPT:
            raise UserError(f"--resume takes the run's own settings from RUN_DIR/run.json: "
                            f"drop {flag}")
        if policy is Resume.REFUSED:
            raise UserError(f"--resume: {flag} has no meaning when a run is taken over "
                            f"({_WHY_REFUSED[f.name]}): drop it")


_WHY_REFUSED = {"run_dir": "RUN_DIR is the --resume folder",
                "dry_run": "the run flies already",
                "setup_signing": "the vehicles hold the key already; give it with "
                                 "--signing-key",
                "simulate_ground": "a resumed run joins its robots with --zenoh"}


def dest_of(flag: str) -> str:
    return flag.lstrip("-").replace("-", "_")


def given_options(args: argparse.Namespace) -> dict[str, Any]:
    """The RunOptions fields a resume takes from its own command line, checked."""
    from gcs.app.plan_flags import signing_key_of, web_options_of
    from gcs.mavlink.link import LinkError, parse_url
    from protocol.zenoh_session import ZenohConfigError, parse_endpoint

    for url in args.connect:
        try:
            parse_url(url)
        except LinkError as exc:
            raise UserError(f"--connect {exc}") from None
    if args.zenoh is not None:
        try:
            parse_endpoint(args.zenoh, what="--zenoh")
        except ZenohConfigError as exc:
            raise UserError(str(exc)) from None
    web, tiles = web_options_of(args)
    given = {"connect": list(args.connect), "zenoh": args.zenoh, "yes": bool(args.yes),
             "signing_key": signing_key_of(args), "web": web, "tiles": tiles,
             "figure_format": args.format, "figure_dpi": args.dpi}
    assert set(given) == resume_given_fields(), "a GIVEN option without its reader"
    return given


def resume_given_fields() -> set[str]:
    """The fields a resume may take from its command line (RunOptions' own list)."""
    return {f.name for f in dataclasses.fields(RunOptions)
            if f.metadata["resume"] in (Resume.GIVEN, Resume.KEPT_OR_GIVEN)}


def _resume(args: argparse.Namespace, defaults: dict[str, Any]) -> int:
    refuse_flags(args, defaults)
    options, saved = load_checked(Path(args.resume), given_options(args))
    execute_resume(options, saved)
    return EXIT_OK


def load_checked(run_dir: Path, given: dict[str, Any]) -> tuple[Any, Any]:
    """RUN_DIR read and checked (gcs.run.resume_checks), nothing written: the run's options
    and what it left; UserError (one line) for a folder that cannot be resumed."""
    from gcs.run.resume import load_saved, resume_options
    from planner.scenario import ScenarioError, load

    saved = load_saved(run_dir)
    try:
        scenario = load(saved.scenario_file)
    except ScenarioError as exc:
        raise UserError(f"--resume {run_dir}: {exc}") from None
    check_drops(saved, scenario)
    return resume_options(saved, scenario, given), saved


def check_drops(saved: Any, scenario: Any) -> None:
    """The drops the crashed run recorded pass the live rules; UserError (one line) if not."""
    from gcs.plan.air_plan import plan_air_layer
    from gcs.run.resume_checks import check_recorded_drops

    try:
        check_recorded_drops(saved.events, saved.report, scenario, plan_air_layer(scenario))
    except (ValueError, TypeError, KeyError) as exc:
        raise UserError(f"--resume {saved.run_dir}: {exc}") from None


def execute_resume(options: Any, saved: Any) -> Any:
    """Check the vehicles, then go on with the run; RunFailed if it fails (report written)."""
    from gcs.plan.air_plan import plan_air_layer
    from gcs.run.orchestrator import LiveRun
    from gcs.run.plan_report import new_report
    from gcs.run.resume import carried_report, check_vehicles

    check_vehicles(options, saved)
    plan = plan_air_layer(options.scenario)
    report = carried_report(saved, new_report(options, plan))
    LiveRun(options, plan, report, saved=saved).run()
    return report
