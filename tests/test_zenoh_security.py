"""The secured Zenoh fleet: certificates, passwords and the router's ACL, with real sessions.

A router (a Python session in router mode, as `gcs router` runs it) on a free loopback TLS
port enforces what `gcs keys zenoh` wrote. Denials are checked without sleeping: after a
forbidden message, the same sender sends an allowed one on the same link; once the allowed
one has arrived, the forbidden one would have arrived before it had the router passed it.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import stat
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from gcs.app.cli import main as gcs_main
from protocol.zenoh_security import (
    FleetFiles,
    cert_pem,
    key_pem,
    make_ca,
    make_cert,
    write_fleet,
)
from protocol.zenoh_session import (
    ZenohConfigError,
    ZenohSettings,
    config_from_args,
    open_session,
)
from tests.support.gcs_runs import BIN
from tests.support.process_helpers import interrupt_then_kill
from tests.support.zenoh_helpers import free_port, wait_until

ROBOTS = ["ugv-1", "ugv-2"]


def _fleet(tmp: Path, auth: str = "mtls") -> FleetFiles:
    incident = f"sec-{uuid.uuid4().hex[:10]}"
    return write_fleet(tmp, incident, ROBOTS, auth=auth, listen=f"tls/127.0.0.1:{free_port()}")


def _session(path: Path) -> zenoh.Session:
    return open_session(config_from_args(None, str(path)))


@contextlib.contextmanager
def _secured(tmp: Path, auth: str = "mtls") -> Iterator[FleetFiles]:
    files = _fleet(tmp, auth)
    router = _session(files.router_config)
    try:
        yield files
    finally:
        router.close()


@contextlib.contextmanager
def _clients(files: FleetFiles, *names: str) -> Iterator[list[zenoh.Session]]:
    sessions: list[zenoh.Session] = []
    try:
        for name in names:
            sessions.append(_session(files.clients[name]))
        yield sessions
    finally:
        for s in sessions:
            s.close()


def _config_without(path: Path, *tls_keys: str, auth: bool = False) -> ZenohSettings:
    """A client config from `path` with some of its credentials taken out."""
    body = json.loads(path.read_text().split("\n", 1)[1])  # after the // header line
    for key in tls_keys:
        body["transport"]["link"]["tls"].pop(key, None)
    if auth:
        body["transport"].pop("auth", None)
    return ZenohSettings(json.dumps(body), f"{path.name} without {tls_keys or 'auth'}")


@pytest.fixture(scope="module")
def mtls(tmp_path_factory) -> Iterator[FleetFiles]:
    with _secured(tmp_path_factory.mktemp("mtls")) as files:
        yield files


def _keys(files: FleetFiles, robot: str) -> dict[str, str]:
    ground = f"hazmat/{files.incident}/ground"
    return {"pose": f"{ground}/{robot}/pose", "goal": f"{ground}/{robot}/goal",
            "token": f"{ground}/{robot}", "all_poses": f"{ground}/*/pose",
            "all_tokens": f"{ground}/*", "events": f"hazmat/{files.incident}/events"}


def test_a_robot_cannot_publish_another_robots_pose(mtls):
    k1, k2 = _keys(mtls, "ugv-1"), _keys(mtls, "ugv-2")
    seen: queue.Queue[str] = queue.Queue()
    with _clients(mtls, "gcs", "ugv-1") as (gcs, ugv1):
        gcs.declare_subscriber(k1["all_poses"], lambda s: seen.put(str(s.key_expr)))
        forged = ugv1.declare_publisher(k2["pose"])
        own = ugv1.declare_publisher(k1["pose"])
        assert wait_until(lambda: own.matching_status.matching, 5.0)
        forged.put(b'{"enu": [0, 0], "t": 1}')
        own.put(b'{"enu": [1, 1], "t": 1}')
        assert seen.get(timeout=5.0) == k1["pose"]  # ugv-1 may publish its own pose
        assert seen.empty()


def test_a_robot_cannot_publish_or_take_another_robots_goal(mtls):
    k1, k2 = _keys(mtls, "ugv-1"), _keys(mtls, "ugv-2")
    to_ugv2: queue.Queue[bytes] = queue.Queue()
    to_ugv1: queue.Queue[bytes] = queue.Queue()
    seen: queue.Queue[str] = queue.Queue()
    # Two sessions of ugv-1: one forges, one eavesdrops (a session delivers its own puts
    # to its own subscribers without the router, which would say nothing about the ACL).
    with _clients(mtls, "gcs", "ugv-1", "ugv-1", "ugv-2") as (gcs, forger, thief, ugv2):
        ugv2.declare_subscriber(k2["goal"], lambda s: to_ugv2.put(s.payload.to_bytes()))
        thief.declare_subscriber(k2["goal"], lambda s: to_ugv1.put(s.payload.to_bytes()))
        thief.declare_subscriber(k1["goal"], lambda s: to_ugv1.put(s.payload.to_bytes()))
        gcs.declare_subscriber(k1["all_poses"], lambda s: seen.put(str(s.key_expr)))
        goal1, goal2 = gcs.declare_publisher(k1["goal"]), gcs.declare_publisher(k2["goal"])
        assert wait_until(lambda: goal1.matching_status.matching, 5.0)
        assert wait_until(lambda: goal2.matching_status.matching, 5.0)

        forger.put(k2["goal"], b"forged")
        forger.put(k1["pose"], b"after the forged goal")
        assert seen.get(timeout=5.0) == k1["pose"]  # the router has handled the forged goal
        goal2.put(b"for ugv-2")
        assert to_ugv2.get(timeout=5.0) == b"for ugv-2"  # the real goal, no forged one first
        goal1.put(b"for ugv-1")
        assert to_ugv1.get(timeout=5.0) == b"for ugv-1"  # its own, not ugv-2's before it
        assert to_ugv2.empty() and to_ugv1.empty()


def test_a_robot_cannot_announce_another_robot(mtls):
    k1, k2 = _keys(mtls, "ugv-1"), _keys(mtls, "ugv-2")
    alive: queue.Queue[str] = queue.Queue()
    with _clients(mtls, "gcs", "ugv-1") as (gcs, ugv1):
        gcs.liveliness().declare_subscriber(k1["all_tokens"],
                                            lambda s: alive.put(str(s.key_expr)), history=True)
        # A round trip first: a token declared while the subscriber's history request is
        # still in flight can be missed (zenoh 1.10, with or without ACL).
        list(gcs.liveliness().get(k1["all_tokens"]))
        ugv1.liveliness().declare_token(k2["token"])
        ugv1.liveliness().declare_token(k1["token"])
        assert alive.get(timeout=5.0) == k1["token"]
        # ugv-1's token may come twice (history and live declaration), ugv-2's never.
        assert {alive.get_nowait() for _ in range(alive.qsize())} <= {k1["token"]}


def test_the_operator_follows_events_and_robots_do_not(mtls):
    k1 = _keys(mtls, "ugv-1")
    to_operator: queue.Queue[bytes] = queue.Queue()
    to_robot: queue.Queue[bytes] = queue.Queue()
    with _clients(mtls, "gcs", "operator", "ugv-1") as (gcs, operator, ugv1):
        operator.declare_subscriber(k1["events"], lambda s: to_operator.put(s.payload.to_bytes()))
        ugv1.declare_subscriber(k1["events"], lambda s: to_robot.put(s.payload.to_bytes()))
        ugv1.declare_subscriber(k1["goal"], lambda s: to_robot.put(s.payload.to_bytes()))
        events, goal = gcs.declare_publisher(k1["events"]), gcs.declare_publisher(k1["goal"])
        assert wait_until(lambda: events.matching_status.matching, 5.0)
        assert wait_until(lambda: goal.matching_status.matching, 5.0)
        events.put(b'{"type": "drop"}')
        goal.put(b"a goal")  # after the event on the robot's link: the event would be first
        assert to_operator.get(timeout=5.0) == b'{"type": "drop"}'
        assert to_robot.get(timeout=5.0) == b"a goal"
        assert to_robot.empty()


def test_the_operator_commands_the_gcs_but_cannot_put_a_goal(mtls):
    """Under the secured router the operator's identity took ugv-1 over with one goal-seq
    jump: the identity that sends commands is no longer the one that steers robots."""
    k1 = _keys(mtls, "ugv-1")
    commands = f"hazmat/{mtls.incident}/commands"
    to_gcs: queue.Queue[bytes] = queue.Queue()
    to_robot: queue.Queue[bytes] = queue.Queue()
    with _clients(mtls, "gcs", "operator", "ugv-1") as (gcs, operator, ugv1):
        gcs.declare_subscriber(commands, lambda s: to_gcs.put(s.payload.to_bytes()))
        ugv1.declare_subscriber(k1["goal"], lambda s: to_robot.put(s.payload.to_bytes()))
        command = operator.declare_publisher(commands)
        goal = gcs.declare_publisher(k1["goal"])
        assert wait_until(lambda: command.matching_status.matching, 5.0)
        assert wait_until(lambda: goal.matching_status.matching, 5.0)
        forged = json.dumps({"enu": [-300.0, -300.0], "seq": 2**62, "t": 0.0}).encode()
        operator.put(k1["goal"], forged)
        operator.put(k1["pose"], b'{"enu": [0, 0], "t": 1}')
        command.put(b'{"command": "hold", "id": "x", "t": 1}')
        assert to_gcs.get(timeout=5.0) == b'{"command": "hold", "id": "x", "t": 1}'
        goal.put(b"the GCS's goal")  # the forged one, had it passed, would be before it
        assert to_robot.get(timeout=5.0) == b"the GCS's goal"
        assert to_robot.empty()


def test_a_client_without_a_certificate_is_refused(mtls):
    no_cert = _config_without(mtls.clients["gcs"], "connect_certificate", "connect_private_key",
                              "enable_mtls")
    with pytest.raises(ZenohConfigError, match="cannot open a zenoh session"):
        open_session(no_cert).close()


def test_a_certificate_from_another_ca_is_refused(mtls, tmp_path):
    rogue = make_ca("rogue CA")
    key, cert = make_cert(rogue, "gcs")  # the right name, the wrong signer
    (tmp_path / "gcs.pem").write_bytes(cert_pem(cert))
    (tmp_path / "gcs.key.pem").write_bytes(key_pem(key))
    body = json.loads(mtls.clients["gcs"].read_text().split("\n", 1)[1])
    body["transport"]["link"]["tls"]["connect_certificate"] = str(tmp_path / "gcs.pem")
    body["transport"]["link"]["tls"]["connect_private_key"] = str(tmp_path / "gcs.key.pem")
    with pytest.raises(ZenohConfigError, match="cannot open a zenoh session"):
        open_session(ZenohSettings(json.dumps(body), "rogue gcs")).close()


def test_usrpwd_wrong_password_refused_right_one_accepted(tmp_path):
    with _secured(tmp_path, auth="usrpwd") as files:
        body = json.loads(files.clients["ugv-1"].read_text().split("\n", 1)[1])
        body["transport"]["auth"]["usrpwd"]["password"] = "not-the-password"
        with pytest.raises(ZenohConfigError, match="cannot open a zenoh session"):
            open_session(ZenohSettings(json.dumps(body), "wrong password")).close()
        with pytest.raises(ZenohConfigError, match="cannot open a zenoh session"):
            open_session(_config_without(files.clients["ugv-1"], auth=True)).close()
        k1, k2 = _keys(files, "ugv-1"), _keys(files, "ugv-2")
        seen: queue.Queue[str] = queue.Queue()
        with _clients(files, "gcs", "ugv-1") as (gcs, ugv1):
            gcs.declare_subscriber(k1["all_poses"], lambda s: seen.put(str(s.key_expr)))
            own = ugv1.declare_publisher(k1["pose"])
            assert wait_until(lambda: own.matching_status.matching, 5.0)
            ugv1.put(k2["pose"], b"forged")  # the ACL holds by user name too
            own.put(b"own")
            assert seen.get(timeout=5.0) == k1["pose"]
            assert seen.empty()


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_keys_zenoh_writes_private_files_0600_and_prints_no_secret(tmp_path, capsys):
    out = tmp_path / "keys"
    assert gcs_main(["keys", "zenoh", "--out", str(out), "--incident", "inc-1",
                     "--robots", "ugv-1,ugv-2", "--auth", "usrpwd"]) == 0
    printed = capsys.readouterr()
    passwords = [line.split(":", 1)[1] for line in
                 (out / "credentials.txt").read_text().splitlines()]
    assert len(passwords) == 4 and len(set(passwords)) == 4  # gcs, operator, 2 robots
    assert not any(p in printed.out + printed.err for p in passwords)
    for name in ("credentials.txt", "gcs.json5", "operator.json5", "ugv-1.json5",
                 "router.json5", "ca.key.pem",
                 "router.key.pem"):
        assert _mode(out / name) == 0o600, name
    router = json.loads((out / "router.json5").read_text().split("\n", 1)[1])
    assert Path(router["transport"]["auth"]["usrpwd"]["dictionary_file"]).is_absolute()
    assert router["access_control"]["default_permission"] == "deny"
    for rule in router["access_control"]["rules"]:
        assert all(k.startswith("hazmat/inc-1/") for k in rule["key_exprs"]), rule

    mtls_out = tmp_path / "mtls"
    assert gcs_main(["keys", "zenoh", "--out", str(mtls_out), "--incident", "inc-1",
                     "--robots", "ugv-1"]) == 0
    capsys.readouterr()
    client = json.loads((mtls_out / "ugv-1.json5").read_text().split("\n", 1)[1])
    tls = client["transport"]["link"]["tls"]
    assert client["mode"] == "client" and client["connect"]["endpoints"] == [
        "tls/127.0.0.1:7447"]
    for key in ("root_ca_certificate", "connect_certificate", "connect_private_key"):
        assert Path(tls[key]).is_absolute() and Path(tls[key]).is_file()
    assert _mode(Path(tls["connect_private_key"])) == 0o600
    assert _mode(mtls_out / "ugv-1.json5") == 0o644  # no secret inside, only paths


@pytest.mark.parametrize("argv, needle", [
    (["--robots", "ugv/1"], "--robots"),
    (["--robots", "ugv-1,ugv-1"], "twice"),
    (["--robots", "gcs"], "GCS"),
    (["--robots", "ugv-1", "--listen", "tcp/127.0.0.1:7447"], "--listen"),
    (["--robots", "ugv-1", "--listen", "tls/0.0.0.0:7447"], "--connect"),
])
def test_keys_zenoh_bad_flags_are_one_line_and_exit_2(tmp_path, capsys, argv, needle):
    code = gcs_main(["keys", "zenoh", "--out", str(tmp_path / "k"), "--incident", "i", *argv])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1


def test_keys_zenoh_refuses_to_overwrite_without_force(tmp_path, capsys):
    args = ["keys", "zenoh", "--out", str(tmp_path), "--incident", "i", "--robots", "ugv-1"]
    assert gcs_main(args) == 0
    before = (tmp_path / "ca.pem").read_bytes()
    assert gcs_main(args) == 2
    assert "--force" in capsys.readouterr().err
    assert (tmp_path / "ca.pem").read_bytes() == before
    assert gcs_main([*args, "--force"]) == 0
    assert (tmp_path / "ca.pem").read_bytes() != before


def test_keys_new_writes_a_private_64_hex_key_and_never_prints_it(tmp_path, capsys):
    path = tmp_path / "signing.key"
    assert gcs_main(["keys", "new", str(path)]) == 0
    printed = capsys.readouterr()
    key = path.read_text().strip()
    assert len(key) == 64 and bytes.fromhex(key)
    assert _mode(path) == 0o600
    assert key not in printed.out + printed.err
    assert gcs_main(["keys", "new", str(path)]) == 2  # never overwritten by accident
    assert "--force" in capsys.readouterr().err
    assert path.read_text().strip() == key
    os.chmod(path, 0o644)
    assert gcs_main(["keys", "new", str(path), "--force"]) == 0
    assert path.read_text().strip() != key and _mode(path) == 0o600


def test_gcs_router_serves_until_sigterm_and_rejects_a_bad_file(tmp_path):
    files = _fleet(tmp_path / "keys")
    cmd = [sys.executable, "-m", "gcs.app.cli", "router", "--config"]
    bad = subprocess.run([*cmd, str(files.clients["gcs"])], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert "router" in bad.stderr
    proc = subprocess.Popen([*cmd, str(files.router_config)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert files.listen in line and "access control on" in line
        with _clients(files, "gcs"):  # it serves: an identity can join
            pass
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err


# slow: the Sarasota mission at 60x through `gcs router`, robots each with their own identity
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sarasota_run_completes_through_the_secured_router(tmp_path):
    from gcs.zenoh.live_coverage import LiveCoverage
    from planner.scenario import load

    sarasota = Path(__file__).resolve().parents[1] / "configs" / "sarasota.yaml"
    LiveCoverage(load(sarasota)).warm_up()  # compile here, not inside the timed run
    assert gcs_main(["keys", "zenoh", "--out", str(tmp_path / "keys"), "--scenario",
                     str(sarasota), "--listen", f"tls/127.0.0.1:{free_port()}"]) == 0
    keys = tmp_path / "keys"
    env = dict(os.environ, MAVLINK20="1")
    port = free_port()
    procs: list[subprocess.Popen[str]] = []
    try:
        router = subprocess.Popen([str(BIN / "gcs"), "router", "--config",
                                   str(keys / "router.json5")],
                                  stdout=subprocess.PIPE, text=True, env=env)
        procs.append(router)
        assert router.stdout is not None and "listening" in router.stdout.readline()
        sim = subprocess.Popen(
            [str(BIN / "vehicles-sim"), "--scenario", str(sarasota), "--speedup", "60",
             "--base-port", str(port), "--gps-delay", "5", "--zenoh-identities", str(keys)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )
        procs.append(sim)
        assert sim.stdout is not None
        lines = [sim.stdout.readline() for _ in range(3)]
        assert "one session per robot" in lines[-1], lines
        run = subprocess.run(
            [str(BIN / "gcs"), "plan", "--scenario", str(sarasota), "--speedup", "60",
             "--connect", f"tcp:127.0.0.1:{port}", "--zenoh-config", str(keys / "gcs.json5"),
             "--yes", "--run-dir", str(tmp_path / "run")],
            capture_output=True, text=True, timeout=240, env=env, stdin=subprocess.DEVNULL,
        )
        assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    finally:
        for proc in reversed(procs):
            interrupt_then_kill(proc, 20.0)
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["completed"] is True and report["failures"] == []
    assert report["ground_converged"] is True
    vehicles = {v["id"] for v in report["vehicles"]}
    assert {"drone-1", "ugv-1", "ugv-2", "ugv-3", "sensor-1"} <= vehicles
    # The dropped sensor joined with its own identity and was steered.
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").open()]
    assert any(ev["type"] == "ground_goal" and ev.get("vehicle") == "sensor-1" for ev in events)
    assert sim.returncode == 0 and router.returncode == 0
