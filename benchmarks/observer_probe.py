"""A live run with an observer of its own: does a slow or stalled subscriber hurt the control path?

Runs `teleop up` (relay, slave, master as three processes) and, from a separate
Zenoh session of this script, subscribes to ``teleop/<session>/**`` with a
callback that sleeps ``--sleep-ms`` per sample (``slow``) or blocks until the
run ends (``stalled``).  Prints, from the run's MCAP files and summaries: the
genuine messages lost each way, the relay's hold error, the nodes' safety
transitions, and how many samples the observer got.

    .venv/bin/python benchmarks/observer_probe.py --mode slow --sleep-ms 2 --duration 8
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from channel.zenoh_config import build_config
from teleop.delivery import delivery
from teleop.report import load
from teleop.up import free_port

REPO = Path(__file__).resolve().parents[1]


class Observer:
    """A subscriber to everything of a session whose callback is slow or never returns."""

    def __init__(self, mode: str, sleep_s: float) -> None:
        self.mode, self.sleep_s = mode, sleep_s
        self.samples = 0
        self.release = threading.Event()

    def on_sample(self, _sample: zenoh.Sample) -> None:
        self.samples += 1
        if self.mode == "stalled":
            self.release.wait()
        else:
            time.sleep(self.sleep_s)


def run(mode: str, sleep_ms: float, duration_s: float, out: Path, key: str | None = None) -> dict[str, Any]:
    """One `teleop up` with the observer attached from the start; the figures."""
    port = free_port()
    session = f"obs{port}"
    cmd = [sys.executable, "-m", "teleop.cli", "up", "--duration", repr(duration_s), "--out", str(out)]
    cmd += ["--port", str(port), "--session", session, "--quiet", "--insecure"]  # an anonymous observer
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    obs = Observer(mode, sleep_ms / 1e3)
    zs = None
    sub = None
    deadline = time.monotonic() + 20
    while zs is None and time.monotonic() < deadline and proc.poll() is None:
        try:
            zs = zenoh.open(build_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
        except zenoh.ZError:
            time.sleep(0.05)
    if zs is not None and mode != "none":
        sub = zs.declare_subscriber(key or f"teleop/{session}/**", obs.on_sample)
    text, _ = proc.communicate(timeout=duration_s + 120)
    obs.release.set()
    if sub is not None:
        sub.undeclare()
    if zs is not None:
        zs.close()
    figures = delivery(out)
    run_ = load(out)
    lines = [ln for ln in (out / "relay.log").read_text().splitlines() if ln.startswith("{")]
    nan = {"hold_error_max_ms": None, "hold_error_p99_ms": None}
    relay = json.loads(lines[-1]) if lines else {"m2s": nan, "s2m": nan, "missing": "no relay summary"}
    result = {
        "mode": mode,
        "returncode": proc.returncode,
        "observer_samples": obs.samples,
        "lost": {d: f["lost"] for d, f in figures.items()},
        "sent": {d: f["sent"] for d, f in figures.items()},
        "delay_max_ms": {d: round(f["delay_max_ms"], 2) for d, f in figures.items()},
        "relay_hold_error_max_ms": {d: relay[d]["hold_error_max_ms"] for d in ("m2s", "s2m")},
        "relay_hold_error_p99_ms": {d: relay[d]["hold_error_p99_ms"] for d in ("m2s", "s2m")},
        "safety_transitions": {r: len(s.get("safety_transitions", [])) for r, s in run_.summaries.items()},
        "dropped": {r: s.get("dropped") for r, s in run_.summaries.items()},
    }
    if "missing" in relay:
        result["relay_summary"] = relay["missing"]
    if "observer" in relay:
        result["relay_observer"] = relay["observer"]
    return result


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mode", choices=("none", "slow", "stalled"), default="slow")
    p.add_argument("--sleep-ms", type=float, default=2.0)
    p.add_argument("--duration", type=float, default=8.0)
    p.add_argument("--key", default=None, help="observer key expression (default teleop/<session>/**)")
    p.add_argument("--out", default="runs/observer_probe")
    a = p.parse_args()
    print(json.dumps(run(a.mode, a.sleep_ms, a.duration, Path(a.out), a.key)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
