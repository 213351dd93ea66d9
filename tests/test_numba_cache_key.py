"""numba's cache lives in a folder keyed on the planner's sources (planner/jit.py)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SNIPPET = """
import os, numpy as np
from planner import control
p = np.zeros((2, 2)); c = np.ones((2, 2))
control.seek_centroids_kernel(p, c, np.ones(2), np.ones(2), 0.02)
print(os.environ["NUMBA_CACHE_DIR"])
"""


def _run(cache: Path, cwd: Path) -> str:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(cwd))
    out = subprocess.run([sys.executable, "-c", SNIPPET], cwd=cwd, env=env, check=True,
                         capture_output=True, text=True, timeout=120)
    return out.stdout.strip()


@pytest.mark.extended
def test_cache_folder_follows_the_sources(tmp_path: Path) -> None:
    repo = Path(__file__).resolve().parents[1]
    keyed = Path(_run(tmp_path / "cache", repo))
    assert keyed.parent == tmp_path / "cache" and re.fullmatch(r"[0-9a-f]{12}", keyed.name)
    assert any(keyed.rglob("*.nbi")), "the kernel was not cached in the keyed folder"
    # An inherited keyed folder is kept as it is (no second level for child processes).
    assert Path(_run(keyed, repo)) == keyed
    # An edit to a compiled source gets a folder of its own; an edit elsewhere keeps it.
    def edited_copy(name: str) -> Path:
        copy = tmp_path / f"edited-{name.replace('/', '-')}"
        shutil.copytree(repo / "planner", copy / "planner",
                        ignore=shutil.ignore_patterns("__pycache__"))
        edited = copy / "planner" / name
        edited.write_text(edited.read_text() + "\n# edited\n")
        return copy

    other = Path(_run(tmp_path / "cache", edited_copy("control.py")))
    assert other.parent == keyed.parent and other != keyed
    assert Path(_run(tmp_path / "cache", edited_copy("importance.py"))) not in (keyed, other)
    # The lab and the rest of the method compile nothing: their edits keep the folder.
    for name in ("lab/figures.py", "warmup.py", "strategies.py"):
        assert Path(_run(tmp_path / "cache", edited_copy(name))) == keyed, name


def test_importing_the_method_leaves_the_environment_alone() -> None:
    code = ("import os; before = dict(os.environ); "
            "import planner, planner.scenario, planner.geo, planner.strategies, planner.lab; "
            "print(before == dict(os.environ))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == "True"


@pytest.mark.extended
def test_warmup_fills_the_cache_and_then_returns_at_once() -> None:
    # The suite's own cache: ./dev.sh test warms it before pytest starts, so this costs
    # nothing there; run alone on a cold cache it compiles once (about 30 s).
    cmd = [sys.executable, "-m", "planner.warmup", "--if-cold"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    keyed = Path(subprocess.run([sys.executable, "-c", "from planner.jit import CACHE_DIR; "
                                 "print(CACHE_DIR)"], capture_output=True,
                                text=True, check=True).stdout.strip())
    assert any(keyed.rglob("dynamics.integrate-*.nbi"))
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert again.returncode == 0 and again.stderr == ""
