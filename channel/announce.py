"""The relay's announcements: the delay it applies (``control/relay``) and its clock (``control/clock/<role>``).

The relay owns the delay: it declares a Zenoh queryable that answers with
its hold (`RelayDelay`), and each node asks before its handshake, derives its
message-age limit and drain time from the answer and records it.  A node's
own ``--delay`` can then only add to it (a delay below Zenoh), never
silently disagree.  The node's query carries a fresh nonce; with a control
key the relay signs its answer with the nonce (`common.auth`, name
``relay/delay``) and a node holding the key accepts only such an answer, so
an outsider cannot hand it a delay (which would set its message-age limit).

The relay is also the run's time reference (issue 12, item 5): a node asks
``control/clock/<role>`` with its send time t1 and a fresh nonce, the relay
answers t1, the nonce, t2 (its receipt) and t3 (its reply), and the node
notes t4 (`ask_clock`; the arithmetic is `common.clock`).  With a control
key (the relay's and the nodes' ``--control-key``) the reply is signed as the
control messages are (`common.auth`, name ``clock/<role>``) and a node keeps
only replies signed with its key that echo its own t1 and nonce: an outsider
cannot forge or replay one to shift a node's clock.  The stamp window of the
control messages is not applied to a clock reply (the node's clock is what
is being measured); the echoed nonce makes it fresh.
"""

from __future__ import annotations

import json
import math
import secrets
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import zenoh

from common import SCHEMA_VERSION, auth, topics
from common.clock import ClockExchange
from common.errors import KeyFileError

RELAY_KEY = "control/relay"
DELAY_NAME = "relay/delay"  # the signed name of a delay answer
CLOCK_KEY = "control/clock"  # + "/<role>": one key per role, so the ACL lets each node ask only its own
CLOCK_ROLES = ("master", "slave")
ASK_TIMEOUT_S = 0.5  # one query's wait for the relay's answer
CLOCK_EXCHANGES = 16  # exchanges a node makes at start-up at least; the one with the smallest round trip is kept
CLOCK_MAX_EXCHANGES = 64  # ... and at most, while no round trip has been as short as CLOCK_GOOD_RTT_S
CLOCK_GOOD_RTT_S = 0.0005  # a round trip that bounds the offset within 0.25 ms
CLOCK_GIVE_UP = 3  # queries without a usable reply before a node stops asking
CONSOLIDATE_NONE = zenoh.ConsolidationMode.NONE
CLOCK_SPACING_S = 0.002  # pause between exchanges: a burst of load on the machine does not spoil them all


@dataclass(frozen=True)
class RelayDelay:
    """The relay's one-way hold: nominal (the profile's mean) and the longest it draws (s), and its profile."""

    delay_s: float
    max_delay_s: float
    profile: dict[str, Any]

    def to_json(self) -> bytes:
        return json.dumps(asdict(self)).encode()

    @classmethod
    def from_json(cls, data: bytes) -> RelayDelay:
        """Parse an answer; ValueError when it is not one."""
        value = json.loads(data)
        if not isinstance(value, dict):
            raise ValueError("a relay delay is a JSON object")
        delay, longest, profile = value.get("delay_s"), value.get("max_delay_s"), value.get("profile")
        if not all(isinstance(x, int | float) and x >= 0 for x in (delay, longest)) or not isinstance(profile, dict):
            raise ValueError(f"not a relay delay: {value!r}")
        return cls(float(delay), float(longest), profile)  # type: ignore[arg-type]


def clock_key(role: str) -> str:
    """The key a node of `role` asks the relay's clock on (under ``teleop/<session>/@node/``)."""
    return f"{CLOCK_KEY}/{role}"


def read_key(path: str | None, option: str = "--control-key") -> bytes | None:
    """The control key of a key file (None: no file given); a bad file is a `KeyFileError` naming `option`
    (a ValueError for the relay's checks, a TeleopError for the tools' one-line answer)."""
    if path is None:
        return None
    try:
        return auth.parse_key(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise KeyFileError(f"{option} {path}: {getattr(exc, 'strerror', None) or exc}") from None


def add_relay_key_arg(parser: Any) -> None:
    """The relay's ``--control-key``: sign its clock replies with the nodes' key."""
    parser.add_argument(
        "--control-key",
        default=None,
        metavar="FILE",
        help="sign the clock replies (control/clock/<role>) with this key, the nodes' --control-key; "
        "nodes holding a key use only signed replies (default: unsigned)",
    )


class Announcement:
    """The relay's queryables: its delay, and its clock for each role; `undeclare` stops them all."""

    def __init__(
        self, session: zenoh.Session, name: str, delay: RelayDelay, key: bytes | None, clock_ns: Callable[[], int]
    ) -> None:
        self.session_name = name
        self.key = key
        self.clock_ns = clock_ns
        self.answered = 0
        self.refused: Counter[str] = Counter()  # clock queries not answered, by reason
        self.delay = delay
        delay_key = topics.zenoh_key(name, RELAY_KEY)
        self._queryables = [session.declare_queryable(delay_key, self._on_delay)]
        for role in CLOCK_ROLES:
            self._queryables.append(session.declare_queryable(topics.zenoh_key(name, clock_key(role)), self._on_clock))

    def _on_delay(self, query: zenoh.Query) -> None:
        """Reply the delay with the query's nonce (signed with a key); a query without one gets the bare delay.
        Zenoh's callback: never raises."""
        nonce = _nonce_of(query)
        fields: dict[str, Any] = asdict(self.delay)
        if nonce is not None:
            fields.update(v=SCHEMA_VERSION, name=DELAY_NAME, session=self.session_name, nonce=nonce)
            fields["t_ns"] = self.clock_ns()
            self._reply(query, fields)
        else:
            self._reply(query, fields, signed=False)

    def _on_clock(self, query: zenoh.Query) -> None:
        """Reply t1, the nonce, t2 and t3 (signed with a key); a query that is not a clock query is
        counted and not answered.  Zenoh's callback: never raises."""
        t2 = self.clock_ns()
        try:
            ask = json.loads(query.payload.to_bytes()) if query.payload is not None else None
        except (ValueError, RecursionError):
            ask = None
        t1, nonce = (ask.get("t1_ns"), ask.get("nonce")) if isinstance(ask, dict) else (None, None)
        if not _is_int(t1) or not isinstance(nonce, str) or not 0 < len(nonce) <= 64:
            self.refused["malformed"] += 1
            return
        role = str(query.key_expr).rsplit("/", 1)[-1]
        fields: dict[str, Any] = {"v": SCHEMA_VERSION, "name": f"clock/{role}", "session": self.session_name}
        fields.update(t1_ns=t1, nonce=nonce, t2_ns=t2)
        fields["t3_ns"] = fields["t_ns"] = self.clock_ns()
        if self._reply(query, fields):
            self.answered += 1

    def _reply(self, query: zenoh.Query, fields: dict[str, Any], signed: bool = True) -> bool:
        """Answer a query with `fields` as JSON, signed with the key if there is one (and `signed`);
        False when the querier is gone (counted)."""
        if signed and self.key is not None:
            fields = auth.sign(self.key, fields)
        try:
            query.reply(query.key_expr, json.dumps(fields).encode())
        except zenoh.ZError:
            self.refused["reply_failed"] += 1
            return False
        return True

    def undeclare(self) -> None:
        for queryable in self._queryables:
            queryable.undeclare()


def announce(
    session: zenoh.Session,
    name: str,
    delay: RelayDelay,
    key: bytes | None = None,
    clock_ns: Callable[[], int] = time.time_ns,
) -> Announcement:
    """Answer every query on the session's relay key with `delay`, and the clock queries of both roles
    on `clock_ns` (signed with `key` if given); undeclare the result to stop."""
    return Announcement(session, name, delay, key, clock_ns)


def ask(
    session: zenoh.Session, name: str, timeout_s: float, stop: Any = None, key: bytes | None = None
) -> RelayDelay | None:
    """The relay's delay, asked until answered or `timeout_s` (or `stop`, an Event, set); None then.
    With `key`, only an answer signed with it for this query's nonce counts (`delay_reply`)."""
    selector = topics.zenoh_key(name, RELAY_KEY)
    give_up = time.monotonic() + timeout_s
    while time.monotonic() < give_up and not (stop is not None and stop.is_set()):
        nonce = secrets.token_hex(12)
        query = json.dumps({"nonce": nonce}).encode()
        for reply in session.get(selector, payload=query, timeout=ASK_TIMEOUT_S, consolidation=CONSOLIDATE_NONE):
            if reply.ok is not None and (delay := delay_reply(reply.ok.payload.to_bytes(), nonce, name, key)):
                return delay
        time.sleep(0.05)
    return None


def delay_reply(data: bytes, nonce: str, session: str, key: bytes | None) -> RelayDelay | None:
    """The relay's delay in an answer to the query with `nonce`; None if it is not one, or, with `key`,
    not signed with it for `relay/delay` of `session` and this nonce."""
    try:
        fields = json.loads(data)
        delay = RelayDelay.from_json(data)
    except (ValueError, RecursionError):
        return None
    if key is not None:
        if auth.verify(key, fields, session, 0, (), window_s=math.inf, name=DELAY_NAME) is not None:
            return None
        if fields.get("nonce") != nonce:
            return None
    return delay


def _nonce_of(query: zenoh.Query) -> str | None:
    """The nonce a node's delay query carries (None: a bare query, or not one)."""
    try:
        ask = json.loads(query.payload.to_bytes()) if query.payload is not None else None
    except (ValueError, RecursionError):
        return None
    nonce = ask.get("nonce") if isinstance(ask, dict) else None
    return nonce if isinstance(nonce, str) and 0 < len(nonce) <= 64 else None


@dataclass(frozen=True)
class ClockReplies:
    """What a node's clock queries brought: the exchanges usable, and the replies refused by reason."""

    exchanges: tuple[ClockExchange, ...]
    refused: dict[str, int]


def clock_reply(data: bytes, t1_ns: int, nonce: str, role: str, session: str, key: bytes | None) -> str | None:
    """Why a reply is not the relay's answer to the query (t1, nonce) of `role` (None: it is).

    With `key` it must be signed with it for ``clock/<role>`` of `session` (`common.auth`; no stamp
    window: the echoed nonce is the freshness)."""
    try:
        reply = json.loads(data)
    except (ValueError, RecursionError):
        return "malformed"
    if not isinstance(reply, dict) or not all(_is_int(reply.get(f)) for f in ("t1_ns", "t2_ns", "t3_ns")):
        return "malformed"
    if key is not None:
        why = auth.verify(key, reply, session, t1_ns, (), window_s=math.inf, name=f"clock/{role}")
        if why is not None:
            return why
    if reply["t1_ns"] != t1_ns or reply.get("nonce") != nonce:
        return "not_ours"
    return None


def ask_clock(
    session: zenoh.Session,
    name: str,
    role: str,
    clock_ns: Callable[[], int],
    key: bytes | None = None,
    exchanges: int = CLOCK_EXCHANGES,
    timeout_s: float = ASK_TIMEOUT_S,
    max_exchanges: int = CLOCK_MAX_EXCHANGES,
) -> ClockReplies:
    """Clock queries to the relay one after the other, t1 and t4 on `clock_ns`: `exchanges` of them, then
    more (up to `max_exchanges`) until one round trip is within `CLOCK_GOOD_RTT_S`; none more once the
    first `CLOCK_GIVE_UP` brought no usable reply (a relay that does not answer, or not with the key).

    Replies are taken as they arrive (no consolidation: the one reply is not held back), t4 noted first."""
    selector = topics.zenoh_key(name, clock_key(role))
    found: list[ClockExchange] = []
    refused: Counter[str] = Counter()
    good_rtt_ns = round(CLOCK_GOOD_RTT_S * 1e9)
    for n in range(max(exchanges, max_exchanges)):
        if (n >= exchanges and any(0 <= x.rtt_ns <= good_rtt_ns for x in found)) or (n >= CLOCK_GIVE_UP and not found):
            break
        if n > 0:
            time.sleep(CLOCK_SPACING_S)
        nonce = secrets.token_hex(12)
        t1 = clock_ns()
        query = json.dumps({"t1_ns": t1, "nonce": nonce}).encode()
        for reply in session.get(selector, payload=query, timeout=timeout_s, consolidation=CONSOLIDATE_NONE):
            t4 = clock_ns()
            if reply.ok is None:
                refused["error_reply"] += 1
                continue
            data = reply.ok.payload.to_bytes()
            why = clock_reply(data, t1, nonce, role, name, key)
            if why is not None:
                refused[why] += 1
                continue
            fields = json.loads(data)
            found.append(ClockExchange(t1, fields["t2_ns"], fields["t3_ns"], t4))
    return ClockReplies(tuple(found), dict(sorted(refused.items())))


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)
