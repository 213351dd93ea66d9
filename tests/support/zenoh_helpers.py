"""Shared pieces of the ground-robot tests: free loopback ports, routers, robot processes."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import yaml
import zenoh

from planner.scenario import Scenario, load, read_mapping
from protocol.zenoh_session import loopback_config, open_session
from tests.support.ports import free_port

__all__ = ["REPO", "SARASOTA", "endpoint", "fleet_process", "free_port", "isolated_scenario",
           "matched_publisher", "raw_session", "wait_until", "zenoh_router"]

REPO = Path(__file__).resolve().parents[2]
SARASOTA = REPO / "configs" / "sarasota.yaml"


def isolated_scenario(tmp_path: Path, incident: str | None = None) -> tuple[Scenario, Path]:
    """The Sarasota scenario under an incident name of its own, so that concurrent tests
    (and a vehicles-sim running beside the suite) never share keys."""
    data = read_mapping(SARASOTA)
    data["incident"] = incident or f"test-{uuid.uuid4().hex[:12]}"
    path = tmp_path / f"{data['incident']}.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return load(path), path


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def wait_until(predicate: Callable[[], bool], timeout: float, step: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() >= deadline:
            return False
        time.sleep(step)
    return True


@contextlib.contextmanager
def zenoh_router(port: int) -> Iterator[zenoh.Session]:
    """A Zenoh router (mode: router) on a loopback port, as docs/zenoh.md shows."""
    session = open_session(loopback_config(listen=[endpoint(port)], mode="router"))
    try:
        yield session
    finally:
        session.close()


@contextlib.contextmanager
def raw_session(connect_port: int) -> Iterator[zenoh.Session]:
    """A plain loopback Zenoh client, to publish hand-made payloads like any other program."""
    session = open_session(loopback_config(connect=[endpoint(connect_port)], mode="client"))
    try:
        yield session
    finally:
        session.close()


def matched_publisher(session: zenoh.Session, key: str, timeout: float = 5.0) -> zenoh.Publisher:
    """A publisher that has seen its subscriber, so the first put is not lost."""
    publisher = session.declare_publisher(key)
    if not wait_until(lambda: publisher.matching_status.matching, timeout):
        publisher.undeclare()
        raise TimeoutError(f"no subscriber matched {key} within {timeout} s")
    return publisher


@contextlib.contextmanager
def fleet_process(*args: str, timeout: float = 20.0) -> Iterator[subprocess.Popen[str]]:
    """`python -m vehicles_sim.ground_fleet ARGS` in its own process, once it prints READY."""
    env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "vehicles_sim.ground_fleet", *args],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        deadline = time.monotonic() + timeout
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.strip() == "READY":
                break
            if time.monotonic() > deadline:
                raise TimeoutError("robot process did not get ready")
        else:
            err = proc.stderr.read() if proc.stderr else ""
            raise RuntimeError(f"robot process exited with {proc.wait()}: {err.strip()}")
        yield proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for stream in (proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()
