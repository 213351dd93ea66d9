"""Commands to a fleet: to all, to a list, every drone's answer, the silent ones named.

Pure: a stand-in run context and drones without sockets (the MAVLink exchange itself is
covered end to end in test_operator.py).
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from gcs.modules import operator as op
from protocol import ground as proto


class Console:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def info(self, line: str) -> None:
        self.lines.append(line)


class Ctx:
    def __init__(self, drones: list) -> None:  # type: ignore[type-arg]
        self.drones = drones
        self.launch_t = 1.0
        self.rate = 1.0
        self.console = Console()
        self.events: list[tuple] = []  # type: ignore[type-arg]
        self.operator = None
        self.bridge = None

    def now(self) -> float:
        return 5.0

    def emit(self, type_: str, vehicle: str | None = None, **fields: object) -> None:
        self.events.append((type_, vehicle, fields))


def drone(name: str, answers: bool) -> SimpleNamespace:
    """A drone whose link is up (`answers`) or lost: a lost one gets no command at all."""
    state = SimpleNamespace(lost=not answers, armed=True)
    return SimpleNamespace(name=name, vehicle=SimpleNamespace(state=lambda: state))


def test_hold_to_all_collects_every_answer_and_names_the_silent(monkeypatch):
    fleet = [drone(f"drone-{i}", answers=i % 7 != 3) for i in range(1, 51)]
    ctx = Ctx(fleet)
    commands = op.OperatorCommands(ctx)
    monkeypatch.setattr(commands, "_one", lambda d, c: commands._result(
        d.name, c, not d.vehicle.state().lost, "stand-in"))
    results = commands.execute("hold", source="test")
    assert [r["vehicle"] for r in results] == [d.name for d in fleet]
    silent = ["drone-3", "drone-10", "drone-17", "drone-24", "drone-31", "drone-38",
              "drone-45"]
    assert op.not_answered(results) == silent
    assert ctx.console.lines == [f"gcs plan: hold: 43 of 50 drones acked; not acked: "
                                 f"{', '.join(silent)}"]
    assert [e[1] for e in ctx.events if e[0] == "operator_command"] == [d.name for d in fleet]


def test_a_list_of_drones_once_each_and_unknown_names_answered():
    fleet = [drone("drone-1", True), drone("drone-2", True), drone("drone-3", True)]
    ctx = Ctx(fleet)
    ctx.launch_t = None  # not started: every listed drone answers why, none is commanded
    commands = op.OperatorCommands(ctx)
    results = commands.execute("rtl", vehicles=["drone-3", "drone-1", "drone-3", "drone-9"])
    assert [(r["vehicle"], r["acked"]) for r in results] == [
        ("drone-9", False), ("drone-3", False), ("drone-1", False)]
    assert "no drone drone-9" in results[0]["detail"]
    with pytest.raises(ValueError, match="abort"):
        commands.execute("abort", vehicles=["drone-1"])


def test_every_drone_is_answered_for_within_three_seconds_at_any_speedup():
    for rate in (0.5, 1.0, 4.0, 20.0, 100.0):
        attempt_s, answer_s = op.answer_windows(rate)
        assert op.ATTEMPTS * attempt_s <= answer_s
        if rate >= 1.0:
            assert answer_s <= 3.0


def test_the_vehicles_list_on_the_wire():
    payload = proto.encode_command("land", None, "req2", 1.7e9, ["drone-1", "drone-2"])
    cmd = proto.decode_command(payload)
    assert cmd.vehicles == ("drone-1", "drone-2") and cmd.vehicle is None
    bad = [b'{"command":"hold","id":"a","t":1,"vehicles":[]}',
           b'{"command":"hold","id":"a","t":1,"vehicles":"drone-1"}',
           b'{"command":"hold","id":"a","t":1,"vehicles":["a/b"]}',
           b'{"command":"hold","id":"a","t":1,"vehicle":"d","vehicles":["e"]}',
           b'{"command":"abort","id":"a","t":1,"vehicles":["drone-1"]}']
    for raw in bad:
        with pytest.raises(proto.ProtocolError):
            proto.decode_command(raw)
