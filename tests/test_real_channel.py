"""Issue 4: the delay made by a real (TCP) channel below Zenoh, not by the relay.

The relay runs as a recording pass-through (``--delay 0``).  Each node
reaches it through its own `channel.tcp_delay_proxy`, which holds every chunk
of bytes 0.125 s each way::

    master --tcp--> proxy A (0.125 s) --tcp--> relay (0 s) --tcp--> proxy B (0.125 s) --tcp--> slave

so a message master -> slave crosses two held links: 0.125 s + 0.125 s =
0.25 s one-way, and the same slave -> master, the thesis's delay.  (One proxy
per node, rather than a single 0.25 s proxy on one side, keeps the two
directions and the two nodes symmetric, as two sites an equal distance from
the relay would be.)  Everything Zenoh sends crosses the holds too: opening
a session takes two round trips of the node's 0.25 s link (0.5 s), and the
start handshake's proposal -> ack round trip master -> slave -> master takes
0.5 s, more than the default lead (0.5 s, ack due 0.1 s before the start: it
never starts), so the nodes get a longer --connect-timeout and a --start-lead
of 1.5 s (ack back after 0.5 s, go at the slave after 0.75 s).

Judged from the MCAP files alone, as `tests/test_distributed.py` judges the
relay-made delay: zero loss both ways; the one-way delay (receiver log time
- sender stamp) 0.25 s with the median within 3 ms (p50/p99/max printed; the
delay is now 0.25 s + two proxy hold errors + four TCP hops + Zenoh, a few
hundred us above the relay-made delay, never below 0.25 s); and the tracking
figures against the in-process simulator within that test's tolerances
(position rms, force rms, contact time), imported, not copied.
"""

from __future__ import annotations

import contextlib
import json
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
import pytest
from delivery import check_delivery, check_no_loss
from retries import judge_missed, least_disturbed
from test_distributed import (
    CONTACT_ABS_S,
    DELAY_S,
    DURATION_S,
    FORCE_RMS_REL,
    POSITION_RMS_ABS,
    POSITION_RMS_REL,
)

from common.simulator import simulate
from runtime.config import build_setup
from teleop import experiments as ex
from teleop import mcap_log
from teleop.report import load, row
from teleop.up import free_port

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
LINK_DELAY_S = DELAY_S / 2  # each node's link to the relay
MEDIAN_TOL_MS = 3.0
START_LEAD_S = 1.5  # ack back by 0.5 s (< lead - 0.1 s), go at the slave by 0.75 s (< lead), with margin
CONNECT_TIMEOUT_S = 20.0
RUN_TIMEOUT_S = 60.0
SCENARIO = ["--controller", "aflc1", "--env", "hard"]
RT = ["--rt-priority", "10"]  # as `teleop up` asks for (SCHED_FIFO where permitted, else reported and ignored)


class Processes:
    """Child processes started in order, each with its log file; stopped in a given order with SIGINT."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self._logs: dict[str, IO[str]] = {}

    def start(self, name: str, cmd: Sequence[str], ready: str | None = None) -> None:
        """Start `cmd`; with `ready`, wait for its first stdout line and check that it starts with it."""
        self._logs[name] = open(self.out / f"{name}.log", "w")  # noqa: SIM115 - closed in stop_all
        self.procs[name] = subprocess.Popen(
            list(cmd),
            cwd=REPO,
            stdout=subprocess.PIPE if ready else self._logs[name],
            stderr=self._logs[name],
            text=True,
        )
        if ready:
            p = self.procs[name]
            assert p.stdout is not None
            line = p.stdout.readline()  # '' if it exits
            assert line.startswith(ready), f"{name} did not start: {line!r}"
            self._logs[name].write(line)

    def wait(self, name: str, timeout_s: float) -> int | None:
        try:
            return self.procs[name].wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def stop_all(self, order: Sequence[str], grace_s: float = 5.0) -> dict[str, int]:
        """SIGINT each (in `order`), kill what has not exited `grace_s` later; the exit codes."""
        codes = {}
        for name in order:
            p = self.procs.get(name)
            if p is None:
                continue
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
            try:
                rest, _ = p.communicate(timeout=grace_s)
            except subprocess.TimeoutExpired:
                p.kill()
                rest, _ = p.communicate()
            if rest:
                self._logs[name].write(rest)
            codes[name] = p.returncode
        for f in self._logs.values():
            f.close()
        return codes

    def log(self, name: str) -> str:
        return (self.out / f"{name}.log").read_text()


def node_cmd(role: str, session: str, endpoint: str, out: Path, extra: Sequence[str] = ()) -> list[str]:
    """The command line of a node (`teleop master|slave`) of the test's scenario, a client of `endpoint`."""
    cmd = [PY, "-m", "teleop.cli", role, "--session", session, "--connect", endpoint, "--zenoh-mode", "client"]
    cmd += ["--out", str(out), "--delay", repr(DELAY_S), "--duration", repr(DURATION_S), *SCENARIO, "--quiet"]
    return [*cmd, *RT, *extra]


def summary_json(text: str) -> dict[str, Any] | None:
    """The last JSON line a process printed (its summary)."""
    for line in reversed(text.strip().splitlines()):
        if line.startswith("{"):
            with contextlib.suppress(ValueError):
                value = json.loads(line)
                if isinstance(value, dict):
                    return value
    return None


def check_tracking(out: Path) -> dict[str, Any]:
    """The run's figures against the in-process simulator, with `tests/test_distributed.py`'s tolerances."""
    live = row(load(out))
    setup = build_setup("aflc1", "hard", DELAY_S, DURATION_S)
    with np.errstate(all="ignore"):
        trace = simulate(setup)
    sim = ex.run_rows("aflc1", [ex.Cell("hard", DELAY_S, 0.5, "sim")], trace, float("nan"))[0]
    for k in ("position_rms_rad", "position_max_rad", "force_rms_nm", "force_max_nm", "contact_s", "position_rel"):
        print(f"{k:18s} sim {sim[k]:.4f}  live {live[k]:.4f}")
    assert live["stable"] and sim["stable"]
    pos_tol = max(POSITION_RMS_REL * sim["position_rms_rad"], POSITION_RMS_ABS)
    assert abs(live["position_rms_rad"] - sim["position_rms_rad"]) < pos_tol
    assert abs(live["force_rms_nm"] - sim["force_rms_nm"]) < FORCE_RMS_REL * sim["force_rms_nm"]
    assert abs(live["contact_s"] - sim["contact_s"]) < CONTACT_ABS_S
    return live


def run_through_proxies(out: Path, session: str) -> dict[str, Any]:
    """Relay (pass-through), two 0.125 s proxies, slave and master: one run into `out`; the summaries."""
    out.mkdir(parents=True)
    relay_port, master_port, slave_port = free_port(), free_port(), free_port()
    procs = Processes(out)
    codes: dict[str, int] = {}
    started = time.monotonic()
    try:
        relay = [PY, "-m", "teleop.cli", "relay", "--session", session, "--delay", "0"]
        procs.start("relay", [*relay, "--listen", f"tcp/127.0.0.1:{relay_port}", "--out", str(out), "--spin", "0", *RT])
        for name, port in (("proxy_master", master_port), ("proxy_slave", slave_port)):
            proxy = [PY, "-m", "channel.tcp_delay_proxy", "--listen", f"127.0.0.1:{port}"]
            proxy += ["--target", f"127.0.0.1:{relay_port}", "--delay", repr(LINK_DELAY_S), *RT]
            procs.start(name, proxy, ready="listening")
        extra = ["--connect-timeout", str(CONNECT_TIMEOUT_S), "--wait", "30", "--start-lead", str(START_LEAD_S)]
        procs.start("slave", node_cmd("slave", session, f"tcp/127.0.0.1:{slave_port}", out, extra))
        procs.start("master", node_cmd("master", session, f"tcp/127.0.0.1:{master_port}", out, extra))
        assert procs.wait("master", RUN_TIMEOUT_S) == 0, procs.log("master")
        assert procs.wait("slave", 10.0) == 0, procs.log("slave")
    finally:
        codes = procs.stop_all(["master", "slave", "proxy_master", "proxy_slave", "relay"])
    print(f"\n{out.name}: {time.monotonic() - started:.1f} s wall, exit codes {codes}")
    assert all(c == 0 for c in codes.values()), codes
    summaries = {name: summary_json(procs.log(name)) for name in procs.procs}
    for name in ("proxy_master", "proxy_slave"):
        sm = summaries[name]
        assert sm is not None
        for way in ("forward", "backward"):
            print(
                f"{name} {way}: {sm[way]['chunks']} chunks, hold error p50 {sm[way]['hold_error_p50_ms']:.3f} ms "
                f"p99 {sm[way]['hold_error_p99_ms']:.3f} ms max {sm[way]['hold_error_max_ms']:.3f} ms"
            )
    return summaries


@pytest.mark.xfail(
    strict=False,
    reason="left open when issue 10 was resolved (load): it passes alone and in the suite alone (XPASS, 2026-12-23),"
    " not beside two CPU-bound programs: there (two runs of 2026-12-23) 3.8-11.5 % of the ticks missed, the "
    "proxies' hold error (SCHED_FIFO 10, as the nodes) reached 51-59 ms, the stalls of issue 10's load, and "
    "the position rms was 0.067 against the simulator's 0.031 rad; the delay's median stayed within 2.5 ms of"
    " 0.25 s",
)
def test_a_tcp_delay_below_zenoh_gives_the_delay_without_loss_and_tracks_like_the_simulator(tmp_path: Path) -> None:
    # missed deadlines measure the machine as much as the code: a disturbed run is repeated (tests/retries.py)
    def attempt(i: int) -> Path:
        out = tmp_path / f"run{i}"
        relay = run_through_proxies(out, f"realchan{i}")["relay"]
        assert relay is not None and relay["m2s"]["released"] > 0
        return out

    out = least_disturbed(attempt, judge_missed)
    for name in ("master.mcap", "slave.mcap", "relay.mcap"):
        assert mcap_log.info(out / name)["truncated"] is False, name
    figures = check_delivery(out, DELAY_S)
    check_no_loss(out, DURATION_S)
    for f in figures.values():
        assert abs(f["p50"] - DELAY_S * 1e3) < MEDIAN_TOL_MS
    run = load(out)
    assert run.ticks == round(DURATION_S / 1e-3)
    for role, sm in run.summaries.items():
        print(f"{role}: missed deadlines {sm['missed_deadlines']} (late {sm['late']}, skipped {sm['skipped']})")
        assert sm["dropped_malformed"] == 0 and sm["dropped_stale"] == 0
    check_tracking(out)


def test_the_proxy_holds_each_chunk_the_delay_both_ways_and_stops_on_sigterm(tmp_path: Path) -> None:
    """Echo server behind the proxy: every round trip takes 2 x delay (never less), EOF passes, SIGTERM ends it."""
    import socket
    import threading

    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]

    def echo() -> None:
        conn, _ = server.accept()
        with conn:
            while data := conn.recv(65536):
                conn.sendall(data)

    threading.Thread(target=echo, daemon=True).start()
    proxy_port = free_port()
    delay = 0.05
    procs = Processes(tmp_path)
    try:
        cmd = [PY, "-m", "channel.tcp_delay_proxy", "--listen", f"127.0.0.1:{proxy_port}"]
        procs.start("proxy", [*cmd, "--target", f"127.0.0.1:{port}", "--delay", str(delay)], ready="listening")
        rtts = []
        with socket.create_connection(("127.0.0.1", proxy_port)) as s:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            for i in range(40):
                msg = f"{i:04d}".encode() * 35
                t0 = time.monotonic()
                s.sendall(msg)
                got = b""
                while len(got) < len(msg):
                    got += s.recv(65536)
                rtts.append(time.monotonic() - t0)
                assert got == msg
            s.shutdown(socket.SHUT_WR)
            assert s.recv(10) == b""  # the half-close crossed both ways
        print(f"round trip p50 {statistics.median(rtts) * 1e3:.3f} ms min {min(rtts) * 1e3:.3f} ms")
        assert min(rtts) >= 2 * delay
        assert statistics.median(rtts) < 2 * delay + 0.005
        assert procs.procs["proxy"].poll() is None
        procs.procs["proxy"].send_signal(signal.SIGTERM)
    finally:
        codes = procs.stop_all(["proxy"])
        server.close()
    assert codes["proxy"] == 0
    sm = summary_json(procs.log("proxy"))
    assert sm is not None and sm["connections"] == 1 and sm["forward"]["chunks"] >= 40


@pytest.mark.parametrize("text", ["127.0.0.1", "tcp/127.0.0.1", ":80"])
def test_the_proxy_refuses_a_bad_address(text: str) -> None:
    from channel.tcp_delay_proxy import parse_hostport

    with pytest.raises(ValueError):
        parse_hostport(text)
