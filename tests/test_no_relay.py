"""Master and slave pointed straight at each other, no relay: the delay is the network's own.

A real channel needs no simulated hold: each node then publishes onto the
key its peer listens on (--no-relay), one listening, the other connecting.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
from pathlib import Path

from delivery import seq_log
from test_distributed import REPO

from common import topics
from teleop.delivery import delivery
from teleop.up import free_port

DURATION_S = 2.0


def node(role: str, out: Path, zenoh: list[str]) -> list[str]:
    return [
        sys.executable, "-m", "teleop.cli", role, "--session", "direct", "--no-relay", "--delay", "0",
        "--controller", "aflc1", "--env", "hard", "--duration", str(DURATION_S), "--out", str(out), "--quiet",
        *zenoh,
    ]  # fmt: skip


def test_nodes_run_straight_at_each_other_without_a_relay(tmp_path: Path) -> None:
    """With no relay the master's messages reach the slave within a few ms, none lost."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    slave = subprocess.Popen(node("slave", tmp_path, ["--zenoh-mode", "peer", "--listen", endpoint]), cwd=REPO)
    try:
        master = subprocess.run(
            node("master", tmp_path, ["--zenoh-mode", "client", "--connect", endpoint]),
            cwd=REPO, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert master.returncode == 0, master.stderr
        assert slave.wait(timeout=30) == 0
    finally:
        if slave.poll() is None:
            slave.kill()
    figures = delivery(tmp_path)
    assert figures["m2s"]["undelivered"] == 0 and figures["s2m"]["undelivered"] == 0
    delays = [(log - pub) / 1e6 for _, log, pub in seq_log(tmp_path / "slave.mcap", topics.M2S_DELIVERED)]
    print(f"direct m2s delay p50 {statistics.median(delays):.3f} ms max {max(delays):.3f} ms")
    assert statistics.median(delays) < 5.0
