"""Issue 12, item 5: two machines whose clocks differ, simulated on one, through the real relay.

`teleop up --clock-offset-s 0.05 --control-key K` starts relay, slave and
master as OS processes over Zenoh on loopback, the slave's wall clock 50 ms
ahead of the others' (`runtime.clock`), the relay's clock replies signed.
Each node measures its offset to the relay before the handshake
(`channel.announce.ask_clock`, `common.clock`) and puts its stamps on the
relay's clock.  Read back from the three MCAP files:

* the slave's estimated offset is -50 ms within 1 ms, the master's 0 within
  1 ms, and the true one (exactly -50 ms and 0: one machine) lies within the
  bound each node recorded (half its best round trip);
* zero loss both ways, and the one-way delay (receive log time - sender's
  stamp) 0.25 s, p50 within 2 ms, both ways;
* the relay's hold, on its own clock alone (release - arrival, relay.mcap),
  0.25 s less the hop to it, p50 within 2 ms, both ways.

Without the correction the slave's stamps would be 50 ms ahead of the relay's
clock: the relay releases at stamp + 0.25 s, so it would hold s2m 0.30 s
(50 ms too long; a slave behind would have it held 50 ms too short), and
m2s would read 0.30 s in the slave's file (received on a clock 50 ms ahead)
while s2m read 0.25 s in the master's although it took 0.30 s.  The hold and
delay checks below fail by 50 ms then (checked once by running this test with
`NodeClock.now_ns` returning `own_ns`: m2s delay p50 300.8 ms in the files,
s2m hold p50 299.6 ms at the relay, the offsets still measured right).

A run the machine disturbed (over 5 % of the ticks missed, or no clock
exchange with a round trip short enough to check the offset to 1 ms) is
repeated (`tests/retries.py`); loss and the medians are asserted on the run
judged, whatever its load.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
from pathlib import Path

import pytest
from delivery import check_delivery, check_no_loss, seq_log
from retries import Excuse, least_disturbed, missed_fraction

from common import topics
from teleop.clocks import clock_offsets

REPO = Path(__file__).resolve().parents[1]
DURATION_S = 3.0
DELAY_S = 0.25
INJECTED_S = 0.05  # the slave's clock runs this far ahead
OFFSET_TOL_S = 1e-3
DELAY_TOL_MS = 2.0
BOUND_SLACK_S = 1e-6  # the stamps' own granularity, beside the bound
CHECKABLE_UNCERTAINTY_S = 0.5e-3  # a bound wider than this cannot show the offset to 1 ms


def run_up(out: Path) -> Path:
    key = out.parent / "control.key"
    key.write_text(os.urandom(32).hex())
    cmd = [sys.executable, "-m", "teleop.cli", "up", "--duration", str(DURATION_S), "--delay", str(DELAY_S)]
    cmd += ["--clock-offset-s", str(INJECTED_S), "--control-key", str(key), "--out", str(out), "--quiet"]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=90)
    print(proc.stdout)
    assert proc.returncode == 0, proc.stderr + proc.stdout
    return out


def judge(out: Path) -> tuple[bool, float, str]:
    missed = missed_fraction(out)
    worst = max(c["uncertainty_s"] for c in clock_offsets(out).values())
    why = f"{missed:.1%} of the ticks missed, clock bound {worst * 1e3:.3f} ms"
    return missed > 0.05 or worst > CHECKABLE_UNCERTAINTY_S, worst, why


def relay_holds_ms(out: Path, sent: str, delivered: str) -> list[float]:
    """Per message, the relay's release - its arrival there (ms): both on the relay's clock."""
    arrived = {seq: log for seq, log, _ in seq_log(out / "relay.mcap", sent)}
    return [(log - arrived[seq]) / 1e6 for seq, log, _ in seq_log(out / "relay.mcap", delivered) if seq in arrived]


def test_a_skewed_slave_is_measured_and_corrected_so_hold_and_delay_stay_the_delay(
    tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    # One machine: the true offsets are exactly -INJECTED_S (slave) and 0 (master) to the relay.
    excuse = Excuse()
    out = least_disturbed(lambda i: run_up(tmp_path / f"run{i}"), judge, excuse=excuse)
    clocks = clock_offsets(out)
    for role, true_s in (("master", 0.0), ("slave", -INJECTED_S)):
        c = clocks[role]
        error_s = c["offset_s"] - true_s
        print(f"{role}: offset {c['offset_s'] * 1e3:+.3f} ms (error {error_s * 1e6:+.1f} us, bound "
              f"{c['uncertainty_s'] * 1e6:.1f} us, {c['exchanges']} exchanges)")  # fmt: skip
        assert c["source"] == "relay" and c["refused"] == {}  # the relay's signed replies, every one used
        assert c["injected_s"] == (INJECTED_S if role == "slave" else 0.0)
        assert abs(error_s) < OFFSET_TOL_S
        assert abs(error_s) <= c["uncertainty_s"] + BOUND_SLACK_S  # the bound holds whatever the asymmetry

    # bytes and order both ways; receive time - sender's stamp, both on the relay's clock
    figures = check_delivery(out, DELAY_S)
    excuse.apply(request)  # the delay's median and zero loss: the machine's as much as the code's
    check_no_loss(out, DURATION_S)
    for name, f in figures.items():
        assert abs(f["p50"] - DELAY_S * 1e3) < DELAY_TOL_MS, name

    # the hold, on the relay's clock alone: 0.25 s from the stamp, less the hop node -> relay
    for name, sent, delivered in (
        ("m2s", topics.M2S_SENT, topics.M2S_DELIVERED),
        ("s2m", topics.S2M_SENT, topics.S2M_DELIVERED),
    ):
        holds = relay_holds_ms(out, sent, delivered)
        p50 = statistics.median(holds)
        print(f"{name}: relay hold p50 {p50:.3f} ms over {len(holds)} messages")
        assert abs(p50 - DELAY_S * 1e3) < DELAY_TOL_MS, name
