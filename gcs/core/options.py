"""What a `gcs plan` run was asked to do: plain data, validated by gcs.app.cli before it is
built, and its own record in RUN_DIR/run.json (`to_record` / `from_record`).

Every field declares what `gcs plan --resume RUN_DIR` does with it (`Resume`), so that no
flag is silently dropped when a crashed run is taken over: it is kept from run.json, given
again on the resume's command line, or refused there. tests/test_gcs_options.py checks that
each field has one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from planner.scenario import Scenario

LOCAL_ZENOH_ENDPOINT = "tcp/127.0.0.1:7447"
FIGURE_KINDS = ("png", "pdf", "svg")  # as the lab's figures (planner.lab.figure_format)
FIGURE_DPI = 110


class Resume(Enum):
    """What `--resume` does with a RunOptions field."""

    KEPT = "kept"  # in run.json, read back; the flag given again is refused
    KEPT_OR_GIVEN = "kept or given"  # in run.json; the flag given again names a new value
    GIVEN = "given"  # never in run.json: from the resume's own command line
    REFUSED = "refused"  # has no meaning when a run is taken over: the flag is refused
    INTERNAL = "internal"  # no flag: the GCS sets it


def _opt(resume: Resume, flag: str | None = None, default: Any = dataclasses.MISSING,
         **kw: Any) -> Any:
    """A field with its resume policy and its `gcs plan` flag (the argparse dest follows)."""
    meta = {"resume": resume, "flag": flag}
    if default is dataclasses.MISSING:
        return field(metadata=meta, **kw)
    return field(default=default, metadata=meta, **kw)


@dataclass
class RunOptions:
    # The scenario is recorded beside run.json (its copy and sha256), not in the options.
    scenario: Scenario = _opt(Resume.KEPT, "--scenario")
    scenario_path: str = _opt(Resume.KEPT)
    connect: list[str] = _opt(Resume.KEPT_OR_GIVEN, "--connect")
    zenoh: str | None = _opt(Resume.KEPT_OR_GIVEN, "--zenoh")
    zenoh_listen: str = _opt(Resume.KEPT, "--zenoh-listen")
    speedup: float = _opt(Resume.KEPT, "--speedup")
    run_dir: Path = _opt(Resume.REFUSED, "--run-dir")  # the resume's RUN_DIR
    events_path: Path = _opt(Resume.KEPT, "--events")
    report_path: Path = _opt(Resume.KEPT, "--report")
    plan_out: Path | None = _opt(Resume.KEPT, "--plan-out")
    dry_run: bool = _opt(Resume.REFUSED, "--dry-run")
    yes: bool = _opt(Resume.GIVEN, "--yes")  # a resume arms nothing: nothing to confirm
    t_final: float = _opt(Resume.KEPT, "--t-final")
    confirm: Callable[[str], bool] | None = _opt(  # asks the operator; None: stdin prompt
        Resume.INTERNAL, default=None)
    zenoh_config: str | None = _opt(  # a Zenoh JSON5 file (protocol.zenoh_session)
        Resume.KEPT, "--zenoh-config", default=None)
    accept_unknown_robots: bool = _opt(  # plan robots that are not in the scenario too
        Resume.KEPT, "--accept-unknown-robots", default=False)
    geojson_path: Path | None = _opt(  # the run on a map (gcs.modules.geo_outputs)
        Resume.KEPT, "--geojson", default=None)
    kml_path: Path | None = _opt(Resume.KEPT, "--kml", default=None)
    # protocol.signing.SigningKey (its repr hides the key). Never written: run.json says
    # only whether the run was signed, and a signed run is resumed with its key only.
    signing_key: Any = _opt(Resume.GIVEN, "--signing-key", default=None)
    setup_signing: bool = _opt(  # send each vehicle SETUP_SIGNING before signing
        Resume.REFUSED, "--setup-signing", default=False)
    require_signing: bool = _opt(  # an unsigned link is a pre-flight fail (authority_watch)
        Resume.KEPT, "--require-signing", default=False)
    force: tuple[str, ...] = _opt(  # pre-flight checks whose fail does not stop the launch
        Resume.KEPT, "--force", default=())
    require_all: bool = _opt(  # every scenario drone must answer, or nothing flies
        Resume.KEPT, "--require-all", default=False)
    resumed: bool = _opt(  # `--resume`: carries on a run a crashed GCS left (gcs.run.resume)
        Resume.INTERNAL, default=False)
    web: Any = _opt(  # gcs.modules.web.WebAddress: serve the live map there (--web)
        Resume.GIVEN, "--web", default=None)
    tiles: Path | None = _opt(  # a local z/x/y tile folder for the map (--tiles)
        Resume.GIVEN, "--tiles", default=None)
    simulate_ground: bool = _opt(  # --connect: simulated ground robots asked for (no warning)
        Resume.REFUSED, "--simulate-ground", default=False)
    figure_format: str = _opt(  # the loss figure's kind: png, pdf or svg (RUN_DIR/loss.*)
        Resume.GIVEN, "--format", default="png")
    figure_dpi: int = _opt(Resume.GIVEN, "--dpi", default=FIGURE_DPI)

    @property
    def joins_zenoh(self) -> bool:
        """The GCS joins robots elsewhere instead of simulating its own."""
        return self.zenoh is not None or self.zenoh_config is not None

    @property
    def embedded(self) -> bool:
        """The drones are the built-in simulators (no --connect)."""
        return not self.connect

    @property
    def mode(self) -> str:
        if self.dry_run:
            return "dry-run"
        return "connect" if self.connect else "embedded"

    # The record in run.json ------------------------------------------------------------
    def to_record(self) -> dict[str, Any]:
        """The fields a resume keeps, as JSON, and whether it was signed. A path inside
        RUN_DIR is written relative to it (a copied folder resumes into itself), any other
        absolute (a resume refuses it: it writes only inside RUN_DIR)."""
        out: dict[str, Any] = {"signed": self.signing_key is not None}
        run_dir = self.run_dir.resolve()
        for f in recorded_fields():
            value = getattr(self, f.name)
            if isinstance(value, Path):
                value = value.resolve()
                value = (value.relative_to(run_dir).as_posix() if value.is_relative_to(run_dir)
                         else str(value))
            elif isinstance(value, tuple | list):
                value = list(value)
            out[f.name] = value
        return out

    @classmethod
    def from_record(cls, record: dict[str, Any], *, scenario: Scenario, run_dir: Path,
                    given: dict[str, Any]) -> RunOptions:
        """The options of a run taken over: its recorded ones, with `given` (by field name:
        the GIVEN fields and any KEPT_OR_GIVEN one named again on the command line).

        KeyError if the record lacks a field; ResumeRefused if the signing does not match.
        """
        values: dict[str, Any] = {"scenario": scenario, "run_dir": run_dir, "dry_run": False,
                                  "setup_signing": False, "resumed": True, "confirm": None}
        types = {f.name: f for f in dataclasses.fields(cls)}
        for f in recorded_fields():
            value = _decoded(f.name, types[f.name].type, record[f.name])
            if isinstance(value, Path):
                value = inside_run_dir(f.metadata["flag"] or f.name, value, run_dir)
            values[f.name] = value
        for name, value in given.items():
            policy = types[name].metadata["resume"]
            if policy not in (Resume.GIVEN, Resume.KEPT_OR_GIVEN):
                raise ValueError(f"{name} is not given on resume ({policy.value})")
            if policy is Resume.GIVEN or value not in (None, [], ()):
                values[name] = value
        for f in dataclasses.fields(cls):
            if f.metadata["resume"] is Resume.GIVEN and f.name not in given:
                values[f.name] = f.default if f.default is not dataclasses.MISSING else None
        signed = bool(record["signed"])
        if signed and values["signing_key"] is None:
            raise ResumeRefused("that run was signed: give its key again with --signing-key "
                                "FILE (keys are never written to run.json)")
        if not signed and values["signing_key"] is not None:
            raise ResumeRefused("that run was not signed: drop --signing-key")
        return cls(**values)


class ResumeRefused(ValueError):
    """The resume's flags do not fit the run (one line, for gcs.app.resume)."""


def inside_run_dir(what: str, recorded: Path, run_dir: Path) -> Path:
    """A recorded path, relative to RUN_DIR, as a path in it; ResumeRefused if it names (or
    a link in RUN_DIR leads to) any other place: a resume writes only inside RUN_DIR."""
    path = run_dir / recorded
    root = run_dir.resolve()
    try:
        inside = path.resolve().is_relative_to(root) and path.resolve() != root
    except (OSError, RuntimeError, ValueError):  # a link loop, a NUL byte
        inside = False
    if not inside:
        raise ResumeRefused(f"{what} {str(recorded)!r} is outside RUN_DIR (a resume writes "
                            "only inside RUN_DIR)")
    return path


def recorded_fields() -> list[dataclasses.Field[Any]]:
    """The fields run.json holds (the scenario has its own entry there)."""
    return [f for f in dataclasses.fields(RunOptions)
            if f.metadata["resume"] in (Resume.KEPT, Resume.KEPT_OR_GIVEN)
            and f.name != "scenario"]


def _decoded(name: str, annotation: str, value: Any) -> Any:
    """A recorded value back as its field's type (annotations are strings here)."""
    if value is None:
        return None
    if annotation.startswith("Path"):
        return Path(value)
    if annotation.startswith("tuple"):
        return tuple(str(v) for v in value)
    if annotation.startswith("list"):
        return [str(v) for v in value]
    if annotation == "float":
        return float(value)
    if annotation == "bool":
        return bool(value)
    if annotation.startswith("str"):
        return str(value)
    raise TypeError(f"run.json options.{name}: no reader for {annotation}")
