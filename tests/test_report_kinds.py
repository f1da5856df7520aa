"""Issue 10, item 8: `teleop report` tells loss, lateness and rejections apart, per reason.

Live: `teleop up` while this test stops the relay (SIGSTOP) for 0.5 s, `STOP_AT_S` into the master's
run (its start found from the first observer copy this test sees: stamp less seq periods, however late a
loaded machine hands the copy over).  The messages held meanwhile are not
lost: they arrive late (released after SIGCONT, up to 0.75 s after their stamp), which is within the
nodes' max age, so they are accepted and counted as late, not lost (on a machine below its floor some
come later still and are refused for their age: nothing lost is asserted on every run, nothing refused
with the timing, `tests/retries.py`).  Offline: a run directory whose
receiver recorded rejections on its diagnostics topic: those genuine seqs are "rejected" by reason, the
others never seen are "lost".
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh
from retries import Excuse, excuse_if_below_floor, judge_missed

from channel.zenoh_config import build_config
from common import topics
from common.codec import encode
from common.messages import MasterState
from common.reasons import REASON_CODE
from common.validation import REASONS
from teleop import mcap_log
from teleop.delivery import delivery, format_delivery
from teleop.up import free_port

REPO = Path(__file__).resolve().parents[1]
DURATION_S = 6.0
DELAY_S = 0.25
STOP_S = 0.5
STOP_AT_S = 1.5  # of the master's run: steady by then, 4.5 s of it left
PERIOD_S = 1e-3


def relay_pid(session: str, timeout_s: float = 20.0) -> int:
    """The pid of the relay `teleop up` started for `session` (its command line names the session)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"runtime.relay_node" in cmd and session.encode() in cmd:
                return int(pid)
        time.sleep(0.05)
    raise AssertionError("no relay process")


def test_messages_held_up_by_a_stalled_relay_are_late_not_lost(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    port, session = free_port(), f"late{free_port()}"
    cmd = [sys.executable, "-m", "teleop.cli", "up", "--duration", str(DURATION_S), "--delay", str(DELAY_S)]
    cmd += ["--out", str(tmp_path), "--port", str(port), "--session", session, "--quiet"]
    cmd += ["--insecure"]  # this test's own client waits on the relay's copies without credentials
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    pid = relay_pid(session)
    deadline = time.monotonic() + 20
    while True:  # the relay is starting
        try:
            z = zenoh.open(build_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
            break
        except zenoh.ZError:
            assert time.monotonic() < deadline, "the relay did not come up"
            time.sleep(0.05)
    starts: list[float] = []
    seen = threading.Event()

    def on_copy(sample: zenoh.Sample) -> None:
        message = msgpack.unpackb(sample.payload.to_bytes())
        starts.append(message["t_send_s"] - message["seq"] * PERIOD_S)  # the master's tick 0, wall clock
        seen.set()

    sub = z.declare_subscriber(topics.observer_key(session, topics.M2S_SENT), on_copy)
    try:
        assert seen.wait(30), "the run did not start"
    finally:
        sub.undeclare()
        z.close()
    into_run_s = time.time() - min(starts)
    assert into_run_s < DURATION_S - 2.0, f"the first observer copy reached this test {into_run_s:.2f} s into the run"
    time.sleep(max(0.0, STOP_AT_S - into_run_s))
    os.kill(pid, signal.SIGSTOP)
    time.sleep(STOP_S)
    os.kill(pid, signal.SIGCONT)
    text, _ = proc.communicate(timeout=DURATION_S + 90)
    figures = delivery(tmp_path)
    print(format_delivery(figures))
    for d, f in figures.items():  # on any machine: a genuine message not accepted is counted, by its reason
        assert f["lost"] == 0, (d, f)
    assert "lost 0 (never arrived)" in text
    # None refused, all accepted: a machine below its floor makes messages later still, refused for their age
    excuse, (disturbed, _, why) = Excuse(), judge_missed(tmp_path)
    excuse_if_below_floor(disturbed, why, excuse)
    excuse.apply(request)
    for d, f in figures.items():
        assert f["undelivered"] == 0 and f["rejected"] == 0, (d, f)
        # about STOP_S at 1 kHz were held past the nodes' 50 ms watchdog
        assert f["late"] > 0.5 * (STOP_S - f["late_threshold_ms"] / 1e3) / 1e-3, (d, f["late"])
    assert "late" in text


def write_node(
    path: Path, topic: str, seqs: list[int], diagnostics: dict[int, str] | None = None, dropped: dict | None = None
) -> None:
    """A node file with messages on `topic` and, optionally, diagnostics records of rejected seqs and an exit
    summary counting the refusals by reason (`dropped`)."""
    t = time.time_ns()
    metadata = {"config": {"json": json.dumps({"sim": {"delay_s": DELAY_S}})}}
    if dropped is not None:
        metadata["summary"] = {"json": json.dumps({"dropped": dropped})}
    with mcap_log.Recorder(path, metadata=metadata) as rec:
        if diagnostics is not None:
            streams = json.dumps([topics.M2S_DELIVERED, topics.S2M_DELIVERED])
            rec.add_metadata("diagnostics", {"topic": "slave/diagnostics", "reasons": json.dumps(REASONS),
                                             "streams": streams})  # fmt: skip
            for i, (seq, reason) in enumerate(diagnostics.items()):
                rec.write_state("slave/diagnostics", {"reason": REASON_CODE[reason], "stream": 0, "seq": seq,
                                                      "count": i + 1}, t)  # fmt: skip
        for s in seqs:
            stamp = t + s * 1_000_000
            rec.write(topic, encode(MasterState(s, stamp / 1e9, 0, 0, 0, 0, 0)), stamp + round(DELAY_S * 1e9),
                      stamp, "teleop.master_state")  # fmt: skip


def test_rejected_genuine_messages_are_told_apart_from_lost_ones(tmp_path: Path) -> None:
    sent = list(range(100))
    write_node(tmp_path / "master.mcap", topics.M2S_SENT, sent)
    got = [s for s in sent if s not in (10, 11, 12, 50)]
    write_node(tmp_path / "slave.mcap", topics.M2S_DELIVERED, got, {10: "too_old", 11: "too_old", 12: "duplicate"})
    f = delivery(tmp_path)["m2s"]
    assert (f["undelivered"], f["rejected"], f["lost"], f["lost_seqs"]) == (4, 3, 1, [50])
    assert f["rejected_by_reason"] == {"duplicate": 1, "too_old": 2}
    assert "lost 1 (never arrived), rejected 3 (duplicate 1, too_old 2)" in format_delivery({"m2s": f})


def test_refusals_for_age_past_the_diagnostics_rate_limit_are_rejected_not_lost(tmp_path: Path) -> None:
    """A late burst is refused faster than the diagnostics may record (100 a second per reason): the
    receiver's summary still counts every refusal, so the seqs no record names are rejected for their age,
    and only what no counter names is lost."""
    sent = list(range(100))
    write_node(tmp_path / "master.mcap", topics.M2S_SENT, sent)
    missing = set(range(20, 60)) | {90}
    got = [s for s in sent if s not in missing]
    write_node(tmp_path / "slave.mcap", topics.M2S_DELIVERED, got, {20: "too_old", 21: "too_old"},
               dropped={"too_old": 40})  # fmt: skip
    f = delivery(tmp_path)["m2s"]
    assert (f["undelivered"], f["rejected"], f["rejected_unrecorded"], f["lost"]) == (41, 40, 38, 1)
    assert f["rejected_by_reason"] == {"too_old": 40}
    assert "lost 1 (never arrived), rejected 40 (too_old 40; 38 of them counted past" in format_delivery({"m2s": f})
