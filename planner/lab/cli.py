"""Command line of the planner: `planner simulate` and `planner compare`.

    planner simulate --scenario FILE --strategy ground-only|standard|two-layer [--json]
                     [--out DIR] [--geo-axes] [--geojson FILE] [--kml FILE] [--adaptive]
    planner compare  --scenario FILE [--json] [--out DIR] [--geo-axes]
    planner sweep    ... (planner.lab.sweep_cli)

FILE is a scenario (YAML/JSON, planner.scenario) or the paper's JSON experiment format
(planner.lab.paper_format), in which case every experiment in it is run. Exit 0 on success, 2 on
a user error (one line on stderr), 1 when a run fails.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

from planner.lab import paper_format
from planner.lab.figure_format import FigureFormat, add_figure_flags, figure_format_of
from planner.lab.sweep_cli import add_sweep_parser
from planner.scenario import Scenario, ScenarioError, from_dict, read_mapping

STRATEGIES = ("ground-only", "standard", "two-layer")  # planner.strategies.STRATEGIES
EXIT_USAGE = 2
EXIT_FAILED = 1


class UsageError(Exception):
    """A bad command line; the message is one line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, not argparse's usage block
        raise UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="planner", description="Offline two-layer Voronoi coverage planning.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    common = _Parser(add_help=False)
    common.add_argument("--scenario", required=True, metavar="FILE",
                        help="scenario YAML/JSON, or a paper-format experiments JSON")
    common.add_argument("--json", action="store_true", help="print the JSON summary only")
    common.add_argument("--out", metavar="DIR", type=Path,
                        help="write CSV curves and summary.json (and figures) into DIR")
    common.add_argument("--count-drones-as-sensors", action="store_true",
                        help="two-layer: drones count as sensors before the drop (the loss "
                             "is H of drones and ground agents together)")
    common.add_argument("--no-figures", action="store_true",
                        help="with --out: write the CSV and JSON only, no figures")
    common.add_argument("--geo-axes", action="store_true",
                        help="with --out: map figures in latitude/longitude, not ENU metres")
    add_figure_flags(common)
    sim = sub.add_parser("simulate", parents=[common], help="simulate one strategy")
    sim.add_argument("--strategy", required=True, choices=STRATEGIES)
    sim.add_argument("--geojson", metavar="FILE", type=Path,
                     help="write the run as a GeoJSON FeatureCollection (planner.geo_export)")
    sim.add_argument("--kml", metavar="FILE", type=Path, help="write the run as KML")
    sim.add_argument("--adaptive", action="store_true",
                     help="two-layer: estimate the plume from simulated readings of the "
                          "scenario's truth and cover the estimate (planner.adaptive)")
    sub.add_parser("compare", parents=[common], help="simulate all three strategies")
    add_sweep_parser(sub)
    return p


def load_experiments(path: str) -> list[tuple[str, Scenario]]:
    """(name, scenario) of every experiment in FILE; ScenarioError names file and field."""
    data = read_mapping(path)
    if paper_format.is_paper_format(data):
        return [(e.name, e.scenario) for e in paper_format.from_data(data, path)]
    scenario = from_dict(data, path)
    return [(scenario.incident, scenario)]


def _check_out_dir(out: Path | None) -> None:
    if out is not None and out.exists() and not out.is_dir():
        raise UsageError(f"planner: --out {out}: exists and is not a directory")


def _write_figures(records: list[Any], scenario: Scenario, out_dir: Path,
                   geo_axes: bool = False, form: FigureFormat | None = None) -> None:
    """Figures hook: when `planner.lab.figures` is installed, its writers put PNGs into --out
    (`write_run_figures(record, scenario, dir)` for one strategy,
    `write_comparison_figures(records, scenario, dir)` for a comparison)."""
    if importlib.util.find_spec("planner.lab.figures") is None:
        return
    figures = importlib.import_module("planner.lab.figures")
    if len(records) == 1:
        figures.write_run_figures(records[0], scenario, out_dir, geo_axes=geo_axes, form=form)
    else:
        figures.write_comparison_figures(records, scenario, out_dir, geo_axes=geo_axes,
                                         form=form)


def _write_out(out_dir: Path, records: list[Any], payload: dict[str, Any],
               scenario: Scenario, figures: bool, geo_axes: bool = False,
               form: FigureFormat | None = None) -> None:
    from planner.lab.summary import write_curves_csv

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        for r in records:
            write_curves_csv(r, out_dir / f"{r.strategy}.csv")
        (out_dir / "summary.json").write_text(json.dumps(payload, indent=2) + "\n",
                                              encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"planner: --out {out_dir}: cannot write: {exc.strerror}") from None
    if figures:
        _write_figures(records, scenario, out_dir, geo_axes, form)


def _geo_path(path: Path, name: str, several: bool) -> Path:
    """FILE itself for one experiment; FILE's stem plus the experiment's name for several."""
    return path.with_name(f"{path.stem}-{name}{path.suffix}") if several else path


def _check_geo_outputs(args: argparse.Namespace) -> None:
    for flag in ("geojson", "kml"):
        path = getattr(args, flag, None)
        if path is not None and path.is_dir():
            raise UsageError(f"planner: --{flag} {path}: is a directory")


def _write_geo(args: argparse.Namespace, record: Any, scenario: Scenario, name: str,
               several: bool) -> None:
    from planner import geo_export

    targets = [(f, getattr(args, f, None)) for f in ("geojson", "kml")]
    if all(path is None for _, path in targets):
        return
    fc = geo_export.record_collection(record, scenario)
    for flag, path in targets:
        if path is None:
            continue
        writer = geo_export.write_geojson if flag == "geojson" else geo_export.write_kml
        try:
            writer(_geo_path(path, name, several), fc)
        except OSError as exc:
            raise UsageError(f"planner: --{flag} {path}: cannot write: {exc.strerror}") from None


def _fmt(x: float | None, unit: str = "", scale: float = 1.0, digits: int = 1) -> str:
    return "never" if x is None else f"{x * scale:.{digits}f}{unit}"


def _print_table(title: str, summaries: list[dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column("metric")
    for s in summaries:
        table.add_column(s["strategy"], justify="right")

    def row(label: str, cells: list[str]) -> None:
        table.add_row(label, *cells)

    row("drop time", [_fmt(s["drop_time_s"], " s", digits=2) if s["drop_time_s"] is not None
                      else "-" for s in summaries])
    row("time to 50 % loss", [_fmt(s["time_to_loss_s"]["0.5"], " s", digits=2)
                              for s in summaries])
    row("time to 18.5 % loss", [_fmt(s["time_to_loss_s"]["0.185"], " s", digits=2)
                                for s in summaries])
    row("final loss", [_fmt(s["final_loss"], " %", 100.0, 2) for s in summaries])
    row("max speed used", [
        _fmt(max((v for v in s["max_speed_mps"].values() if v is not None), default=None),
             " m/s", digits=2) for s in summaries])
    row("trapping events", [str(s["trapping_events"]) for s in summaries])
    row("wall time", [_fmt(s["wall_time_s"], " s", digits=3) for s in summaries])
    Console().print(table)


def _print_estimate(run: Any) -> None:
    """The estimate as the console shows it: source, error ellipse, readings above."""
    if not run.estimates:
        return
    e = run.estimates[-1]
    major, minor, bearing = e["ellipse_2sigma_m"]
    x, y = e["source_enu"]
    print(f"estimate: source ({x:.1f}, {y:.1f}) m, 2-sigma ellipse {major:.1f} x {minor:.1f} m "
          f"along {bearing:.0f} deg, wind from {e['wind_from_deg']:.0f} deg, "
          f"{100 * e['share_above_threshold']:.0f} % of {e['readings']} readings above the "
          + (f"threshold; error {e['source_error_m']:.1f} m, {e['wind_error_deg']:.1f} deg; "
             if "source_error_m" in e else "threshold; ")
          + f"{len(run.retargets)} re-target(s)")


def _run(args: argparse.Namespace) -> int:
    experiments = load_experiments(args.scenario)
    _check_out_dir(args.out)
    _check_geo_outputs(args)
    if args.command == "simulate" and args.adaptive and args.strategy != "two-layer":
        raise UsageError("planner simulate: --adaptive needs --strategy two-layer")
    from planner.jit import notify_first_compile  # numba, past the checks of what was typed

    with notify_first_compile(_say_compiling):
        return _simulate(args, experiments)


def _simulate(args: argparse.Namespace, experiments: list[tuple[str, Scenario]]) -> int:
    from planner.adaptive import simulate_adaptive, true_loss_curve, truth_metrics
    from planner.geo_export import geo_summary
    from planner.importance import truth_from_scenario
    from planner.lab.summary import details, summarise
    from planner.strategies import StrategyError, simulate

    strategies = [args.strategy] if args.command == "simulate" else list(STRATEGIES)
    adaptive = args.command == "simulate" and args.adaptive
    results: dict[str, Any] = {}
    for name, scenario in experiments:
        runs = []
        try:
            if adaptive:
                runs = [simulate_adaptive(scenario)]
                records = [runs[0].record]
            else:
                records = [simulate(scenario, s, drones_sense=args.count_drones_as_sensors)
                           for s in strategies]
        except StrategyError as exc:  # a scenario the chosen strategy cannot run
            raise UsageError(f"{args.scenario} ({name}): {exc}") from None
        # The contract keys first, then where the drops and the agents ended up.
        summaries = [{**summarise(r), **geo_summary(r, scenario)} for r in records]
        # A field-file truth has no importance: no true loss ("truth": null).
        truth_phi = truth_from_scenario(scenario) if scenario.truth_field is None else None
        for summary, record in zip(summaries, records, strict=True):
            if truth_phi is None:
                summary["truth"] = None
                continue
            true_loss = runs[0].true_loss if runs else true_loss_curve(record, truth_phi)
            summary["truth"] = truth_metrics(record.t, true_loss)
        if runs:
            last = runs[0].estimates[-1] if runs[0].estimates else {}
            summaries[0]["estimate"] = {
                "source_enu": last.get("source_enu"),
                "rate_g_s": last.get("rate_g_s"),
                "wind_from_deg": last.get("wind_from_deg"),
                "stability": last.get("stability"),
                "model": last.get("model"),
                "ellipse_2sigma_m": last.get("ellipse_2sigma_m"),
                "source_error_m": last.get("source_error_m"),
                "rate_ratio": last.get("rate_ratio"),
                "wind_error_deg": last.get("wind_error_deg"),
                "retargets": len(runs[0].retargets)}
        payload: Any = summaries[0] if args.command == "simulate" else {"strategies": summaries}
        results[name] = payload
        if args.out is not None:
            out_dir = args.out if len(experiments) == 1 else args.out / name
            full = [{**s, **details(r)} for s, r in zip(summaries, records, strict=True)]
            _write_out(out_dir, records,
                       full[0] if args.command == "simulate" else {"strategies": full},
                       scenario, figures=not args.no_figures, geo_axes=args.geo_axes,
                       form=figure_format_of(args))
        if args.command == "simulate":
            _write_geo(args, records[0], scenario, name, several=len(experiments) > 1)
        if not args.json:
            _print_table(f"{scenario.name} ({name})", summaries)
            from planner.importance import describe_shares, from_scenario

            print(describe_shares(from_scenario(scenario)))
            for r in runs:
                _print_estimate(r)
    if args.json:
        single = len(results) == 1
        print(json.dumps(next(iter(results.values())) if single else {"experiments": results},
                         indent=2))
    return 0


def _say_compiling() -> None:
    from planner.jit import COMPILING_NOTICE

    print(COMPILING_NOTICE, file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    try:
        args = _parser().parse_args(argv)
        if args.command == "sweep":
            from planner.jit import notify_first_compile

            with notify_first_compile(_say_compiling):
                return int(args.func(args))
        return _run(args)
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_USAGE
    except ScenarioError as exc:
        print(f"planner: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("planner: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a failed run is one line too; PLANNER_DEBUG=1 shows where
        if os.environ.get("PLANNER_DEBUG"):
            raise
        print(f"planner: run failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
