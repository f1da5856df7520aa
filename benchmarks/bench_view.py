"""What `teleop up --view` costs the run, and what the view shows.

Runs `teleop up --view` `--runs` times (optionally beside `--hogs` CPU-bound
programs) and prints per run: the nodes' missed deadlines, the delay p99
over the delay (from the MCAP files), the relay's CPU, the view's CPU, what
the view published per live channel against its configured rate, and the
relay's observer copies (offered, published, dropped by its queue) per key.
Then the medians over the runs.

    .venv/bin/python benchmarks/bench_view.py --runs 3 --duration 10
    .venv/bin/python benchmarks/bench_view.py --runs 3 --duration 10 --hogs 2
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from teleop.delivery import delivery  # noqa: E402
from teleop.up import free_port  # noqa: E402
from teleop.view import DEFAULT_RATE_HZ  # noqa: E402

LIVE = ("/teleop/master", "/teleop/slave", "/teleop/delay/m2s", "/teleop/delay/s2m")
HOG = "while True: pass"
DELAY_S = 0.25


def last_json(path: Path) -> dict[str, Any]:
    lines = [ln for ln in path.read_text().splitlines() if ln.startswith("{")]
    return json.loads(lines[-1]) if lines else {}


def one_run(out: Path, duration_s: float) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "teleop.cli", "up", "--view", "--duration", repr(duration_s), "--quiet"]
    cmd += ["--out", str(out), "--view-port", str(free_port()), "--delay", repr(DELAY_S)]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=duration_s + 120)
    if proc.returncode != 0:
        raise SystemExit(f"teleop up --view failed ({proc.returncode}): {proc.stderr.strip()[-500:]}")
    relay, view = last_json(out / "relay.log"), last_json(out / "view.log")
    nodes = [last_json(out / f"{role}.log") for role in ("master", "slave")]
    missed = max(s["missed_deadlines"] / max(s["ticks"], 1) for s in nodes)
    p99 = max(d["delay_p99_ms"] for d in delivery(out).values()) - DELAY_S * 1e3
    return {"missed": missed, "p99_over_ms": p99, "relay_cpu": relay["cpu_s"] / relay["wall_s"],
            "view_cpu": view["cpu_s"] / duration_s, "view_published": {c: view["published"][c] for c in LIVE},
            "polls": view["polls"],
            "observer": {k: (v["offered"], v["published"], v["dropped_queue"]) for k, v in relay["observer"].items()
                         if v["published"] or v["dropped_queue"]}}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--hogs", type=int, default=0, help="CPU-bound programs beside the runs")
    args = ap.parse_args()
    hogs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(args.hogs)]
    results = []
    try:
        for i in range(args.runs):
            r = one_run(Path(tempfile.mkdtemp(prefix="bench_view_")) / "up", args.duration)
            results.append(r)
            print(f"run {i}: missed {r['missed']:.2%}, delay p99 +{r['p99_over_ms']:.2f} ms; relay CPU "
                  f"{r['relay_cpu']:.1%}, view CPU {r['view_cpu']:.1%}; view published {r['view_published']} "
                  f"(configured {DEFAULT_RATE_HZ:g}/s) "
                  f"in {r['polls']} polls; relay observer copies (offered, published, dropped) {r['observer']}",
                  flush=True)  # fmt: skip
    finally:
        for h in hogs:
            h.kill()
    med = {k: statistics.median(r[k] for r in results) for k in ("missed", "p99_over_ms", "relay_cpu", "view_cpu")}
    print(f"median of {len(results)} ({args.hogs} hogs): missed {med['missed']:.2%}, delay p99 +"
          f"{med['p99_over_ms']:.2f} ms, relay CPU {med['relay_cpu']:.1%}, view CPU {med['view_cpu']:.1%}")  # fmt: skip


if __name__ == "__main__":
    main()
