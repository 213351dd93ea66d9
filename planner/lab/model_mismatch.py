"""Model-mismatch study (docs/plume_study.md): the estimator's forward model x the truth's.

    python -m planner.lab.model_mismatch --out docs/plume_study/mismatch --seeds 5 \
        [--t-final S] [--particles N] [--only ESTIMATOR:TRUTH ...]

Base: configs/sarasota_chlorine.yaml (region, team, readings). The estimator's prior puts
the release at (-150, -100) at 500 g/s, wind from 240 degrees; every truth puts it 150 m away
at (-50, 11.8) at 300 g/s, same wind. Estimators: `paper` (the importance's plume shape,
kind plume in the responders' form, crosswind sigma 30 m, downwind 150 m) and `gaussian`
(the dispersion model, class D rural, the class estimated). Truths: `paper` (that shape),
`gaussian` (class D rural), `stability+1` (class E), `urban` (class D, urban sigmas) and
`field` (a CSV field written here by a separate numpy code path with Martin's (1976)
Pasquill-Gifford sigma fits, not Briggs', read back through planner.field).

Per cell: the adaptive run per seed (source error, rate ratio, wind error, true final loss),
prior-only (two-layer on the prior, deterministic) and oracle (two-layer on the truth) true
final losses; a field truth has no importance, so no losses. OUT/results.jsonl keeps every
run (rerunning resumes), OUT/table.md the medians and ranges, OUT/mismatch.png the figure.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

from planner.lab.figure_format import FigureFormat, add_figure_flags, figure_format_of

BASE = Path(__file__).resolve().parents[2] / "configs" / "sarasota_chlorine.yaml"
PRIOR_SOURCE = (-150.0, -100.0)
TRUE_SOURCE = (-50.0, 11.8)  # 150 m from the prior
PRIOR_RATE, TRUE_RATE = 500.0, 300.0
WIND = {"from_deg": 240.0, "speed_mps": 4.0}
ESTIMATORS = ("paper", "gaussian")
TRUTHS = ("paper", "gaussian", "stability+1", "urban", "field")

# Martin (1976) fits of the Pasquill-Gifford curves, class D: sigma_y = a x^0.894,
# sigma_z = c x^d + f, x in km (the form EPA screening codes use); x < 1 km and x > 1 km.
MARTIN_D = {"a": 68.0, "near": (33.2, 0.725, -1.7), "far": (44.5, 0.516, -13.0)}


def _paper_section(source: tuple[float, float], rate: float) -> dict[str, Any]:
    return {"kind": "plume", "sources": [{"position": list(source), "rate_g_s": rate}],
            "sigma_x": 30.0, "sigma_y": 150.0,
            "wind": {**WIND, "k": 0.1, "front_upwind_m": 10.0},
            "weights": {"plume": 1, "attraction": 0.25, "offset": 1}, "normalise_terms": True}


def _gaussian_section(source: tuple[float, float], rate: float, stability: str = "D",
                      terrain: str = "rural") -> dict[str, Any]:
    return {"kind": "gaussian_plume",
            "sources": [{"position": list(source), "rate_g_s": rate, "height_m": 1.0}],
            "wind": dict(WIND), "atmosphere": {"stability": stability, "terrain": terrain},
            "weights": {"plume": 1, "attraction": 0.25, "offset": 1}}


def martin_field_mg_m3(east: np.ndarray, north: np.ndarray, source: tuple[float, float],
                       rate_g_s: float, height_m: float) -> np.ndarray:
    """Ground-level mg/m3, class D, Martin's sigma fits: a code path of its own (numpy)."""
    a = math.radians(WIND["from_deg"])
    down = (-math.sin(a), -math.cos(a))
    ex, ey = east - source[0], north - source[1]
    x = down[0] * ex + down[1] * ey
    y = down[1] * ex - down[0] * ey
    xkm = np.maximum(x, 1e-6) / 1000.0
    sy = MARTIN_D["a"] * xkm**0.894
    c, d, f = MARTIN_D["near"]
    cf, df, ff = MARTIN_D["far"]
    sz = np.where(xkm < 1.0, c * xkm**d + f, cf * xkm**df + ff)
    sz = np.maximum(sz, 1e-3)
    u = max(WIND["speed_mps"], 1.0)
    conc = 1000.0 * rate_g_s / (np.pi * u * sy * sz) * np.exp(-0.5 * (y / sy) ** 2) * np.exp(
        -0.5 * (height_m / sz) ** 2)
    return np.where(x > 0.5, conc, 0.0)  # Martin's fits start at metres, not at the source


def write_field(path: Path, bounds: tuple[float, float, float, float], step: float = 5.0
                ) -> None:
    xs = np.arange(bounds[0], bounds[1] + 1e-9, step)
    ys = np.arange(bounds[2], bounds[3] + 1e-9, step)
    gx, gy = np.meshgrid(xs, ys)
    c = martin_field_mg_m3(gx.ravel(), gy.ravel(), TRUE_SOURCE, TRUE_RATE, 1.0)
    with path.open("w") as fh:
        fh.write("east_m,north_m,c_mg_m3\n")
        for e, n, v in zip(gx.ravel(), gy.ravel(), c, strict=True):
            fh.write(f"{e:.3f},{n:.3f},{v:.9g}\n")


def cell_scenario(estimator: str, truth: str, out: Path, seed: int, particles: int,
                  t_final: float | None):  # noqa: ANN201 (planner.scenario.Scenario)
    from planner import scenario as scenario_mod

    data = scenario_mod.read_mapping(BASE)
    data["importance"] = (_paper_section(PRIOR_SOURCE, PRIOR_RATE) if estimator == "paper"
                          else _gaussian_section(PRIOR_SOURCE, PRIOR_RATE))
    if truth == "paper":
        data["truth"] = _paper_section(TRUE_SOURCE, TRUE_RATE)
    elif truth == "gaussian":
        data["truth"] = _gaussian_section(TRUE_SOURCE, TRUE_RATE)
    elif truth == "stability+1":
        data["truth"] = _gaussian_section(TRUE_SOURCE, TRUE_RATE, "E")
    elif truth == "urban":
        data["truth"] = _gaussian_section(TRUE_SOURCE, TRUE_RATE, "D", "urban")
    else:
        path = out / "martin_field.csv"
        if not path.exists():
            b = data["region"]
            write_field(path, (b["xmin"], b["xmax"], b["ymin"], b["ymax"]))
        data["truth"] = {"field": str(path)}
    data["estimation"] = {**data.get("estimation", {}), "seed": seed, "particles": particles}
    if t_final is not None:
        data["control"] = {**data.get("control", {}), "t_final_s": t_final}
    return scenario_mod.from_dict(copy.deepcopy(data), f"{estimator}:{truth}")


def _true_final_loss(record, truth_phi) -> float:  # noqa: ANN001
    from planner.adaptive import true_loss_curve

    return float(true_loss_curve(record, truth_phi)[-1])


def run_cell(estimator: str, truth: str, out: Path, seed: int, particles: int,
             t_final: float | None) -> dict[str, Any]:
    from planner import importance as importance_mod
    from planner.adaptive import simulate_adaptive, with_truth_as_importance
    from planner.strategies import simulate

    sc = cell_scenario(estimator, truth, out, seed, particles, t_final)
    run = simulate_adaptive(sc)
    last = run.estimates[-1]
    row: dict[str, Any] = {"estimator": estimator, "truth": truth, "seed": seed,
                           "particles": particles, "t_final_s": sc.control.t_final_s,
                           "source_enu": last["source_enu"], "rate_g_s": last["rate_gps"],
                           "wind_from_deg": last["wind_from_deg"],
                           "stability": last.get("stability"),
                           "readings": last["readings"],
                           "share_above_threshold": last["share_above_threshold"]}
    row["source_error_m"] = math.dist(last["source_enu"], TRUE_SOURCE)
    row["rate_ratio"] = last["rate_gps"] / TRUE_RATE
    row["wind_error_deg"] = abs((last["wind_from_deg"] - WIND["from_deg"] + 180) % 360 - 180)
    if sc.truth_field is None:
        truth_phi = importance_mod.truth_from_scenario(sc)
        row["adaptive_loss"] = float(run.true_loss[-1])
        if seed == 0:  # prior-only and oracle are deterministic: once per cell
            row["prior_only_loss"] = _true_final_loss(simulate(sc, "two-layer"), truth_phi)
            row["oracle_loss"] = _true_final_loss(
                simulate(with_truth_as_importance(sc), "two-layer"), truth_phi)
    return row


def _done(path: Path) -> set[tuple[str, str, int]]:
    if not path.exists():
        return set()
    return {(r["estimator"], r["truth"], r["seed"]) for r in map(json.loads, path.open())}


def _rows(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.open()] if path.exists() else []


def _med(values: list[float], digits: int = 2, pct: bool = False) -> str:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return "n/a"
    k = 100.0 if pct else 1.0
    med = statistics.median(vals) * k
    if len(vals) == 1:
        return f"{med:.{digits}f}"
    return f"{med:.{digits}f} ({min(vals) * k:.{digits}f}-{max(vals) * k:.{digits}f})"


def table(rows: list[dict[str, Any]]) -> str:
    lines = ["| estimator | truth | seeds | source error m | rate ratio | wind error deg | "
             "classes | true final loss %: adaptive | prior-only | oracle |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for est in ESTIMATORS:
        for tr in TRUTHS:
            cell = [r for r in rows if r["estimator"] == est and r["truth"] == tr]
            if not cell:
                continue
            classes = ",".join(sorted({r["stability"] for r in cell if r.get("stability")}))
            lines.append(
                f"| {est} | {tr} | {len(cell)} | "
                f"{_med([r['source_error_m'] for r in cell], 1)} | "
                f"{_med([r['rate_ratio'] for r in cell])} | "
                f"{_med([r['wind_error_deg'] for r in cell], 1)} | {classes or '-'} | "
                f"{_med([r.get('adaptive_loss') for r in cell], 1, True)} | "
                f"{_med([r.get('prior_only_loss') for r in cell], 1, True)} | "
                f"{_med([r.get('oracle_loss') for r in cell], 1, True)} |")
    return "\n".join(lines) + "\n"


def figure(rows: list[dict[str, Any]], path: Path, form: FigureFormat | None = None) -> Path:
    from planner.lab.plotting import plt, save  # headless, the figures' one face

    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    width = 0.38
    xs = np.arange(len(TRUTHS))
    for k, est in enumerate(ESTIMATORS):
        for ax, key, label in ((axes[0], "source_error_m", "source error (m)"),
                               (axes[1], "rate_ratio", "rate ratio (estimate / truth)")):
            meds, lo, hi = [], [], []
            for tr in TRUTHS:
                v = [r[key] for r in rows if r["estimator"] == est and r["truth"] == tr]
                m = statistics.median(v) if v else np.nan
                meds.append(m)
                lo.append(m - min(v) if v else 0)
                hi.append(max(v) - m if v else 0)
            ax.bar(xs + (k - 0.5) * width, meds, width, yerr=[lo, hi], capsize=3,
                   label=f"{est} estimator")
            ax.set_ylabel(label)
        loss = []
        for tr in TRUTHS:
            v = [r.get("adaptive_loss") for r in rows if r["estimator"] == est
                 and r["truth"] == tr and r.get("adaptive_loss") is not None]
            loss.append(100 * statistics.median(v) if v else np.nan)
        axes[2].bar(xs + (k - 0.5) * width, loss, width, label=f"{est}: adaptive")
        for key, marker in (("prior_only_loss", "v"), ("oracle_loss", "^")):
            v = [100 * next((r[key] for r in rows if r["estimator"] == est
                             and r["truth"] == tr and key in r), np.nan) for tr in TRUTHS]
            axes[2].plot(xs + (k - 0.5) * width, v, marker, color="k", ms=6,
                         label=f"{key.split('_')[0]}-only" if key == "prior_only_loss"
                         and k == 0 else ("oracle" if k == 0 and key == "oracle_loss"
                                          else None))
    axes[1].axhline(1.0, color="grey", lw=0.8)
    axes[2].set_ylabel("true final loss (% of t = 0)")
    for ax in axes:
        ax.set_xticks(xs, TRUTHS, rotation=20)
        ax.set_xlabel("truth")
    axes[0].legend(fontsize=8)
    axes[2].legend(fontsize=7)
    fig.suptitle("Estimator model x truth model: source 150 m from the prior, rate x0.6")
    fig.tight_layout()
    return save(fig, path, form)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m planner.lab.model_mismatch")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--particles", type=int, default=300)
    ap.add_argument("--t-final", type=float, default=None)
    ap.add_argument("--only", action="append", default=[],
                    help="ESTIMATOR:TRUTH cells to run (default: all)")
    ap.add_argument("--report", action="store_true", help="write the table and figure only")
    add_figure_flags(ap)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    results = args.out / "results.jsonl"
    cells = [(e, t) for e in ESTIMATORS for t in TRUTHS]
    if args.only:
        cells = [tuple(c.split(":", 1)) for c in args.only]
    if not args.report:
        done = _done(results)
        for seed in range(args.seeds):
            for est, tr in cells:
                if (est, tr, seed) in done:
                    continue
                row = run_cell(est, tr, args.out, seed, args.particles, args.t_final)
                with results.open("a") as fh:
                    fh.write(json.dumps(row) + "\n")
                print(json.dumps(row), flush=True)
    rows = _rows(results)
    (args.out / "table.md").write_text(table(rows))
    figure(rows, args.out / "mismatch.png", figure_format_of(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
