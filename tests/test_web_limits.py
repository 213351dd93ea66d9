"""The live map's server under hostile local clients: the token on loopback, the connection
cap, the header timeout, and a GCS with `ulimit -n 1024` against 1,100 idle connections.

The attack: any local process could POST abort without a token; ~1,100 idle connections
took every descriptor (run.json could not be written at the drop) and 197,215 traceback
lines (80 MB) were logged in a minute; half-open requests were held with no timeout.
"""

from __future__ import annotations

import json
import os
import re
import resource
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from gcs.modules.web.limits import HEADER_TIMEOUT_S, MAX_CONNECTIONS  # noqa: E402
from tests.support.browser import wait_port
from tests.support.incidents import wide_incident
from tests.support.ports import free_port
from tests.support.process_helpers import interrupt_then_kill
from tests.support.web_stand_in import http, stand_in_server

ROOT = Path(__file__).parent.parent
IDLE_CONNECTIONS = 1_100

WEB_INCIDENT = wide_incident("Small test incident", "gcs-web-e2e")


def _closed_by_peer(sock: socket.socket, timeout: float) -> bool:
    sock.settimeout(timeout)
    try:
        return sock.recv(1024) == b""
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


def test_a_command_without_the_token_is_forbidden_on_loopback() -> None:
    sent: list = []
    with stand_in_server(token="loop-token", commands=sent) as server:
        url = f"http://127.0.0.1:{server.port}/api/command"
        abort = {"command": "abort", "vehicle": None, "confirm": True}
        assert http(url, data=abort)[0] == 403
        assert http(url + "?token=nope", data=abort)[0] == 403
        assert http(url, data=abort, headers={"Cookie": "gcs_token=nope"})[0] == 403
        assert sent == []
        assert http(url, data=abort, headers={"X-GCS-Token": "loop-token"})[0] == 200
        assert sent == [("abort", None)]


def test_the_page_sets_a_strict_httponly_cookie_from_the_printed_address() -> None:
    import urllib.request

    with stand_in_server(token="loop-token") as server:
        with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/?token=loop-token",
                                    timeout=10) as r:
            cookie = r.headers["Set-Cookie"]
        assert "gcs_token=loop-token" in cookie
        assert "HttpOnly" in cookie and "SameSite=Strict" in cookie


def test_half_open_requests_are_closed_and_connections_capped() -> None:
    with stand_in_server(token="t") as server:
        port = server.port
        # Slowloris: a request head that never ends.
        slow = socket.create_connection(("127.0.0.1", port))
        slow.sendall(b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\nX-A: ")
        start = time.monotonic()
        assert _closed_by_peer(slow, HEADER_TIMEOUT_S + 10.0)
        assert time.monotonic() - start >= HEADER_TIMEOUT_S - 0.5
        slow.close()
        # Idle connections past the cap are closed at once; the map still answers after.
        idle = [socket.create_connection(("127.0.0.1", port)) for _ in range(MAX_CONNECTIONS + 40)]
        try:
            assert _wait(lambda: server.limits.refused >= 40, 5.0), server.limits.refused
            assert server.limits.active <= MAX_CONNECTIONS
        finally:
            for sock in idle:
                sock.close()
        assert _wait(lambda: server.limits.active == 0, 5.0), server.limits.active
        assert http(f"http://127.0.0.1:{port}/api/state?token=t")[0] == 200


def _wait(predicate, timeout: float) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


class IdleCrowd:
    """`n` idle connections to the map, each reopened as soon as the server drops it."""

    def __init__(self, port: int, n: int) -> None:
        self._port, self._n = port, n
        self._stop = threading.Event()
        self.opened = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        socks: list[socket.socket] = []
        try:
            while not self._stop.is_set():
                alive = []
                for sock in socks:  # keep those the server has not closed
                    sock.setblocking(False)
                    try:
                        gone = sock.recv(1) == b""
                    except BlockingIOError:
                        gone = False
                    except OSError:
                        gone = True
                    if gone:
                        sock.close()
                    else:
                        alive.append(sock)
                socks = alive
                while len(socks) < self._n and not self._stop.is_set():
                    try:
                        socks.append(socket.create_connection(("127.0.0.1", self._port), 2.0))
                        self.opened += 1
                    except OSError:
                        break  # the port is gone (the run ended) or the backlog is full
                self._stop.wait(0.5)
        finally:
            for sock in socks:
                sock.close()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)


@pytest.mark.extended
@pytest.mark.timeout(600)
def test_1100_idle_connections_under_ulimit_1024_spare_run_json_and_the_log(tmp_path) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and hard < IDLE_CONNECTIONS + 200:
        pytest.skip(f"this process may open only {hard} descriptors")
    resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, IDLE_CONNECTIONS + 200), hard))
    scenario = tmp_path / "incident.yaml"
    scenario.write_text(yaml.safe_dump(dict(WEB_INCIDENT, incident=f"web-fd-{os.getpid()}")),
                        encoding="utf-8")
    port = free_port()
    log_path = tmp_path / "gcs.log"
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "gcs.app.cli", "plan", "--scenario", str(scenario),
             "--speedup", "4", "--web", f"127.0.0.1:{port}", "--yes",
             "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--run-dir",
             str(tmp_path / "run"), "--events", str(tmp_path / "events.jsonl"),
             "--report", str(tmp_path / "report.json")],
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT,
            env=dict(os.environ, MAVLINK20="1"),
            preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_NOFILE, (1024, 1024)))
        crowd = None
        try:
            wait_port(port, proc, timeout=300)  # the plan (an offline simulation) comes first
            crowd = IdleCrowd(port, IDLE_CONNECTIONS)
            code = proc.wait(timeout=400)
        finally:
            if crowd is not None:
                crowd.stop()
            interrupt_then_kill(proc, 20.0)
    text = log_path.read_text(encoding="utf-8", errors="replace")
    print(f"{crowd.opened} connections opened against the map, {len(text.splitlines())} "
          f"log lines, exit {code}")
    assert code == 0, text[-3000:]
    assert crowd.opened >= IDLE_CONNECTIONS, crowd.opened
    lines = text.splitlines()
    assert len(lines) < 100, f"{len(lines)} log lines:\n" + "\n".join(lines[-40:])
    assert "Traceback" not in text
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    (drop,) = [e for e in events if e["type"] == "drop"]
    assert not [e for e in events if e["type"] == "warning"
                and "cannot write" in e.get("message", "")]
    record = json.loads((tmp_path / "run" / "run.json").read_text())
    assert record["launch_t"] is not None and max(record["ground"]["t"]) > drop["t"]
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["web"]["token_required"] is True
    # The printed address carries the token, as Jupyter's does.
    assert re.search(rf"http://127\.0\.0\.1:{port}/\?token=\S{{20,}}", text)
