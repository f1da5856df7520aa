"""The live tests' one delivery check: what each node sent, the other received, read from their MCAP files."""

from __future__ import annotations

from pathlib import Path

from channel.loop import percentile
from common import topics
from common.codec import decode
from teleop import mcap_log


def seq_log(path: Path, topic: str) -> list[tuple[int, int, int]]:
    """(seq, log ns, publish ns) per message of a topic, straight from the file."""
    return [(decode(r.payload).seq, r.log_time_ns, r.publish_time_ns) for r in mcap_log.read_messages(path, topic)]


def check_delivery(out: Path, delay_s: float, duration_s: float) -> dict[str, dict[str, float]]:
    """Zero loss, byte-identical, in order, never early, both ways; the delay figures (ms) per direction, printed.

    `duration_s` at 1 kHz: each node must have sent at least half of it (the run ran)."""
    figures = {}
    for name, sender, sent, receiver, delivered in (
        ("m2s", "master", topics.M2S_SENT, "slave", topics.M2S_DELIVERED),
        ("s2m", "slave", topics.S2M_SENT, "master", topics.S2M_DELIVERED),
    ):
        tx = seq_log(out / f"{sender}.mcap", sent)
        rx = seq_log(out / f"{receiver}.mcap", delivered)
        tx_seqs, rx_seqs = [s for s, _, _ in tx], [s for s, _, _ in rx]
        assert len(tx) > 0.5 * duration_s / 1e-3, f"{sender} sent only {len(tx)} messages"
        assert set(tx_seqs) - set(rx_seqs) == set(), f"{sent}: lost {sorted(set(tx_seqs) - set(rx_seqs))[:10]}"
        assert set(rx_seqs) - set(tx_seqs) == set(), f"{delivered}: received seqs never sent"
        assert rx_seqs == tx_seqs, f"{delivered}: duplicated or reordered"
        # the payload bytes are the sender's, through the relay
        sent_bytes = [r.payload for r in mcap_log.read_messages(out / f"{sender}.mcap", sent)]
        got_bytes = [r.payload for r in mcap_log.read_messages(out / f"{receiver}.mcap", delivered)]
        assert sent_bytes == got_bytes
        delays = sorted((log - pub) / 1e6 for _, log, pub in rx)  # receive time - sender's stamp
        f = {
            "p50": percentile(delays, 50),  # the percentile `teleop report` and the retries judge by
            "p99": percentile(delays, 99),
            "max": max(delays),
            "min": min(delays),
            "n": len(rx),
        }
        print(
            f"{name}: {len(rx)} of {len(tx)} received, lost 0; delay p50 {f['p50']:.3f} ms p99 {f['p99']:.3f} ms "
            f"max {f['max']:.3f} ms min {f['min']:.3f} ms (nominal {delay_s * 1e3:g} ms)"
        )
        assert f["min"] > delay_s * 1e3 - 0.1, "a message arrived before the delay"
        figures[name] = f
    return figures
