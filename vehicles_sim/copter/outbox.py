"""The copter's outgoing MAVLink: one encoder, one byte sink shared by every link.

`Outbox.emit(msg)` queues a message (signed first when signing is on); `flush()` hands
everything queued to every attached link in one write, so a burst of telemetry costs one
system call per link instead of one per message. Nothing is encoded while no link is
attached.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from protocol.mavlink import mavlink
from vehicles_sim.copter.signing import DroneSigning

M = mavlink


STATUSTEXT_BYTES = 50  # the text field of STATUSTEXT


class Sink:
    """File-like target for pymavlink's encoder: collects packed bytes for the links."""

    def __init__(self) -> None:
        self.writers: list[Callable[[bytes], None]] = []
        self._pending = bytearray()

    def write(self, data: bytes) -> None:
        self._pending += data

    def flush(self) -> None:
        if not self._pending:
            return
        data = bytes(self._pending)
        self._pending.clear()
        for w in list(self.writers):
            w(data)


class Outbox:
    def __init__(self, sysid: int, signing_key: Any = None) -> None:
        self.sink = Sink()
        self.mav = M.MAVLink(self.sink, srcSystem=sysid, srcComponent=1)
        self.signing = DroneSigning(self.mav, signing_key)
        self._text_id = 0  # the id of the last chunked STATUSTEXT line

    @property
    def connected(self) -> bool:
        return bool(self.sink.writers)

    def attach(self, write: Callable[[bytes], None]) -> None:
        self.sink.writers.append(write)

    def detach(self, write: Callable[[bytes], None]) -> None:
        if write in self.sink.writers:
            self.sink.writers.remove(write)

    def emit(self, msg: Any) -> None:
        """Queue a message for the links; it leaves at the next flush()."""
        if msg is not None and self.sink.writers:
            self.signing.before_send()
            self.mav.send(msg)

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        """One STATUSTEXT; a line longer than the 50-byte field goes in chunks sharing a
        non-zero `id`, `chunk_seq` counting up, as ArduPilot sends them (MAVLink 2)."""
        data = text.encode()
        if len(data) <= STATUSTEXT_BYTES:
            self.emit(self.mav.statustext_encode(severity, data))
            return
        self._text_id = self._text_id % 0xFFFF + 1
        for seq, start in enumerate(range(0, len(data), STATUSTEXT_BYTES)):
            self.emit(self.mav.statustext_encode(
                severity, data[start:start + STATUSTEXT_BYTES], self._text_id, seq))

    def flush(self) -> None:
        self.sink.flush()
