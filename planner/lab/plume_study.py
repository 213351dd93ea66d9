"""The plume study (docs/plume_study.md): prior-only vs adaptive vs oracle over prior errors.

    python -m planner.lab.plume_study --scenario configs/plume_study.yaml --seeds 5 \
        --out docs/plume_study/dominant [--workers 2] [--group source ...] [--t-final S]

Runs `planner sweep` (planner.lab.sweep_cli) once per group of prior errors: prior-only
(`two-layer`) and `oracle` once per point (both deterministic), `adaptive` once per seed
(`estimation.seed`: the filter's draws and the simulated readings' noise). Every result is
kept in OUT/<group>/results.jsonl (rerunning resumes). Then OUT/table.md gives, per point and
strategy, the median over seeds and the range of the true final loss, the true loss averaged
over the run, the time to 18.5 % of the true loss and the estimate's errors, and
OUT/study.png draws the first two; OUT/estimate_over_time.png the estimate's errors over
time at the combined point (100 m, 30 degrees), one line per seed.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path
from typing import Any

from planner.lab import sweep_cli
from planner.lab.figure_format import FigureFormat, add_figure_flags, figure_format_of

# (group, the sweep's --vary arguments): the ranges, source 0-200 m, wind 0-60 deg,
# rate x0.2-x5, and one combined point.
GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("source", ("prior.source_off_m=0,50,100,200",)),
    ("wind", ("prior.wind_off_deg=15,30,60",)),
    ("rate", ("prior.rate_factor=0.2,0.5,2,5",)),
    ("both", ("prior.source_off_m=100", "prior.wind_off_deg=30")),
)
STRATEGY_ORDER = ("two-layer", "adaptive", "oracle")
LABELS = {"two-layer": "prior-only", "adaptive": "adaptive", "oracle": "oracle"}


def run_group(scenario: str, out: Path, vary: tuple[str, ...], seeds: int,
              workers: int, t_final: float | None = None) -> int:
    common = ["--scenario", scenario, "--no-figures", "--resume", "--workers", str(workers),
              "--out", str(out)]
    if t_final is not None:
        common += ["--t-final", str(t_final)]
    for v in vary:
        common += ["--vary", v]
    code = sweep_cli.main([*common, "--strategy", "two-layer", "--strategy", "oracle"])
    if code:
        return code
    return sweep_cli.main([*common, "--strategy", "adaptive",
                           "--vary", f"estimation.seed=0:{seeds - 1}"])


def point_label(row: dict[str, Any]) -> str:
    parts = []
    if row.get("prior.source_off_m") not in (None, "", "0"):
        parts.append(f"source {row['prior.source_off_m']} m")
    if row.get("prior.wind_off_deg") not in (None, ""):
        parts.append(f"wind {row['prior.wind_off_deg']} deg")
    if row.get("prior.rate_factor") not in (None, ""):
        parts.append(f"rate x{row['prior.rate_factor']}")
    return ", ".join(parts) or "none (prior = truth)"


def load_rows(out: Path) -> list[dict[str, Any]]:
    rows = []
    for group, _ in GROUPS:
        path = out / group / "results.jsonl"
        if path.exists():
            rows += [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()
                     if line.strip()]
    return rows


def aggregate(rows: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, list[float]]]]:
    """point label -> strategy -> metric -> the values over seeds (failed runs left out)."""
    table: dict[str, dict[str, dict[str, list[float]]]] = {}
    for r in rows:
        if r.get("error"):
            continue
        label = point_label(r)
        per = table.setdefault(label, {}).setdefault(r["strategy"], {})
        for m in ("true_final_loss", "true_mean_loss", "true_time_to_18_5_s",
                  "source_error_m", "wind_error_deg"):
            v = r.get(m)
            if v is not None and math.isfinite(float(v)):
                per.setdefault(m, []).append(float(v))
    return table


def _cell(values: list[float] | None, scale: float = 1.0, digits: int = 2) -> str:
    if not values:
        return "-"
    med = statistics.median(values) * scale
    if len(values) == 1:
        return f"{med:.{digits}f}"
    return f"{med:.{digits}f} ({min(values) * scale:.{digits}f}-{max(values) * scale:.{digits}f})"


def markdown(table: dict[str, dict[str, dict[str, list[float]]]]) -> str:
    head = ["prior error", "final true loss %: prior-only / adaptive (range) / oracle",
            "mean true loss %: prior-only / adaptive (range) / oracle",
            "time to 18.5 % s: prior-only / adaptive / oracle",
            "adaptive better than prior-only (final)", "estimate: source m, wind deg"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, per in table.items():
        po, ad, orc = (per.get(s, {}) for s in STRATEGY_ORDER)
        wins = "-"
        if po.get("true_final_loss") and ad.get("true_final_loss"):
            ref = po["true_final_loss"][0]
            wins = f"{sum(v < ref for v in ad['true_final_loss'])} of {len(ad['true_final_loss'])}"
        cells = [
            " / ".join([_cell(po.get("true_final_loss"), 100),
                        _cell(ad.get("true_final_loss"), 100),
                        _cell(orc.get("true_final_loss"), 100)]),
            " / ".join([_cell(po.get("true_mean_loss"), 100),
                        _cell(ad.get("true_mean_loss"), 100),
                        _cell(orc.get("true_mean_loss"), 100)]),
            " / ".join(_cell(x.get("true_time_to_18_5_s"), 1, 1).split(" ")[0]
                       for x in (po, ad, orc)),
            wins,
            f"{_cell(ad.get('source_error_m'), 1, 0)}, {_cell(ad.get('wind_error_deg'), 1, 0)}",
        ]
        lines.append("| " + " | ".join([label, *cells]) + " |")
    return "\n".join(lines) + "\n"


def figure(table: dict[str, dict[str, dict[str, list[float]]]], path: Path, title: str,
           form: FigureFormat | None = None) -> Path:
    import numpy as np

    from planner.lab.plotting import plt, save  # headless, the figures' one face

    labels = list(table)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), sharey=False)
    colours = {"two-layer": "#888888", "adaptive": "#d62728", "oracle": "#1f77b4"}
    x = np.arange(len(labels))
    for ax, metric, name in zip(axes, ("true_final_loss", "true_mean_loss"),
                                ("final loss on the truth, %", "loss on the truth averaged "
                                 "over the run, %"), strict=True):
        for k, s in enumerate(STRATEGY_ORDER):
            vals = [table[lb].get(s, {}).get(metric) or [math.nan] for lb in labels]
            med = np.array([statistics.median(v) for v in vals]) * 100
            lo = med - np.array([min(v) for v in vals]) * 100
            hi = np.array([max(v) for v in vals]) * 100 - med
            ax.bar(x + (k - 1) * 0.27, med, 0.27, color=colours[s], label=LABELS[s],
                   yerr=[lo, hi] if s == "adaptive" else None, capsize=2)
        ax.set_xticks(x, labels, rotation=35, ha="right", fontsize=8)
        ax.set_ylabel(name)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title + " (adaptive: median of the seeds, bars span min-max)", fontsize=10)
    fig.tight_layout()
    return save(fig, path, form)


def error_figure(scenario_path: str, path: Path, seeds: int, t_final: float | None,
                 assignment: dict[str, float], form: FigureFormat | None = None) -> Path:
    """The estimate's source and wind errors over time at one prior error, one line per seed
    (the sweep rows keep only the final errors)."""
    from planner import adaptive
    from planner import scenario as scenario_mod
    from planner.lab import sweep
    from planner.lab.plotting import plt, save  # headless, the figures' one face

    base = scenario_mod.load(scenario_path)
    fig, (ax_s, ax_w) = plt.subplots(1, 2, figsize=(11, 3.8))
    for seed in range(seeds):
        varied = sweep.vary_scenario(base, {**assignment, "estimation.seed": seed}, t_final)
        run = adaptive.simulate_adaptive(varied)
        t = [e["t"] for e in run.estimates]
        ax_s.plot(t, [e["source_error_m"] for e in run.estimates], lw=1, label=f"seed {seed}")
        ax_w.plot(t, [e["wind_error_deg"] for e in run.estimates], lw=1)
        if run.record.drop_time_s is not None:
            ax_s.axvline(run.record.drop_time_s, color="#bbbbbb", lw=0.6)
    ax_s.set_ylabel("source position error, m")
    ax_w.set_ylabel("wind direction error, deg")
    for ax in (ax_s, ax_w):
        ax.set_xlabel("t, s")
        ax.grid(alpha=0.3)
    ax_s.legend(fontsize=7)
    label = ", ".join(f"{k.split('.')[1]} {v:g}" for k, v in assignment.items())
    fig.suptitle(f"the estimate over time, prior error {label} (grey: drops)", fontsize=10)
    fig.tight_layout()
    return save(fig, path, form)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m planner.lab.plume_study")
    p.add_argument("--scenario", required=True, metavar="FILE")
    p.add_argument("--out", required=True, metavar="DIR", type=Path)
    p.add_argument("--seeds", type=int, default=5, help="adaptive runs per point (default 5)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--title", default="")
    p.add_argument("--group", action="append", choices=[g for g, _ in GROUPS],
                   help="run only these groups of prior errors (default: all)")
    p.add_argument("--t-final", type=float, default=None, metavar="S",
                   help="override control.t_final_s")
    add_figure_flags(p)
    args = p.parse_args(argv)
    if args.seeds < 1:
        print("plume_study: --seeds must be at least 1", file=sys.stderr)
        return 2
    for group, vary in GROUPS:
        if args.group and group not in args.group:
            continue
        code = run_group(args.scenario, args.out / group, vary, args.seeds, args.workers,
                         args.t_final)
        if code:
            return code
    table = aggregate(load_rows(args.out))
    (args.out / "table.md").write_text(markdown(table), encoding="utf-8")
    form = figure_format_of(args)
    written = [args.out / "table.md",
               figure(table, args.out / "study.png", args.title or Path(args.scenario).stem,
                      form)]
    if not args.group or "both" in args.group:
        written.append(error_figure(args.scenario, args.out / "estimate_over_time.png",
                                    args.seeds, args.t_final,
                                    {"prior.source_off_m": 100.0, "prior.wind_off_deg": 30.0},
                                    form))
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
