"""A flood on the nodes' delivered keys: `teleop up` secured (its default) against `--insecure` (printed only).

    .venv/bin/python benchmarks/flood_acl.py [--pairs 3] [--seconds 5]

Each pair runs two 9 s `teleop up` (AFLC1, hard wall, 0.25 s; sleep-only
waits, as `tests/test_flood.py`), secured first, each with one outside
client that, one second after the relay's first copy, puts `PER_MS`
far-ahead and malformed messages per ms on both ``*/delivered`` keys for
`--seconds`: with the run's observer credentials when secured, with none
when not.  Prints per run the rate the flooder offered, how many flood
messages the nodes dropped (what reached them), their safety transitions and
missed deadlines, and what the nodes dropped by reason.  `tests/test_up_secure.py` uses the same flooder.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import msgpack  # noqa: E402
import zenoh  # noqa: E402

from channel.zenoh_config import build_config, declare_publisher  # noqa: E402
from common import topics  # noqa: E402
from common.codec import encode  # noqa: E402
from common.messages import MasterState, SlaveState  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PER_MS = 10  # flood messages per millisecond, both keys together (10x the control rate)
FAR = 10**6  # the flood's seq lead: one accepted would make every genuine message after it stale
MAX_BURST = 200


def open_client(endpoint: str, config_file: Path | None, deadline_s: float) -> zenoh.Session:
    """A client session to the relay (`config_file`: credentials), retried while the relay starts."""
    give_up = time.monotonic() + deadline_s
    while True:
        try:
            return zenoh.open(build_config(mode="client", connect=[endpoint], config_file=config_file))
        except zenoh.ZError:
            if time.monotonic() > give_up:
                raise
            time.sleep(0.1)


def flood_payloads() -> list[tuple[str, bytes]]:
    """(direction, payload): messages that every check but the seq would pass, and garbage."""
    now = time.time()
    ahead_m = encode(MasterState(FAR, now, 0.1, 0.0, 0.0, 0.0, 0.0))
    ahead_s = encode(SlaveState(FAR, now, 0.1, 0.0, 0.0, 0.0, 0.0, False))
    junk = msgpack.packb({"v": 1, "k": "master_state", "seq": FAR})
    return [("m2s", ahead_m), ("s2m", ahead_s), ("m2s", junk), ("s2m", os.urandom(24))]


def flood(client: zenoh.Session, session: str, seconds: float) -> tuple[int, float]:
    """Put PER_MS messages per ms on both delivered keys for `seconds`; (how many, how long)."""
    pubs = {d: declare_publisher(client, topics.zenoh_key(session, f"{d}/delivered")) for d in ("m2s", "s2m")}
    payloads = flood_payloads()
    sent, begin = 0, time.monotonic()
    try:
        while (now := time.monotonic()) - begin < seconds:
            due = min(int((now - begin) * PER_MS * 1000) - sent, MAX_BURST)
            if due <= 0:
                time.sleep(2e-4)
                continue
            for i in range(due):
                direction, payload = payloads[(sent + i) % len(payloads)]
                pubs[direction].put(payload)
            sent += due
    finally:
        for p in pubs.values():
            p.undeclare()
    return sent, time.monotonic() - begin


def one_run(secure: bool, out: Path, seconds: float) -> str:
    """One flooded `teleop up`; its line of figures."""
    from teleop.report import load
    from teleop.up import free_port

    port, session = free_port(), f"acl{os.getpid()}{int(secure)}"
    cmd = [sys.executable, "-m", "teleop.cli", "up", "--duration", "9", "--quiet", "--out", str(out)]
    cmd += ["--port", str(port), "--session", session, "--spin", "0", *([] if secure else ["--insecure"])]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    config = out / "secure" / "observer.json5" if secure else None
    while config is not None and not config.is_file():
        time.sleep(0.05)
    client = open_client(f"tcp/127.0.0.1:{port}", config, 30.0)
    seen: list[int] = []
    sub = client.declare_subscriber(topics.observer_key(session, "**"), lambda _s: seen.append(1))
    while not seen:
        time.sleep(0.01)
    time.sleep(1.0)
    sent, took = flood(client, session, seconds)
    sub.undeclare()
    client.close()
    proc.wait(60)
    s = load(out).summaries
    roles = ("master", "slave")
    dropped = "/".join(str(sum(s[r]["dropped"].values())) for r in roles)
    transitions = "/".join(str(len(s[r]["safety_transitions"])) for r in roles)
    missed = "/".join(f"{s[r]['missed_deadlines'] / s[r]['scheduled_ticks']:.1%}" for r in roles)
    label = "secured" if secure else "insecure"
    reasons = "; ".join(f"{r} {dict(s[r]['dropped'])}" for r in roles if s[r]["dropped"])
    line = f"{label:9s} {sent / took:8.0f}/s  dropped {dropped:>11s}  transitions {transitions:>7s}  missed {missed}"
    return line + (f"\n          dropped by reason: {reasons}" if reasons else "")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=5.0, help="flood length (s) within the 9 s run")
    args = ap.parse_args()
    print("run       flood offered  dropped m/s  safety transitions m/s  missed deadlines m/s")
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.pairs):
            for secure in (True, False):
                print(one_run(secure, Path(tmp) / f"{i}{int(secure)}", args.seconds), flush=True)


if __name__ == "__main__":
    main()
