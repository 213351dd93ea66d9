"""`planner simulate` and `planner compare` through a real subprocess."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.support.incidents import APPENDIX

ROOT = Path(__file__).resolve().parents[1]
SARASOTA = ROOT / "configs" / "sarasota.yaml"
CONTRACT_KEYS = {"strategy", "drop_time_s", "time_to_loss_s", "final_loss", "max_speed_mps",
                 "trapping_events", "wall_time_s", "truth"}
GEO_KEYS = {"drop_points", "final_positions"}  # added by the geo-export issue

SMALL = {
    "name": "small", "incident": "small",
    "origin": {"lat": 27.0, "lon": -82.0},
    "region": {"xmin": -60, "xmax": 60, "ymin": -40, "ymax": 40},
    "importance": {"kind": "gaussian", "spill": [30, 5], "sigma_x": 8, "sigma_y": 12},
    "control": {"t_final_s": 40},
    "staging": [-55, -35],
    "agents": [
        {"id": "d1", "type": "drone", "speed_mps": 8},
        {"id": "g1", "type": "ground_robot", "speed_mps": 1.0},
        {"id": "g2", "type": "ground_robot", "speed_mps": 1.0},
    ],
}


def planner(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "planner.lab.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)


def write_yaml(path: Path, data: object) -> Path:
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def check_contract(obj: dict, strategy: str, agents: set[str]) -> None:
    assert set(obj) == CONTRACT_KEYS | GEO_KEYS
    assert set(obj["final_positions"]) <= agents
    for where in [*obj["final_positions"].values(), *obj["drop_points"].values()]:
        assert {"enu", "lat", "lon"} <= where.keys()
    assert obj["strategy"] == strategy
    assert obj["drop_time_s"] is None or isinstance(obj["drop_time_s"], float)
    assert set(obj["time_to_loss_s"]) == {"0.5", "0.185"}
    for v in obj["time_to_loss_s"].values():
        assert v is None or isinstance(v, float)
    assert isinstance(obj["final_loss"], float) and 0 < obj["final_loss"] < 1
    # without a truth section the truth is the importance: the same figures
    assert obj["truth"]["final_loss"] == pytest.approx(obj["final_loss"], rel=1e-9)
    assert set(obj["truth"]["time_to_loss_s"]) == {"0.5", "0.185"}
    assert set(obj["max_speed_mps"]) == agents
    for agent, v in obj["max_speed_mps"].items():
        # null only for a sensor that never dropped
        assert isinstance(v, float) or (v is None and obj["drop_time_s"] is None
                                        and "sensor" in agent)
    assert isinstance(obj["trapping_events"], int)
    assert isinstance(obj["wall_time_s"], float) and obj["wall_time_s"] > 0


def test_simulate_json_on_sarasota_is_the_contract_object() -> None:
    res = planner("simulate", "--scenario", SARASOTA, "--strategy", "two-layer", "--json")
    assert res.returncode == 0, res.stderr
    obj = json.loads(res.stdout)
    check_contract(obj, "two-layer", {"drone-1", "ugv-1", "ugv-2", "ugv-3", "sensor-1"})
    assert 15 < obj["drop_time_s"] < 40
    assert obj["time_to_loss_s"]["0.185"] > obj["drop_time_s"] - 1e-9
    assert obj["max_speed_mps"]["drone-1"] == pytest.approx(15.0)


def test_compare_json_and_out_files(tmp_path: Path) -> None:
    scenario = write_yaml(tmp_path / "small.yaml", SMALL)
    out = tmp_path / "out"
    res = planner("compare", "--scenario", scenario, "--json", "--out", out, "--no-figures")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert [s["strategy"] for s in doc["strategies"]] == ["ground-only", "standard",
                                                          "two-layer"]
    check_contract(doc["strategies"][0], "ground-only", {"g1", "g2", "d1-sensor"})
    check_contract(doc["strategies"][1], "standard", {"d1", "g1", "g2"})
    check_contract(doc["strategies"][2], "two-layer", {"d1", "g1", "g2", "d1-sensor"})
    summary = json.loads((out / "summary.json").read_text())
    assert [s["strategy"] for s in summary["strategies"]] == ["ground-only", "standard",
                                                              "two-layer"]
    assert len(summary["strategies"][2]["drops"]) == 1
    for name in ("ground-only", "standard", "two-layer"):
        with (out / f"{name}.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        assert float(rows[0]["t"]) == 0.0 and float(rows[0]["loss"]) == 1.0
        assert float(rows[-1]["t"]) == pytest.approx(40.0)
        assert {"speed_g1", "area_share_g1", "x_g1", "y_g1"} <= set(rows[0])
    with (out / "two-layer.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert rows[0]["x_d1-sensor"] == "" and rows[-1]["x_d1-sensor"] != ""


def test_figures_in_the_format_and_resolution_asked_for(tmp_path: Path) -> None:
    scenario = write_yaml(tmp_path / "small.yaml", {**SMALL, "control": {"t_final_s": 10}})
    out = tmp_path / "out"
    res = planner("simulate", "--strategy", "ground-only", "--scenario", scenario, "--out", out,
                  "--format", "svg", "--dpi", "60")
    assert res.returncode == 0, res.stderr
    figures = sorted(p.name for p in out.iterdir() if p.suffix in (".svg", ".png", ".pdf"))
    assert figures == ["ground-only_importance.svg", "ground-only_three_panel.svg",
                       "ground-only_trajectories.svg", "ground-only_voronoi.svg"], figures
    assert (out / "ground-only_voronoi.svg").read_text().lstrip().startswith("<?xml")


def test_readable_table_without_json(tmp_path: Path) -> None:
    scenario = write_yaml(tmp_path / "small.yaml", SMALL)
    res = planner("simulate", "--scenario", scenario, "--strategy", "standard")
    assert res.returncode == 0, res.stderr
    assert "time to 18.5 % loss" in res.stdout and "standard" in res.stdout


def test_paper_format_runs_every_experiment(tmp_path: Path) -> None:
    data = json.loads(json.dumps(APPENDIX))
    exp = data["all_experiments"]["experiment_name"]
    exp["t_final"] = 30
    data["all_experiments"]["second"] = {**exp, "vel_max": [0.5, 0.5, 3.0]}
    path = tmp_path / "paper.json"
    path.write_text(json.dumps(data), encoding="utf-8")
    res = planner("simulate", "--scenario", path, "--strategy", "two-layer", "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert list(doc["experiments"]) == ["experiment_name", "second"]
    for obj in doc["experiments"].values():
        check_contract(obj, "two-layer", {"ugv-1", "ugv-2", "drone-1", "drone-1-sensor"})
    first, second = doc["experiments"].values()
    assert first["drop_time_s"] is not None  # 90 m at 5 m/s: dropped within 30 s
    assert second["drop_time_s"] is None and second["max_speed_mps"]["drone-1-sensor"] is None


def one_line_error(res: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert "Traceback" not in res.stderr
    for n in needles:
        assert n in lines[0]


def _bad_paper(tmp_path: Path) -> Path:
    bad = json.loads(json.dumps(APPENDIX))
    bad["all_experiments"]["experiment_name"]["vel_max"] = [0.5, "fast", 5.0]
    path = tmp_path / "paper.json"
    path.write_text(json.dumps(bad), encoding="utf-8")
    return path


def _bad_yaml(tmp_path: Path) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text("name: [unclosed\n", encoding="utf-8")
    return path


# (name, scenario file maker, extra arguments, words the one error line must contain)
USER_ERRORS = [
    ("missing file", lambda d: d / "nope.yaml", ["simulate", "--strategy", "standard"],
     ["nope.yaml", "no such file"]),
    ("bad yaml", _bad_yaml, ["compare"], ["bad.yaml", "not valid YAML"]),
    ("bad field", lambda d: write_yaml(d / "field.yaml", {**SMALL, "region": {
        "xmin": -60, "xmax": 60, "ymin": -40, "ymax": "north"}}), ["compare"],
     ["field.yaml", "region.ymax", "north"]),
    ("bad strategy", lambda d: write_yaml(d / "s.yaml", SMALL),
     ["simulate", "--strategy", "teleport"], ["--strategy", "teleport", "ground-only"]),
    ("no strategy", lambda d: write_yaml(d / "s.yaml", SMALL), ["simulate"], ["--strategy"]),
    ("unknown flag", lambda d: write_yaml(d / "s.yaml", SMALL), ["compare", "--frobnicate"],
     ["--frobnicate"]),
    ("out is a file", lambda d: write_yaml(d / "s.yaml", SMALL),
     ["simulate", "--strategy", "standard", "--out", "s.yaml"], ["--out", "not a directory"]),
    ("bad figure format", lambda d: write_yaml(d / "s.yaml", SMALL),
     ["compare", "--format", "jpg"], ["--format", "jpg", "'svg'"]),
    ("bad dpi", lambda d: write_yaml(d / "s.yaml", SMALL),
     ["compare", "--dpi", "0"], ["--dpi", "0"]),
    ("bad paper field", _bad_paper, ["compare"],
     ["paper.json", "all_experiments.experiment_name.vel_max[1]"]),
    ("two-layer without ground agents",
     lambda d: write_yaml(d / "drones.yaml", {**SMALL, "agents": SMALL["agents"][:1]}),
     ["simulate", "--strategy", "two-layer"], ["drones.yaml", "no ground agents"]),
]


@pytest.mark.parametrize(("make", "args", "needles"), [e[1:] for e in USER_ERRORS],
                         ids=[e[0] for e in USER_ERRORS])
def test_user_errors_are_one_line_and_exit_2(tmp_path: Path, make, args: list[str],  # noqa: ANN001
                                            needles: list[str]) -> None:
    scenario = make(tmp_path)
    command, *rest = args
    rest = [str(tmp_path / r) if r == "s.yaml" else r for r in rest]
    one_line_error(planner(command, "--scenario", scenario, *rest), *needles)


def test_help_and_errors_do_not_load_numba() -> None:
    code = ("import sys\nfrom planner.lab.cli import main\n"
            "rc = main(['simulate', '--scenario', 'missing.yaml', '--strategy', 'standard'])\n"
            "print(rc, 'numba' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert res.stdout.split() == ["2", "False"], res.stderr
    res = planner("--help")
    assert res.returncode == 0 and "compare" in res.stdout
