"""Shared test set-up: a warm numba cache before any test runs, and common fixtures.

The planner's kernels take ~40 s to compile on a cold cache. The controller process
compiles them once (`python -m planner.warmup --if-cold`) before pytest-xdist starts its
workers, so no test, timed subprocess or per-test timeout ever pays for a cold cache.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Before any planner import (numba reads it once); children inherit both.
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
os.environ.setdefault("MPLBACKEND", "Agg")

import protocol.mavlink  # noqa: E402, F401  (MAVLink 2 before anything imports pymavlink)


def pytest_configure(config: pytest.Config) -> None:
    if hasattr(config, "workerinput"):
        return  # an xdist worker: the controller has warmed the cache already
    done = subprocess.run([sys.executable, "-m", "planner.warmup", "--if-cold"], cwd=ROOT,
                          capture_output=True, text=True, timeout=900)
    if done.returncode != 0:
        raise pytest.UsageError(f"planner.warmup failed:\n{done.stderr[-3000:]}")


def free_loopback_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def free_port() -> Callable[[], int]:
    """A function giving a free TCP port on 127.0.0.1 each call."""
    return free_loopback_port


@pytest.fixture(scope="session")
def sarasota_path() -> Path:
    return ROOT / "configs" / "sarasota.yaml"


@pytest.fixture(scope="session")
def sarasota(sarasota_path: Path):  # -> planner.scenario.Scenario
    from planner.scenario import load

    return load(sarasota_path)
