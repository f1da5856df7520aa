"""A node's publisher on its own thread: the loop queues the payload, the thread puts it on Zenoh.

A Zenoh put costs a node's loop more than its controller does; queued, it
leaves as soon as the loop goes back to sleep (`idle`), before the recorder
writes.  The relay holds each message from the stamp the loop wrote into it,
so the hand-over does not lengthen the delay a message is delivered at.
"""

from __future__ import annotations

import queue
import threading

import zenoh

from channel.realtime import name_this_thread

IDLE_WAIT_S = 0.002  # the sender puts anyway when the loop has not slept for this long


class SenderThread:
    """Puts the queued payloads on one publisher, in order, preferably while the loop sleeps."""

    def __init__(self, pub: zenoh.Publisher, idle: threading.Event) -> None:
        self.queue: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self.errors = 0
        self._pub = pub
        self._idle = idle
        self._thread = threading.Thread(target=self._run, name="sender", daemon=True)
        self._thread.start()

    def put(self, payload: bytes) -> None:
        self.queue.put(payload)

    def _run(self) -> None:
        name_this_thread(self._thread.name)
        put, get, idle = self._pub.put, self.queue.get, self._idle
        while True:
            payload = get()
            if payload is None:
                return
            idle.wait(IDLE_WAIT_S)
            try:
                put(payload)
            except zenoh.ZError:  # a put the session refuses costs a counter, not the loop
                self.errors += 1

    def close(self) -> None:
        """Put what is queued, then stop."""
        self.queue.put(None)
        self._thread.join()
