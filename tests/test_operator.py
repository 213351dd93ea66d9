"""Operator commands: hold, resume, rtl, land, abort, from the console keys, from `gcs command`
over Zenoh and on Ctrl-C, against the simulated ArduCopter and the PX4-like vehicle.

End to end: `gcs plan` runs in its own process (as an operator runs it) and `gcs command`
in others; what the drones did is read back from the run's tlog (both directions, wall-time
stamps) and from the PX4-like vehicle's own record, in vehicle time.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import signal
import struct
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

import pytest
import yaml

from gcs.ui.console_keys import KeyCommands
from protocol import ground as proto
from protocol.mavlink import mavutil
from tests.support.events import read_events
from tests.support.incidents import two_drone_incident
from tests.support.px4_like_vehicle import (
    SUB_LOITER,
    SUB_MISSION,
    SUB_RTL,
    Px4LikeVehicle,
    px4_mode,
)

SPEEDUP = 10.0
PY = [sys.executable, "-m", "gcs.app.cli"]
ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(ROOT))


# The keys, without a terminal -----------------------------------------------------------

def test_keys_for_all_drones_one_drone_and_abort_with_its_question():
    sent: list[tuple[str, str | None]] = []
    shown: list[str | None] = []
    keys = KeyCommands(["drone-1", "drone-2"], lambda c, v: sent.append((c, v)), shown.append)
    assert "h hold" in shown[-1] and "1 drone-1" in shown[-1] and "2 drone-2" in shown[-1]
    keys.press("h")
    assert sent == [("hold", None)]
    keys.press("2")
    assert keys.selected == "drone-2" and "[drone-2]" in shown[-1]
    keys.press("r")
    assert sent[-1] == ("resume", "drone-2") and keys.selected is None  # one command, then all
    keys.press("1")
    keys.press("\x1b")  # Esc: back to every drone
    keys.press("t")
    assert sent[-1] == ("rtl", None)
    keys.press("1")
    keys.press("l")
    assert sent[-1] == ("land", "drone-1")
    keys.press("a")
    assert keys.confirming_abort and "ABORT" in shown[-1] and len(sent) == 4
    keys.press("n")  # anything but y: not sent
    assert len(sent) == 4 and "abort cancelled" in shown[-1]
    keys.press("a")
    keys.press("y")
    assert sent[-1] == ("abort", None)
    keys.press("9")
    assert "no drone 9" in shown[-1] and keys.selected is None
    assert keys.press("x") is None and len(sent) == 5  # other keys do nothing


# The wire ---------------------------------------------------------------------------------

def test_command_codec_round_trip_and_refusals():
    assert proto.commands_key("sarasota") == "hazmat/sarasota/commands"
    payload = proto.encode_command("hold", "drone-1", "req1", 1.7e9)
    assert proto.decode_command(payload) == proto.OperatorCommand("hold", "drone-1", "req1",
                                                                  1.7e9)
    assert proto.decode_command(proto.encode_command("abort", None, "r2", 5.0)).vehicle is None
    bad = [b'{"command":"explode","id":"a","t":1}', b'{"command":"hold","t":1}',
           b'{"command":"hold","id":"a/b","t":1}', b'{"command":"hold","id":"a"}',
           b'{"command":"hold","id":"a","t":1,"vehicle":"*"}',
           b'{"command":"abort","id":"a","t":1,"vehicle":"drone-1"}',
           b'{"command":"hold","id":"a","t":NaN}', b"[1]", b"\xff"]
    for raw in bad:
        with pytest.raises(proto.ProtocolError):
            proto.decode_command(raw)
    with pytest.raises(proto.ProtocolError):
        proto.encode_command("abort", "drone-1", "r", 1.0)


def _gcs_command(*argv: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*PY, "command", *argv], capture_output=True, text=True,
                          timeout=timeout, env=ENV, stdin=subprocess.DEVNULL, cwd=ROOT)


def _gcs_command_here(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    """`gcs command` in this process; the signal handlers `main` installs are put back."""
    from gcs.app.cli import main

    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    capsys.readouterr()
    try:
        try:
            code = main(["command", *argv])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
    return code, capsys.readouterr().err


def test_gcs_command_refuses_bad_input_in_one_line(free_port, capsys):
    cases = [(["--incident", "a/b", "hold"], "--incident"),
             (["--incident", "x", "--vehicle", "d*", "hold"], "--vehicle"),
             (["--incident", "x", "--vehicle", "drone-1", "abort", "--yes"], "for one drone"),
             (["--incident", "x", "abort"], "pass --yes"),
             (["--incident", "x", "--zenoh", "tcp/nowhere", "hold"], "--zenoh"),
             (["--incident", "x", "--timeout", "-1", "hold"], "--timeout")]
    # The first through a real process; the rest in this one (argument checks only: a
    # process each cost ~1.5 s).
    done = _gcs_command(*cases[0][0])
    assert done.returncode == 2, (cases[0][0], done.stderr)
    assert cases[0][1] in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    for argv, said in cases[1:]:
        code, err = _gcs_command_here(capsys, *argv)
        assert code == 2, (argv, err)
        assert said in err and len(err.strip().splitlines()) == 1, err
    # Nothing listening there: not a user error, but nothing acked either.
    done = _gcs_command("--incident", "x", "--zenoh", f"tcp/127.0.0.1:{free_port()}", "hold")
    assert done.returncode == 1 and "Traceback" not in done.stderr


# Reading what happened back from the tlog ---------------------------------------------------

def _tlog_messages(path: Path) -> list:
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (m := log.recv_match()) is not None:
        out.append(m)
    log.close()
    return out


class Flight:
    """One drone's GLOBAL_POSITION_INT track and the GCS's mode commands, from its tlog."""

    def __init__(self, path: Path, sysid: int) -> None:
        msgs = _tlog_messages(path)
        self.positions = [(m._timestamp, m.time_boot_ms / 1000.0, m.lat / 1e7, m.lon / 1e7,
                           (m.vx ** 2 + m.vy ** 2) ** 0.5 / 100.0) for m in msgs
                          if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == sysid]
        self.mode_commands = [(m._timestamp, int(m.param2)) for m in msgs
                              if m.get_type() == "COMMAND_LONG" and m.get_srcSystem() == 255
                              and m.command == 176 and m.target_system == sysid]
        self.acks = [m._timestamp for m in msgs if m.get_type() == "COMMAND_ACK"
                     and m.get_srcSystem() == sysid and m.command == 176]

    def vehicle_t(self, wall: float) -> float:
        """The drone's time at a wall-clock moment, from the position just before it."""
        before = [p for p in self.positions if p[0] <= wall]
        w, t = before[-1][:2]
        return t + (wall - w) * SPEEDUP

    def between(self, t0: float, t1: float) -> list[tuple]:
        return [p for p in self.positions if t0 <= p[1] <= t1]

    def sent_mode(self, custom_mode: int, nth: int = 0) -> float:
        return [w for w, mode in self.mode_commands if mode == custom_mode][nth]

    def ack_delay_s(self, sent_wall: float) -> float:
        """Vehicle seconds from the command to its COMMAND_ACK."""
        ack = min(w for w in self.acks if w >= sent_wall)
        return (ack - sent_wall) * SPEEDUP


def _span_m(points: list[tuple]) -> float:
    lat0 = points[0][2]
    es = [p[3] * 111_320.0 * math.cos(math.radians(lat0)) for p in points]
    ns = [p[2] * 111_320.0 for p in points]
    return max(max(es) - min(es), max(ns) - min(ns))


def _wait_events(path: Path, proc: subprocess.Popen, predicate, timeout: float = 90) -> list:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while True:
        if path.exists():
            events = read_events(path)
            if predicate(events):
                return events
        assert proc.poll() is None, "gcs plan ended early"
        assert time.monotonic() < deadline, "the events never came"
        time.sleep(0.05)


def _climbed(*drones: str):  # type: ignore[no-untyped-def]
    """Every drone has finished its take-off (mission item 1 reached)."""
    def check(events: list) -> bool:
        done = {e["vehicle"] for e in events if e["type"] == "waypoint_reached"
                and e.get("seq") == 1}
        return set(drones) <= done
    return check


def _start_plan(tmp_path: Path, incident: dict, zport: int, *extra: str,
                **popen) -> subprocess.Popen:  # type: ignore[no-untyped-def]
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(yaml.safe_dump(incident), encoding="utf-8")
    argv = [*PY, "plan", "--scenario", str(scenario), "--speedup", str(SPEEDUP),
            "--run-dir", str(tmp_path / "run"), *extra]
    if "--connect" not in extra:
        argv += ["--zenoh-listen", f"tcp/127.0.0.1:{zport}"]
    popen.setdefault("stdout", subprocess.PIPE)
    popen.setdefault("stderr", subprocess.PIPE)
    popen.setdefault("stdin", subprocess.DEVNULL)
    return subprocess.Popen(argv, text=popen.pop("text", True), env=ENV, cwd=ROOT, **popen)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()


# ArduCopter (the simulator): gcs command from another process -------------------------------

# slow: a two-drone sortie at 10x with commands in flight, ~40 s. Extended: its 1 s of
# vehicle time for an ack is 0.1 s of wall time, and beside two CPU burners one ack came
# 17.3 s (1.7 s of wall time) after the command.
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.serial  # timing of a terminal and of acks: run alone (dev.sh test)
@pytest.mark.timeout(300)
def test_hold_one_then_all_and_resume_from_another_process_on_the_simulator(tmp_path,
                                                                            free_port):
    zport = free_port()
    incident = two_drone_incident(f"op-sim-{os.getpid()}")
    plan = _start_plan(tmp_path, incident, zport)
    events_path = tmp_path / "run" / "events.jsonl"
    zenoh = ["--incident", incident["incident"], "--zenoh", f"tcp/127.0.0.1:{zport}"]
    try:
        _wait_events(events_path, plan, _climbed("drone-1", "drone-2"))
        one = _gcs_command(*zenoh, "--vehicle", "drone-1", "hold")
        assert one.returncode == 0, one.stdout + one.stderr
        assert one.stdout.splitlines() == [
            "drone-1: hold acked (BRAKE: COMMAND_ACK MAV_RESULT_ACCEPTED)"]
        time.sleep(1.0)  # 10 s of vehicle time with drone-1 held and drone-2 flying on
        both = _gcs_command(*zenoh, "hold")
        assert both.returncode == 0, both.stdout + both.stderr
        assert sorted(both.stdout.splitlines()) == [
            f"drone-{i}: hold acked (BRAKE: COMMAND_ACK MAV_RESULT_ACCEPTED)" for i in (1, 2)]
        time.sleep(0.6)
        resumed = _gcs_command(*zenoh, "resume")
        assert resumed.returncode == 0 and len(resumed.stdout.splitlines()) == 2, resumed.stderr
        out, err = plan.communicate(timeout=200)
    finally:
        _stop(plan)
    assert plan.returncode == 0, out[-2000:] + err[-2000:]
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert sorted(d["vehicle"] for d in report["drops"]) == ["drone-1", "drone-2"]  # resumed
    ops = [e for e in read_events(events_path) if e["type"] == "operator_command"]
    assert [(e["command"], e["vehicle"], e["acked"], e["of"]) for e in ops][:1] == [
        ("hold", "drone-1", True, 1)]
    assert all(e["source"] == "zenoh" and e["id"] for e in ops) and len(ops) == 5
    assert len(report["operator_commands"]) == 5

    tlogs = sorted((tmp_path / "run").glob("link*.tlog"))
    d1, d2 = Flight(tlogs[0], 3), Flight(tlogs[1], 4)
    brake, auto = 17, 3  # ArduCopter's hold is BRAKE (a LOITER without a pilot sinks)
    sent = d1.sent_mode(brake)
    assert d1.ack_delay_s(sent) < 1.0  # acked within a second of vehicle time
    t_hold = d1.vehicle_t(sent)
    speed_before = max(p[4] for p in d1.between(t_hold - 2.0, t_hold))
    assert speed_before > 3.0
    after_1s = d1.between(t_hold + 1.0, t_hold + 1.5)
    assert after_1s and max(p[4] for p in after_1s) < speed_before - 1.0  # slowing within 1 s
    held = d1.between(t_hold + 3.0, t_hold + 9.0)
    assert _span_m(held) < 1.0 and max(p[4] for p in held) < 0.3  # and stays there
    # drone-2 was not told anything: it flew on meanwhile.
    w3, w9 = sent + 3.0 / SPEEDUP, sent + 9.0 / SPEEDUP
    d2_meanwhile = [p for p in d2.positions if w3 <= p[0] <= w9]
    assert min(p[4] for p in d2_meanwhile) > 3.0
    # Both held, then both resumed: on its way again within a second or two of vehicle time.
    t_resume = d2.vehicle_t(d2.sent_mode(auto))
    assert d2.ack_delay_s(d2.sent_mode(auto)) < 1.0
    assert max(p[4] for p in d2.between(t_resume + 0.5, t_resume + 2.0)) > 1.5


def fast_drone_incident(incident: str) -> dict:
    """One drone planned at 15 m/s, above ArduCopter's WPNAV_SPEED default (10 m/s), on a
    ~740 m leg to its drop: long enough to hold and resume in mid-cruise at 10x."""
    inc = two_drone_incident(incident, n_drones=1)
    inc["region"] = {"xmin": -600, "xmax": 600, "ymin": -600, "ymax": 600}
    inc["staging"] = [-500, -500]
    inc["importance"]["spill"] = [400.0, 300.0]
    inc["agents"][0]["speed_mps"] = 15
    inc["agents"][1]["start"], inc["agents"][2]["start"] = [-450, -450], [-450, 450]
    return inc


# slow: one sortie at 10x with a hold and a resume in mid-cruise, ~25 s
@pytest.mark.extended
@pytest.mark.timeout(300)
def test_resume_flies_the_plans_speed_again_on_the_simulator(tmp_path, free_port):
    """ArduCopter re-enters AUTO at WPNAV_SPEED (the mission's DO_CHANGE_SPEED is behind it):
    after resume the GCS sets the plan's speed again, and the drone flies it."""
    zport = free_port()
    incident = fast_drone_incident(f"op-speed-{os.getpid()}")
    planned = float(incident["agents"][0]["speed_mps"])
    plan = _start_plan(tmp_path, incident, zport)
    events_path = tmp_path / "run" / "events.jsonl"
    zenoh = ["--incident", incident["incident"], "--zenoh", f"tcp/127.0.0.1:{zport}"]
    try:
        _wait_events(events_path, plan, _climbed("drone-1"))
        time.sleep(0.5)  # 5 s of vehicle time at cruise
        held = _gcs_command(*zenoh, "hold")
        assert held.returncode == 0, held.stdout + held.stderr
        time.sleep(0.5)
        resumed = _gcs_command(*zenoh, "resume")
        assert resumed.returncode == 0, resumed.stdout + resumed.stderr
        assert resumed.stdout.strip() == (
            "drone-1: resume acked (AUTO: COMMAND_ACK MAV_RESULT_ACCEPTED; speed 15 m/s "
            "restored (DO_CHANGE_SPEED MAV_RESULT_ACCEPTED))")
        out, err = plan.communicate(timeout=200)
    finally:
        _stop(plan)
    assert plan.returncode == 0, out[-2000:] + err[-2000:]
    (tlog,) = sorted((tmp_path / "run").glob("link*.tlog"))
    d1 = Flight(tlog, 3)
    brake, auto = 17, 3
    t_hold, t_resume = d1.vehicle_t(d1.sent_mode(brake)), d1.vehicle_t(d1.sent_mode(auto))
    before = [p[4] for p in d1.between(t_hold - 3.0, t_hold - 0.5)]
    assert before and min(before) > 0.9 * planned  # cruising at the plan's speed
    events = read_events(events_path)
    drop_t = next(e["t"] for e in events if e["type"] == "drop")
    # Past the acceleration, until the drop waypoint: the plan's speed, not WPNAV_SPEED's 10.
    after = sorted(p[4] for p in d1.between(t_resume + 6.0, drop_t - 3.0))
    assert len(after) > 20, (t_resume, drop_t)
    assert after[len(after) // 2] == pytest.approx(planned, rel=0.10), after
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    cruise = report["vehicles"][0]["cruise_mps"]
    assert cruise["planned"] == planned and cruise["flown"] == pytest.approx(planned, rel=0.10)
    assert not [e for e in events if e["type"] == "warning" and "cruised at" in e["message"]]


# PX4: hold, resume and abort --------------------------------------------------------------

# slow: a sortie on the PX4-like vehicle at 10x with commands in flight, ~25 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_hold_resume_and_abort_on_the_px4_like_vehicle(tmp_path, free_port):
    incident = two_drone_incident(f"op-px4-{os.getpid()}", n_drones=1)
    origin = incident["origin"]
    from planner.geo import enu2_to_latlon
    from planner.scenario import from_dict

    lat, lon = enu2_to_latlon(tuple(incident["staging"]), from_dict(incident).origin)
    vehicle = Px4LikeVehicle("tcpin:127.0.0.1:0", sysid=3, speedup=SPEEDUP,
                             home=(lat, lon, origin["alt_m"]), cruise_mps=4.0).start()
    zport = free_port()
    plan = _start_plan(tmp_path, incident, zport, "--connect",
                       f"tcp:127.0.0.1:{vehicle.local_port}", "--yes",
                       "--zenoh-listen", f"tcp/127.0.0.1:{zport}")
    events_path = tmp_path / "run" / "events.jsonl"
    zenoh = ["--incident", incident["incident"], "--zenoh", f"tcp/127.0.0.1:{zport}"]
    try:
        _wait_events(events_path, plan, _climbed("drone-1"))
        held = _gcs_command(*zenoh, "hold")
        assert held.returncode == 0, held.stdout + held.stderr
        assert held.stdout.strip() == ("drone-1: hold acked (AUTO.LOITER: COMMAND_ACK "
                                       "MAV_RESULT_ACCEPTED)")
        time.sleep(0.5)
        assert _gcs_command(*zenoh, "resume").returncode == 0
        assert _gcs_command(*zenoh, "hold").returncode == 0  # held again, then sent home
        aborted = _gcs_command(*zenoh, "abort", "--yes")
        assert aborted.returncode == 0, aborted.stdout + aborted.stderr
        assert "drone-1: abort acked (AUTO.RTL" in aborted.stdout
        out, err = plan.communicate(timeout=200)
    finally:
        _stop(plan)
        vehicle.close()
    # Read on the vehicle's own clock: what it was told and where it was.
    modes = vehicle.modes_commanded
    t_hold = next(t for m, t in modes if m == px4_mode(4, SUB_LOITER))
    t_resume = next(t for m, t in modes if m == px4_mode(4, SUB_MISSION) and t > t_hold)
    t_rtl = next(t for m, t in modes if m == px4_mode(4, SUB_RTL))
    track = vehicle.track
    moving_before = [p for p in track if t_hold - 1.0 <= p[0] < t_hold]
    assert _moved(moving_before) > 2.0
    still = [p for p in track if t_hold + 0.2 <= p[0] <= min(t_hold + 4.0, t_resume)]
    assert len(still) > 10 and _moved(still) < 0.05  # stopped at once and held
    assert _moved([_at(track, t_resume), _at(track, t_resume + 1.0)]) > 1.0  # on its way
    # and told its mission's speed again (PX4's navigator takes DO_CHANGE_SPEED in flight)
    assert [v for v, t in vehicle.speed_commands if t >= t_resume][:1] == [4.0]
    home = [math.hypot(p[1], p[2]) for p in (_at(track, t_rtl), _at(track, t_rtl + 1.0))]
    assert home[1] < home[0] - 1.0  # heading home within a second
    assert not vehicle.armed and vehicle.rtl_commands == 1  # home and landed
    ops = [(e["command"], e["acked"]) for e in read_events(events_path)
           if e["type"] == "operator_command"]
    assert ops == [("hold", True), ("resume", True), ("hold", True), ("abort", True)]
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["vehicles"][0]["landed"] is True
    assert plan.returncode in (0, 1), err[-2000:]  # no drop after an abort is a failed sortie


def _at(track: list[tuple], t: float) -> tuple:
    """The vehicle's first recorded state at or after vehicle time t."""
    return next(p for p in track if p[0] >= t)


def _moved(points: list[tuple]) -> float:
    if not points:
        return 0.0
    es = [p[1] for p in points]
    ns = [p[2] for p in points]
    return max(max(es) - min(es), max(ns) - min(ns))


# The live console under a pseudo-terminal: keys, then Ctrl-C and its abort question ---------

class _Pty:
    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        fcntl.ioctl(self.slave, termios.TIOCSWINSZ, struct.pack("HHHH", 50, 200, 0, 0))
        self.output = bytearray()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self.master, 65536)
            except OSError:
                return
            if not data:
                return
            self.output += data

    def wait_for(self, text: bytes, timeout: float = 60) -> None:
        deadline = time.monotonic() + timeout
        while text not in self.output:
            assert time.monotonic() < deadline, f"{text!r} never shown"
            time.sleep(0.05)

    def type(self, data: bytes) -> None:
        os.write(self.master, data)

    def close(self) -> None:
        os.close(self.master)
        os.close(self.slave)


def _controlling_terminal() -> None:
    os.setsid()
    fcntl.ioctl(0, termios.TIOCSCTTY, 0)


# slow: a two-drone sortie at 10x on a pseudo-terminal, ~20 s
@pytest.mark.extended
@pytest.mark.e2e
@pytest.mark.slow
@pytest.mark.serial  # timing of a terminal and of acks: run alone (dev.sh test)
@pytest.mark.timeout(300)
def test_console_keys_and_the_ctrl_c_abort_question_on_a_terminal(tmp_path, free_port):
    pty = _Pty()
    cooked = termios.tcgetattr(pty.slave)[3]
    assert cooked & termios.ICANON and cooked & termios.ECHO
    incident = two_drone_incident(f"op-pty-{os.getpid()}")
    # Slower still: typing through a terminal on a loaded machine must not outlast the flight.
    for agent in incident["agents"][:2]:
        agent["speed_mps"] = 2
    incident["control"]["t_final_s"] = 600
    plan = _start_plan(tmp_path, incident, free_port(), stdin=pty.slave, stdout=pty.slave,
                       stderr=pty.slave, preexec_fn=_controlling_terminal, text=False)
    events_path = tmp_path / "run" / "events.jsonl"
    try:
        _wait_events(events_path, plan, _climbed("drone-1", "drone-2"))
        pty.wait_for(b"h hold")  # the keys are on screen
        pty.type(b"2h")  # drone-2 alone: hold
        events = _wait_events(events_path, plan, lambda evs: any(
            e["type"] == "operator_command" for e in evs), timeout=30)
        (hold,) = [e for e in events if e["type"] == "operator_command"]
        assert (hold["vehicle"], hold["command"], hold["acked"], hold["source"]) == (
            "drone-2", "hold", True, "console")
        pty.type(b"\x03")  # Ctrl-C on the terminal
        pty.wait_for(b"home (RTL) now? [y/N]")
        assert b"gcs plan: stopping; the drones:" in pty.output
        pty.type(b"y\n")
        try:
            plan.wait(timeout=120)
        except subprocess.TimeoutExpired:
            pytest.fail("gcs plan did not end:\n" + pty.output[-3000:].decode("utf-8", "replace"))
    finally:
        _stop(plan)
    text = pty.output.decode("utf-8", "replace")
    attrs = termios.tcgetattr(pty.slave)
    pty.close()
    assert plan.returncode == 1  # interrupted
    assert "drone-1: abort acked (RTL: COMMAND_ACK MAV_RESULT_ACCEPTED)" in text
    assert "drone-2: abort acked (RTL: COMMAND_ACK MAV_RESULT_ACCEPTED)" in text
    assert attrs[3] == cooked  # the terminal is given back as it was
    aborts = [e for e in read_events(events_path) if e["type"] == "operator_command"
              and e["command"] == "abort"]
    assert {(e["vehicle"], e["acked"], e["source"]) for e in aborts} == {
        ("drone-1", True, "ctrl-c"), ("drone-2", True, "ctrl-c")}


@pytest.mark.extended
def test_ctrl_c_without_a_terminal_does_not_ask(tmp_path, free_port):
    """Off a terminal the run stops at once on SIGINT, and says what the drones do."""
    incident = two_drone_incident(f"op-noterm-{os.getpid()}", n_drones=1)
    plan = _start_plan(tmp_path, incident, free_port())
    try:
        _wait_events(tmp_path / "run" / "events.jsonl", plan, _climbed("drone-1"))
        plan.send_signal(signal.SIGINT)
        out, err = plan.communicate(timeout=60)
    finally:
        _stop(plan)
    assert plan.returncode == 1
    assert "gcs plan: stopping; the drones:" in out and "[y/N]" not in out + err
    assert "flies its mission to its end" in out
