"""Timing of the distributed system (printed, never asserted).

    .venv/bin/python benchmarks/bench_live.py [--duration 30] [--controller aflc1] [--env hard] [--spin S]

Runs relay, slave and master as three processes (`teleop up`) for the
duration, then reads their MCAP files and prints: loop period p50/p99/max and
missed deadlines per node; the relay's hold error p50/p99/max (release time
less stamp + delay); the transport latency p50/p99/max (sender stamp to relay
arrival); the one-way delay at each receiver; CPU per process; and the CPU of
each thread of the three processes over the middle of the run (``/proc``:
the threads the project names, ``main`` for the process's first thread,
``python`` for the others Python started, Zenoh's by Zenoh's names).
Targets (issue 3): missed deadlines < 0.1 %, period p99 within 200 µs of
1 ms, hold error p99 < 0.5 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from channel.loop import DEFAULT_SPIN_S
from teleop import mcap_log


def pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


PROCESSES = {"runtime.relay_node": "relay", "master_node": "master", "slave_node": "slave"}


def run_processes(session: str) -> dict[str, int]:
    """pid of the relay and the two nodes of `session` (`teleop up` starts them as ``python -m <module>``)."""
    found = {}
    for entry in os.listdir("/proc"):
        try:
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        words = [a.decode(errors="replace") for a in argv]
        if len(words) > 2 and words[1] == "-m" and words[2] in PROCESSES and session in words:
            found[PROCESSES[words[2]]] = int(entry)
    return found


def thread_ticks(pids: dict[str, int]) -> Counter:
    """CPU clock ticks (user + system) so far per (process, thread name, tid)."""
    ticks: Counter = Counter()
    for role, pid in pids.items():
        for tid in os.listdir(f"/proc/{pid}/task"):
            try:
                stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
            except OSError:
                continue
            name = "main" if int(tid) == pid else stat[stat.index("(") + 1 : stat.rindex(")")]
            fields = stat.rsplit(")", 1)[1].split()
            ticks[(role, name, tid)] = int(fields[11]) + int(fields[12])
    return ticks


def thread_shares(session: str, duration_s: float, started: float) -> dict[tuple[str, str], float]:
    """% of a CPU per (process, thread name) over the run's middle (from 3 s after `started` to 3 s before its end)."""
    while len(pids := run_processes(session)) < 3:
        if time.monotonic() - started > 60:
            return {}
        time.sleep(0.1)
    window_s = max(1.0, duration_s - 6.0)
    time.sleep(max(0.0, started + 3.0 - time.monotonic()))
    before, t0 = thread_ticks(pids), time.monotonic()
    time.sleep(window_s)
    after, t1 = thread_ticks(pids), time.monotonic()
    shares: Counter = Counter()
    for (role, name, tid), n in after.items():
        shares[(role, name)] += 100.0 * (n - before.get((role, name, tid), 0)) / os.sysconf("SC_CLK_TCK") / (t1 - t0)
    return dict(shares)


def print_threads(shares: dict[tuple[str, str], float]) -> None:
    print("threads over the run's middle, % of a CPU (rows of 0.5 % and more; `python`: Python threads the "
          "project does not name, e.g. Zenoh's callback thread)")  # fmt: skip
    for role in ("master", "slave", "relay"):
        rows = sorted(((v, n) for (r, n), v in shares.items() if r == role), reverse=True)
        listed = ", ".join(f"{n} {v:.1f}" for v, n in rows if v >= 0.5)
        print(f"  {role:6s} {sum(v for v, _ in rows):5.1f} %: {listed}")
    print(f"  all three {sum(shares.values()):.1f} % of the machine's {100 * os.cpu_count()} %")


def summary_of(path: Path) -> dict:
    return json.loads(mcap_log.info(path)["metadata"]["summary"]["json"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--controller", default="aflc1")
    ap.add_argument("--env", default="hard")
    ap.add_argument("--spin", type=float, default=DEFAULT_SPIN_S, help="the nodes' spin before each deadline (s)")
    args = ap.parse_args()
    session = f"bench{os.getpid()}"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        cmd = [sys.executable, "-m", "teleop.cli", "up", "--quiet", "--controller", args.controller, "--env", args.env,
               "--duration", str(args.duration), "--out", str(out), "--spin", repr(args.spin)]  # fmt: skip
        cmd += ["--session", session]
        started = time.monotonic()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        shares = thread_shares(session, args.duration, started)
        _, err = proc.communicate(timeout=args.duration + 120)
        if proc.returncode != 0:
            raise SystemExit(f"teleop up failed ({proc.returncode}): {err.strip()[-500:]}")
        relay = out / "relay.mcap"
        delay = float(mcap_log.info(relay)["metadata"]["relay"]["delay_s"])
        print(f"{args.controller} {args.env}, {args.duration:g} s, one-way delay {delay:g} s")
        print("node    ticks  missed  missed%  period p50/p99/max ms      cpu s / wall s")
        for role in ("master", "slave"):
            s = summary_of(out / f"{role}.mcap")
            share = 100.0 * s["missed_deadlines"] / max(1, s["scheduled_ticks"])
            print(
                f"{role:7s} {s['ticks']:6d} {s['missed_deadlines']:6d} {share:7.3f}  "
                f"{s['period_p50_ms']:.4f} / {s['period_p99_ms']:.4f} / {s['period_max_ms']:.3f}   "
                f"{s['cpu_s']:.1f} / {s['wall_s']:.1f}"
            )
        # miss events (a state record whose missed counter grew): how many of the master's had one of the
        # slave's within 2 ms, i.e. both loops stalled at once (the machine, not one process)
        events = {}
        for role in ("master", "slave"):
            recs = [(t, v) for t, v in mcap_log.decoded(out / f"{role}.mcap", f"{role}/state") if isinstance(v, dict)]
            t = np.array([r[0] for r in recs])
            m = np.array([r[1]["missed"] for r in recs])
            events[role] = t[1:][np.diff(m) > 0]
        both = sum(bool(len(events["slave"])) and np.min(np.abs(events["slave"] - x)) < 2e6 for x in events["master"])
        print(
            f"miss events: master {len(events['master'])}, slave {len(events['slave'])}; "
            f"master events with a slave event within 2 ms: {both}"
        )
        rs = summary_of(relay)
        print(f"relay   cpu {rs['cpu_s']:.1f} s / wall {rs['wall_s']:.1f} s")
        if shares:
            print_threads(shares)
        for role in ("master", "slave", "relay"):
            s = rs if role == "relay" else summary_of(out / f"{role}.mcap")
            print(
                f"{role}: gc collections (gen 0/1/2) {'/'.join(map(str, s['gc_collections']))}, "
                f"longest pause {s['gc_pause_max_ms']:.3f} ms"
            )
        for direction in ("m2s", "s2m"):
            sent = {r.publish_time_ns: r.log_time_ns for r in mcap_log.read_messages(relay, f"{direction}/sent")}
            rel = [r.log_time_ns for r in mcap_log.read_messages(relay, f"{direction}/delivered")]
            pub = [r.publish_time_ns for r in mcap_log.read_messages(relay, f"{direction}/delivered")]
            transport = (np.array(list(sent.values())) - np.array(list(sent.keys()))) / 1e6
            hold = (np.array(rel) - np.array(pub)) / 1e6 - delay * 1e3
            receiver = out / ("slave.mcap" if direction == "m2s" else "master.mcap")
            got = [r for r in mcap_log.read_messages(receiver, f"{direction}/delivered")]
            one_way = np.array([r.log_time_ns - r.publish_time_ns for r in got]) / 1e6
            print(
                f"{direction}: transport p50/p99/max {pct(transport, 50):.3f}/{pct(transport, 99):.3f}/"
                f"{transport.max():.3f} ms; relay hold error p50/p99/max {pct(hold, 50):.3f}/{pct(hold, 99):.3f}/"
                f"{hold.max():.3f} ms; one-way at receiver p50/p99/max {pct(one_way, 50):.2f}/"
                f"{pct(one_way, 99):.2f}/{one_way.max():.2f} ms; received {len(got)}/{rs[direction]['received']}"
            )


if __name__ == "__main__":
    main()
