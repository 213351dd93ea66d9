"""Shared test set-up: a warm numba cache before any test runs, and common fixtures.

The planner's kernels take ~40 s to compile on a cold cache. The controller process
compiles them once (`python -m planner.warmup --if-cold`), in the background while the
pytest-xdist workers start and collect (importing the suite compiles nothing), and waits
for it before the first test is given out, so no test, timed subprocess or per-test timeout
ever pays for a cold cache.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# numba's cache is the user's, as for ./dev.sh and the console scripts (planner/jit.py);
# children inherit the backend.
os.environ.setdefault("MPLBACKEND", "Agg")
# `gcs plan` leaves a pointer to itself under the user's cache (gcs.modules.discovery): the
# suite's runs point into a folder of their own, never at a developer's real incidents.
if "GCS_TEST_CACHE_HOME" not in os.environ:
    os.environ["GCS_TEST_CACHE_HOME"] = os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(
        prefix="gcs-test-cache-")

import protocol.mavlink  # noqa: E402, F401  (MAVLink 2 before anything imports pymavlink)
from tests.support.fixtures import scenario_file  # noqa: E402, F401  (a fixture)
from tests.support.ports import free_port as support_free_port  # noqa: E402
from tests.support.sorties import embedded_sortie  # noqa: E402, F401  (a fixture)

_warmup: subprocess.Popen[str] | None = None


def pytest_configure(config: pytest.Config) -> None:
    global _warmup
    if hasattr(config, "workerinput"):
        return  # an xdist worker: the controller warms the cache before any test runs
    _warmup = subprocess.Popen([sys.executable, "-m", "planner.warmup", "--if-cold"], cwd=ROOT,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _wait_for_the_warm_cache() -> None:
    global _warmup
    if _warmup is None:
        return
    proc, _warmup = _warmup, None
    try:
        _, err = proc.communicate(timeout=900)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise pytest.UsageError("planner.warmup did not finish within 900 s") from None
    if proc.returncode != 0:
        raise pytest.UsageError(f"planner.warmup failed:\n{err[-3000:]}")


@pytest.hookimpl(tryfirst=True)
def pytest_runtestloop(session: pytest.Session) -> None:
    """Before the first test runs; xdist's workers have started at session start and
    collect meanwhile, and the controller gives out no test before its loop runs."""
    _wait_for_the_warm_cache()


def pytest_unconfigure(config: pytest.Config) -> None:
    if _warmup is not None and _warmup.poll() is None:  # e.g. --collect-only
        _warmup.wait()


@pytest.fixture
def free_port() -> Callable[[], int]:
    """A function giving a free TCP port on 127.0.0.1 each call."""
    return support_free_port


@pytest.fixture(scope="session")
def sarasota_path() -> Path:
    return ROOT / "configs" / "sarasota.yaml"


@pytest.fixture(scope="session")
def sarasota(sarasota_path: Path):  # -> planner.scenario.Scenario
    from planner.scenario import load

    return load(sarasota_path)
