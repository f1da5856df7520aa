"""The live tests' one delivery check: what each node sent, the other received, read from their MCAP files."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from channel.loop import percentile
from common import topics
from common.codec import decode
from common.reasons import Reason
from teleop import mcap_log

AGE = Reason.TOO_OLD.value  # why a genuine message is refused on a late machine


def seq_log(path: Path, topic: str) -> list[tuple[int, int, int]]:
    """(seq, log ns, publish ns) per message of a topic, straight from the file."""
    return [(r.seq, r.log_ns, r.publish_ns) for r in sent_records(path, topic)]


def check_delivery(out: Path, delay_s: float) -> dict[str, dict[str, float]]:
    """What holds on any machine, both ways: byte-identical, in order, never early, every message a node
    counted as sent in its file, and every genuine message not accepted refused for its age and counted;
    the delay figures (ms) per direction.

    Zero loss and the run's length (`check_no_loss`) are judged with the timing: a machine below its floor
    makes messages late, and a late one is refused for its age, by the relay or the receiver, and counted;
    and its loops skip ticks, and count them."""
    streams = read_streams(out)
    figures = check_integrity(streams, delay_s)
    check_recorded(out, streams)
    check_accounted(out, streams)
    return figures


def check_no_loss(out: Path, duration_s: float) -> None:
    """Zero loss both ways (every message sent was accepted), over a run of at least half `duration_s`."""
    streams = read_streams(out)
    check_ran(streams, duration_s)
    check_complete(streams)


@dataclass(frozen=True)
class Stream:
    """One direction of a run: its name and topics, what the sender sent and what the receiver got."""

    name: str
    sender: str
    sent_topic: str
    delivered_topic: str
    sent: list[Sent]
    received: list[Sent]

    def not_accepted(self) -> set[int]:
        """The seqs the sender sent that the receiver never accepted."""
        return {r.seq for r in self.sent} - {r.seq for r in self.received}


def read_streams(out: Path) -> list[Stream]:
    """Both directions of the run in `out`, from the nodes' MCAP files."""
    return [
        Stream(
            name,
            sender,
            sent,
            delivered,
            sent_records(out / f"{sender}.mcap", sent),
            sent_records(out / f"{receiver}.mcap", delivered),
        )
        for name, sender, sent, receiver, delivered in (
            ("m2s", "master", topics.M2S_SENT, "slave", topics.M2S_DELIVERED),
            ("s2m", "slave", topics.S2M_SENT, "master", topics.S2M_DELIVERED),
        )
    ]


def check_integrity(streams: list[Stream], delay_s: float) -> dict[str, dict[str, float]]:
    """Every message received was sent, byte-identical, once, in the order sent, never before the delay; the
    delay figures (ms) per direction, printed."""
    figures = {}
    for st in streams:
        tx = {r.seq: r for r in st.sent}
        rx = st.received
        rx_seqs = [r.seq for r in rx]
        assert set(rx_seqs) - set(tx) == set(), f"{st.delivered_topic}: received seqs never sent"
        assert rx_seqs == sorted(set(rx_seqs)), f"{st.delivered_topic}: duplicated or reordered"
        assert all(r.payload == tx[r.seq].payload for r in rx), "the payload bytes are the sender's, through the relay"
        delays = sorted((r.log_ns - r.publish_ns) / 1e6 for r in rx)  # receive time - sender's stamp
        f = {
            "p50": percentile(delays, 50),  # the percentile `teleop report` and the retries judge by
            "p99": percentile(delays, 99),
            "max": max(delays),
            "min": min(delays),
            "n": len(rx),
        }
        print(
            f"{st.name}: {len(rx)} of {len(tx)} received, lost {len(tx) - len(rx)}; delay p50 {f['p50']:.3f} ms "
            f"p99 {f['p99']:.3f} ms max {f['max']:.3f} ms min {f['min']:.3f} ms (nominal {delay_s * 1e3:g} ms)"
        )
        assert f["min"] > delay_s * 1e3 - 0.1, "a message arrived before the delay"
        figures[st.name] = f
    return figures


def check_ran(streams: list[Stream], duration_s: float) -> None:
    """The run ran: each node sent at least half of `duration_s` at 1 kHz."""
    for st in streams:
        assert len(st.sent) > 0.5 * duration_s / 1e-3, f"{st.sender} sent only {len(st.sent)} messages"


def check_recorded(out: Path, streams: list[Stream]) -> None:
    """Each sender sent, and its file holds every message its summary counts as sent."""
    for st in streams:
        counted = node_summary(out / f"{st.sender}.mcap")["sent"]
        assert len(st.sent) == counted > 0, f"{st.sender}: {len(st.sent)} sent messages recorded, {counted} counted"


def check_complete(streams: list[Stream]) -> None:
    """Zero loss both ways: every message sent was accepted."""
    for st in streams:
        lost = st.not_accepted()
        assert lost == set(), f"{st.sent_topic}: lost {sorted(lost)[:10]}"


def check_accounted(out: Path, streams: list[Stream]) -> None:
    """Nothing lost silently: per direction, the messages sent and not accepted are exactly those counted as
    refused for their age (`too_old`, by the relay or the receiver) or dropped at the relay's full queue (the
    counters of their summaries)."""
    relay = node_summary(out / "relay.mcap")
    for st in streams:
        missing = len(st.not_accepted())
        receiver = "slave" if st.sender == "master" else "master"
        dropped = node_summary(out / f"{receiver}.mcap")["dropped"]
        old, full = relay[st.name]["refused"].get(AGE, 0), relay[st.name]["dropped_overflow"]
        assert missing == old + full + dropped.get(AGE, 0), (
            f"{st.name}: {missing} not accepted; the relay refused {relay[st.name]['refused']} and dropped "
            f"{full} at its full queue, the {receiver} refused {dropped}"
        )


def node_summary(path: Path) -> dict[str, Any]:
    """A node's (or the relay's) summary, as it wrote it into its file's metadata when it exited."""
    summary: dict[str, Any] = json.loads(mcap_log.info(path)["metadata"]["summary"]["json"])
    return summary


@dataclass(frozen=True)
class Sent:
    """One message of a stream as a file holds it."""

    seq: int
    log_ns: int
    publish_ns: int
    payload: bytes


def sent_records(path: Path, topic: str) -> list[Sent]:
    """A stream's messages in log order, straight from the file."""
    return [
        Sent(decode(r.payload).seq, r.log_time_ns, r.publish_time_ns, bytes(r.payload))
        for r in mcap_log.read_messages(path, topic)
    ]
