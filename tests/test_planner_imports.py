"""The planner's layering: the method imports neither gcs, vehicles_sim nor its own lab."""

from __future__ import annotations

import ast
from pathlib import Path

PLANNER = Path(__file__).resolve().parents[1] / "planner"
ENTRY_SHIMS = {"cli.py"}  # the console script's old path, which forwards to the lab


def imported_modules(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


def test_planner_imports_neither_gcs_nor_vehicles_sim() -> None:
    for path in sorted(PLANNER.rglob("*.py")):
        bad = {m for m in imported_modules(path) if m.split(".")[0] in ("gcs", "vehicles_sim")}
        assert not bad, f"{path.relative_to(PLANNER)} imports {sorted(bad)}"


def test_the_method_does_not_import_the_lab() -> None:
    for path in sorted(PLANNER.glob("*.py")):
        if path.name in ENTRY_SHIMS:
            continue
        lab = {m for m in imported_modules(path) if m.startswith("planner.lab")}
        assert not lab, f"{path.name} imports {sorted(lab)}"


def test_no_lab_file_uses_another_files_private_names() -> None:
    for path in sorted((PLANNER / "lab").glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("planner"):
                private = [a.name for a in node.names if a.name.startswith("_")]
                assert not private, f"{path.name} imports {private} from {node.module}"
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                    and not node.attr.startswith("__") and isinstance(node.value, ast.Name)
                    and node.value.id in {"figures", "plotting", "sweep", "summary",
                                          "paper_format", "animation", "sweep_cli"}):
                raise AssertionError(f"{path.name} uses {node.value.id}.{node.attr}")
