"""RunOptions owns its record: every field says what `--resume` does with it, and what
run.json holds comes back as it was (pure logic, no run)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from gcs.app.cli import build_parser, plan_defaults
from gcs.app.resume import dest_of, resume_given_fields
from gcs.core.options import Resume, ResumeRefused, RunOptions, recorded_fields
from planner.scenario import Scenario


def test_every_field_declares_its_resume_policy():
    flags = {a.dest for a in build_parser()._subparsers._group_actions[0]  # type: ignore[union-attr]
             .choices["plan"]._actions}
    for f in dataclasses.fields(RunOptions):
        assert isinstance(f.metadata.get("resume"), Resume), f.name
        flag = f.metadata["flag"]
        if f.metadata["resume"] is Resume.INTERNAL:
            assert flag is None, f.name
        elif flag is not None:
            assert dest_of(flag) in flags, (f.name, flag)
    # Every `gcs plan` flag but --resume itself belongs to one field, so none is forgotten.
    named = {dest_of(f.metadata["flag"]) for f in dataclasses.fields(RunOptions)
             if f.metadata["flag"]}
    assert flags - named == {"help", "resume"}


def test_every_refused_flag_says_why():
    from gcs.app.resume import _WHY_REFUSED

    refused = {f.name for f in dataclasses.fields(RunOptions)
               if f.metadata["resume"] is Resume.REFUSED}
    assert refused == set(_WHY_REFUSED)


def test_the_given_fields_are_the_ones_gcs_app_resume_reads():
    assert resume_given_fields() == {"connect", "zenoh", "yes", "signing_key", "web", "tiles",
                                     "figure_format", "figure_dpi"}
    assert set(plan_defaults()) >= {dest_of(f.metadata["flag"])
                                    for f in dataclasses.fields(RunOptions)
                                    if f.metadata["flag"]}


def options(tmp_path: Path, scenario: Scenario, **kw) -> RunOptions:  # type: ignore[no-untyped-def]
    base = dict(scenario=scenario, scenario_path="s.yaml", connect=["tcp:127.0.0.1:5760"],
                zenoh="tcp/127.0.0.1:7448", zenoh_listen="tcp/127.0.0.1:7447", speedup=4.0,
                run_dir=tmp_path, events_path=tmp_path / "e.jsonl",
                report_path=tmp_path / "r.json", plan_out=None, dry_run=False, yes=True,
                t_final=120.0, geojson_path=tmp_path / "m.geojson", force=("gps",),
                require_all=True, accept_unknown_robots=True)
    return RunOptions(**{**base, **kw})


GIVEN = {"connect": [], "zenoh": None, "yes": False, "signing_key": None, "web": None,
         "tiles": None}


@pytest.fixture()
def scenario() -> Scenario:
    from planner.scenario import load

    return load(Path(__file__).resolve().parents[1] / "configs" / "sarasota.yaml")


def test_the_record_comes_back_as_it_was(tmp_path, scenario):
    before = options(tmp_path, scenario)
    record = before.to_record()
    assert record["signed"] is False and "signing_key" not in record
    assert {f.name for f in recorded_fields()} | {"signed"} == set(record)
    after = RunOptions.from_record(record, scenario=scenario, run_dir=tmp_path, given=GIVEN)
    for f in recorded_fields():
        assert getattr(after, f.name) == getattr(before, f.name), f.name
    assert after.resumed and not after.dry_run and after.run_dir == tmp_path


def test_connect_and_zenoh_given_again_replace_the_runs_own(tmp_path, scenario):
    record = options(tmp_path, scenario).to_record()
    after = RunOptions.from_record(
        record, scenario=scenario, run_dir=tmp_path,
        given={**GIVEN, "connect": ["tcp:127.0.0.1:6000"], "zenoh": "tcp/127.0.0.1:9"})
    assert after.connect == ["tcp:127.0.0.1:6000"] and after.zenoh == "tcp/127.0.0.1:9"


def test_the_signing_must_match_the_run(tmp_path, scenario):
    key = object()
    signed = options(tmp_path, scenario, signing_key=key).to_record()
    assert signed["signed"] is True
    with pytest.raises(ResumeRefused, match="--signing-key FILE"):
        RunOptions.from_record(signed, scenario=scenario, run_dir=tmp_path, given=GIVEN)
    again = RunOptions.from_record(signed, scenario=scenario, run_dir=tmp_path,
                                   given={**GIVEN, "signing_key": key})
    assert again.signing_key is key
    unsigned = options(tmp_path, scenario).to_record()
    with pytest.raises(ResumeRefused, match="drop --signing-key"):
        RunOptions.from_record(unsigned, scenario=scenario, run_dir=tmp_path,
                               given={**GIVEN, "signing_key": key})
