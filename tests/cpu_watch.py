"""A watch on each CPU of the machine while a live test runs: how long each one failed to serve a timer.

One process per CPU the tests may use (`os.sched_getaffinity`), pinned to it
and at SCHED_FIFO `WATCH_RT_PRIORITY`, above the nodes' and the relay's
loops (a SCHED_DEADLINE loop, `--loop-deadline-us`, preempts it for at most
its budget, less than a period): no thread of the project can keep it
from running for a period, only the kernel and the hypervisor can (a vCPU
the host does not run serves no timer, and every thread whose timer sits on
it waits with it).  Each process sleeps to a deadline every `PERIOD_S`,
without spinning.  A wake-up a period or more late is a miss, counted by
the deadlines that went by; one later than `STALL_S` is also a stall, with
when it began (CLOCK_REALTIME, the clock the run's stamps are on) and how
long it lasted.

    python tests/cpu_watch.py --cpu 0   # runs until SIGTERM (at most --max-s), then prints its figures as JSON
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from channel.realtime import make_realtime  # noqa: E402

WATCH_RT_PRIORITY = 20  # above the loops (channel.realtime.LOOP_RT_PRIORITY), below the e-stop's command
PERIOD_S = 1e-3
STALL_S = 2e-3  # a wake-up this late: the CPU did not serve its timer for two periods
MAX_S = 900.0  # a watch left behind by a killed test stops by itself
WINDOW_S = 1.0  # the missed fraction is the worst second's: a watch spans a run's start-up and drain too


@dataclass(frozen=True)
class Stall:
    """One CPU's stall: when it began (CLOCK_REALTIME, ns) and how long it lasted (ms)."""

    cpu: int
    start_ns: int
    ms: float


@dataclass(frozen=True)
class Watched:
    """What the watches saw over a span: per CPU each late wake-up (CLOCK_REALTIME ns, the deadlines that
    went by before it), each stall over STALL_S, and why a watch was weaker than meant (None: it was not)."""

    misses: dict[int, tuple[tuple[int, int], ...]]
    stalls: tuple[Stall, ...]
    refused: str | None  # why a watch could not be pinned or made real-time

    def missed(self, cpu: int, window_s: float = WINDOW_S) -> float:
        """The largest fraction of its deadlines `cpu`'s watch missed within any `window_s`."""
        times = [t for t, _ in self.misses[cpu]]
        counts = [n for _, n in self.misses[cpu]]
        worst = inside = first = 0
        for last, t in enumerate(times):
            inside += counts[last]
            while t - times[first] >= window_s * 1e9:
                inside -= counts[first]
                first += 1
            worst = max(worst, inside)
        return worst * PERIOD_S / window_s

    def worst_missed(self) -> float:
        """The worse CPU's `missed`."""
        return max((self.missed(cpu) for cpu in self.misses), default=0.0)

    def longest_ms(self) -> float:
        return max((s.ms for s in self.stalls), default=0.0)

    def __str__(self) -> str:
        where = f" ({self.refused})" if self.refused else ""
        return (
            f"the CPUs' watches (pinned, SCHED_FIFO {WATCH_RT_PRIORITY}{where}) missed {self.worst_missed():.2%} "
            f"of their 1 kHz deadlines in the worse CPU's worst second, the longest stall {self.longest_ms():.1f} ms"
        )


class CpuWatch:
    """One watch process per CPU from `start` to `stop` (a context manager)."""

    def __init__(self) -> None:
        self._procs: list[subprocess.Popen[str]] = []
        self.watched = Watched({}, (), None)

    def __enter__(self) -> CpuWatch:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--cpu"]
        self._procs = [
            subprocess.Popen([*cmd, str(cpu)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for cpu in sorted(os.sched_getaffinity(0))
        ]
        for proc in self._procs:  # each says "ready" once pinned and real-time
            assert proc.stdout is not None
            proc.stdout.readline()
        return self

    def __exit__(self, *_exc: object) -> None:
        misses: dict[int, tuple[tuple[int, int], ...]] = {}
        stalls: list[Stall] = []
        refused: str | None = None
        for proc in self._procs:
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=30)
            try:
                figures = json.loads(out)
            except json.JSONDecodeError:  # a watch that died gives no figures: the run is judged without them
                refused = refused or f"a watch gave no figures ({err.strip()[-200:] or f'exit {proc.returncode}'})"
                continue
            misses[figures["cpu"]] = tuple((t, n) for t, n in figures["misses"])
            stalls += [Stall(figures["cpu"], start, ms) for start, ms in figures["stalls"]]
            refused = refused or figures["refused"]
        self.watched = Watched(misses, tuple(sorted(stalls, key=lambda s: s.start_ns)), refused)


def watch(cpu: int, max_s: float) -> None:
    """Pin to `cpu`, go real-time, wake every PERIOD_S until SIGTERM (or `max_s`, should its parent be
    gone); print the misses and stalls as JSON."""
    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, _frame: stopping.append(signum))
    refused = None
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError as exc:
        refused = f"not pinned to CPU {cpu}: {exc.strerror}"
    refused = refused or make_realtime(WATCH_RT_PRIORITY)
    print("ready", flush=True)
    period_ns, stall_ns = round(PERIOD_S * 1e9), round(STALL_S * 1e9)
    misses: list[tuple[int, int]] = []  # (CLOCK_REALTIME ns at the deadline, deadlines gone by since)
    stalls: list[tuple[int, float]] = []
    deadline = time.monotonic_ns() + period_ns
    end = deadline + round(max_s * 1e9)
    while not stopping and deadline < end:
        time.sleep(max(0, deadline - time.monotonic_ns()) / 1e9)
        now = time.monotonic_ns()
        late = now - deadline
        passed = late // period_ns  # the deadlines after this one that went by before it woke
        if passed:
            misses.append((time.time_ns() - late, passed))
        if late > stall_ns:
            stalls.append((time.time_ns() - late, late / 1e6))
        deadline += (1 + passed) * period_ns
    figures = {"cpu": cpu, "misses": misses, "stalls": stalls, "refused": refused}
    print(json.dumps(figures), flush=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cpu", type=int, required=True)
    ap.add_argument("--max-s", type=float, default=MAX_S, help="stop by then if not told to")
    args = ap.parse_args()
    watch(args.cpu, args.max_s)
