"""A watch on each CPU of the machine while a live test runs: how long each one failed to serve a timer.

One process per CPU the tests may use (`os.sched_getaffinity`), pinned to it
and at SCHED_FIFO `WATCH_RT_PRIORITY`, above the nodes' and the relay's
loops (a SCHED_DEADLINE loop, `--loop-deadline-us`, preempts it for at most
its budget, less than a period): no thread of the project can keep it
from running for a period, only the kernel and the hypervisor can (a vCPU
the host does not run serves no timer, and every thread whose timer sits on
it waits with it).  Each process keeps a `PERIOD_S` deadline on the
nodes' `channel.loop.LoopTimer`, without spinning, and notes each wake-up a
period or more late: when the deadline it was late for fell (CLOCK_REALTIME,
the clock the run's stamps are on) and by how long.  Every period in that
time is a missed deadline; a wake-up later than `STALL_S` is a stall.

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

from channel.loop import LoopTimer  # noqa: E402
from channel.realtime import make_realtime  # noqa: E402

WATCH_RT_PRIORITY = 20  # above the loops (channel.realtime.LOOP_RT_PRIORITY), below the e-stop's command
PERIOD_S = 1e-3
STALL_S = 2e-3  # a wake-up this late: the CPU did not serve its timer for two periods
MAX_S = 900.0  # a watch left behind by a killed test stops by itself
WINDOW_S = 1.0  # the missed fraction is the worst second's: a watch spans a run's start-up and drain too


@dataclass(frozen=True)
class Stall:
    """One CPU's late wake-up: the deadline it was late for (CLOCK_REALTIME, ns) and by how long (ms)."""

    cpu: int
    start_ns: int
    ms: float

    def missed(self) -> int:
        """The deadlines that went by before the watch woke."""
        return int(self.ms // (PERIOD_S * 1e3))


@dataclass(frozen=True)
class Watched:
    """What the watches saw over a span: every wake-up a period or more late, and why a watch was weaker
    than meant (None: it was not)."""

    lates: tuple[Stall, ...]
    cpus: frozenset[int]
    refused: str | None  # why a watch could not be pinned or made real-time, or gave no figures

    def missed(self, cpu: int, window_s: float = WINDOW_S) -> float:
        """The largest fraction of its deadlines `cpu`'s watch missed within any `window_s`."""
        own = [s for s in self.lates if s.cpu == cpu]
        worst = inside = first = 0
        for last in own:
            inside += last.missed()
            while last.start_ns - own[first].start_ns >= window_s * 1e9:
                inside -= own[first].missed()
                first += 1
            worst = max(worst, inside)
        return worst * PERIOD_S / window_s

    def worst_missed(self) -> float:
        """The worse CPU's `missed`."""
        return max((self.missed(cpu) for cpu in self.cpus), default=0.0)

    def stalls(self) -> tuple[Stall, ...]:
        """The wake-ups later than STALL_S."""
        return tuple(s for s in self.lates if s.ms > STALL_S * 1e3)

    def longest_ms(self) -> float:
        return max((s.ms for s in self.lates), default=0.0)

    def __str__(self) -> str:
        where = f" ({self.refused})" if self.refused else ""
        return (
            f"the CPUs' watches (pinned, SCHED_FIFO {WATCH_RT_PRIORITY}{where}) missed {self.worst_missed():.2%} "
            f"of their 1 kHz deadlines in the worse CPU's worst second, the longest stall {self.longest_ms():.1f} ms"
        )


class CpuWatch:
    """One watch process per CPU for the span of a `with` block."""

    def __init__(self) -> None:
        self._procs: list[subprocess.Popen[str]] = []
        self.watched = Watched((), frozenset(), None)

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
        lates: list[Stall] = []
        cpus: set[int] = set()
        refused: str | None = None
        for proc in self._procs:
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=30)
            try:
                figures = json.loads(out)
            except json.JSONDecodeError:  # a watch that died gives no figures: the run is judged without them
                refused = refused or f"a watch gave no figures ({err.strip()[-200:] or f'exit {proc.returncode}'})"
                continue
            cpus.add(figures["cpu"])
            lates += [Stall(figures["cpu"], start, ms) for start, ms in figures["lates"]]
            refused = refused or figures["refused"]
        self.watched = Watched(tuple(sorted(lates, key=lambda s: s.start_ns)), frozenset(cpus), refused)


def watch(cpu: int, max_s: float) -> None:
    """Pin to `cpu`, go real-time, keep `channel.loop.LoopTimer`'s deadlines (no spin) until SIGTERM (or
    `max_s`, should its parent be gone); print every wake-up a period or more late as JSON."""
    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, _frame: stopping.append(signum))
    refused = None
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError as exc:
        refused = f"not pinned to CPU {cpu}: {exc.strerror}"
    refused = refused or make_realtime(WATCH_RT_PRIORITY)
    print("ready", flush=True)
    timer = LoopTimer(PERIOD_S, spin_s=0.0)
    lates: list[tuple[int, float]] = []  # (CLOCK_REALTIME ns of the deadline, how late it woke, ms)
    while not stopping and timer.next_tick * PERIOD_S < max_s:
        k = timer.wait_next()  # after a stall it returns the late tick, then skips what went by
        late_ns = time.monotonic_ns() - timer.deadline_ns(k)
        if late_ns >= timer.period_ns:
            lates.append((time.time_ns() - late_ns, late_ns / 1e6))
    print(json.dumps({"cpu": cpu, "lates": lates, "refused": refused}), flush=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cpu", type=int, required=True)
    ap.add_argument("--max-s", type=float, default=MAX_S, help="stop by then if not told to")
    args = ap.parse_args()
    watch(args.cpu, args.max_s)
