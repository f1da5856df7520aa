"""Issue 12, item 5: with a control key nobody but the relay can set a node's clock (`channel.announce`).

Real Zenoh on loopback, in-process: the relay's clock queryable signing with
the key, a forger's queryable on the same key answering too, and a node's
`ask_clock` holding the key.  A forged reply that were believed would shift
every stamp of the node, and so the relay's hold of its messages, by the
forger's choice.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator

import pytest
import zenoh
from live_peers import three_sessions

from channel.announce import RelayDelay, announce, ask_clock, clock_key, clock_reply
from common import auth, topics
from common.clock import best_estimate

SESSION = "clk"
KEY = os.urandom(32)
SHIFT_NS = 1_000_000_000  # what the forger would like the node to believe: the relay 1 s ahead


@pytest.fixture()
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session, zenoh.Session]]:
    """The relay (listening), a node and a forger (clients)."""
    with three_sessions() as trio:
        yield trio


def forge(query: zenoh.Query, key: bytes | None) -> None:
    """Answer a clock query as the relay would, 1 s off; signed with `key` (a wrong one) or unsigned."""
    ask = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
    t = time.time_ns() + SHIFT_NS
    fields = {"v": 1, "name": "clock/slave", "session": SESSION, "t1_ns": ask["t1_ns"], "nonce": ask["nonce"]}
    fields.update(t2_ns=t, t3_ns=t, t_ns=t)
    query.reply(query.key_expr, json.dumps(auth.sign(key, fields) if key is not None else fields).encode())


@pytest.mark.parametrize("forger_key", [None, os.urandom(32)], ids=["unsigned", "wrong_key"])
def test_forged_clock_replies_are_refused_and_do_not_shift_the_estimate(
    sessions: tuple[zenoh.Session, zenoh.Session, zenoh.Session], forger_key: bytes | None
) -> None:
    # Both the relay and the forger answer every query; only the relay's signature verifies.
    relay, node, forger = sessions
    announcement = announce(relay, SESSION, RelayDelay(0.25, 0.25, {}), KEY)
    rogue = forger.declare_queryable(topics.zenoh_key(SESSION, clock_key("slave")), lambda q: forge(q, forger_key))
    try:
        time.sleep(0.5)  # the forger's declaration reaches the node's router (the relay) first
        replies = ask_clock(node, SESSION, "slave", time.time_ns, KEY, exchanges=8, max_exchanges=8)
        estimate = best_estimate(replies.exchanges)
    finally:
        rogue.undeclare()
        announcement.undeclare()
    assert replies.refused == {("unsigned" if forger_key is None else "bad_mac"): 8}
    assert len(replies.exchanges) == 8  # the relay's, every one
    # One clock: the true offset, 0, lies within the estimate's bound (half the best round trip, by causality)
    # however slow the exchange was, and that bound is far tighter than the forger's 1 s.
    assert estimate is not None and abs(estimate.offset_ns) <= estimate.uncertainty_ns + 1
    assert estimate.uncertainty_ns < SHIFT_NS // 10


def test_a_signed_reply_replayed_for_another_query_is_refused(
    sessions: tuple[zenoh.Session, zenoh.Session, zenoh.Session],
) -> None:
    # The forger asks the genuine relay, then answers the node's queries with that signed reply: its t1 and
    # nonce are not the node's, so it cannot stand for the node's exchange (nor shift it by its age).
    relay, node, forger = sessions
    selector = topics.zenoh_key(SESSION, clock_key("slave"))
    announcement = announce(relay, SESSION, RelayDelay(0.25, 0.25, {}), KEY)
    try:
        time.sleep(0.3)
        ask = json.dumps({"t1_ns": time.time_ns(), "nonce": "forger"}).encode()
        genuine = [r.ok.payload.to_bytes() for r in forger.get(selector, payload=ask, timeout=1.0) if r.ok]
    finally:
        announcement.undeclare()  # the node hears only the replay from now on
    assert len(genuine) == 1
    rogue = forger.declare_queryable(selector, lambda q: q.reply(q.key_expr, genuine[0]))
    try:
        time.sleep(0.3)
        replies = ask_clock(node, SESSION, "slave", time.time_ns, KEY, exchanges=4, max_exchanges=4)
    finally:
        rogue.undeclare()
    assert replies.exchanges == ()
    assert replies.refused == {"not_ours": 3}  # three unanswered queries and the node stops asking


def test_a_reply_for_the_other_role_or_session_is_refused() -> None:
    # The signed name and session bind a reply to one node of one run: the master's cannot set the slave's clock.
    t1, nonce = 1_000, "n"
    fields = {"v": 1, "session": SESSION, "t1_ns": t1, "nonce": nonce, "t2_ns": 2_000, "t3_ns": 2_100, "t_ns": 2_100}
    master_reply = json.dumps(auth.sign(KEY, {**fields, "name": "clock/master"})).encode()
    other_run = json.dumps(auth.sign(KEY, {**fields, "name": "clock/slave", "session": "other"})).encode()
    assert clock_reply(master_reply, t1, nonce, "master", SESSION, KEY) is None
    assert clock_reply(master_reply, t1, nonce, "slave", SESSION, KEY) == "wrong_name"
    assert clock_reply(other_run, t1, nonce, "slave", SESSION, KEY) == "other_session"
    assert clock_reply(b"[1, 2]", t1, nonce, "slave", SESSION, KEY) == "malformed"


def test_the_relay_counts_and_ignores_a_query_that_is_not_a_clock_query(
    sessions: tuple[zenoh.Session, zenoh.Session, zenoh.Session],
) -> None:
    # A query without t1 and a nonce has nothing to answer; the relay's callback must not raise either.
    relay, node, _ = sessions
    announcement = announce(relay, SESSION, RelayDelay(0.25, 0.25, {}), KEY)
    selector = topics.zenoh_key(SESSION, clock_key("master"))
    try:
        time.sleep(0.3)
        for payload in (b"not json", b'{"t1_ns": "soon"}', b'{"t1_ns": 5}'):
            assert [r for r in node.get(selector, payload=payload, timeout=0.3) if r.ok] == []
        assert announcement.refused == {"malformed": 3}
        assert announcement.answered == 0
    finally:
        announcement.undeclare()
