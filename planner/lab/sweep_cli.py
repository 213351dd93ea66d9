"""`planner sweep`: sensitivity sweeps from the command line.

    planner sweep --scenario FILE --vary PARAM=VALUES [--vary ...] [--strategy S ...]
                  [--out DIR] [--workers N] [--dask ADDRESS] [--resume] [--t-final S]

Writes DIR/results.jsonl and DIR/results.csv as runs finish, then DIR/summary.md and one
DIR/sweep_<param>.png per varied parameter. Exit 0 when every run succeeded, 1 when some
run failed (its row says why), 2 on a user error, 130 when interrupted (rerun with
--resume to finish).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from planner.lab import sweep
from planner.lab.figure_format import add_figure_flags, figure_format_of
from planner.scenario import Scenario, ScenarioError, load


def add_sweep_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the `sweep` subcommand on a parent parser's subparsers."""
    p = subparsers.add_parser(
        "sweep",
        help="sensitivity sweep over scenario parameters",
        description="Run a grid of scenario variations x strategies; results are written "
        "as runs finish.",
    )
    add_sweep_arguments(p)
    p.set_defaults(func=run_sweep)
    return p


def add_sweep_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, metavar="FILE", help="base scenario (YAML/JSON)")
    p.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="PARAM=VALUES",
        help=f"a varied parameter ({', '.join(sweep.PARAMETERS)}); several make a grid",
    )
    p.add_argument(
        "--strategy",
        action="append",
        choices=sweep.ALL_STRATEGIES,
        help="strategy to run (repeatable; default: the paper's three; adaptive and oracle "
        "for the plume study)",
    )
    p.add_argument("--out", metavar="DIR", help="output folder (default runs/sweep-<scenario>)")
    p.add_argument(
        "--workers", type=int, default=None, metavar="N", help="local worker processes"
    )
    p.add_argument("--dask", metavar="ADDRESS", help="run on this Dask scheduler instead")
    p.add_argument("--resume", action="store_true", help="skip runs already in --out")
    p.add_argument(
        "--t-final", type=float, default=None, metavar="S", help="override control.t_final_s"
    )
    p.add_argument("--no-figures", action="store_true", help="skip the summary figures")
    add_figure_flags(p)


def _error(message: str) -> int:
    print(f"planner sweep: {message}", file=sys.stderr)
    return 2


def run_sweep(args: argparse.Namespace) -> int:
    """Run the sweep described by parsed arguments; returns the exit code."""
    try:
        base = _load_base(args.scenario)
        axes = sweep.parse_axes(args.vary)
        strategies = args.strategy or list(sweep.STRATEGIES)
        specs = sweep.plan_runs(axes, list(dict.fromkeys(strategies)), args.t_final)
        if args.workers is not None and args.workers < 1:
            raise sweep.SweepError(f"--workers {args.workers}: must be at least 1")
        if args.t_final is not None and not args.t_final > 0:
            raise sweep.SweepError(f"--t-final {args.t_final}: must be > 0")
        sweep.validate_runs(base, specs)
        out = Path(args.out) if args.out else Path("runs") / f"sweep-{Path(args.scenario).stem}"
        names = [a.name for a in axes]
    except (ScenarioError, sweep.SweepError) as exc:
        return _error(str(exc))
    # The cluster first: a sweep that cannot start leaves --out as it was.
    client = None
    try:
        if args.dask:
            client = sweep.connect_dask(args.dask)
        store = sweep.ResultStore(out, names, resume=args.resume)
    except sweep.SweepError as exc:
        if client is not None:
            client.close()
        return _error(str(exc))
    try:
        return _run_and_summarise(args, base, axes, specs, strategies, store, client)
    finally:
        if client is not None:
            client.close()


def _run_and_summarise(
    args: argparse.Namespace,
    base: Scenario,
    axes: list[sweep.Axis],
    specs: list[sweep.RunSpec],
    strategies: list[str],
    store: sweep.ResultStore,
    client: Any,
) -> int:
    """Run what `store` lacks (on `client` when given), then write summary and figures."""
    out, names = store.out_dir, [a.name for a in axes]

    done = store.done_keys
    todo = [s for s in specs if s.key not in done]
    skipped = len(specs) - len(todo)
    where = f"Dask at {args.dask}" if args.dask else f"{_workers(args, len(todo))} local worker(s)"
    print(
        f"sweep: {len(specs)} runs ({len(axes)} parameter(s) x {len(strategies)} "
        f"strateg{'y' if len(strategies) == 1 else 'ies'}), {skipped} already done, "
        f"{len(todo)} to run on {where}; results in {out}",
        file=sys.stderr,
    )
    base_json = base.model_dump(mode="json")
    failed = 0
    bar = _Progress(len(todo))
    try:

        def on_result(row: dict) -> None:
            nonlocal failed
            store.add(row)
            if row.get("error"):
                failed += 1
                bar.console_print(f"sweep: run {row['key']} failed: {row['error']}")
            bar.advance()

        if todo and client is not None:
            bar.start()
            sweep.run_dask(base_json, todo, on_result, client)
        elif todo:
            workers = _workers(args, len(todo))
            sweep.run_local(base_json, todo, on_result, workers, on_start=bar.start)
    except sweep.SweepError as exc:
        return _error(str(exc))
    except KeyboardInterrupt:
        bar.stop()
        print(
            f"sweep: interrupted; {len(store.rows)} of {len(specs)} runs kept in "
            f"{store.jsonl}; rerun with --resume to finish",
            file=sys.stderr,
        )
        return 130
    finally:
        bar.stop()

    # Summaries cover this sweep's runs (a resumed folder may hold rows of other grids).
    wanted = {s.key for s in specs}
    rows = [r for r in store.rows if r["key"] in wanted]
    (out / "summary.md").write_text(sweep.markdown_table(rows, names), encoding="utf-8")
    written = [out / "results.csv", out / "results.jsonl", out / "summary.md"]
    if not args.no_figures and axes:
        from planner.lab import figures

        written += figures.write_sweep_figures(rows, axes, out, form=figure_format_of(args))
    for path in written:
        print(path)
    if failed:
        print(f"sweep: {failed} run(s) failed; see the error column", file=sys.stderr)
        return 1
    return 0


def _load_base(path: str):  # -> Scenario
    """A scenario file, or a paper-format experiments file holding exactly one experiment."""
    from planner.lab import paper_format
    from planner.scenario import read_mapping

    data = read_mapping(path)
    if not paper_format.is_paper_format(data):
        return load(path)
    experiments = paper_format.from_data(data, path)
    if len(experiments) != 1:
        names = ", ".join(e.name for e in experiments)
        raise sweep.SweepError(
            f"--scenario {path}: holds {len(experiments)} experiments ({names}); a sweep "
            "varies one: keep one experiment in the file"
        )
    return experiments[0].scenario


def _workers(args: argparse.Namespace, n_runs: int) -> int:
    wanted = args.workers if args.workers is not None else (os.cpu_count() or 1)
    return max(1, min(wanted, n_runs))


class _Progress:
    """A rich progress bar on stderr, started on demand (after the workers are forked)."""

    def __init__(self, total: int) -> None:
        self.total = total
        self._bar = None
        self._task = None

    def start(self) -> None:
        if self._bar is not None:
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

        self._bar = Progress(
            "[progress.description]{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=Console(stderr=True),
        )
        self._bar.start()
        self._task = self._bar.add_task("sweep", total=self.total)

    def advance(self) -> None:
        self.start()
        self._bar.advance(self._task)

    def console_print(self, message: str) -> None:
        if self._bar is not None:
            self._bar.console.print(message, markup=False, highlight=False)
        else:
            print(message, file=sys.stderr)

    def stop(self) -> None:
        if self._bar is not None:
            self._bar.stop()


def main(argv: list[str] | None = None) -> int:
    """Standalone entry (`python -m planner.lab.sweep_cli ...`), same flags as `planner sweep`."""
    parser = argparse.ArgumentParser(prog="planner sweep")
    add_sweep_arguments(parser)
    return run_sweep(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
