"""numba's cache lives in a folder keyed on the planner's sources (planner/__init__.py)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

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


def test_cache_folder_follows_the_sources(tmp_path: Path) -> None:
    repo = Path(__file__).resolve().parents[1]
    keyed = Path(_run(tmp_path / "cache", repo))
    assert keyed.parent == tmp_path / "cache" and re.fullmatch(r"[0-9a-f]{12}", keyed.name)
    assert any(keyed.rglob("*.nbi")), "the kernel was not cached in the keyed folder"
    # An inherited keyed folder is kept as it is (no second level for child processes).
    assert Path(_run(keyed, repo)) == keyed
    # A copy of the planner with one edited source gets a folder of its own.
    copy = tmp_path / "copy"
    (copy / "planner").mkdir(parents=True)
    for src in (repo / "planner").glob("*.py"):
        text = src.read_text()
        if src.name == "control.py":
            text += "\n# edited\n"
        (copy / "planner" / src.name).write_text(text)
    other = Path(_run(tmp_path / "cache", copy))
    assert other.parent == keyed.parent and other != keyed
