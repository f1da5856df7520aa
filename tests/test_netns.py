"""Issue 4: relay, master and slave on three "hosts": Linux network namespaces joined by veth links.

The test makes its own network, with unique names, and always removes it::

    master ns                 relay ns                    slave ns
    10.200.1.2/24 <--veth--> 10.200.1.1/24
                             10.200.2.1/24 <--veth--> 10.200.2.2/24

Nothing routes between the two links: the master reaches only the relay's
10.200.1.1 and the slave only its 10.200.2.1, so every message crosses the
relay (which listens on both) over a real network interface, not loopback.
Each process runs under ``ip netns exec NS`` (the same Python, files and
clock: namespaces separate the network only, so the wall-clock send stamps
stay comparable and the relay's 0.25 s hold is measured from them as on one
host).  A 5 s AFLC1 hard run, judged from the MCAP files: zero loss, the
delay 0.25 s (median within 1 ms, p99 within 3 ms; printed), the veth
counters show the traffic, and the tracking figures agree with the
simulator as in `tests/test_distributed.py`.

Skipped, with the reason, where the machine does not allow it: not root, no
``ip`` (iproute2), or ``ip netns add`` / veth creation refused (a container
without CAP_SYS_ADMIN / CAP_NET_ADMIN).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from delivery import check_delivery, check_no_loss
from retries import Excuse, judge_timing, least_disturbed
from test_distributed import DELAY_S, DURATION_S
from test_real_channel import (
    RUN_TIMEOUT_S,
    Processes,
    check_tracking,
    node_cmd,
    summary_json,
)

from teleop import mcap_log
from teleop.report import load

PY = sys.executable
RELAY_PORT = 7447  # each namespace has its own ports: no clash with the host or another run
MEDIAN_TOL_MS = 1.0
P99_TOL_MS = 3.0


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=10)


class Network:
    """Three namespaces (relay, master, slave) and two veth links, named uniquely; `remove` undoes it all."""

    def __init__(self) -> None:
        tag = uuid.uuid4().hex[:6]
        self.ns = {role: f"tl{role[0]}-{tag}" for role in ("relay", "master", "slave")}
        # (relay end, node end, relay address, node address) per node; interface names <= 15 characters
        self.links = {
            "master": (f"tlrm{tag}", f"tlm{tag}", "10.200.1.1", "10.200.1.2"),
            "slave": (f"tlrs{tag}", f"tls{tag}", "10.200.2.1", "10.200.2.2"),
        }
        self.made: list[str] = []

    def create(self) -> None:
        for ns in self.ns.values():
            ip("netns", "add", ns)
            self.made.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
        relay_ns = self.ns["relay"]
        for node, (relay_end, node_end, relay_addr, node_addr) in self.links.items():
            ip("link", "add", relay_end, "type", "veth", "peer", "name", node_end)
            ip("link", "set", relay_end, "netns", relay_ns)
            ip("link", "set", node_end, "netns", self.ns[node])
            ip("-n", relay_ns, "addr", "add", f"{relay_addr}/24", "dev", relay_end)
            ip("-n", self.ns[node], "addr", "add", f"{node_addr}/24", "dev", node_end)
            ip("-n", relay_ns, "link", "set", relay_end, "up")
            ip("-n", self.ns[node], "link", "set", node_end, "up")

    def remove(self) -> list[str]:
        """Delete the namespaces (their veth ends go with them) and any veth left in this one; what failed."""
        failed = []
        for ns in self.made:
            r = ip("netns", "del", ns, check=False)
            if r.returncode != 0:
                failed.append(f"netns {ns}: {r.stderr.strip()}")
        for relay_end, node_end, _, _ in self.links.values():
            for name in (relay_end, node_end):  # only if creation stopped half-way, before the move
                if ip("link", "show", name, check=False).returncode == 0:
                    ip("link", "del", name, check=False)
        return failed

    def exec(self, role: str, cmd: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.ns[role], *cmd]

    def bytes_through(self, node: str) -> tuple[int, int]:
        """(rx, tx) bytes counted on the node's veth end."""
        _, node_end, _, _ = self.links[node]
        stats = json.loads(ip("-n", self.ns[node], "-j", "-s", "link", "show", node_end).stdout)[0]["stats64"]
        return int(stats["rx"]["bytes"]), int(stats["tx"]["bytes"])


@pytest.fixture(scope="module")
def network() -> Iterator[Network]:
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (ip netns add)")
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2 not installed)")
    net = Network()
    try:
        try:
            net.create()
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"this machine does not allow network namespaces / veth: {' '.join(exc.cmd)}: {exc.stderr}")
        yield net
    finally:
        failed = net.remove()
        assert not failed, failed
        assert not (set(net.made) & set(ip("netns", "list").stdout.split())), "a namespace was left behind"


def run_in_namespaces(net: Network, out: Path, session: str) -> None:
    out.mkdir(parents=True)
    procs = Processes(out)
    relay_addr = {node: link[2] for node, link in net.links.items()}
    started = time.monotonic()
    try:
        relay = [PY, "-m", "teleop.cli", "relay", "--session", session, "--delay", repr(DELAY_S)]
        for addr in relay_addr.values():
            relay += ["--listen", f"tcp/{addr}:{RELAY_PORT}"]
        procs.start("relay", net.exec("relay", [*relay, "--out", str(out), "--spin", "0", "--rt-priority", "10"]))
        for role in ("slave", "master"):
            endpoint = f"tcp/{relay_addr[role]}:{RELAY_PORT}"
            procs.start(role, net.exec(role, node_cmd(role, session, endpoint, out, ["--connect-timeout", "20"])))
        assert procs.wait("master", RUN_TIMEOUT_S) == 0, procs.log("master")
        assert procs.wait("slave", 10.0) == 0, procs.log("slave")
    finally:
        codes = procs.stop_all(["master", "slave", "relay"])
    print(f"\n{out.name}: {time.monotonic() - started:.1f} s wall, exit codes {codes}")
    assert all(c == 0 for c in codes.values()), codes
    relay_summary = summary_json(procs.log("relay"))
    assert relay_summary is not None and relay_summary["m2s"]["released"] > 0


@pytest.fixture(scope="module")
def judged(network: Network, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Excuse]:
    """The least disturbed run in three namespaces (tests/retries.py), shared by the tests below.

    As in tests/test_distributed.py, a disturbed run is repeated: more than OVERLOADED of the ticks missed,
    or the delay's p99 past its bound (the relay's release thread was kept off the CPU: on 2 shared vCPUs
    that happens at under 5 % missed ticks too).  Loss never is; the median and tracking only where the
    machine itself was below its floor (tests/retries.py's `Excuse`).
    """
    base = tmp_path_factory.mktemp("netns")

    def attempt(i: int) -> Path:
        run_in_namespaces(network, base / f"run{i}", f"netns{i}")
        return base / f"run{i}"

    excuse = Excuse()
    return least_disturbed(attempt, lambda o: judge_timing(o, DELAY_S, P99_TOL_MS), excuse=excuse), excuse


def test_the_delay_tail_through_the_namespaces_stays_within_its_bound(
    judged: tuple[Path, Excuse], request: pytest.FixtureRequest
) -> None:
    # real links between three network stacks add microseconds, not milliseconds
    judged[1].apply(request)
    for f in check_delivery(judged[0], DELAY_S).values():
        assert f["p99"] - DELAY_S * 1e3 < P99_TOL_MS


def test_relay_master_and_slave_in_three_namespaces_deliver_everything_at_the_delay(
    network: Network, judged: tuple[Path, Excuse], request: pytest.FixtureRequest
) -> None:
    out, excuse = judged
    for node in ("master", "slave"):
        rx, tx = network.bytes_through(node)
        print(f"{node} veth: rx {rx} bytes, tx {tx} bytes (all runs)")
        # at least the run's messages each way crossed the link (~100 bytes each, plus TCP/IP headers)
        assert rx > 100 * DURATION_S / 1e-3 and tx > 100 * DURATION_S / 1e-3
    for name in ("master.mcap", "slave.mcap", "relay.mcap"):
        assert mcap_log.info(out / name)["truncated"] is False, name
    figures = check_delivery(out, DELAY_S)
    run = load(out)
    assert run.ticks == round(DURATION_S / 1e-3)
    for role, sm in run.summaries.items():
        print(f"{role}: missed deadlines {sm['missed_deadlines']} (late {sm['late']}, skipped {sm['skipped']})")
        assert sm["dropped_malformed"] == 0 and sm["dropped_stale"] == 0
    excuse.apply(request)
    check_no_loss(out, DURATION_S)
    for f in figures.values():
        assert abs(f["p50"] - DELAY_S * 1e3) < MEDIAN_TOL_MS
    check_tracking(out)
