"""The nodes' tick against a lean AFLC tick, live in `teleop up` (printed, never asserted; a probe).

    .venv/bin/python benchmarks/bench_lean.py [--seconds 8] [--rounds 4] [--controller aflc1]

Alternates, in each round, `teleop up` as it is (``nodes``) and `teleop up`
with both nodes running `lean_site/lean_loop.py` in place of
`runtime.loop.run_loop` (``lean``: the side's compiled loops on buffers kept
over the run, floats between them, one dataclass per tick; no safety modes'
actuation, no velocity cut), then the lean loop with the nodes' per-tick
dataclasses built of floats and dropped (``+dataclasses``), then with the
nodes' safety layer as well (``+safety``), switched by ``TELEOP_BENCH_LEAN``
(1, 2, 3) and `lean_site/sitecustomize.py` on ``PYTHONPATH``.  Everything else (Zenoh, the
relay, the sender, the recorders, the timer, the stamps and how a tick is
timed) is the nodes' own.  Prints per run the worse node's tick work p50,
each node's parts, the missed deadlines and the report's position and force
rms, then the medians over rounds.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.bench_floor import print_medians  # noqa: E402
from teleop.report import format_parts  # noqa: E402

SITE = Path(__file__).resolve().parent / "lean_site"
KINDS = {"nodes": "0", "lean": "1", "+dataclasses": "2", "+safety": "3"}  # TELEOP_BENCH_LEAN


@dataclass(frozen=True)
class Run:
    work_us: float  # the worse node's tick work p50
    control_us: float  # the worse node's control part
    missed: float  # the worse node's missed-deadline fraction
    position_rms_rad: float
    force_rms_nm: float


def one_run(kind: str, seconds: float, controller: str) -> Run | None:
    """One `teleop up` of `kind`; None when it failed (its stderr's last line printed, its directory kept)."""
    tmp = tempfile.mkdtemp(prefix="bench_lean_")
    env = dict(os.environ)
    env["TELEOP_BENCH_LEAN"] = KINDS[kind]
    if KINDS[kind] != "0":
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(SITE), env.get("PYTHONPATH", "")) if p)
    cmd = [sys.executable, "-m", "teleop.cli", "up", "--duration", repr(seconds), "--controller", controller,
           "--out", tmp, "--quiet"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no stderr)"])[-1]
        print(f"  {kind}: teleop up exited {proc.returncode}: {last}; kept {tmp}", flush=True)
        return None
    report = json.loads((Path(tmp) / "report.json").read_text())
    shutil.rmtree(tmp)
    lines = [line for line in proc.stdout.splitlines() if line.startswith(("master: {", "slave: {"))]
    nodes = [json.loads(line.split(": ", 1)[1]) for line in lines]
    for s in nodes:
        print(f"  {kind} {s['role']}'s tick by part: {format_parts(s['tick_parts_us_p50'])}", flush=True)
    worse = max(nodes, key=lambda s: s["tick_work_us_p50"])
    missed = max(s["missed_deadlines"] / s["scheduled_ticks"] for s in nodes)
    return Run(worse["tick_work_us_p50"], worse["tick_parts_us_p50"]["control_us"], missed,
               report["position_rms_rad"], report["force_rms_nm"])  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--controller", choices=("aflc1", "aflc2"), default="aflc1")
    args = ap.parse_args()
    results: dict[str, list[Run]] = {kind: [] for kind in KINDS}
    for r in range(args.rounds):
        for kind in KINDS:
            x = one_run(kind, args.seconds, args.controller)
            if x is None:
                continue
            results[kind].append(x)
            print(f"round {r + 1} {kind:12s}: tick work p50 {x.work_us:.0f} µs (control {x.control_us:.0f}), "
                  f"missed {x.missed:.3%}, position rms {x.position_rms_rad:.4f} rad, "
                  f"force rms {x.force_rms_nm:.3f} N m", flush=True)  # fmt: skip
    print(f"\n{args.controller}, {args.seconds:g} s runs, {args.rounds} rounds, medians:")
    columns = ("tick", "tick work p50 µs", "control µs", "missed deadlines", "position rms rad", "force rms N m")
    print_medians(columns, results, lambda m: f"{m['work_us']:.0f} | {m['control_us']:.0f} | {m['missed']:.3%} | "
                  f"{m['position_rms_rad']:.4f} | {m['force_rms_nm']:.3f}")  # fmt: skip
    for kind, runs in results.items():
        if len(runs) < args.rounds:
            print(f"{kind}: {args.rounds - len(runs)} of {args.rounds} rounds failed (not in the medians)")


if __name__ == "__main__":
    main()
