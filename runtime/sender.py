"""A node's publisher on its own thread: the loop queues each tick's outgoing message with its send stamp
and the tick's state record; the thread encodes the message, puts it on Zenoh and hands the exact bytes
and the record on to be recorded.

A Zenoh put, and the encoding before it, are more work than the controller
half's compiled law (`benchmarks/bench_tick.py`); queued, they run as soon as the loop goes back to
sleep (`idle`), before the recorder writes.  The relay holds each message
from the stamp the loop took, written into it here, so the hand-over does not
lengthen the delay a message is delivered at.  One queue put per tick: the loop
wakes one thread, not two.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any

import zenoh
from msgpack import Packer

from channel.realtime import name_this_thread
from common.codec import to_dict
from common.errors import MessageError
from common.messages import Message

IDLE_WAIT_S = 0.002  # the sender puts anyway when the loop has not slept for this long

Sent = Callable[[Message, bytes | None, int, dict[str, Any]], None]
"""What follows each put: the message, its bytes as sent (None: the codec refused it), the send stamp (ns)
and the tick's state record; e.g. the recorder's copy."""


def stamped(msg: Message, stamp_ns: int) -> dict[str, object]:
    """The wire map of `msg` with the wall-clock send stamp the relay holds it by (`t_send_s`)."""
    wire = to_dict(msg)
    wire["t_send_s"] = stamp_ns / 1e9
    return wire


class SenderThread:
    """Encodes and puts the queued messages on one publisher, in order, preferably while the loop sleeps."""

    def __init__(self, pub: zenoh.Publisher, idle: threading.Event, sent: Sent | None = None) -> None:
        self.queue: queue.SimpleQueue[tuple[Message, int, dict[str, Any]] | None] = queue.SimpleQueue()
        self.errors = 0
        self._pub = pub
        self._idle = idle
        self._sent = sent
        self._thread = threading.Thread(target=self._run, name="sender", daemon=True)
        self._thread.start()

    def send(self, msg: Message, stamp_ns: int, record: dict[str, Any]) -> None:
        """Queue one tick's message, its send stamp and the tick's state record (never blocks)."""
        self.queue.put((msg, stamp_ns, record))

    def _run(self) -> None:
        name_this_thread(self._thread.name)
        put, get, idle, sent, pack = self._pub.put, self.queue.get, self._idle, self._sent, Packer().pack
        while True:
            item = get()
            if item is None:
                return
            idle.wait(IDLE_WAIT_S)
            msg, stamp_ns, record = item
            payload: bytes | None = None
            try:
                payload = pack(stamped(msg, stamp_ns))
                put(payload)
            except (MessageError, zenoh.ZError):  # a message the codec or the session refuses: a counter
                self.errors += 1
            if sent is not None:
                sent(msg, payload, stamp_ns, record)

    def close(self) -> None:
        """Put what is queued, then stop."""
        self.queue.put(None)
        self._thread.join()
