"""`teleop up` secured by default: Zenoh usrpwd and the session's ACL (issue 10, item 1).

One `teleop up` (its default: secured) (AFLC1, hard wall, 0.25 s each way) runs for
`DURATION_S` while this test's own Zenoh clients try it: a session without
credentials, and a flooder holding the observer's credentials (what a viewer
gets) that puts far-ahead well-formed messages and garbage on both nodes'
delivered keys at 10 per ms (`benchmarks/flood_acl.py`'s flooder).  The nodes must see none of the flood and lose
nothing; the observer still gets the relay's copies; the secured e-stop
(`teleop estop --run`: the run's estop user and key), started with
the flood, stops both nodes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh
from delivery import check_delivery, check_no_loss
from retries import Excuse, excuse_if_below_floor, judge_missed

from benchmarks.flood_acl import flood, open_client
from channel.zenoh_config import build_config
from common import topics
from teleop.report import load
from teleop.up import free_port

REPO = Path(__file__).resolve().parents[1]
DURATION_S = 10.0
DELAY_S = 0.25
FLOOD_S = 3.0  # from the first copy the observer sees


@dataclass
class Attack:
    """What the test's own clients did and saw during the secured run."""

    anonymous_refused: bool
    flood_sent: int
    flood_seconds: float
    copies_seen: dict[str, int]  # per stream of observe/**
    estop_returncode: int
    estop_started_ns: int  # wall clock when `teleop estop` was started (the nodes stamp their transitions on it)


def _attack(out: Path, endpoint: str, session: str) -> Attack:
    """The outside clients' part of the run, from the moment `teleop up` has written its credentials."""
    secure = out / "secure"
    give_up = time.monotonic() + 30.0
    while not (secure / "observer.json5").is_file():
        if time.monotonic() > give_up:
            raise AssertionError("teleop up wrote no observer config")
        time.sleep(0.05)
    observer = open_client(endpoint, secure / "observer.json5", 30.0)
    copies: dict[str, int] = {}
    seen = threading.Event()
    prefix = topics.observer_key(session, "")

    def on_copy(sample: zenoh.Sample) -> None:
        stream = str(sample.key_expr).removeprefix(prefix)
        copies[stream] = copies.get(stream, 0) + 1
        seen.set()

    sub = observer.declare_subscriber(topics.observer_key(session, "**"), on_copy)
    try:
        if not seen.wait(30.0):
            raise AssertionError("the observer saw no copy: the run did not start")
        started = time.monotonic()
        estop_started_ns = time.time_ns()
        cmd = [sys.executable, "-m", "teleop.cli", "estop", "--run", str(out)]  # the run's access file
        # started first, then the flood: it sends once its interpreter is up, during the flood or after it
        # (on a loaded machine its start takes seconds, and it must land well before the run ends)
        estop = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            zenoh.open(build_config(mode="client", connect=[endpoint])).close()
            anonymous_refused = False
        except zenoh.ZError:
            anonymous_refused = True
        refused_s = time.monotonic() - started
        sent, took = flood(observer, session, FLOOD_S)
        estop.communicate(timeout=30)
        print(f"\nanonymous refused at {refused_s:.2f} s; flood {took:.2f} s")
    finally:
        sub.undeclare()
        observer.close()
    return Attack(anonymous_refused, sent, took, dict(copies), estop.returncode, estop_started_ns)


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, dict[str, Any], Attack]]:
    out = tmp_path_factory.mktemp("secure") / "run"
    port, session = free_port(), f"sec{os.getpid()}"
    cmd = [sys.executable, "-m", "teleop.cli", "up", "--duration", str(DURATION_S), "--delay", str(DELAY_S), "--quiet"]
    cmd += ["--out", str(out), "--port", str(port), "--session", session, "--spin", "0"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        attack = _attack(out, f"tcp/127.0.0.1:{port}", session)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    print(f"\n{stdout}\n{attack}")
    assert proc.returncode == 0, stderr + stdout
    yield out, load(out).summaries, attack


def test_a_client_without_credentials_cannot_open_a_session(secured: tuple[Path, dict[str, Any], Attack]) -> None:
    """usrpwd: the relay closes the transport of an unauthenticated client during the handshake."""
    assert secured[2].anonymous_refused


def test_an_observer_flood_on_the_delivered_keys_never_reaches_the_nodes(
    secured: tuple[Path, dict[str, Any], Attack],
) -> None:
    """The ACL lets nobody but the relay's own session put on */delivered: no node counts a single drop."""
    _, summaries, attack = secured
    rate = attack.flood_sent / attack.flood_seconds
    print(f"flood {attack.flood_sent} messages in {attack.flood_seconds:.2f} s = {rate:.0f}/s")
    assert rate > 1000  # at least the control rate was offered
    for role in ("master", "slave"):
        assert summaries[role]["dropped"] == {}, role
        assert summaries[role]["dropped_malformed"] == 0 and summaries[role]["dropped_stale"] == 0, role


def test_the_secured_run_loses_no_genuine_message(
    secured: tuple[Path, dict[str, Any], Attack], request: pytest.FixtureRequest
) -> None:
    """Byte for byte and in order, what each node sent is what the other accepted, never early.  On a machine
    below its floor a message can be late and refused for its age: counted, so judged as timing."""
    out = secured[0]
    check_delivery(out, DELAY_S)
    excuse, (disturbed, _, why) = Excuse(), judge_missed(out)
    excuse_if_below_floor(disturbed, why, excuse)
    excuse.apply(request)
    check_no_loss(out, DURATION_S)


def test_the_observer_still_gets_the_relays_copies(
    secured: tuple[Path, dict[str, Any], Attack], request: pytest.FixtureRequest
) -> None:
    """Denied the control path, not the run: a viewer with the observer's credentials sees observe/** of both
    directions.  How many copies it keeps up with is a timing figure: the relay drops an observer's copies
    rather than wait for it, and this observer's own process is flooding (`tests/retries.py` rule)."""
    out, _, attack = secured
    print(f"copies seen per stream: {attack.copies_seen}")
    assert attack.copies_seen.get(topics.M2S_DELIVERED, 0) > 0 and attack.copies_seen.get(topics.S2M_DELIVERED, 0) > 0
    excuse, (disturbed, _, why) = Excuse(), judge_missed(out)
    excuse_if_below_floor(disturbed, why, excuse)
    excuse.apply(request)
    assert sum(attack.copies_seen.values()) > 1000


def test_the_secured_estop_stops_both_nodes(secured: tuple[Path, dict[str, Any], Attack]) -> None:
    """`teleop estop --run DIR`, as `teleop up` prints it: the estop user and the run's key reach both nodes
    during the flood or after it, while the run still goes (a stop that lands after the run ends is no stop)."""
    _, summaries, attack = secured
    assert attack.estop_returncode == 0
    for role in ("master", "slave"):
        to_estop = [t for t in summaries[role]["safety_transitions"] if t["to"] == "estop"]
        assert summaries[role]["final_mode"] == "estop" and len(to_estop) == 1, role
        after_s = (to_estop[0]["t_ns"] - attack.estop_started_ns) / 1e9
        print(f"{role} in e-stop {after_s:.2f} s after teleop estop started")
        assert json.dumps(summaries[role]["control_rejected"]) == "{}", role
