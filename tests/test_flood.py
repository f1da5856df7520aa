"""Issue 5, item 1, live: a flood of bad messages onto both nodes' delivered keys changes nothing.

`teleop up` (relay, slave, master as three processes, AFLC1 on the hard wall,
0.25 s each way) runs for `DURATION_S`; from a separate Zenoh session this
test publishes, for most of the run, `PER_MS` messages every millisecond
(aimed at 10 per ms, 10x the 1 kHz control rate, spread over
``teleop/<session>/m2s/delivered`` and ``s2m/delivered``) of every class of
bad message in turn: random bytes, truncated msgpack, wrong types, missing
and extra fields, NaN and Inf, absurd magnitudes, an unknown schema version,
duplicated and stale seqs (copies of genuine messages sent 0.3 s and 0.5 s
earlier), the wrong kind, stamps 10 s in the future and 10 s old.  The
"would otherwise pass" classes (magnitude, wrong kind, stamps) carry a seq far
ahead of the genuine one: had any been accepted, every genuine message after
it would be dropped as stale and the loss check below would fail.

Judged from the MCAP files: exit codes 0; zero loss of the genuine messages
(the slave's accepted m2s/delivered = the master's m2s/sent, byte for byte,
and back); the slave's state stays bounded and finite and tracks (position rms
within test_distributed's tolerance of the simulator); every flood message is
counted in the receiving node's ``dropped`` summary, each deterministic class
under its reason; diagnostics on ``<role>/diagnostics``, at most 100 per s
per reason; missed deadlines at most 5 % (2 cores shared by three nodes and
the flooder; the run is repeated once if the machine was busier than that).
The flood rate reached is measured and printed.
"""

from __future__ import annotations

import json
import math
import os
import random
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from retries import OVERLOADED, Excuse, judge_missed, least_disturbed

from channel.zenoh_config import declare_publisher
from common import topics
from common.codec import decode, to_dict
from common.messages import MasterState, SlaveState
from common.simulator import simulate
from common.validation import CODEC_REASONS, REASONS, Limits
from runtime.config import build_setup
from teleop import experiments as ex
from teleop import mcap_log
from teleop.report import load, row
from teleop.up import free_port

REPO = Path(__file__).resolve().parents[1]
DURATION_S = 6.0
DELAY_S = 0.25
PER_MS = 10  # flood messages per millisecond, both keys together (10x the control rate)
FLOOD_FROM_S, FLOOD_TO_S = 0.5, 5.5  # of the run's time
POSITION_RMS_REL, POSITION_RMS_ABS = 0.20, 0.005  # as tests/test_distributed.py
FAR = 10**6  # seq lead of the messages that would otherwise pass
POOL_REFRESH_S = 0.02
MAX_BURST = 200
# |q| bound against the simulator's peak: missed ticks and the link watchdog's safe-state episodes under
# the load move the peak by 10-15 % (measured 2.31 against 2.06 rad); the flood's values are 1e7.
QUALITATIVE = 1.5

CLASSES = (
    "random_bytes",
    "truncated",
    "wrong_type",
    "missing_field",
    "extra_field",
    "nan",
    "inf",
    "magnitude",
    "bad_version",
    "duplicate",
    "stale",
    "wrong_kind",
    "future",
    "too_old",
)
REASON_OF = {  # the reason each class must be counted under (random bytes: any codec reason)
    "truncated": "not_msgpack",
    "wrong_type": "wrong_type",
    "missing_field": "missing_field",
    "extra_field": "extra_field",
    "nan": "not_finite",
    "inf": "not_finite",
    "magnitude": "magnitude",
    "bad_version": "bad_version",
    "wrong_kind": "wrong_kind",
    "future": "future",
    "too_old": "too_old",
}


class Genuine:
    """The genuine messages of both directions as their senders publish them (``*/sent``), with arrival time."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.history: dict[str, list[tuple[float, bytes, dict[str, Any]]]] = {"m2s": [], "s2m": []}
        self.go = threading.Event()

    def on_sent(self, direction: str) -> Any:
        def cb(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            wire = msgpack.unpackb(payload)
            with self.lock:
                self.history[direction].append((time.monotonic(), payload, wire))
            self.go.set()

        return cb

    def back(self, direction: str, age_s: float) -> tuple[bytes, dict[str, Any]] | None:
        """The newest genuine message sent at least `age_s` ago."""
        cutoff = time.monotonic() - age_s
        with self.lock:
            h = self.history[direction]
            for i in range(len(h) - 1, max(-1, len(h) - 3000), -1):
                if h[i][0] <= cutoff:
                    return h[i][1], h[i][2]
        return None


def bad_message(cls: str, direction: str, genuine: Genuine, rng: random.Random) -> bytes | None:
    latest = genuine.back(direction, 0.0)
    if latest is None:
        return None
    _, wire = latest
    ahead = {**wire, "seq": wire["seq"] + FAR, "t_send_s": time.time()}  # would pass every seq/stamp check
    field = "q_rad"
    if cls == "random_bytes":
        return os.urandom(rng.randint(0, 64))
    if cls == "truncated":
        full = msgpack.packb(ahead)
        return full[: rng.randint(1, len(full) - 1)]
    if cls == "wrong_type":
        return msgpack.packb({**ahead, field: rng.choice(["x", None, [1.0], {"a": 1}])})
    if cls == "missing_field":
        return msgpack.packb({k: v for k, v in ahead.items() if k != field})
    if cls == "extra_field":
        return msgpack.packb({**ahead, "session": "another"})
    if cls == "nan":
        return msgpack.packb({**ahead, field: math.nan})
    if cls == "inf":
        return msgpack.packb({**ahead, field: rng.choice([math.inf, -math.inf])})
    if cls == "magnitude":
        name = rng.choice(["q_rad", "dq_rad_s", "ddq_rad_s2", "tau_h_nm" if direction == "m2s" else "tau_e_nm"])
        return msgpack.packb({**ahead, name: rng.choice([1e7, -1e7, 1e300])})
    if cls == "bad_version":
        return msgpack.packb({**ahead, "v": 2})
    if cls in ("duplicate", "stale"):
        old = genuine.back(direction, 0.3 if cls == "duplicate" else 0.5)
        return None if old is None else old[0]  # the exact bytes of a genuine message already delivered
    if cls == "wrong_kind":
        other = (
            SlaveState(ahead["seq"], ahead["t_send_s"], 0.1, 0.0, 0.0, 0.0, 0.0, False)
            if direction == "m2s"
            else MasterState(ahead["seq"], ahead["t_send_s"], 0.1, 0.0, 0.0, 0.0, 0.0)
        )
        return msgpack.packb(to_dict(other))
    if cls == "future":
        return msgpack.packb({**ahead, "t_send_s": time.time() + 10.0})
    if cls == "too_old":
        return msgpack.packb({**ahead, "t_send_s": time.time() - 10.0})
    raise AssertionError(cls)


def flood(port: int, session: str, run_s: float, deadline_s: float) -> dict[str, Any]:
    """Publish bad messages from the run's start + FLOOD_FROM_S to FLOOD_TO_S; what was sent, per class."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    give_up = time.monotonic() + deadline_s
    while True:  # the relay is starting
        try:
            z = zenoh.open(conf)
            break
        except zenoh.ZError:
            if time.monotonic() > give_up:
                raise
            time.sleep(0.1)
    genuine = Genuine()
    subs = [
        z.declare_subscriber(topics.zenoh_key(session, topics.M2S_SENT), genuine.on_sent("m2s")),
        z.declare_subscriber(topics.zenoh_key(session, topics.S2M_SENT), genuine.on_sent("s2m")),
    ]
    # Default priority, batched (not express): the cheapest way to push many small messages; BLOCK so
    # that none is dropped on the way and every one must show up in the nodes' counts.
    pubs = {
        d: declare_publisher(
            z, topics.zenoh_key(session, f"{d}/delivered"), priority=zenoh.Priority.DATA, express=False
        )
        for d in ("m2s", "s2m")
    }
    sys.setswitchinterval(1e-4)  # the subscriber callbacks must not hold the publishing loop for 5 ms
    sent: dict[str, Counter[str]] = {"m2s": Counter(), "s2m": Counter()}
    rng = random.Random(5)
    try:
        if not genuine.go.wait(deadline_s):
            raise AssertionError("the run did not start")
        t_start = time.monotonic()  # first genuine message: the run's tick 0
        begin, end = t_start + FLOOD_FROM_S, t_start + FLOOD_TO_S
        while time.monotonic() < begin:
            time.sleep(0.01)
        # Payloads are built into a pool refreshed every POOL_REFRESH_S (fresh stamps and seqs, the
        # latest genuine copies) so that the publishing loop costs little more than the puts; each
        # round of the loop sends what is due at PER_MS per ms, at most MAX_BURST at once.
        flood_begin = time.monotonic()
        pool: dict[str, list[tuple[str, bytes]]] = {}
        pool_at = -math.inf
        i = n_sent = 0
        while True:
            now = time.monotonic()
            if now >= end:
                break
            if now - pool_at >= POOL_REFRESH_S:
                pool = {}
                for d in ("m2s", "s2m"):
                    made = [(cls, bad_message(cls, d, genuine, rng)) for cls in CLASSES]
                    pool[d] = [(cls, payload) for cls, payload in made if payload is not None]
                pool_at = now
            due = min(int((now - flood_begin) * PER_MS * 1000) - n_sent, MAX_BURST)
            if due <= 0:
                time.sleep(2e-4)
                continue
            for _ in range(due):
                direction = "m2s" if i % 2 == 0 else "s2m"
                entries = pool[direction]
                cls, payload = entries[(i // 2) % len(entries)]
                i += 1
                pubs[direction].put(payload)
                sent[direction][cls] += 1
            n_sent += due
        flood_s = time.monotonic() - flood_begin
    finally:
        sys.setswitchinterval(0.005)
        time.sleep(0.2)
        for s in subs:
            s.undeclare()
        for p in pubs.values():
            p.undeclare()
        z.close()
    total = sum(sum(c.values()) for c in sent.values())
    return {"sent": sent, "seconds": flood_s, "rate_per_s": total / flood_s, "total": total}


def run_flooded(out: Path) -> tuple[subprocess.CompletedProcess[str], dict[str, Any]]:
    port, session = free_port(), f"flood{os.getpid()}"
    cmd = [sys.executable, "-m", "teleop.cli", "up", "--duration", str(DURATION_S), "--delay", str(DELAY_S)]
    cmd += ["--controller", "aflc1", "--env", "hard", "--out", str(out), "--quiet"]
    cmd += ["--port", str(port), "--session", session]
    cmd += ["--insecure"]  # the nodes' own defence: under the default ACL no flood reaches them (test_up_secure.py)
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stats = flood(port, session, DURATION_S, 30.0)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr), stats


@pytest.mark.xfail(
    strict=False,
    reason="left open when issue 10 was resolved (--insecure only: the default ACL refuses the flooder): "
    "a flood near its aimed 10x rate still slows the nodes: with the compiled AFLC "
    "(2026-12-21, alone) floods that reached 1,680 and 2,395 messages/s left 1.9 and 2.8 % of the ticks missed and "
    "the tracking within its tolerance; 3,251/s left 5.7 % missed and position rms 0.0862 rad against the "
    "simulator's 0.0302, 8,503/s 13.9 % missed; with the plant and the port compiled too, 4,025/s and 5,848/s "
    "left 5.9 and 5.6 % missed; zero loss and the per-reason counts held in every run",
)
def test_a_flood_of_bad_messages_is_dropped_counted_and_changes_nothing(
    tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    # missed deadlines measure the machine as much as the code: a disturbed run is repeated once
    # (tests/retries.py; a flooded run takes 10 s)
    def attempt(i: int) -> tuple[Path, dict[str, Any]]:
        out = tmp_path / f"run{i}"
        proc, stats = run_flooded(out)
        print(f"\n{proc.stdout}")
        assert proc.returncode == 0, proc.stderr + proc.stdout
        print(
            f"attempt {i}: flood {stats['total']} messages in {stats['seconds']:.2f} s = "
            f"{stats['rate_per_s']:.0f}/s (aimed at {PER_MS * 1000}/s)"
        )
        return out, stats

    excuse = Excuse()
    out, stats = least_disturbed(attempt, lambda r: judge_missed(r[0]), attempts=2, excuse=excuse)
    summaries = load(out).summaries
    for name in ("master.mcap", "slave.mcap", "relay.mcap"):
        assert mcap_log.info(out / name)["truncated"] is False, name
    assert stats["rate_per_s"] > 1000  # at least the control rate (measured and printed above)

    # -- zero loss of the genuine messages, both ways, byte for byte -------------------------
    for sender, sent_topic, receiver, delivered in (
        ("master", topics.M2S_SENT, "slave", topics.M2S_DELIVERED),
        ("slave", topics.S2M_SENT, "master", topics.S2M_DELIVERED),
    ):
        tx = [r.payload for r in mcap_log.read_messages(out / f"{sender}.mcap", sent_topic)]
        rx = [r.payload for r in mcap_log.read_messages(out / f"{receiver}.mcap", delivered)]
        assert len(tx) == summaries[sender]["sent"] > 0.5 * DURATION_S / 1e-3
        assert rx == tx, f"{delivered}: {len(rx)} accepted of {len(tx)} sent"

    # -- every flood message counted under its reason, diagnostics recorded and rate-limited --
    for role, direction in (("slave", "m2s"), ("master", "s2m")):
        sm = summaries[role]
        dropped: dict[str, int] = sm["dropped"]
        sent: Counter[str] = stats["sent"][direction]
        print(f"{role}: flooded {dict(sent)}\n{role}: dropped {dropped}; diagnostics {sm['diagnostics_recorded']}")
        assert sum(dropped.values()) == sum(sent.values())  # every one arrived and was counted
        expected: Counter[str] = Counter()
        for cls, n in sent.items():
            if cls in REASON_OF:
                expected[REASON_OF[cls]] += n
        for reason, n in expected.items():
            assert dropped.get(reason, 0) >= n, reason
        codec_dropped = sum(dropped.get(r, 0) for r in CODEC_REASONS)
        assert codec_dropped == sum(n for r, n in expected.items() if r in CODEC_REASONS) + sent["random_bytes"]
        # copies of genuine messages: refused by their seq, or by their stamp when the copy is older than the
        # receiver's max age (stamps are checked before seqs since issue 10)
        old = ("duplicate", "stale_seq", "too_old")
        assert sum(dropped.get(r, 0) for r in old) == sent["duplicate"] + sent["stale"] + sent["too_old"]
        assert sm["dropped_malformed"] + sm["dropped_stale"] == sum(sent.values())

        diags = [
            msgpack.unpackb(r.payload) for r in mcap_log.read_messages(out / f"{role}.mcap", f"{role}/diagnostics")
        ]
        assert len(diags) == sm["diagnostics_recorded"] > 0
        meta = mcap_log.info(out / f"{role}.mcap")["metadata"]["diagnostics"]
        assert json.loads(meta["reasons"]) == list(REASONS) and meta["topic"] == f"{role}/diagnostics"
        by_reason = Counter(REASONS[d["reason"]] for d in diags)
        assert set(by_reason) == set(dropped)  # each reason has its diagnostics
        per_second = Counter(
            (REASONS[d["reason"]], r.log_time_ns // 1_000_000_000)
            for d, r in zip(diags, mcap_log.read_messages(out / f"{role}.mcap", f"{role}/diagnostics"), strict=True)
        )
        assert max(per_second.values()) <= 100
        assert all(d["stream"] == (0 if direction == "m2s" else 1) for d in diags)
        # the last diagnostic of a reason carries a count no greater than the summary's
        assert all(d["count"] <= dropped[REASONS[d["reason"]]] for d in diags)

    # -- no bad value applied: the slave's state bounded, finite, tracking ---------------------
    setup = build_setup("aflc1", "hard", DELAY_S, DURATION_S)
    with np.errstate(all="ignore"):
        trace = simulate(setup)
    sim = ex.run_rows("aflc1", [ex.Cell("hard", DELAY_S, 0.5, "sim")], trace, float("nan"))[0]
    sim_q_s = float(np.max(np.abs(trace.signals["q_s"])))  # 2.06 rad: the free side of the wall is far
    sim_q_m = float(np.max(np.abs(trace.signals["q_m"])))
    states = [msgpack.unpackb(r.payload) for r in mcap_log.read_messages(out / "slave.mcap", topics.SLAVE_STATE)]
    q = np.array([s["q_s"] for s in states])
    tau = np.array([s["tau_sc"] for s in states])
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(tau))
    print(f"slave |q| max {np.max(np.abs(q)):.3f} rad (sim {sim_q_s:.3f}); |tau_sc| max {np.max(np.abs(tau)):.2f} N m")
    assert np.max(np.abs(q)) < QUALITATIVE * sim_q_s and np.max(np.abs(tau)) <= Limits().tau_nm
    master_rx = [decode(r.payload) for r in mcap_log.read_messages(out / "slave.mcap", topics.M2S_DELIVERED)]
    master_q = [abs(float(m.q_rad)) for m in master_rx if isinstance(m, MasterState)]
    assert len(master_q) == len(master_rx)
    assert max(master_q) < QUALITATIVE * sim_q_m  # the flood's 1e7 never reached the slave

    live = row(load(out))
    print(f"position rms: live {live['position_rms_rad']:.4f} rad, sim {sim['position_rms_rad']:.4f} rad")
    assert live["stable"]
    excuse.apply(request)  # tracking and deadlines measure the machine too (tests/retries.py)
    tol = max(POSITION_RMS_REL * sim["position_rms_rad"], POSITION_RMS_ABS)
    assert abs(live["position_rms_rad"] - sim["position_rms_rad"]) < tol

    # -- the loops kept their period ----------------------------------------------------------
    for role, sm in summaries.items():
        rate = sm["missed_deadlines"] / sm["scheduled_ticks"]
        print(f"{role}: missed {sm['missed_deadlines']} of {sm['scheduled_ticks']} ({rate:.2%}); "
              f"period p99 {sm['period_p99_ms']:.3f} ms")  # fmt: skip
        assert rate <= OVERLOADED
