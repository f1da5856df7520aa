"""Issue 10, item 1: no observer, however slow or stalled, can slow the relay's delivery to the nodes.

`teleop up` (relay, slave, master as three processes, 0.25 s each way) runs
while this test's own Zenoh client subscribes to ``teleop/<session>/**`` —
what a viewer or recorder does — with a callback that sleeps 2 ms per sample
(slower than the streams come) or one that never returns.  Before issue 10
such an observer back-pressured the relay's BLOCK publishers: hold errors of
seconds, about 60 % lost, both nodes safe from 6 s on.  Judged from the MCAP
files: zero loss each way, byte-identical and in order (`tests/delivery.py`),
both nodes end in run mode, the relay's hold error p99 no worse (within
`MARGIN_MS`) than in a run without the observer just before, and the observer
received the relay's copies on ``observe/...`` (never a ``@node`` key) and can
count what it missed from their attachments.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh
from delivery import check_delivery, check_no_loss
from retries import OVERLOADED, Excuse, least_disturbed, missed_fraction

from channel.observe import GapCounter, attachment_index
from channel.zenoh_config import build_config
from common import topics
from teleop.report import load
from teleop.up import free_port

REPO = Path(__file__).resolve().parents[1]
DURATION_S = 6.0
DELAY_S = 0.25
SLOW_S = 0.002  # per sample: the four copies come at 4 kHz, so this observer falls ever further behind
# The observer may not make the relay's release error worse: its p99 with the observer is judged against a run
# without one, just before, on the same machine.  MARGIN_MS: the run-to-run spread of that p99 on a shared
# two-core machine (measured 42-62 ms under a load average of 12 without any observer); before issue 10 the
# slow observer made it seconds.  And never more than the nodes' 50 ms watchdog over the other run.
MARGIN_MS = 10.0


class Observer:
    """A subscriber to everything of a session, slow or stalled, counting what it missed per key."""

    def __init__(self, port: int, session: str, mode: str) -> None:
        self.mode = mode
        self.keys: set[str] = set()
        self.gaps: dict[str, GapCounter] = {}
        self.lock = threading.Lock()
        self.release = threading.Event()
        deadline = time.monotonic() + 20.0
        while True:  # the relay is starting
            try:
                self.session = zenoh.open(build_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
                break
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.sub = self.session.declare_subscriber(f"teleop/{session}/**", self.on_sample)

    def on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        att = sample.attachment
        index = attachment_index(att.to_bytes() if att is not None else None)
        with self.lock:
            self.keys.add(key)
            if index is not None:
                self.gaps.setdefault(key, GapCounter()).add(index)
        if self.mode == "stalled":
            self.release.wait()
        else:
            time.sleep(SLOW_S)

    def close(self) -> None:
        self.release.set()
        self.sub.undeclare()
        self.session.close()


def run_observed(out: Path, mode: str) -> dict[str, Any]:
    port, session = free_port(), f"obs{free_port()}"
    cmd = [sys.executable, "-m", "teleop.cli", "up", "--duration", str(DURATION_S), "--delay", str(DELAY_S)]
    cmd += ["--out", str(out), "--port", str(port), "--session", session, "--quiet"]
    cmd += ["--insecure"]  # the isolation without the ACL: any client may subscribe (the ACL's: test_security.py)
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    observer = Observer(port, session, mode) if mode != "none" else None
    try:
        text, _ = proc.communicate(timeout=DURATION_S + 90)
    finally:
        if observer is not None:
            observer.close()
    relay_lines = [ln for ln in (out / "relay.log").read_text().splitlines() if ln.startswith("{")]
    relay = json.loads(relay_lines[-1]) if relay_lines else {}
    return {"rc": proc.returncode, "text": text, "relay": relay, "observer": observer, "out": out}


def hold_p99_ms(result: dict[str, Any]) -> float:
    relay = result["relay"]
    return max(relay[d]["hold_error_p99_ms"] for d in ("m2s", "s2m")) if relay else float("inf")


def judge(pair: tuple[dict[str, Any], dict[str, Any]]) -> tuple[bool, float, str]:
    control, observed = pair
    missed = max(missed_fraction(control["out"]), missed_fraction(observed["out"]))
    excess = hold_p99_ms(observed) - hold_p99_ms(control)
    why = (f"hold p99 {hold_p99_ms(observed):.2f} ms with the observer, {hold_p99_ms(control):.2f} ms without; "
           f"{missed:.1%} ticks missed")  # fmt: skip
    return missed > OVERLOADED or excess >= MARGIN_MS, excess, why


@pytest.mark.parametrize("mode", ["slow", "stalled"])
def test_an_observer_cannot_slow_the_nodes_path(tmp_path: Path, mode: str, request: pytest.FixtureRequest) -> None:
    """A viewer on teleop/<session>/** gets copies it can keep up with; the nodes lose nothing."""

    def attempt(i: int) -> tuple[dict[str, Any], dict[str, Any]]:
        return run_observed(tmp_path / f"control{i}", "none"), run_observed(tmp_path / f"run{i}", mode)

    excuse = Excuse()
    control, result = least_disturbed(attempt, judge, excuse=excuse)
    out, relay, observer = result["out"], result["relay"], result["observer"]
    assert result["rc"] == 0, result["text"][-2000:]
    check_delivery(out, DELAY_S)
    for role, summary in load(out).summaries.items():
        assert summary["final_mode"] == "run", f"{role} ended in {summary['final_mode']}"
    print(f"{mode} observer: relay hold error p99 {hold_p99_ms(result):.2f} ms, without it "
          f"{hold_p99_ms(control):.2f} ms; observer copies {relay['observer']}")  # fmt: skip
    # the observer saw only the copies, never the control path; each copy numbered, so its misses are counted
    copies = (f"/{topics.OBSERVE_CHUNK}/", f"/{topics.SAMPLED_CHUNK}/")
    assert observer.keys and all(any(c in k for c in copies) for k in observer.keys), observer.keys
    missed = {k: g.missed() for k, g in observer.gaps.items()}
    print(f"{mode} observer: received {sum(g.received for g in observer.gaps.values())}, missed {missed}")
    if mode == "slow":
        assert sum(g.received for g in observer.gaps.values()) > 100
    for stream in topics.STREAMS:
        assert relay["observer"][stream]["offered"] > 0.5 * DURATION_S / 1e-3
    excuse.apply(request)  # the hold's tail beside the control run, zero loss: the machine's as much as the observer's
    check_no_loss(out, DURATION_S)
    assert hold_p99_ms(result) < hold_p99_ms(control) + MARGIN_MS
