"""`teleop view`: a live run in Foxglove, read by a real Foxglove WebSocket client.

The live test runs `teleop up --view` (relay, slave, master as processes and
`teleop view` beside them as a fourth, below the nodes' SCHED_FIFO priority),
and reads the view with
`@foxglove/ws-protocol`'s FoxgloveClient (Node, over `ws`, subprotocol
foxglove.sdk.v1): every channel advertised with its JSON Schema, messages
decoded and typed, each channel's rate within 10 % of the configured one, and
the run's delivery unchanged (zero loss, the delay p99 within its bound, from
the MCAP files).  The same run's files, exported, are read back by `@mcap/core`:
every channel typed, times that Foxglove shows as dates.  The view's rates,
the one-way delay and the delay p99 are timing figures (`tests/retries.py`):
a run that misses them is repeated, and only on a machine below its floor
are they excused; the schemas, the decoding and zero loss never are.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import pytest
from delivery import check_delivery, check_no_loss
from foxglove_checks import node_report
from npm_tools import node_modules
from retries import Excuse, judge_timing, least_disturbed

from channel.observe import SampledStamp
from common import topics
from common.decimate import Decimator
from teleop import export, mcap_log, view_layout
from teleop import view_model as vm
from teleop.up import free_port
from teleop.view import View

REPO = Path(__file__).resolve().parents[1]
RATE_HZ = 50.0
DURATION_S = 8.0
DELAY_S = 0.25
P99_TOL_MS = 3.0
WINDOW_S = 4.0
RATE_HZ_TOL = 0.1  # each live channel's rate in run time, as a fraction of RATE_HZ
VIEW_PACKAGES = ("@foxglove/ws-protocol@0.8", "ws@8")
LIVE_CHANNELS = (vm.MASTER, vm.SLAVE, vm.DELAY_M2S, vm.DELAY_S2M)  # what the wire alone carries (aflc1)


class Sample:
    """A stand-in for a Zenoh sample: what the callbacks read of one (`relay_ns`: a sampled copy's relay clock)."""

    def __init__(self, data: dict, relay_ns: int | None = None) -> None:
        self.payload = Bytes(msgpack.packb(data))
        self.attachment = None if relay_ns is None else Bytes(SampledStamp(0, relay_ns).to_bytes())


class Bytes:
    def __init__(self, data: bytes) -> None:
        self._bytes = data

    def to_bytes(self) -> bytes:
        return self._bytes


def master_msg(seq: int, stamp_s: float) -> dict:
    return {"v": 1, "k": "master_state", "seq": seq, "t_send_s": stamp_s, "q_rad": 0.1, "dq_rad_s": 0.0,
            "ddq_rad_s2": 0.0, "tau_h_nm": 0.5, "echo_tau_nm": 0.0}  # fmt: skip


def test_the_one_way_delay_is_the_relays_release_less_the_send_stamp():
    """Seq 1000 sent at t - 250 ms, released by the relay at t, polled 0.3 ms after t: one-way 250 ms, the view
    0.3 ms behind; the master's sent copy is logged at its send time."""
    logged = []
    view = View(lambda topic, msg, t: logged.append((topic, msg, t)), RATE_HZ)
    t = 1_797_000_000_000_000_000
    kept = [
        (topics.M2S_SENT, Sample(master_msg(1250, t / 1e9), t)),
        (topics.M2S_DELIVERED, Sample(master_msg(1000, (t - 250_000_000) / 1e9), t)),
    ]
    view.poll(kept, t + 300_000)
    (arm, arm_msg, arm_t), (delay, delay_msg, delay_t) = logged
    assert (arm, arm_msg["seq"], arm_msg["q_m_rad"]) == (vm.MASTER, 1250, 0.1)
    assert abs(arm_t - t) < 1000  # logged at its send time (a float stamp of epoch seconds: ~0.2 us)
    assert delay == vm.DELAY_M2S and delay_msg["seq"] == 1000 and abs(delay_t - (t - 250_000_000)) < 1000
    assert delay_msg["one_way_ms"] == pytest.approx(250.0, abs=1e-3)
    assert delay_msg["view_lag_ms"] == pytest.approx(0.3, abs=1e-3)


def test_a_delivered_copy_without_the_relays_stamp_is_counted_not_shown():
    """No relay clock, no delay to show: the copy is counted as undecodable."""
    logged = []
    view = View(lambda topic, msg, t: logged.append(topic), RATE_HZ)
    view.poll([(topics.M2S_DELIVERED, Sample(master_msg(1, 1.797e9)))], 1_797_000_000_300_000_000)
    assert logged == [] and view.undecodable == 1


def test_a_burst_of_a_1_khz_stream_is_decimated_on_the_senders_stamps():
    """The machine delivered 1 s of the master's stream in one burst: still 50 messages, one per 20 ms of the run."""
    logged = []
    view = View(lambda topic, msg, t: logged.append(t), RATE_HZ)
    t0 = 1_797_000_000_000_000_000
    view.poll([(topics.M2S_SENT, Sample(master_msg(k, (t0 + k * 1_000_000) / 1e9))) for k in range(1000)], t0 + 10**9)
    assert len(logged) == 50 and all(abs(b - a - 20_000_000) < 1000 for a, b in zip(logged, logged[1:], strict=False))


def test_a_stall_in_the_stream_leaves_the_decimators_grid_in_phase():
    """A sender stalls 50 ms: the slots it missed stay empty, the later ones pass on the same 20 ms grid."""
    d = Decimator(20)
    passed = [t for t in range(0, 200) if not 61 <= t < 111 and d.due(t)]
    assert passed == [0, 20, 40, 60, 111, 120, 140, 160, 180]


def test_a_burst_of_delivered_copies_still_gives_one_delay_per_period_of_the_run():
    """1 s of m2s delivered copies (the relay's 100 Hz), handed over in one poll: 50 delays of 250 ms."""
    logged = []
    view = View(lambda topic, msg, t: logged.append((topic, msg)), RATE_HZ)
    t0 = 1_797_000_000_000_000_000
    kept = [(topics.M2S_DELIVERED, Sample(master_msg(k, (t0 + k * 1_000_000) / 1e9), t0 + (k + 250) * 1_000_000))
            for k in range(0, 1000, 10)]  # fmt: skip
    view.poll(kept, t0 + 1250 * 1_000_000)
    delays = [m["one_way_ms"] for topic, m in logged if topic == vm.DELAY_M2S]
    assert len(delays) == 50 and all(abs(d - 250.0) < 1e-3 for d in delays)


def test_a_poll_with_nothing_new_logs_nothing():
    """The ring channels were empty (the run stalled or ended): no message is repeated."""
    logged = []
    View(lambda topic, msg, t: logged.append(topic), RATE_HZ).poll([], 1)
    assert logged == []


def test_loop_state_is_reduced_to_the_typed_keys_and_feeds_the_safety_channel():
    """τ_mc and the mode come from the node's loop state; the schema's types are kept."""
    logged = []
    view = View(lambda topic, msg, t: logged.append((topic, msg)), RATE_HZ)
    state = {"tick": 7, "q_m": 0.2, "tau_mc": -1.5, "mode": 1, "theta_norm": 3.0, "t_s": 0.007}
    view.poll([(topics.MASTER_STATE, Sample(state))], 1_000)
    assert logged == [(vm.MASTER_LOOP, {"tick": 7, "q_m": 0.2, "tau_mc": -1.5, "mode": 1}),
                      (vm.SAFETY, {"master_mode": 1})]  # fmt: skip


def test_the_shipped_layout_is_the_generated_one_and_plots_only_typed_fields():
    """docs/foxglove-layout.json shows q_m & q_s, τ_e & τ_mc, delay and safety; each path names a typed field."""
    shipped = (REPO / "docs" / "foxglove-layout.json").read_text(encoding="utf-8")
    assert shipped == view_layout.layout_json()
    titles = list(view_layout.series())
    assert titles[:2] == ["q_m & q_s (rad)", "τ_e & τ_mc (N·m)"]
    for paths in view_layout.series().values():
        for path, _ in paths:
            topic, _, field = path.rpartition(".")
            assert field in vm.SCHEMAS[topic]["properties"], path


def run_rate_hz(channel: dict) -> float:
    """Messages per second of the run (their log times, the senders' stamps) a client received in its window.

    Arrival at the client follows the view's scheduling: on a loaded machine the view, a normal process
    beside the SCHED_FIFO nodes, receives and forwards in bursts, so the arrival rate of a short window
    swings around the configured rate while the rate in run time stays exact."""
    if channel["count"] < 2:
        return 0.0
    return (channel["count"] - 1) / ((int(channel["lastLogNs"]) - int(channel["firstLogNs"])) / 1e9)


def _wait_listening(port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise AssertionError(f"nothing listens on port {port} after {timeout_s} s")


def _run_with_view(out: Path, where: Path) -> dict:
    """`teleop up --view` and the Node client reading the view; the client's report, with the view's summary."""
    wsport = free_port()
    up = subprocess.Popen(
        [sys.executable, "-m", "teleop.cli", "up", "--duration", str(DURATION_S), "--delay", str(DELAY_S),
         "--controller", "aflc1", "--env", "hard", "--out", str(out), "--quiet", "--view", "--view-port", str(wsport)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        _wait_listening(wsport, 30.0)
        client = subprocess.run(
            ["node", "foxglove_view.js", f"ws://127.0.0.1:{wsport}", str(WINDOW_S), "1.5", "30",
             ",".join(LIVE_CHANNELS)],
            cwd=where, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert client.returncode == 0, client.stderr
        stdout, stderr = up.communicate(timeout=90)
    finally:
        if up.poll() is None:
            up.send_signal(2)
            try:
                up.wait(15)
            except subprocess.TimeoutExpired:
                up.kill()
                up.wait()
    assert f"live view on ws://127.0.0.1:{wsport}" in stdout, stderr + stdout
    # judged from the processes' own records (up's exit code also covers its report, not under test here)
    for role in ("master", "slave", "relay"):
        assert mcap_log.info(out / f"{role}.mcap")["truncated"] is False, (role, stderr)
        summary_lines = [ln for ln in (out / f"{role}.log").read_text().splitlines() if ln.startswith("{")]
        assert summary_lines, f"{role} did not exit through its summary"
    summary = json.loads((out / "view.log").read_text().strip().splitlines()[-1])
    print(f"\nview: {json.dumps(summary)}")
    report = json.loads(client.stdout)
    report["view"] = summary
    return report


def test_teleop_view_beside_a_live_run_serves_typed_channels_at_its_rate_and_leaves_delivery_unchanged(
    tmp_path, request
):
    """The operator watches the run in Foxglove; the view must not cost the nodes a message.  The delay's bound
    is judged unless the machine itself was below its floor (`retries.Excuse`), as the other live tests'."""
    where = node_modules(VIEW_PACKAGES)

    def attempt(i: int) -> tuple[Path, dict]:
        return tmp_path / f"run{i}", _run_with_view(tmp_path / f"run{i}", where)

    def judge(result: tuple[Path, dict]) -> tuple[bool, float, str]:
        out, report = result
        disturbed, score, why = judge_timing(out, DELAY_S, P99_TOL_MS)
        rates = {c["topic"]: run_rate_hz(c) for c in report["channels"] if c["topic"] in LIVE_CHANNELS}
        off = max(abs(r - RATE_HZ) / (RATE_HZ_TOL * RATE_HZ) for r in rates.values())
        return disturbed or off > 1.0, max(score, off), f"{why}; view rates {rates}"

    excuse = Excuse()
    out, report = least_disturbed(attempt, judge, excuse=excuse)
    assert report["subprotocol"] == "foxglove.sdk.v1" and report["sawMessages"]
    channels = {c["topic"]: c for c in report["channels"]}
    assert set(channels) == set(vm.SCHEMAS)  # every channel advertised, with its schema
    for topic, c in channels.items():
        assert (c["encoding"], c["schemaEncoding"]) == ("json", "jsonschema"), topic
        assert c["properties"] == vm.SCHEMAS[topic]["properties"], topic
        assert c["untyped"] == {}, topic
    rates = {topic: run_rate_hz(channels[topic]) for topic in LIVE_CHANNELS}
    for topic, rate in rates.items():
        count, received = channels[topic]["count"], channels[topic]["received"]
        print(f"{topic}: {received} messages received, {count} in the client's {WINDOW_S:g} s window, "
              f"{rate:.2f} per second of the run ({count / WINDOW_S:.1f} per second of arrival; "
              f"configured {RATE_HZ:g})")  # fmt: skip
        assert received > 0, topic  # every live channel reached the client (how often is timing, below)
    assert set(channels[vm.MASTER]["sample"]) == set(vm.SCHEMAS[vm.MASTER]["properties"])  # decoded, every field
    seen = channels[vm.DELAY_M2S]["sample"]
    print(f"last m2s delay message: {seen}")
    # the nodes' delivery with the view beside them: in order, nothing lost silently; zero loss and the delay
    # within its bound on a machine at its floor
    delivered = check_delivery(out, DELAY_S)
    excuse.apply(request)  # the view (below the nodes' priority) keeps its rate only on a machine at its floor
    check_no_loss(out, DURATION_S)
    for topic, rate in rates.items():
        assert abs(rate - RATE_HZ) <= RATE_HZ_TOL * RATE_HZ, topic
    assert abs(seen["one_way_ms"] - DELAY_S * 1e3) < P99_TOL_MS, seen  # the relay's release, from its own clock
    for f in delivered.values():
        assert f["p99"] - DELAY_S * 1e3 < P99_TOL_MS
    # the same run exported: an independent reader sees typed channels and wall-clock dates
    for role in ("master", "slave", "relay"):
        exported = out / f"{role}.json.mcap"
        export.to_json_mcap(out / f"{role}.mcap", exported)
        for channel in node_report(exported)["channels"]:
            assert channel["hasProperties"] and channel["untyped"] == {}, (role, channel["topic"])
            assert int(channel["firstLogTimeNs"]) > 1_577_836_800 * 10**9, "a live run's times are 2020 or later"


@pytest.mark.parametrize("argv", [["--rate", "0"], ["--rate", "101"], ["--session", "a/b"], ["--duration", "-1"]])
def test_bad_view_options_get_one_line_and_exit_2(argv):
    """Bad input: one line, exit 2, no traceback."""
    proc = subprocess.run([sys.executable, "-m", "teleop.cli", "view", *argv], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
