"""Pieces of the live nodes that need no network: the inbox's newest-message rule, the sender and the recorder
threads."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from common import messages, topics
from common.codec import encode
from runtime.inbox import Inbox, as_batch
from runtime.loop import PartTimes, TickParts
from runtime.recorder import RecorderThread, SentCopy
from runtime.sender import SenderThread
from teleop import mcap_log


@dataclass
class _Payload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class _Sample:
    payload: _Payload


def sample(data: bytes) -> Any:
    """A stand-in for a zenoh.Sample: only .payload.to_bytes() is used."""
    return _Sample(_Payload(data))


T0_S = time.time()  # stamps near now: the inbox drops a message older than its max age (reset per test)


def slave_msg(seq: int, q: float = 0.1) -> bytes:
    return encode(messages.SlaveState(seq, T0_S + seq * 1e-3, q, 0.0, 0.0, -0.2, -0.2, True))


@pytest.fixture(autouse=True)
def _fresh_stamps() -> None:
    global T0_S
    T0_S = time.time()


def test_inbox_keeps_the_newest_accepted_and_counts_what_it_drops(tmp_path: Path) -> None:
    """The sequence window accepts an unseen seq just below the highest (a reordered genuine message is not
    lost) and the node follows arrival order, so that one forged seq steers one tick at most."""
    rec = RecorderThread(tmp_path / "x.mcap")
    inbox = Inbox(messages.prior_slave(1), topics.S2M_DELIVERED, rec)
    assert inbox.newest().seq == -1  # the prior until something arrives
    inbox.on_sample(sample(slave_msg(2, 0.2)))
    inbox.on_sample(sample(slave_msg(1, 0.1)))  # reordered: unseen, inside the window, accepted
    inbox.on_sample(sample(slave_msg(3, 0.3)))
    inbox.on_sample(sample(slave_msg(3, 0.3)))  # duplicate
    inbox.on_sample(sample(b"\xc1garbage"))
    inbox.on_sample(sample(encode(messages.MasterState(9, 1.0, 0, 0, 0, 0, 0))))  # the wrong direction's kind
    inbox.on_sample(sample(msgpack.packb({"v": 1, "k": "slave_state", "seq": 4})))  # fields missing
    newest = inbox.newest()
    assert newest.seq == 3 and isinstance(newest, messages.SlaveState)
    q, contact = np.asarray(newest.q_rad), np.asarray(newest.contact)
    assert q.shape == (1,) and float(q[0]) == 0.3  # shaped as in the simulator
    assert contact.dtype == bool
    counts = inbox.counts()
    assert counts.received == 7 and counts.dropped_malformed == 3 and counts.dropped_stale == 1
    assert counts.dropped == {"duplicate": 1, "missing_field": 1, "not_msgpack": 1, "wrong_kind": 1}
    rec.close()
    # only accepted messages are logged, with the sender's stamp as publish time (rejections are diagnostics)
    logged = list(mcap_log.read_messages(tmp_path / "x.mcap", topics.S2M_DELIVERED))
    assert [r.payload for r in logged] == [slave_msg(2, 0.2), slave_msg(1, 0.1), slave_msg(3, 0.3)]
    assert logged[2].publish_time_ns == round((T0_S + 3e-3) * 1e9)


def test_as_batch_matches_the_simulators_prior_shapes() -> None:
    prior = messages.prior_master(1)
    live = as_batch(messages.MasterState(0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    for name in ("q_rad", "dq_rad_s", "ddq_rad_s2", "tau_h_nm", "echo_tau_nm"):
        assert np.asarray(getattr(live, name)).shape == np.asarray(getattr(prior, name)).shape


def test_recorder_thread_writes_messages_states_and_metadata_in_order(tmp_path: Path) -> None:
    rec = RecorderThread(tmp_path / "r.mcap", {"node": {"role": "test"}})
    rec.idle.clear()  # a loop is computing: the recorder waits (at most IDLE_WAIT_S) ...
    for k in range(100):
        rec.state(topics.MASTER_STATE, {"tick": k, "q_m": np.array([0.1 * k])}, 1000 + k)
    rec.message(topics.M2S_SENT, encode(messages.MasterState(0, 1.0, 0, 0, 0, 0, 0)), 5000, 4000, "teleop.master_state")
    rec.metadata("summary", {"json": "{}"})
    rec.idle.set()  # ... and writes once the loop sleeps
    rec.close()
    info = mcap_log.info(tmp_path / "r.mcap")
    assert not info["truncated"] and rec.errors == 0
    assert info["topics"][topics.MASTER_STATE]["count"] == 100
    assert info["metadata"]["summary"] == {"json": "{}"}
    states: list[Any] = [v for _, v in mcap_log.decoded(tmp_path / "r.mcap", topics.MASTER_STATE)]
    assert [s["tick"] for s in states] == list(range(100)) and states[5]["q_m"] == 0.5


@dataclass
class _Publisher:
    """A stand-in for a zenoh.Publisher: keeps what is put."""

    payloads: list[bytes] = field(default_factory=list)

    def put(self, payload: bytes) -> None:
        self.payloads.append(payload)


def _send(tmp_path: Path, msgs: list[messages.MasterState]) -> tuple[SenderThread, _Publisher, Path]:
    """Each message through a sender recording into a fresh file, as a master's loop hands them on."""
    rec, pub, idle = RecorderThread(tmp_path / "m.mcap"), _Publisher(), threading.Event()
    idle.set()  # the loop sleeps: the sender puts at once
    sender = SenderThread(pub, idle, SentCopy(rec, topics.M2S_SENT, topics.MASTER_STATE))  # type: ignore[arg-type]
    for k, msg in enumerate(msgs):
        sender.send(msg, 2_000_000_000 + k * 1_000_000, {"tick": k, "q_m": np.array([0.1 * k])})
    sender.close()
    rec.close()
    return sender, pub, tmp_path / "m.mcap"


def test_sender_puts_each_message_with_the_loops_stamp_and_records_those_bytes_and_the_tick(tmp_path: Path) -> None:
    # The relay holds a message by the stamp the loop took; the log must hold the exact bytes that left.
    msgs = [messages.MasterState(k, k * 1e-3, np.array([0.1 * k]), 0.0, 0.0, 0.0, 0.0) for k in range(20)]
    sender, pub, path = _send(tmp_path, msgs)
    assert sender.errors == 0 and len(pub.payloads) == 20
    wires = [msgpack.unpackb(b) for b in pub.payloads]
    assert [w["seq"] for w in wires] == list(range(20)) and wires[3]["q_rad"] == pytest.approx(0.3)
    assert [w["t_send_s"] for w in wires] == [2.0 + k * 1e-3 for k in range(20)]
    assert [r.payload for r in mcap_log.read_messages(path, topics.M2S_SENT)] == pub.payloads
    assert [v["tick"] for _, v in mcap_log.decoded(path, topics.MASTER_STATE)] == list(range(20))


def test_a_message_the_codec_refuses_is_counted_not_sent_and_its_tick_still_recorded(tmp_path: Path) -> None:
    # A batch of two cannot go on the wire as one message; the tick's state is still the node's record.
    bad = messages.MasterState(0, 0.0, np.zeros(2), 0.0, 0.0, 0.0, 0.0)
    sender, pub, path = _send(tmp_path, [bad])
    assert sender.errors == 1 and pub.payloads == []
    assert [v["tick"] for _, v in mcap_log.decoded(path, topics.MASTER_STATE)] == [0]


def test_report_aligns_the_two_state_streams_by_tick_and_holds_a_skipped_tick(tmp_path: Path) -> None:
    import json

    from runtime.config import build_setup, setup_to_dict
    from teleop.report import load

    config = {"json": json.dumps(setup_to_dict(build_setup("aflc1", "hard", 0.002, 0.01)))}
    master = RecorderThread(tmp_path / "master.mcap", {"config": config, "node": {"role": "master", "env": "hard"}})
    slave = RecorderThread(tmp_path / "slave.mcap", {"config": config, "node": {"role": "slave", "env": "hard"}})
    for k in range(10):
        base = {"tick": k, "t_s": k * 1e-3, "missed": 0}
        master.state(topics.MASTER_STATE, {**base, "rx_seq": k - 3, "q_m": 1.0 * k, "dq_m": 0.0, "tau_h": 0.5,
                                           "tau_mc": 0.0, "s": 0.0}, k)  # fmt: skip
        if k != 4:  # the slave skipped tick 4
            slave.state(topics.SLAVE_STATE, {**base, "rx_seq": k - 3, "q_s": 2.0 * k, "dq_s": 0.0, "tau_sc": 0.0,
                                             "tau_e": -0.1, "contact": k > 5, "s": 1.0}, k)  # fmt: skip
    master.close()
    slave.close()
    run = load(tmp_path)
    assert run.ticks == 10 and run.filled_ticks == 1 and run.env_name == "hard"
    assert run.signals["q_m"][:, 0].tolist() == [float(k) for k in range(10)]
    assert run.signals["q_s"][4, 0] == 6.0  # held from tick 3
    assert run.signals["contact"].dtype == bool and run.signals["contact"][:, 0].sum() == 4
    assert set(run.master) == {"s"} and set(run.slave) == {"s"}
    assert run.rx_seq_slave[0] == -3 and run.delay_s == 0.002


def test_part_times_give_each_parts_median_in_the_loops_order() -> None:
    # six stamps bound five consecutive parts of one tick; over three ticks each part's median is its middle value
    parts = PartTimes(10)
    for scale in (1, 3, 2):
        stamps = [0]
        for took_us in (40, 8, 9, 10, 4):
            stamps.append(stamps[-1] + took_us * 1000 * scale)
        parts.add(*stamps)
    expected = TickParts(
        control_us=80.0, safety_us=16.0, message_us=18.0, advance_us=20.0, queues_us=8.0, whole_us=142.0
    )
    assert parts.medians() == expected
