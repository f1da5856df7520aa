"""A node's MCAP recorder on its own thread: the node's threads queue records, the thread writes them.

The loop never waits on the disk: `RecorderThread` puts each record on a
`queue.SimpleQueue` and a thread of lower priority writes it (the exact
bytes of a message; log time = local send or receive time, publish time =
the sender's stamp), preferably while the loop sleeps (`idle`).  A tick's
sent message and state record come through the sender thread (`SentCopy`),
a delivered message through the inbox, safety events from the loop.
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from msgpack import packb, unpackb

from channel.realtime import name_this_thread
from common.messages import Message
from runtime.mcap_schemas import plain_state, schema_name, schema_name_of
from runtime.mcap_writer import Recorder

IDLE_WAIT_S = 0.01  # the recorder writes anyway when the loop has not slept for this long
OBSERVE_EVERY = 10  # every tenth state record goes to the observers (100 Hz at 1 kHz)
RECORDER_NICE = 5  # the recorder thread yields the CPU to the loop and to Zenoh's threads (it has a queue)
RECORD_COMPRESSION = "lz4"  # cheaper than zstd per chunk: the loops share the cores with the recorders


class RecorderThread:
    """An MCAP `Recorder` owned by one thread, fed by a queue (put never blocks)."""

    def __init__(self, path: str | Path, metadata: dict[str, dict[str, str]] | None = None) -> None:
        self.queue: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        self.errors = 0
        # Set while the control loop sleeps: the recorder writes then, so that it does not
        # take the GIL from a tick being computed.  Set by default (no loop: write at once).
        self.idle = threading.Event()
        self.idle.set()
        self.path = Path(path)
        self._recorder = Recorder(self.path, metadata=metadata, compression=RECORD_COMPRESSION)
        self._observer: Callable[[bytes], None] | None = None
        self._thread = threading.Thread(target=self._run, name=f"recorder-{self.path.stem}", daemon=True)
        self._thread.start()

    def message(self, topic: str, payload: bytes, log_ns: int, publish_ns: int, schema: str) -> None:
        self.queue.put(("msg", topic, payload, log_ns, publish_ns, schema))

    def state(self, topic: str, values: dict[str, Any], log_ns: int) -> None:
        self.queue.put(("state", topic, values, log_ns))

    def observe(self, sink: Callable[[bytes], None]) -> None:
        """Hand every OBSERVE_EVERY-th state record, msgpack-packed, to `sink` (a viewer's publisher).

        Called from the recorder's thread, never the loop's: a slow sink delays the log, not a tick.
        """
        self._observer = sink

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self.queue.put(("meta", name, data))

    def relayed(self, topic: str, payload: bytes, log_ns: int) -> None:
        """A payload as the relay saw it: its stamp and kind are read on the recorder's thread."""
        self.queue.put(("raw", topic, payload, log_ns))

    def _run(self) -> None:
        name_this_thread(self._thread.name)
        rec = self._recorder
        with contextlib.suppress(OSError, AttributeError):  # Linux: nice is per thread; the loop comes first
            tid = threading.get_native_id()
            os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + RECORDER_NICE)
        states = 0
        try:
            while True:
                item = self.queue.get()
                if item is None:
                    return
                self.idle.wait(IDLE_WAIT_S)
                try:
                    if item[0] == "msg":
                        rec.write(item[1], item[2], item[3], item[4], item[5])
                    elif item[0] == "state":
                        rec.write_state(item[1], item[2], item[3])
                        states += 1
                        if self._observer is not None and states % OBSERVE_EVERY == 0:
                            self._observer(packb(plain_state(item[2])))
                    elif item[0] == "raw":
                        wire = unpackb(item[2])
                        rec.write(item[1], item[2], item[3], round(wire["t_send_s"] * 1e9), schema_name(wire["k"]))
                    else:
                        rec.add_metadata(item[1], item[2])
                except Exception:  # a bad record costs a counter, not the log
                    self.errors += 1
        finally:
            rec.close()

    def close(self) -> None:
        """Write what is queued, then the MCAP summary and footer."""
        self.idle.set()
        self.queue.put(None)
        self._thread.join()


@dataclass(frozen=True)
class SentCopy:
    """The recorder's copy of each tick a sender hands on (a `runtime.sender.Sent`): the message's exact
    bytes on `sent_topic`, logged and published at the send stamp, then the tick's state record."""

    recorder: RecorderThread
    sent_topic: str
    state_topic: str

    def __call__(self, msg: Message, payload: bytes | None, stamp_ns: int, record: dict[str, Any]) -> None:
        if payload is not None:
            self.recorder.message(self.sent_topic, payload, stamp_ns, stamp_ns, schema_name_of(msg))
        self.recorder.state(self.state_topic, record, stamp_ns)
