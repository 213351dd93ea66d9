"""GCS events out on `hazmat/{incident}/events`, put from one thread of their own.

An event can be emitted from inside a Zenoh callback (a robot's liveliness token, a reply to
the bridge's token query); a put from there waits on the session that is running the
callback, and at 500 robots that stalled the whole session (no pose taken, no close). So
`publish` only queues, in order, and this module's thread puts. The queue is bounded: when
Zenoh cannot keep up, the newest events are dropped and counted (`dropped`), the run goes on.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
from typing import Any

import zenoh

from protocol import ground as proto

log = logging.getLogger(__name__)

MAX_QUEUED_EVENTS = 10_000
CLOSE_WAIT_S = 2.0  # wall seconds close() lets the queue drain
_STOP = object()


class EventPublisher:
    def __init__(self, session: zenoh.Session, incident: str) -> None:
        self._publisher = session.declare_publisher(proto.events_key(incident),
                                                    encoding="application/json")
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=MAX_QUEUED_EVENTS)
        self.dropped = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="zenoh-events", daemon=True)
        self._thread.start()

    def publish(self, event: dict[str, Any]) -> None:
        """Queue `event` (any thread, never blocks); RuntimeError once closed."""
        if self._closed:
            raise RuntimeError("the events publisher is closed")
        try:
            self._queue.put_nowait(proto.encode_event(event))
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            payload = self._queue.get()
            if payload is _STOP:
                return
            try:
                self._publisher.put(payload)
            except Exception as exc:  # a closed session: nothing more can go out
                log.debug("events put: %s", exc)
                return

    def close(self) -> None:
        """Put what is queued (up to CLOSE_WAIT_S), then stop; before the session closes."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(queue.Full):
            self._queue.put(_STOP, timeout=CLOSE_WAIT_S)
        self._thread.join(timeout=CLOSE_WAIT_S)
