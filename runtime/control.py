"""Handshake and run control between the two nodes, on ``teleop/<session>/control/...``.

Both nodes publish ``hello/<role>`` until they hear the peer; the master
proposes a wall-clock start time (now + `START_LEAD_S`) on ``start``, the
slave acknowledges it on ``ack``, the master confirms it on ``go``; both
start tick 0 at that instant (`handshake`).  The master ends the run with
``stop`` carrying the tick at which the slave stops too.  ``estop`` (from
`teleop estop`) puts both in their safe state until the run ends.

With a control key (the nodes' ``--control-key``) every control message is
signed and verified (`common.auth`: HMAC-SHA256 over every field, the
session, a fresh stamp, a nonce and the message's name): a hello, start,
ack, go, stop or e-stop that is unsigned, forged, stale, replayed or of
another session is refused and counted, never obeyed.  A payload that is not
a JSON object is counted as ``malformed``; nothing raises in the callback.
"""

from __future__ import annotations

import json
import secrets
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import zenoh

from common import SCHEMA_VERSION, auth
from common.topics import control_key

START_LEAD_S = 0.5  # the master proposes to start this long after now
HANDSHAKE_RESEND_S = 0.02
MAX_NONCES = 4096  # seen nonces kept; beyond, those older than the stamp window are forgotten


class Control:
    """The handshake's subscriber: peer hello, start proposal, ack and stop, as they arrive."""

    def __init__(
        self,
        session: zenoh.Session,
        name: str,
        role: str,
        peer: str,
        key: bytes | None = None,
        clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        """With `key`, every control message sent is signed with it, and only those signed with it
        (`common.auth`) are obeyed; the others are counted (`estop_rejected`, `rejected`).  `clock_ns`:
        the wall clock of the start times and the stamps (a node's `runtime.clock.NodeClock.now_ns`)."""
        self.role, self.peer = role, peer
        self.clock_ns = clock_ns
        self.session_name = name
        self.key = key
        self.estop_rejected: Counter[str] = Counter()  # reason -> count, e-stops not obeyed
        self.rejected: Counter[str] = Counter()  # "<name>/<reason>" -> count, other control messages refused
        self._estop_nonces: set[str] = set()
        self._nonces: dict[str, int] = {}  # nonce -> stamp (ns), of the accepted non-e-stop messages
        self.peer_hello = threading.Event()
        self.start_ns: int | None = None
        self.acked_ns: int | None = None
        self.go_ns: int | None = None
        self.stop_tick: int | None = None
        self.estop = threading.Event()  # control/estop heard (from `teleop estop`): kept until the run ends
        self.changed = threading.Event()
        self._lock = threading.Lock()
        self._pubs = {
            n: session.declare_publisher(control_key(name, n)) for n in (f"hello/{role}", "start", "ack", "go", "stop")
        }
        self._sub = session.declare_subscriber(control_key(name, "**"), self._on_sample)
        self._prefix = control_key(name, "")

    @property
    def estop_key(self) -> bytes | None:
        return self.key

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh's callback: never raises (an exception here would be logged by Zenoh and the message lost
        uncounted), so whatever a hostile payload provokes is counted as malformed."""
        name = str(sample.key_expr)[len(self._prefix) :]
        try:
            self._on_message(name, sample.payload.to_bytes())
        except Exception:  # noqa: BLE001 - see the docstring
            with self._lock:
                self._refuse(name, "malformed")

    def _on_message(self, name: str, payload: bytes) -> None:
        try:
            data = json.loads(payload)
        except (ValueError, RecursionError):
            data = None
        with self._lock:
            if not isinstance(data, dict):
                self._refuse(name, "malformed")
                return
            before = self._state()
            if name == "estop":
                self._on_estop(data)
            elif self._authentic(name, data):
                self._obey(name, data)
            moved = self._state() != before
        if moved:  # a repeat, a refusal or this side's own message (Zenoh loops it back) wakes no one
            self.changed.set()

    def _state(self) -> tuple[object, ...]:
        """What the handshake and the stop act on: a message that leaves it as it was changes nothing."""
        return (self.peer_hello.is_set(), self.start_ns, self.acked_ns, self.go_ns, self.stop_tick, self.estop.is_set())

    def _obey(self, name: str, data: dict[str, Any]) -> None:
        """An authentic (or, without a key, any) message of the handshake or the stop (lock held)."""
        if name == f"hello/{self.peer}":
            self.peer_hello.set()
        elif name == "start" and self.role == "slave" and _is_int(data.get("start_ns")):
            self.start_ns = data["start_ns"]
        elif name == "go" and self.role == "slave" and _is_int(data.get("start_ns")):
            self.go_ns = data["start_ns"]
        elif name == "ack" and self.role == "master" and _is_int(data.get("start_ns")):
            self.acked_ns = data["start_ns"]
        elif name == "stop" and self.role == "slave" and _is_int(data.get("at_tick")):
            self.stop_tick = data["at_tick"]

    def _authentic(self, name: str, data: dict[str, Any]) -> bool:
        """Without a key: always; with one, whether `data` is signed with it for `name` (lock held)."""
        if self.key is None:
            return True
        now = self.clock_ns()
        why = auth.verify(self.key, data, self.session_name, now, self._nonces.keys(), name=name)
        if why is not None:
            self._refuse(name, why)
            return False
        if len(self._nonces) >= MAX_NONCES:  # a stale stamp is refused anyway: its nonce need not be kept
            old = now - round(auth.DEFAULT_WINDOW_S * 1e9)
            self._nonces = {n: t for n, t in self._nonces.items() if t >= old}
        self._nonces[data["nonce"]] = data["t_ns"]
        return True

    def _refuse(self, name: str, why: str) -> None:
        """Count a refused control message (lock held); the first of each kind is printed."""
        kind = f"{name}/{why}"
        self.rejected[kind] += 1
        if self.rejected[kind] == 1:
            print(f"{self.role}: control message refused: {kind} (further ones counted)", file=sys.stderr, flush=True)

    def _on_estop(self, data: dict[str, Any]) -> None:
        if self.key is None:
            self.estop.set()
            return
        why = auth.verify(self.key, data, self.session_name, self.clock_ns(), self._estop_nonces)
        if why is None:
            self._estop_nonces.add(data["nonce"])
            self.estop.set()
        elif not (why == "replayed" and self.estop.is_set()):  # the sender's own repeats are not refusals
            self.estop_rejected[why] += 1
            if self.estop_rejected[why] == 1:  # a flood of them must not flood stderr (a pipe may fill)
                print(f"{self.role}: e-stop refused ({why}; further ones counted)", file=sys.stderr, flush=True)

    def send(self, name: str, **data: Any) -> None:
        key = f"hello/{self.role}" if name == "hello" else name
        fields = {"v": SCHEMA_VERSION, "role": self.role, **data}
        if self.key is not None:
            fields.update(name=key, session=self.session_name, t_ns=self.clock_ns(), nonce=secrets.token_hex(12))
            fields = auth.sign(self.key, fields)
        self._pubs[key].put(json.dumps(fields).encode())

    def close(self) -> None:
        self._sub.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def handshake(control: Control, stop: threading.Event, timeout_s: float, lead_s: float = START_LEAD_S) -> int | None:
    """Agree with the peer on a wall-clock start (ns); None when stopped or timed out.

    Master: hello until the slave's hello is heard; propose ``start`` S = now +
    `lead_s` (0.5 s) until the slave's ``ack`` of S arrives; without it by S - 100 ms,
    propose anew.  Once acknowledged, the master is committed to S and confirms
    it with ``go`` until S draws near.  Slave: hello until a proposal arrives,
    acknowledge the latest proposal, start at S only once ``go`` confirmed it.
    So neither starts alone unless a confirmation takes over 100 ms to cross.
    """
    give_up = time.monotonic() + timeout_s
    now_ns = control.clock_ns  # the start is on the relay's clock (runtime.clock)
    while not stop.is_set():
        if time.monotonic() > give_up:
            return None
        control.send("hello")
        if control.role == "master":
            if control.peer_hello.is_set():
                start = now_ns() + round(lead_s * 1e9)
                while now_ns() < start - 100_000_000 and not stop.is_set():
                    if control.acked_ns == start:
                        while now_ns() < start - 20_000_000 and not stop.is_set():
                            control.send("go", start_ns=start)
                            time.sleep(HANDSHAKE_RESEND_S)
                        return None if stop.is_set() else start
                    control.send("start", start_ns=start)
                    control.changed.clear()
                    control.changed.wait(HANDSHAKE_RESEND_S)
                continue  # no ack in time: propose again
        else:
            go, proposed = control.go_ns, control.start_ns
            if go is not None and go > now_ns():
                return go
            if proposed is not None and proposed > now_ns():
                control.send("ack", start_ns=proposed)
        control.changed.clear()
        control.changed.wait(HANDSHAKE_RESEND_S if control.peer_hello.is_set() else 0.05)
    return None
