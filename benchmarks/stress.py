"""`teleop up` on a machine kept busy: is anything lost, how late, how fast to safe state, deadlines missed?

Starts N CPU-bound processes (normal priority, each ending by itself after
the run: bounded in time) that keep the cores busy, then `teleop up`
(relay, slave, master; SCHED_FIFO 10 where permitted, as by default).  In
the middle of the run the relay is stopped (SIGSTOP) for ``--pause`` s, so
that both nodes lose their link and the time from the last message to the
safe state is measured under load, then resumed (SIGCONT): what the relay
held meanwhile arrives late, and is counted as late, not as lost.  Prints,
from the run's files (`teleop report`'s `delivery`):

- messages lost each way (sent, never arrived; must be 0), late (accepted
  more than the receiver's watchdog past the nominal delay) and rejected;
- the time from the last message a node received to its safe state (ms);
- the missed deadlines of each node's loop;
- the busy processes' CPU share (how busy the cores were).

    .venv/bin/python benchmarks/stress.py --busy 2 --duration 10
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import topics  # noqa: E402
from teleop import mcap_log  # noqa: E402
from teleop.delivery import delivery  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BUSY_CODE = "import time\nend = time.monotonic() + {s}\nwhile time.monotonic() < end:\n    pass\n"


def children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(x) for x in path.read_text().split()] if path.is_file() else []


def relay_pid(up_pid: int) -> int | None:
    for pid in children(up_pid):
        try:
            if b"runtime.relay_node" in Path(f"/proc/{pid}/cmdline").read_bytes():
                return pid
        except FileNotFoundError:
            continue
    return None


def wait_live(up: subprocess.Popen[str], out: Path, timeout_s: float) -> bool:
    """Until both nodes record their loop (their MCAP files grow past the start-up records)."""
    deadline = time.monotonic() + timeout_s
    files = [out / "master.mcap", out / "slave.mcap"]
    while time.monotonic() < deadline and up.poll() is None:
        if all(f.is_file() and f.stat().st_size > 40_000 for f in files):
            return True
        time.sleep(0.05)
    return False


def time_to_safe_ms(out: Path, role: str, after_ns: int) -> float | None:
    """From the last message `role` received to its first safe state record after `after_ns` (ms)."""
    path = out / f"{role}.mcap"
    recs = [(t, v) for t, v in mcap_log.decoded(path, f"{role}/state") if isinstance(v, dict) and t > after_ns]
    first_safe = next((t for t, v in recs if v.get("safe") == 1), None)
    if first_safe is None:
        return None
    delivered = topics.M2S_DELIVERED if role == "slave" else topics.S2M_DELIVERED
    rx = [r.log_time_ns for r in mcap_log.read_messages(path, delivered) if r.log_time_ns < first_safe]
    return (first_safe - max(rx)) / 1e6 if rx else None


def node_summary(out: Path, role: str) -> dict[str, Any]:
    try:
        return dict(json.loads(mcap_log.info(out / f"{role}.mcap")["metadata"]["summary"]["json"]))
    except (KeyError, ValueError, OSError):
        return {}


def run(busy: int, duration_s: float, delay_s: float, pause_s: float, out: Path) -> dict[str, Any]:
    """One stressed `teleop up`; its figures."""
    out.mkdir(parents=True, exist_ok=True)
    budget_s = duration_s + 60.0  # the busy processes end by themselves by then at the latest
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY_CODE.format(s=budget_s)]) for _ in range(busy)]
    cmd = [sys.executable, "-m", "teleop.cli", "up", "--duration", repr(duration_s), "--delay", repr(delay_s)]
    cmd += ["--out", str(out), "--quiet"]
    t0 = time.monotonic()
    paused_ns = None
    with open(out / "up.log", "w") as log:
        up = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT, text=True)
        try:
            live = wait_live(up, out, 90.0)
            pid = relay_pid(up.pid)
            if live and pid is not None and pause_s > 0:
                time.sleep(duration_s / 2)  # into the middle of the run: the fault's moment, not a wait
                paused_ns = time.time_ns()
                os.kill(pid, signal.SIGSTOP)
                time.sleep(pause_s)  # the fault's length
                os.kill(pid, signal.SIGCONT)
            up.wait(budget_s)
        finally:
            if up.poll() is None:
                up.send_signal(signal.SIGINT)
                up.wait(30)
            cpu = []
            for h in hogs:
                h.terminate()
                _, _, usage = os.wait4(h.pid, 0)
                h.returncode = 0
                cpu.append(usage.ru_utime + usage.ru_stime)
    wall_s = time.monotonic() - t0
    result: dict[str, Any] = {
        "busy_processes": busy,
        "busy_cpu_share": [round(c / wall_s, 3) for c in cpu],
        "duration_s": duration_s,
        "pause_s": pause_s if paused_ns is not None else 0.0,
        "teleop_up_exit": up.returncode,
        "report_written": (out / "report.json").is_file(),
    }
    if not (out / "master.mcap").is_file() or not (out / "slave.mcap").is_file():
        return result
    flows = delivery(out)
    for name, f in flows.items():
        result[name] = {k: f[k] for k in ("sent", "received", "lost", "late", "rejected", "delay_p99_ms")}
    for role in ("master", "slave"):
        s = node_summary(out, role)
        result[role] = {
            "missed_deadlines": s.get("missed_deadlines"),
            "ticks": s.get("ticks"),
            "safety_transitions": len(s.get("safety_transitions", [])),
            "time_to_safe_ms": None if paused_ns is None else time_to_safe_ms(out, role, paused_ns),
        }
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--busy", type=int, default=2, help="CPU-bound processes beside the run (default 2)")
    p.add_argument("--duration", type=float, default=10.0, help="run length (s)")
    p.add_argument("--delay", type=float, default=0.25, help="one-way delay (s)")
    p.add_argument("--pause", type=float, default=0.3, help="relay stopped this long mid-run (s; 0: no fault)")
    p.add_argument("--out", default="runs/stress")
    p.add_argument("--json", default=None, help="also write the figures here")
    args = p.parse_args(argv)
    result = run(args.busy, args.duration, args.delay, args.pause, Path(args.out))
    for key in ("m2s", "s2m"):
        if key in result:
            f = result[key]
            print(f"{key}: sent {f['sent']} received {f['received']} lost {f['lost']} late {f['late']} "
                  f"rejected {f['rejected']} delay p99 {f['delay_p99_ms']:.1f} ms")  # fmt: skip
    for role in ("master", "slave"):
        if role in result:
            r = result[role]
            safe = "n/a" if r["time_to_safe_ms"] is None else f"{r['time_to_safe_ms']:.1f} ms"
            print(f"{role}: missed deadlines {r['missed_deadlines']} of {r['ticks']} ticks, "
                  f"{r['safety_transitions']} safety transitions, safe {safe} after the last message")  # fmt: skip
    print(f"busy processes: {result['busy_processes']}, CPU share {result['busy_cpu_share']}; "
          f"teleop up exit {result['teleop_up_exit']}, report written {result['report_written']}")  # fmt: skip
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
