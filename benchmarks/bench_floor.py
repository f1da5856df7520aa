"""The machine's own floor for a 1 kHz Python loop, beside the full system (printed, never asserted).

    .venv/bin/python benchmarks/bench_floor.py [--seconds 20] [--rounds 3] [--work-us 250] [--no-system] [--hogs N]

Runs, in each round and in this order, on the same `channel.loop.LoopTimer`
and `channel.realtime.make_realtime` the nodes use:

- ``bare``: one loop that does nothing per tick;
- ``work``: one loop that busy-waits `--work-us` per tick (a node's tick work,
  as its summary's ``tick_work_us_p50`` reports it and `bench_tick.py` breaks it down);
- ``two``: two such loops in two processes, half a period apart (master and
  slave without Zenoh, recorder or relay);
- ``system``: `teleop up` (relay, slave, master: Zenoh, recording, relay).

and prints per configuration the median over rounds of the missed-deadline
fraction, of the period p99 and of the tick work p50 (the worse of the loops
in a run; the bare loops' is the work they are given).  What the
``bare``/``work`` loops miss is the machine's (the hypervisor or the host
taking the CPU), not the project's; the distance from ``two`` to ``system``
is what Zenoh, recording and the relay cost.  ``--hogs N`` runs N CPU-bound
programs at normal priority beside every configuration (a busy machine).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from channel.loop import DEFAULT_SPIN_S, LoopTimer  # noqa: E402
from channel.realtime import LOOP_RT_PRIORITY, make_realtime  # noqa: E402
from teleop.report import format_parts  # noqa: E402

PERIOD_S = 1e-3


def worker(seconds: float, work_us: float, start_ns: int, rt_priority: int, spin_s: float) -> None:
    """One loop from `start_ns` (CLOCK_MONOTONIC) for `seconds`; prints its counters as JSON."""
    refused = make_realtime(rt_priority)
    timer = LoopTimer(PERIOD_S, start_ns=start_ns, spin_s=spin_s)
    n = round(seconds / PERIOD_S)
    work_ns = round(work_us * 1e3)
    while timer.wait_next() < n:
        end = time.perf_counter_ns() + work_ns
        while time.perf_counter_ns() < end:
            pass
    st = timer.stats(end_tick=n)
    print(json.dumps({"missed": st.missed / n, "period_p99_ms": st.period_p99_s * 1e3,
                      "period_max_ms": st.period_max_s * 1e3, "realtime": refused}))  # fmt: skip


@dataclass(frozen=True)
class Run:
    """One configuration's run: the worse loop's figures."""

    missed: float  # fraction of scheduled ticks
    period_p99_ms: float
    period_max_ms: float
    work_us: float  # the tick work p50 (the bare loops': the work they are given)


def run_loops(count: int, args: argparse.Namespace, work_us: float) -> Run:
    """`count` worker processes half a period apart."""
    start_ns = time.monotonic_ns() + 1_000_000_000  # interpreters start within a second
    procs = []
    for i in range(count):
        cmd = [sys.executable, __file__, "--worker", "--seconds", repr(args.seconds), "--work-us", repr(work_us)]
        cmd += ["--start-ns", str(start_ns + i * round(PERIOD_S * 1e9 / count)), "--rt-priority", str(args.rt_priority)]
        cmd += ["--spin", repr(args.spin)]
        procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True))
    results = [json.loads(p.communicate()[0]) for p in procs]
    return Run(*(max(r[key] for r in results) for key in ("missed", "period_p99_ms", "period_max_ms")), work_us)


def field_medians(runs: Sequence[Any]) -> dict[str, float]:
    """The median over `runs` (instances of one dataclass of numbers) of each of its fields."""
    return {f.name: statistics.median(getattr(x, f.name) for x in runs) for f in fields(runs[0])}


def print_medians(
    columns: Sequence[str], results: Mapping[str, Sequence[Any]], cells: Callable[[dict[str, float]], str]
) -> None:
    """A Markdown table: per configuration its name, then `cells` of its `field_medians` (the other columns)."""
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    for name, runs in results.items():
        print(f"| {name} | {cells(field_medians(runs))} |" if runs else f"| {name} | every round failed |")


def run_system(args: argparse.Namespace) -> Run | None:
    """`teleop up` for the same length, the worse of its two nodes; prints the nodes' tick CPU p50 (the loop
    thread's CPU time over the tick) beside their tick work.  None when `teleop up` failed: its stderr's
    last line is printed and its run directory kept, with the three processes' logs."""
    tmp = tempfile.mkdtemp(prefix="bench_floor_")
    cmd = [sys.executable, "-m", "teleop.cli", "up", "--duration", repr(args.seconds), "--out", tmp, "--quiet"]
    cmd += ["--rt-priority", str(args.rt_priority), "--spin", repr(args.spin)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no stderr)"])[-1]
        print(f"  system: teleop up exited {proc.returncode}: {last}; kept {tmp}", flush=True)
        return None
    shutil.rmtree(tmp)
    lines = [line for line in proc.stdout.splitlines() if line.startswith(("master: {", "slave: {"))]
    nodes = [json.loads(line.split(": ", 1)[1]) for line in lines]
    missed = max(s["missed_deadlines"] / s["scheduled_ticks"] for s in nodes)
    works = ", ".join(f"{s['role']} {s['tick_work_us_p50']:.0f} / {s['tick_cpu_us_p50']:.0f}" for s in nodes)
    print(f"  system tick work / its CPU time, p50 µs: {works}", flush=True)
    for s in nodes:
        print(f"  {s['role']}'s tick by part: {format_parts(s['tick_parts_us_p50'])}", flush=True)
    worst = (max(s[key] for s in nodes) for key in ("period_p99_ms", "period_max_ms", "tick_work_us_p50"))
    return Run(missed, *worst)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--work-us", type=float, default=250.0)
    ap.add_argument("--rt-priority", type=int, default=LOOP_RT_PRIORITY)
    ap.add_argument("--spin", type=float, default=DEFAULT_SPIN_S, help="spin before each deadline (s), as the nodes")
    ap.add_argument("--no-system", action="store_true", help="skip the teleop up runs")
    ap.add_argument("--hogs", type=int, default=0, help="CPU-bound programs at normal priority beside every run")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--start-ns", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args.seconds, args.work_us, args.start_ns, args.rt_priority, args.spin)
        return
    configs: dict[str, Callable[[], Run | None]] = {
        "bare": lambda: run_loops(1, args, 0.0),
        "work": lambda: run_loops(1, args, args.work_us),
        "two": lambda: run_loops(2, args, args.work_us),
    }
    if not args.no_system:
        configs["system"] = lambda: run_system(args)
    results: dict[str, list[Run]] = {name: [] for name in configs}
    failed: dict[str, int] = {}
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.hogs)]
    try:
        for r in range(args.rounds):
            for name, run in configs.items():
                x = run()
                if x is None:
                    failed[name] = failed.get(name, 0) + 1
                    continue
                results[name].append(x)
                print(f"round {r + 1} {name:6s}: missed {x.missed:.3%}, period p99 {x.period_p99_ms:.3f} ms, "
                      f"max {x.period_max_ms:.3f} ms, work p50 {x.work_us:.0f} us", flush=True)  # fmt: skip
    finally:
        for hog in hogs:
            hog.kill()
    print(f"\n{args.seconds:g} s runs, {args.rounds} rounds, medians (work {args.work_us:g} us, spin {args.spin:g} s, "
          f"{args.hogs} CPU-bound programs beside):")  # fmt: skip
    columns = ("configuration", "missed deadlines", "period p99 ms", "period max ms", "tick work p50 µs")
    print_medians(columns, results, lambda m: f"{m['missed']:.3%} | {m['period_p99_ms']:.3f} | "
                  f"{m['period_max_ms']:.3f} | {m['work_us']:.0f}")  # fmt: skip
    for name, n in failed.items():
        print(f"{name}: {n} of {args.rounds} rounds failed (not in the medians)")


if __name__ == "__main__":
    main()
