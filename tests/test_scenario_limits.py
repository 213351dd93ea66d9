"""The scenario loader's limits: hostile files are one line naming the file and field, exit 2,
from `planner`, `gcs plan` and `vehicles-sim` alike, and never a hang or a traceback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gcs.app import cli as gcs_cli
from planner import cli as planner_cli
from planner.scenario import ScenarioError, from_dict, load, read_mapping
from vehicles_sim import cli as sim_cli

REPO = Path(__file__).resolve().parents[1]
SARASOTA = REPO / "configs" / "sarasota.yaml"

LAUGHS = "a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
    f"{n}: &{n} [{', '.join([f'*{p}'] * 9)}]\n"
    for p, n in zip("abcdefgh", "bcdefghi", strict=True))


def _sarasota() -> dict:
    return read_mapping(SARASOTA)


def _with(tmp_path: Path, name: str, edit) -> Path:
    data = _sarasota()
    edit(data)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def _error(path: Path | str) -> str:
    with pytest.raises(ScenarioError) as info:
        load(path)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_yaml_aliases_are_refused_before_they_expand(tmp_path):
    path = tmp_path / "laughs.yaml"
    path.write_text(LAUGHS, encoding="utf-8")
    assert "aliases" in _error(path)


def test_deep_nesting_is_one_line_not_a_recursion_traceback(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 20_000, encoding="utf-8")
    assert "nested more than 32 levels" in _error(path)


def test_an_integer_of_5000_digits_names_its_field(tmp_path):
    path = tmp_path / "huge.yaml"
    text = SARASOTA.read_text(encoding="utf-8").replace("alt_m: 5.0", "alt_m: " + "9" * 5000)
    path.write_text(text, encoding="utf-8")
    msg = _error(path)
    assert "origin.alt_m" in msg and "5000 digits" in msg


def test_a_device_and_a_directory_are_not_scenario_files(tmp_path):
    assert "not a regular file" in _error("/dev/zero")
    assert "a directory" in _error(tmp_path)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_fifo_is_refused_at_once_not_waited_on(tmp_path):
    fifo = tmp_path / "scenario.yaml"
    os.mkfifo(fifo)
    code = ("import sys\nfrom planner.scenario import load, ScenarioError\n"
            "try:\n    load(sys.argv[1])\nexcept ScenarioError as e:\n    print(e)\n")
    # In a child with a timeout: the old loader blocked forever on open().
    proc = subprocess.run([sys.executable, "-c", code, str(fifo)], capture_output=True,
                          text=True, timeout=60)
    assert "not a regular file" in proc.stdout, proc.stderr


def test_a_file_over_1_mib_is_refused(tmp_path):
    path = tmp_path / "big.yaml"
    path.write_text(SARASOTA.read_text(encoding="utf-8") + "#" * (1 << 20), encoding="utf-8")
    assert "at most 1048576 bytes" in _error(path)


def test_120001_agents_are_refused_by_count_before_validation(tmp_path):
    data = _sarasota()
    agent = {"id": "r", "type": "ground_robot", "speed_mps": 1.0}
    data["agents"] = [dict(agent, id=f"r{i}") for i in range(120_001)]
    with pytest.raises(ScenarioError, match="agents: 120001 agents, at most 4000"):
        from_dict(data, "many.json")
    path = tmp_path / "many.json"  # as a file it is over the size limit already
    path.write_text(json.dumps(data), encoding="utf-8")
    assert "bytes" in _error(path)


@pytest.mark.parametrize(("field", "edit"), [
    ("importance.wind.k", lambda d: d["importance"].update(wind={"k": 1e308, "y0": 0})),
    ("origin.alt_m", lambda d: d["origin"].update(alt_m=1e308)),
    ("importance.sigma_x", lambda d: d["importance"].update(sigma_x=1e-320)),
    ("region.xmin", lambda d: d["region"].update(xmin=-1e308)),
    ("flight.climb_mps", lambda d: d.setdefault("flight", {}).update(climb_mps=1e300)),
    ("control.deadband_m", lambda d: d.setdefault("control", {}).update(deadband_m=1e300)),
])
def test_absurd_numbers_are_refused_naming_the_field(tmp_path, field, edit):
    assert field in _error(_with(tmp_path, "absurd.yaml", edit))


# The three programs -------------------------------------------------------------------
def _hostile_files(tmp_path: Path) -> list[Path]:
    laughs = tmp_path / "laughs.yaml"
    laughs.write_text(LAUGHS, encoding="utf-8")
    deep = tmp_path / "deep.yaml"
    deep.write_text("x: " + "[" * 20_000, encoding="utf-8")
    return [laughs, deep,
            _with(tmp_path, "wind.yaml",
                  lambda d: d["importance"].update(wind={"k": 1e308, "y0": 0})),
            _with(tmp_path, "alt.yaml", lambda d: d["origin"].update(alt_m=1e308))]


@pytest.mark.parametrize("program", ["planner", "gcs", "vehicles-sim"])
def test_every_program_rejects_the_same_files_with_one_line_and_exit_2(tmp_path, program,
                                                                       capsys):
    for path in _hostile_files(tmp_path):
        argv = {"planner": lambda p: planner_cli.main(["simulate", "--scenario", str(p),
                                                       "--strategy", "ground-only"]),
                "gcs": lambda p: gcs_cli.main(["plan", "--scenario", str(p), "--dry-run"]),
                "vehicles-sim": lambda p: sim_cli.main(["--scenario", str(p), "--base-port",
                                                        "0", "--no-ground"])}[program]
        assert argv(path) == 2, path
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and path.name in err, err
        assert "Traceback" not in err
