"""The live tests' one rule for a run the machine disturbed.

These tests run real processes on two vCPUs shared with other work.  A figure
that measures the machine as much as the code (missed deadlines, the tail of
the delay or of the send intervals, and the delay's median: the two hops
through Zenoh's and Python's threads take 0.6-0.9 ms of it on an idle machine
and moved it to 1.6 ms over the delay in one full-suite run, aflcp) can miss
its bound because something else took the CPU: an image build that just
finished, another suite.  Such a run is *disturbed*; it is repeated, up to
`ATTEMPTS`, and the least disturbed run is judged, bounds included, whatever
its load (a slow build misses every time, so it still fails).  What no load
excuses (order, bytes, nothing received that was not sent; loss too, except
where an overloaded relay's refusals of messages past their age are the
designed answer: the poison and deadline-reserved runs) is asserted on the
judged run as on any other.

Only when every attempt was disturbed *and* the machine itself was below its
floor is a timing figure not judged.  Each attempt runs under `cpu_watch.CpuWatch`:
one watch per CPU, pinned and at a real-time priority above the project's
loops, wakes every millisecond and counts the deadlines that went by while
its CPU served no timer (no thread of the project can cause that; the kernel
and the hypervisor can: a vCPU the host does not run for tens of
milliseconds stalls every thread that sleeps on it).  After each disturbed
attempt `machine_floor` takes what the watches saw *during* that attempt, then
measures AFLC1's per-step cost in the test's own process (`teleop.cost`, as
`benchmarks/bench_sim.py`).  If a watch missed more than FLOOR_OVERLOADED of
its deadlines within any one second (`cpu_watch.WINDOW_S`: a watch spans the
run's start-up and drain too), or a step costs more than SLOW_MACHINE times
REFERENCE_AFLC_STEP_US (the README's Speed table: the machine the bounds were
measured on), after any of them, the test's timing assertions become a
non-strict xfail that names the figures (`Excuse`).  The first attempt found
below the floor ends the attempts: its timing figures are not judgeable now,
and more runs on it would cost the suite minutes for a verdict already given.
The assertions still run, so a run that meets its bounds anyway shows as
XPASS.  A run that is not repeated (`excuse_if_below_floor`) is judged by a
watch of FLOOR_SECONDS just after it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import pytest
from cpu_watch import CpuWatch, Watched

from teleop.cost import us_per_step
from teleop.delivery import delivery
from teleop.report import load

ATTEMPTS = 3
MEDIAN_BOUND_MS = 1.0  # the one-way delay's median, off the delay (either way)
OVERLOADED = 0.05  # fraction of the ticks that missed their deadline
FLOOR_OVERLOADED = 0.01  # fraction of its deadlines a CPU's watch missed: the machine cannot judge timing
FLOOR_SECONDS = 2.0  # the watch after a run that is not repeated
REFERENCE_AFLC_STEP_US = 10.0  # AFLC1's costlier compiled half per step on the bounds' machine, README "Speed"
SLOW_MACHINE = 2.0  # a step this many times its reference: the machine is not the one the bounds came from
T = TypeVar("T")


@dataclass(frozen=True)
class Floor:
    """What the machine gave: the fraction of its 1 kHz deadlines the worse CPU's watch missed, its longest
    stall (ms), and the AFLC1 step cost (us)."""

    missed: float
    aflc_step_us: float
    longest_stall_ms: float = 0.0

    def overloaded(self) -> bool:
        return self.missed > FLOOR_OVERLOADED or self.aflc_step_us > SLOW_MACHINE * REFERENCE_AFLC_STEP_US

    def __str__(self) -> str:
        return (
            f"the worse CPU's watch missed {self.missed:.2%} of its 1 kHz deadlines (bound "
            f"{FLOOR_OVERLOADED:.0%}; its longest stall {self.longest_stall_ms:.1f} ms), an AFLC1 step took "
            f"{self.aflc_step_us:.1f} us (bound {SLOW_MACHINE * REFERENCE_AFLC_STEP_US:g} us)"
        )


def machine_floor(watched: Watched | None = None, seconds: float = FLOOR_SECONDS) -> Floor:
    """The machine's floor: what the CPUs' watches saw during a run (`watched`; None: a watch of `seconds`
    now), then `benchmarks/bench_sim.py`'s step cost of AFLC1's costlier half."""
    if watched is None:
        with CpuWatch() as watch:
            time.sleep(seconds)
        watched = watch.watched
    return Floor(watched.worst_missed(), max(us_per_step("aflc1", ticks=1000, repeats=3)), watched.longest_ms())


@dataclass
class Excuse:
    """Why the timing figures of a test were not judgeable here (None: they were); filled by
    `least_disturbed`, applied by the test just before its timing assertions."""

    reason: str | None = None

    def apply(self, request: pytest.FixtureRequest) -> None:
        if self.reason is not None:
            request.applymarker(pytest.mark.xfail(strict=False, reason=self.reason))


def least_disturbed(
    run: Callable[[int], T],
    judge: Callable[[T], tuple[bool, float, str]],
    attempts: int = ATTEMPTS,
    excuse: Excuse | None = None,
    floor: Callable[[Watched], Floor] = machine_floor,
    watch: Callable[[], CpuWatch] = CpuWatch,
) -> T:
    """Run attempt 1, 2, ... until `judge` says not disturbed; the least disturbed result.

    `judge(result)` -> (disturbed, score: lower is better, a line saying why).  With `excuse` given, each
    attempt runs under `watch()`, and after each disturbed attempt the machine's floor during it
    (`floor(watched)`) is taken; the first below the floor ends the attempts, and `excuse` gets a reason
    that names it.
    """
    tried: list[tuple[bool, float, int, str, T]] = []
    below: tuple[int, Floor] | None = None
    for attempt in range(1, attempts + 1):
        if excuse is None:
            result = run(attempt)
        else:
            with watch() as watching:
                result = run(attempt)
        disturbed, score, why = judge(result)
        tried.append((disturbed, score, attempt, why, result))
        if not disturbed:
            break
        print(f"attempt {attempt} disturbed: {why}")
        if excuse is not None:
            now = floor(watching.watched)
            print(f"during attempt {attempt}: {now}")
            if now.overloaded():
                below = (attempt, now)
                break
    best = min(tried, key=lambda t: t[:3])
    print(f"judging attempt {best[2]}: {best[3]}")
    if excuse is not None and below is not None:
        judged = f"{'every attempt was' if len(tried) > 1 else 'the attempt was'} disturbed (judged: {best[3]})"
        excuse.reason = below_floor(judged, f"during attempt {below[0]}", below[1])
    return best[4]


def excuse_if_below_floor(
    disturbed: bool, why: str, excuse: Excuse, floor: Callable[[], Floor] = machine_floor
) -> None:
    """The rule for a run that is not repeated: when it was disturbed, the floor is taken right after it
    (a watch of FLOOR_SECONDS), and if that was below, `excuse` gets the reason."""
    if disturbed:
        now = floor()
        print(f"disturbed: {why}; then {now}")
        if now.overloaded():
            excuse.reason = below_floor(f"the run was disturbed ({why})", "then", now)


def below_floor(judged: str, when: str, floor: Floor) -> str:
    """An excuse's reason: what was judged, and the floor found `when`."""
    return f"this machine was below the floor the bounds were measured on: {judged}; {when} {floor}"


def judge_missed(out: Path) -> tuple[bool, float, str]:
    """The usual judge of a run directory: disturbed when more than OVERLOADED of its ticks missed their
    deadline, scored by that fraction."""
    missed = missed_fraction(out)
    return missed > OVERLOADED, missed, f"{missed:.1%} of the ticks missed their deadline"


def missed_fraction(out: Path) -> float:
    """The larger fraction of ticks that missed their deadline, over the nodes of a run directory."""
    return max(sm["missed_deadlines"] / sm["scheduled_ticks"] for sm in load(out).summaries.values())


def delay_tail_ms(out: Path, delay_s: float) -> float:
    """The worse direction's one-way delay p99, less the nominal delay (ms)."""
    return max(f["delay_p99_ms"] for f in delivery(out).values()) - delay_s * 1e3


def delay_median_off_ms(out: Path, delay_s: float) -> float:
    """The worse direction's one-way delay median, off the nominal delay (ms, absolute)."""
    return max(abs(f["delay_p50_ms"] - delay_s * 1e3) for f in delivery(out).values())


def judge_timing(
    out: Path, delay_s: float, tail_bound_ms: float, median_bound_ms: float = MEDIAN_BOUND_MS
) -> tuple[bool, float, str]:
    """Disturbed: more than OVERLOADED of the ticks missed, or the delay's p99 or median at or past its bound;
    scored by the worse of the two as a fraction of its bound."""
    missed, tail, median = missed_fraction(out), delay_tail_ms(out, delay_s), delay_median_off_ms(out, delay_s)
    why = f"{missed:.1%} of the ticks missed their deadline, delay p99 {tail:+.3f} ms over the delay"
    why += f", median {median:.3f} ms off"
    disturbed = missed > OVERLOADED or tail >= tail_bound_ms or median >= median_bound_ms
    return disturbed, max(tail / tail_bound_ms, median / median_bound_ms), why
