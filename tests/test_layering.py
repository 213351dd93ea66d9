"""The house's import rules, checked on the sources (docs/architecture.md):

vehicles_sim never imports gcs; gcs imports vehicles_sim only in gcs/embedded.py; protocol
imports neither; no import cycles between the files of gcs, protocol and vehicles_sim
(function-level imports included); no file in gcs over ~500 lines.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gcs", "protocol", "vehicles_sim", "planner")
GCS_LAUNCHER = "gcs/embedded.py"
MAX_GCS_LINES = 520


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_nodes(tree: ast.AST):  # type: ignore[no-untyped-def]
    """Every node except those under `if TYPE_CHECKING:` (never imported at run time)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if (isinstance(child, ast.If) and isinstance(child.test, ast.Name)
                    and child.test.id == "TYPE_CHECKING"):
                todo.extend(child.orelse)
                continue
            todo.append(child)


def imports_of(path: Path) -> set[str]:
    """Every module of ours that `path` imports at run time, at any depth of the file."""
    out: set[str] = set()
    for node in _runtime_nodes(ast.parse(path.read_text(encoding="utf-8"))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        out.update(n for n in names if n.split(".")[0] in PACKAGES)
    return out


def sources() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def graph() -> dict[str, set[str]]:
    mods = sources()
    return {m: {i for i in imports_of(p) if i in mods and i != m} for m, p in mods.items()}


def test_vehicles_sim_and_protocol_never_import_gcs() -> None:
    for name, path in sources().items():
        if name.startswith(("vehicles_sim", "protocol")):
            bad = sorted(i for i in imports_of(path) if i.startswith("gcs"))
            assert not bad, f"{name} imports {bad}"
        if name.startswith("protocol"):
            bad = sorted(i for i in imports_of(path) if i.startswith("vehicles_sim"))
            assert not bad, f"{name} imports {bad}"


def test_gcs_imports_vehicles_sim_only_in_the_launcher() -> None:
    for name, path in sources().items():
        if name.startswith("gcs") and path.relative_to(ROOT).as_posix() != GCS_LAUNCHER:
            bad = sorted(i for i in imports_of(path) if i.startswith("vehicles_sim"))
            assert not bad, f"{name} imports {bad}"


def test_no_import_cycles_between_files() -> None:
    g = graph()
    state: dict[str, int] = {}  # 1 on the stack, 2 done

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for n in sorted(g[m]):
            if state.get(n) == 1:
                cycle = stack[stack.index(n):] + [n]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if n not in state:
                visit(n, stack + [n])
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m, [m])


def test_no_gcs_file_is_over_the_size_of_one_job() -> None:
    for path in sorted((ROOT / "gcs").rglob("*.py")):
        lines = len(path.read_text(encoding="utf-8").splitlines())
        assert lines <= MAX_GCS_LINES, f"{path.relative_to(ROOT)}: {lines} lines"
