"""The CPUs' watch (tests/cpu_watch.py), which tells the live tests' retry rule what the machine gave."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
from cpu_watch import WATCH_RT_PRIORITY, CpuWatch, Stall, Watched

HOLD_S = 0.03  # a CPU held from the watch this long: fifteen times its stall threshold
CPU = min(os.sched_getaffinity(0))
HOLDER = f"""
import os, time
os.sched_setaffinity(0, {{{CPU}}})
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({WATCH_RT_PRIORITY + 10}))
start = time.time_ns()
end = time.monotonic() + {HOLD_S}
while time.monotonic() < end:
    pass
print(start, time.time_ns())
"""


@pytest.mark.skipif(os.geteuid() != 0, reason="needs SCHED_FIFO (root) to hold a CPU above the watch")
def test_a_cpu_held_above_the_watch_shows_as_a_stall_of_that_cpu_at_that_time() -> None:
    # the watch's only claim: a deadline of its CPU that went by unserved is a stall, stamped on the run's clock
    with CpuWatch() as watch:
        done = subprocess.run([sys.executable, "-c", HOLDER], capture_output=True, text=True, check=True)
    start_ns, end_ns = map(int, done.stdout.split())
    held = [s for s in watch.watched.stalls() if s.cpu == CPU and s.ms >= HOLD_S * 1e3 / 2]
    assert any(start_ns - 2_000_000 <= s.start_ns <= end_ns for s in held), (held, start_ns, end_ns)
    assert watch.watched.missed(CPU) >= 0.5 * HOLD_S and watch.watched.refused is None


def test_every_cpu_the_tests_may_use_gets_its_own_watch() -> None:
    # a vCPU the host stops stalls only the threads on it: each CPU is watched, none stands for another
    with CpuWatch() as watch:
        time.sleep(0.2)
    assert watch.watched.cpus == set(os.sched_getaffinity(0))
    assert all(0.0 <= watch.watched.missed(cpu) <= 1.0 for cpu in watch.watched.cpus), watch.watched


def test_the_missed_fraction_is_the_worst_seconds_not_the_whole_watchs() -> None:
    # a watch spans a run's start-up and drain as well: stalls a second apart are judged apart, not diluted
    second = 1_000_000_000
    apart = Watched((Stall(0, 0, 300.0), Stall(0, 2 * second, 300.0)), frozenset({0}), None)
    together = Watched((Stall(0, 0, 300.0), Stall(0, second // 2, 300.0)), frozenset({0}), None)
    assert apart.missed(0) == 0.3 and together.missed(0) == 0.6
