"""Each direction's delivery in a live run, from its MCAP files: sent, accepted, lost, refused by reason,
late, and the one-way delay (`teleop report`'s delivery lines)."""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from channel.loop import percentile
from common import topics
from common.reasons import Reason
from teleop import mcap_log

MASTER_FILE = "master.mcap"
SLAVE_FILE = "slave.mcap"
RELAY_FILE = "relay.mcap"


def metadata(path: Path) -> dict[str, dict[str, str]]:
    """A run file's metadata records by name."""
    meta: dict[str, dict[str, str]] = mcap_log.info(path)["metadata"]
    return meta


def _log(path: Path, topic: str) -> list[tuple[int, int, int]]:
    """(seq, log time ns, publish time ns) of every message on a topic."""
    from common.codec import decode

    return [(decode(r.payload).seq, r.log_time_ns, r.publish_time_ns) for r in mcap_log.read_messages(path, topic)]


def one_way_delays_ms(run_dir: str | Path) -> dict[str, np.ndarray]:
    """Per direction, the one-way delay of every received message: receive log time - send stamp (ms)."""
    d = Path(run_dir)
    return {
        "m2s": np.array([(log - pub) / 1e6 for _, log, pub in _log(d / SLAVE_FILE, topics.M2S_DELIVERED)]),
        "s2m": np.array([(log - pub) / 1e6 for _, log, pub in _log(d / MASTER_FILE, topics.S2M_DELIVERED)]),
    }


def measured_delay_s(run_dir: str | Path) -> float | None:
    """The run's one-way delay: the median over both directions of receive log time - send stamp (s);
    None when no message was received."""
    delays = np.concatenate(list(one_way_delays_ms(run_dir).values()))
    return float(np.median(delays)) / 1e3 if delays.size else None


def _rejected_seqs(path: Path, role: str, stream: str) -> dict[int, str]:
    """seq -> reason of the rejections a node (or the relay) recorded on its diagnostics topic for one stream
    (rate-limited: at most 100 records a second per reason, so a flood's records may miss some)."""
    meta = metadata(path).get("diagnostics")
    if meta is None:
        return {}
    reasons = json.loads(meta["reasons"])
    streams = json.loads(meta["streams"])
    out: dict[int, str] = {}
    for _, rec in mcap_log.decoded(path, meta["topic"]):
        assert isinstance(rec, dict)
        if 0 <= rec["stream"] < len(streams) and streams[rec["stream"]] == stream and rec["seq"] >= 0:
            out[int(rec["seq"])] = reasons[rec["reason"]] if 0 <= rec["reason"] < len(reasons) else "unknown"
    return out


def relay_refused(run_dir: str | Path) -> dict[str, dict[str, int]]:
    """Per direction, what the relay refused by reason (its relay.mcap summary; empty without one)."""
    data = summary_of(Path(run_dir) / RELAY_FILE)  # unreadable: the relay's figures are simply not shown
    return {d: dict(data.get(d, {}).get("refused", {})) for d in ("m2s", "s2m")} if data else {}


def delivery(run_dir: str | Path, late_ms: float | None = None) -> dict[str, dict[str, Any]]:
    """Per direction: messages sent and accepted, and of the genuine messages not accepted those the receiver
    refused (``rejected``, by reason, from its diagnostics; beyond their rate limit, the refusals for age and
    the relay's full queue its and the relay's summaries count, ``rejected_unrecorded``, whose seqs no
    record names: ``lost_seqs`` is then left empty) and those that never arrived (``lost``); the
    accepted ones more than `late_ms` over the nominal delay (``late``; default the receiver's watchdog:
    by then it had declared the link down); the delay receive - send stamp (ms)."""
    d = Path(run_dir)
    nominal_ms = _nominal_delay_ms(d)
    out: dict[str, dict[str, Any]] = {}
    for name, sender, sent, receiver, delivered, role in (
        ("m2s", MASTER_FILE, topics.M2S_SENT, SLAVE_FILE, topics.M2S_DELIVERED, "slave"),
        ("s2m", SLAVE_FILE, topics.S2M_SENT, MASTER_FILE, topics.S2M_DELIVERED, "master"),
    ):
        tx = _log(d / sender, sent)
        rx = _log(d / receiver, delivered)
        sent_seqs = [s for s, _, _ in tx]
        got = [s for s, _, _ in rx]
        delays = np.array([(log - pub) / 1e6 for _, log, pub in rx]) if rx else np.zeros(0)
        ok = len(delays) > 0
        missing = set(sent_seqs) - set(got)
        refused = _rejected_seqs(d / receiver, role, delivered)
        if (d / RELAY_FILE).is_file():  # what the relay refused of this stream, where it recorded that
            with contextlib.suppress(ValueError):
                at_relay = _rejected_seqs(d / RELAY_FILE, "relay", sent)
                refused.update({s: f"relay:{r}" for s, r in at_relay.items()})
        rejected = {s: refused[s] for s in missing if s in refused}
        unattributed = sorted(missing - set(rejected))
        beyond = _counted_beyond_records(d, receiver, name, rejected, len(unattributed))
        lost = unattributed if not beyond else []
        bound_ms = late_ms if late_ms is not None else _watchdog_ms(d / receiver)
        late = int(np.sum(delays > nominal_ms + bound_ms)) if ok and math.isfinite(nominal_ms) else 0

        ordered = sorted(delays.tolist())  # for the project's one percentile (nan when empty)
        by_reason: dict[str, int] = {}
        for reason in rejected.values():
            by_reason[reason] = by_reason.get(reason, 0) + 1
        for reason, n in beyond.items():
            by_reason[reason] = by_reason.get(reason, 0) + n
        counted = sum(beyond.values())
        out[name] = {
            "sent": len(tx),
            "received": len(rx),
            "undelivered": len(missing),  # sent and never accepted: lost + rejected
            "lost": len(unattributed) - counted,
            "lost_seqs": lost[:20],
            "rejected": len(rejected) + counted,
            "rejected_unrecorded": counted,
            "rejected_by_reason": dict(sorted(by_reason.items())),
            "late": late,
            "late_threshold_ms": bound_ms,
            "duplicates": len(got) - len(set(got)),
            "out_of_order": int(np.sum(np.diff(got) <= 0)) if len(got) > 1 else 0,
            "delay_p50_ms": percentile(ordered, 50),
            "delay_p99_ms": percentile(ordered, 99),
            "delay_max_ms": float(delays.max()) if ok else math.nan,
            "delay_min_ms": float(delays.min()) if ok else math.nan,
        }
    return out


def _counted_beyond_records(
    d: Path, receiver: str, direction: str, rejected: dict[int, str], unattributed: int
) -> dict[str, int]:
    """Refusals of one direction that the summaries count and no diagnostics record names (the records are
    rate-limited), by reason: the receiver's and the relay's refusals for age and the relay's full queue,
    the only refusals a genuine message gets on a late machine; at most `unattributed` in all."""
    node = summary_of(d / receiver)
    relay = summary_of(d / RELAY_FILE).get(direction, {})
    counted = {
        Reason.TOO_OLD.value: int(node.get("dropped", {}).get(Reason.TOO_OLD.value, 0)),
        f"relay:{Reason.TOO_OLD.value}": int(relay.get("refused", {}).get(Reason.TOO_OLD.value, 0)),
        "relay:dropped_overflow": int(relay.get("dropped_overflow", 0)),
    }
    recorded = list(rejected.values())
    out: dict[str, int] = {}
    left = unattributed
    for reason, n in counted.items():
        extra = min(max(0, n - recorded.count(reason)), left)
        if extra:
            out[reason] = extra
            left -= extra
    return out


def summary_of(path: Path) -> dict[str, Any]:
    """A node's (or the relay's) exit summary from its file; empty when there is none."""
    if not path.is_file():
        return {}
    try:
        summary = metadata(path).get("summary")
    except ValueError:
        return {}
    return dict(json.loads(summary["json"])) if summary is not None else {}


def _nominal_delay_ms(d: Path) -> float:
    try:
        config = json.loads(metadata(d / MASTER_FILE)["config"]["json"])
        return float(np.max(config["sim"]["delay_s"])) * 1e3
    except (KeyError, ValueError, TypeError):
        return math.nan


def _watchdog_ms(path: Path) -> float:
    """The receiving node's watchdog (its summary), 50 ms when it wrote none."""
    try:
        return float(json.loads(metadata(path)["summary"]["json"])["watchdog_s"]) * 1e3
    except (KeyError, ValueError, TypeError):
        return 50.0


def format_delivery(figures: dict[str, dict[str, Any]], refused: dict[str, dict[str, int]] | None = None) -> str:
    """Per direction: loss, rejections (by reason) and lateness, each apart, and the delay figures."""
    lines = []
    for name, f in figures.items():
        why = ", ".join(f"{r} {n}" for r, n in f["rejected_by_reason"].items()) or "none"
        if f.get("rejected_unrecorded"):
            why += f"; {f['rejected_unrecorded']} of them counted past the diagnostics' rate limit"
        lines.append(
            f"{name}: sent {f['sent']} accepted {f['received']}; lost {f['lost']} (never arrived), rejected "
            f"{f['rejected']} ({why}), late {f['late']} (over {f['late_threshold_ms']:g} ms past the delay), "
            f"duplicates {f['duplicates']}; delay p50 {f['delay_p50_ms']:.3f} ms p99 {f['delay_p99_ms']:.3f} ms "
            f"max {f['delay_max_ms']:.3f} ms"
        )
    for name, reasons in (refused or {}).items():
        if reasons:
            lines.append(f"{name}: refused at the relay: " + ", ".join(f"{r} {n}" for r, n in sorted(reasons.items())))
    return "\n".join(lines)


def format_rejections(summaries: dict[str, dict[str, Any]]) -> list[str]:
    """Every message each node refused (genuine or not), by reason, from its summary."""
    lines = []
    for role, sm in summaries.items():
        dropped = sm.get("dropped") or {}
        text = ", ".join(f"{r} {n}" for r, n in sorted(dropped.items())) or "none"
        lines.append(f"{role}: refused {sum(dropped.values())} received messages ({text})")
    return lines
