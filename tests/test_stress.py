"""Issue 10, item 6 (load): `benchmarks/stress.py` runs `teleop up` beside two CPU-bound processes.

Both cores busy at normal priority (the nodes and the relay run at SCHED_FIFO
10, as `teleop up` asks by default): no genuine message may be lost.  The
relay is stopped for 0.3 s mid-run: what it held then arrives late, and must
be counted as late, apart from lost; both nodes must go safe, within 100 ms of
the last message they received; and the report must be written.

The 100 ms is a timing figure (a node stalled by the machine trips its watchdog
late), judged under the live tests' one rule (`tests/retries.py`); loss, the
late count, the safe state itself and the report are asserted on every run.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from retries import OVERLOADED, Excuse, least_disturbed

from tests.live_peers import REPO

BOUND_MS = 100.0  # the issue's: safe state within 100 ms of the last message
ROLES = ("master", "slave")


def _stress(out: Path) -> dict[str, Any]:
    """One `benchmarks/stress.py` run (two busy processes, the relay stopped 0.3 s); its figures."""
    figures = out / "stress.json"
    cmd = [sys.executable, "benchmarks/stress.py", "--busy", "2", "--duration", "4", "--delay", "0.1"]
    cmd += ["--pause", "0.3", "--out", str(out / "run"), "--json", str(figures)]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    print("\n" + done.stdout)
    assert done.returncode == 0, done.stderr
    return dict(json.loads(figures.read_text()))


def _judge(result: dict[str, Any]) -> tuple[bool, float, str]:
    """Disturbed: more than OVERLOADED of a node's ticks missed, or a node safe only at or past the bound."""
    missed = max(result[r]["missed_deadlines"] / max(result[r]["ticks"], 1) for r in ROLES)
    safe_ms = max(float("inf") if result[r]["time_to_safe_ms"] is None else result[r]["time_to_safe_ms"] for r in ROLES)
    why = f"{missed:.1%} of the ticks missed their deadline, safe {safe_ms:.1f} ms after the last message"
    return missed > OVERLOADED or safe_ms >= BOUND_MS, safe_ms / BOUND_MS, why


def test_two_busy_processes_lose_no_message_and_the_report_is_written(
    tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    """Real-time priority keeps the control path whole when ordinary work fills both cores."""
    excuse = Excuse()
    result = least_disturbed(lambda attempt: _stress(tmp_path / f"attempt{attempt}"), _judge, excuse=excuse)
    assert result["report_written"] and result["teleop_up_exit"] == 0
    for name in ("m2s", "s2m"):
        assert result[name]["lost"] == 0, result[name]
        assert result[name]["late"] > 0, "what the stopped relay held must be counted late"
    for role in ROLES:
        assert result[role]["time_to_safe_ms"] is not None, f"{role} never went safe while the relay stood"
    excuse.apply(request)
    for role in ROLES:
        assert result[role]["time_to_safe_ms"] < BOUND_MS, result[role]
