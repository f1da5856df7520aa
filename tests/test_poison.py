"""Issue 10, item 2, live: one forged message cannot poison a stream.

Before issue 10 one well-formed message with a huge seq (or a stamp 0.6 s
ahead) on ``s2m/sent`` — with the slave's credentials under the ACL, or with
none without it — made the master reject every genuine message after it as
stale, safe to the end of the run; the future stamp also blocked the relay's
queue for that direction until it was due.

Three real processes (relay, slave, master; `teleop up`, or the secured
three-terminal recipe with `channel.security` configs) and this test's own
Zenoh client, which reads the genuine seq from the relay's observer copies
and then publishes, on each stream, a message with the seq 10^6 ahead and
one with a plausible seq stamped 0.6 s ahead.  Judged from the MCAP files:
zero loss of the genuine messages both ways (`tests/delivery.py`), both nodes
end in run mode, and the relay refused each forgery by its reason.  A run
whose loops missed over 5 % of their ticks is repeated once (`tests/retries.py`);
what no load excuses (the forgeries refused, every message received genuine,
byte-identical and in order) is asserted on every run; loss, the end in run
mode, and the future stamp's reason only when the machine was at its floor
(an overloaded relay refuses genuine messages as too old, rightly, and a
forger's put that reached the relay 0.5 s late is no longer ahead: its seq,
seen by then, is refused as a duplicate).
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh
from delivery import check_accounted, check_complete, check_integrity, check_ran, read_streams
from retries import Excuse, judge_missed, least_disturbed

from channel import security
from channel.zenoh_config import build_config
from common import topics
from common.codec import decode, encode
from common.messages import MasterState, Message, SlaveState
from teleop.report import load
from teleop.up import free_port

REPO = Path(__file__).resolve().parents[1]
DURATION_S = 5.0
DELAY_S = 0.25
FORGE_AT_S = 1.5  # after the first genuine message
FAR = 10**6


def forged(direction: str, seq: int, t_send_s: float) -> bytes:
    msg: Message
    if direction == "m2s":
        msg = MasterState(seq, t_send_s, 0.1, 0.0, 0.0, 0.0, 0.0)
    else:
        msg = SlaveState(seq, t_send_s, 0.1, 0.0, 0.0, 0.0, 0.0, False)
    return encode(msg)


def open_client(port: int, auth: tuple[str, str] | None = None) -> zenoh.Session:
    config = build_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"])
    if auth is not None:
        config.insert_json5("transport/auth/usrpwd", json.dumps({"user": auth[0], "password": auth[1]}))
    deadline = time.monotonic() + 20.0
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


class Forger:
    """Watches the genuine seqs on the observer copies, then forges on each stream's given key."""

    def __init__(self, watcher: zenoh.Session, session: str) -> None:
        self.latest = {"m2s": -1, "s2m": -1}
        self.lock = threading.Lock()
        self.started = threading.Event()
        self.subs = [
            watcher.declare_subscriber(topics.observer_key(session, f"{d}/sent"), self._on(d)) for d in self.latest
        ]

    def _on(self, direction: str) -> Any:
        def cb(sample: zenoh.Sample) -> None:
            with self.lock:
                self.latest[direction] = max(self.latest[direction], decode(sample.payload.to_bytes()).seq)
            self.started.set()

        return cb

    def forge(self, pubs: dict[str, zenoh.Session], keys: dict[str, str]) -> None:
        assert self.started.wait(30.0), "the run did not start"
        time.sleep(FORGE_AT_S)
        for d, key in keys.items():
            with self.lock:
                seq = self.latest[d]
            pubs[d].put(key, forged(d, seq + FAR, time.time()))  # far ahead
            pubs[d].put(key, forged(d, seq + 30, time.time() + 0.6))  # plausible seq, stamped 0.6 s ahead

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def judge(out: Path, relay: dict[str, Any], excuse: Excuse, request: pytest.FixtureRequest) -> None:
    """The judged run of `least_disturbed_run` (its processes exited 0)."""
    streams = read_streams(out)
    check_integrity(streams, DELAY_S)
    check_accounted(out, streams)
    for d in ("m2s", "s2m"):  # both forgeries refused (check_integrity: none reached a node), whatever the load
        refused = relay[d]["refused"]
        print(f"{d}: the relay refused {refused}")
        assert refused.get("far_ahead", 0) >= 1 and sum(refused.values()) >= 2, refused
    excuse.apply(request)
    for d in ("m2s", "s2m"):  # by its stamp: unless a stalled forger's put reached the relay 0.5 s late, its seq seen
        assert relay[d]["refused"].get("future", 0) >= 1, relay[d]["refused"]
    check_ran(streams, DURATION_S)  # a stalled machine ran fewer ticks
    check_complete(streams)
    for role, summary in load(out).summaries.items():
        assert summary["final_mode"] == "run", f"{role} ended in {summary['final_mode']}"


def least_disturbed_run(tmp: Path, run: Callable[[Path], object], excuse: Excuse) -> Path:
    """`run(out)` into tmp/run1, tmp/run2 (a second when the first was disturbed); the judged directory."""

    def attempt(i: int) -> Path:
        out = tmp / f"run{i}"
        out.mkdir()
        run(out)
        return out

    return least_disturbed(attempt, judge_missed, attempts=2, excuse=excuse)


def relay_summary(out: Path) -> dict[str, Any]:
    lines = [ln for ln in (out / "relay.log").read_text().splitlines() if ln.startswith("{")]
    return dict(json.loads(lines[-1]))


def forge_into_up(out: Path, end: str) -> int:
    """`teleop up` into `out` (no access control), the forgeries published onto both ``*/<end>`` keys
    as any client could; the run's exit code (asserted 0, with its output)."""
    port, session = free_port(), f"poison{free_port()}"
    cmd = [sys.executable, "-m", "teleop.cli", "up", "--duration", str(DURATION_S), "--delay", str(DELAY_S)]
    cmd += ["--out", str(out), "--port", str(port), "--session", session, "--quiet", "--insecure"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    z = open_client(port)
    forger = Forger(z, session)
    try:
        keys = {d: topics.zenoh_key(session, f"{d}/{end}") for d in ("m2s", "s2m")}
        forger.forge({"m2s": z, "s2m": z}, keys)
        text, _ = proc.communicate(timeout=DURATION_S + 90)
    finally:
        forger.close()
        z.close()
    assert proc.returncode == 0, text[-2000:]
    return proc.returncode


def test_forged_far_ahead_and_future_messages_through_the_relay_change_nothing(
    tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    """No access control (`teleop up`): the forgeries go onto both */sent keys, as any client could."""
    excuse = Excuse()
    out = least_disturbed_run(tmp_path, lambda o: forge_into_up(o, "sent"), excuse)
    judge(out, relay_summary(out), excuse, request)


def start(role: str, args: list[str], out: Path) -> subprocess.Popen[str]:
    log = open(out / f"{role}.log", "w")  # noqa: SIM115 - closed with the process
    return subprocess.Popen(
        [sys.executable, "-m", "teleop.cli", role, *args], cwd=REPO, stdout=log, stderr=subprocess.STDOUT, text=True
    )


def forge_with_credentials(out: Path) -> None:
    """The secured three-terminal recipe into `out`, the forgeries published with the master's and the
    slave's own credentials; its processes' exit codes asserted 0."""
    secure = security.init(out / "secure", "acl")
    passwords = json.loads(secure["passwords"].read_text())
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    common = ["--session", "acl", "--out", str(out)]
    common += ["--rt-priority", "10"]  # as `teleop up` starts them: real-time where permitted
    node = [*common, "--connect", endpoint, "--duration", str(DURATION_S), "--delay", str(DELAY_S), "--quiet"]
    relay_args = [*common, "--delay", str(DELAY_S), "--listen", endpoint, "--zenoh-config", str(secure["relay"])]
    procs = {"relay": start("relay", [*relay_args, "--log-level", "WARNING"], out)}
    watcher = open_client(port, ("observer", passwords["observer"]))
    as_master = open_client(port, ("master", passwords["master"]))
    as_slave = open_client(port, ("slave", passwords["slave"]))
    for role in ("slave", "master"):
        procs[role] = start(role, [*node, "--zenoh-config", str(secure[role])], out)
    forger = Forger(watcher, "acl")
    try:
        keys = {d: topics.zenoh_key("acl", f"{d}/sent") for d in ("m2s", "s2m")}
        forger.forge({"m2s": as_master, "s2m": as_slave}, keys)
        for role in ("master", "slave"):
            procs[role].wait(DURATION_S + 60)
    finally:
        forger.close()
        for s in (watcher, as_master, as_slave):
            s.close()
        procs["relay"].send_signal(2)
        procs["relay"].wait(10)
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    rc = {r: p.returncode for r, p in procs.items()}
    assert all(c == 0 for c in rc.values()), rc


def test_forged_messages_with_the_senders_credentials_under_the_acl_change_nothing(
    tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    """Access control on: the forger holds the master's and the slave's own credentials (a stolen password),
    so the ACL lets its puts on m2s/sent and s2m/sent through; the relay's checks must refuse them."""
    excuse = Excuse()
    out = least_disturbed_run(tmp_path, forge_with_credentials, excuse)
    judge(out, relay_summary(out), excuse, request)


def test_forged_far_ahead_seq_straight_onto_a_delivered_key_changes_nothing(
    tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    """No access control: a forgery onto */delivered skips the relay; the node's own window must refuse it."""
    excuse = Excuse()
    out = least_disturbed_run(tmp_path, lambda o: forge_into_up(o, "delivered"), excuse)
    streams = read_streams(out)
    check_integrity(streams, DELAY_S)
    check_accounted(out, streams)
    summaries = load(out).summaries
    for role in ("master", "slave"):
        assert summaries[role]["dropped"].get("far_ahead", 0) >= 1
    excuse.apply(request)
    check_ran(streams, DURATION_S)  # a stalled machine ran fewer ticks
    check_complete(streams)
    for role in ("master", "slave"):
        assert summaries[role]["final_mode"] == "run"
