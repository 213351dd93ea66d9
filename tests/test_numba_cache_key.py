"""numba's cache lives in a folder keyed on the planner's sources (planner/jit.py)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import threading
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


# One cache and a word when it is cold --------------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]


def test_dev_sh_the_console_scripts_and_the_tests_share_the_users_cache(tmp_path: Path) -> None:
    # The tests' set-up (conftest) chooses no cache of its own: the default is the user's.
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(HOME=str(tmp_path), PYTHONPATH=str(ROOT))
    code = "import tests.conftest; from planner.jit import CACHE_DIR; print(CACHE_DIR)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True,
                         capture_output=True, text=True, timeout=120).stdout.strip()
    assert Path(out).parent == tmp_path / ".cache" / "hazmat-gcs" / "numba"
    # Nor do ./dev.sh, the test modules or the benchmarks (a console script sets none).
    setters = re.compile(r"NUMBA_CACHE_DIR=\"?\$|setdefault\(\"NUMBA_CACHE_DIR\"")
    files = [ROOT / "dev.sh", *ROOT.glob("tests/**/*.py"), *ROOT.glob("bench/*.py")]
    assert [f.name for f in files if setters.search(f.read_text(encoding="utf-8"))] == []


def test_the_first_compile_in_a_block_is_announced_once() -> None:
    from planner.jit import njit, notify_first_compile

    @njit(cache=False)
    def twice(x: float) -> float:
        return 2.0 * x

    @njit(cache=False)
    def thrice(x: float) -> float:
        return 3.0 * x

    said: list[str] = []
    with notify_first_compile(lambda: said.append("compiling")):
        assert twice(2.0) == 4.0 and twice(3.0) == 6.0 and thrice(1.0) == 3.0
    assert said == ["compiling"]
    with notify_first_compile(lambda: said.append("again")):
        twice(5.0)  # compiled already: nothing to say
    assert said == ["compiling"]
    twice(1)  # an int: a new compile, outside any block
    assert said == ["compiling"]


def _first_stderr_line(cmd: list[str], cache: Path, timeout_s: float = 300.0) -> str:
    """The first line the command writes on stderr (a cold cache: it is then stopped)."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        timer = threading.Timer(timeout_s, proc.kill)  # bounds a hang only
        timer.start()
        assert proc.stderr is not None
        return proc.stderr.readline()
    finally:
        timer.cancel()
        proc.kill()
        proc.wait()


def test_gcs_plan_and_planner_say_so_when_they_compile(tmp_path: Path,
                                                       scenario_file: Path) -> None:
    # The first `gcs plan --dry-run` on a cold cache was a minute or two without a word.
    for cmd in ([sys.executable, "-m", "gcs.app.cli", "plan", "--scenario", str(scenario_file),
                 "--dry-run", "--run-dir", str(tmp_path / "run")],
                [sys.executable, "-m", "planner.lab.cli", "simulate", "--scenario",
                 str(scenario_file), "--strategy", "ground-only", "--json"]):
        line = _first_stderr_line(cmd, tmp_path / f"cold-{len(cmd)}")
        assert line.startswith("planner: compiling the numba kernels (once"), (cmd, line)
    # On the suite's warm cache the same dry run says nothing of compiling.
    warm = subprocess.run([sys.executable, "-m", "gcs.app.cli", "plan", "--scenario",
                           str(scenario_file), "--dry-run", "--run-dir", str(tmp_path / "w")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert warm.returncode == 0, warm.stderr
    assert "compiling" not in warm.stderr
