"""Figures of a live run from its MCAP files alone (`teleop report DIR`).

The delay the run is graded at is the one measured from the files (the
median one-way delay), not a configured one.  ``master.mcap`` and ``slave.mcap`` hold each node's state at the loop rate
(``master/state``, ``slave/state``, one record per tick, with its index
``tick``) and every message it sent and received.  The two state streams are
aligned by tick index into the ``signals`` of `common.metrics.compute` and
graded as `teleop sim` grades a simulated run (`teleop.experiments.rows_of`'s
row keys); the message logs give each direction's loss and delay.
"""

from __future__ import annotations

import contextlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from channel.loop import percentile
from common import grades, metrics, reference, topics
from common.delay import delay_steps
from common.evaluation import fuzzy_shares
from common.params import PlantParams, SimParams
from common.reasons import Reason
from common.simulator import SIGNALS
from runtime.config import env_from_dict
from teleop import mcap_log
from teleop.clocks import clock_offsets, format_clock

MASTER_FILE = "master.mcap"
SLAVE_FILE = "slave.mcap"
RELAY_FILE = "relay.mcap"
_BOOKKEEPING = ("tick", "t_s", "rx_seq", "missed")


@dataclass
class LiveRun:
    """A live run's state, tick-aligned: arrays of shape (ticks, 1), as a simulator `Trace` holds them."""

    ticks: int
    period_s: float
    delay_s: float  # the one-way delay measured from the files (`measured_delay_s`), graded at
    config: dict[str, Any]
    env_name: str
    signals: dict[str, np.ndarray]
    master: dict[str, np.ndarray]
    slave: dict[str, np.ndarray]
    rx_seq_master: np.ndarray  # seq of the slave message the master used at each tick (-1: the prior)
    rx_seq_slave: np.ndarray
    filled_ticks: int  # ticks one side never ran (skipped), held from the previous tick
    summaries: dict[str, dict[str, Any]]


def _states(path: Path, topic: str) -> dict[int, dict[str, Any]]:
    out: dict[int, dict[str, Any]] = {}
    for _, value in mcap_log.decoded(path, topic):
        assert isinstance(value, dict)
        out[int(value["tick"])] = value
    return out


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    meta: dict[str, dict[str, str]] = mcap_log.info(path)["metadata"]
    return meta


def _columns(by_tick: dict[int, dict[str, Any]], n: int) -> tuple[dict[str, np.ndarray], int]:
    """Every field as an (n, 1) array over ticks 0..n-1; a tick missing is held from the one before."""
    names = [k for k in next(iter(by_tick.values())) if k not in ("tick", "t_s", "missed")]
    cols = {k: np.zeros((n, 1), dtype=bool if isinstance(by_tick[min(by_tick)][k], bool) else float) for k in names}
    filled = 0
    last: dict[str, Any] | None = None
    for k in range(n):
        rec = by_tick.get(k)
        if rec is None:
            filled += 1
            rec = last if last is not None else {name: 0 for name in names}
        for name in names:
            cols[name][k, 0] = rec[name]
        last = rec
    return cols, filled


def _extent(by_tick: dict[int, dict[str, Any]], summary: dict[str, Any] | None) -> int:
    """Ticks a side's run spans: all it was scheduled for when it ran to its end (a last tick the timer skipped
    is held from the one before, as any skipped tick), else up to its last recorded tick."""
    last = max(by_tick) + 1
    if summary is None or summary["stopped_by_signal"]:
        return last
    done = summary["ticks"] + summary["skipped"] >= summary["scheduled_ticks"]
    return max(int(summary["scheduled_ticks"]), last) if done else last


def load(run_dir: str | Path) -> LiveRun:
    """Read and align the two nodes' state records of a run directory."""
    d = Path(run_dir)
    for name in (MASTER_FILE, SLAVE_FILE):
        if not (d / name).is_file():
            from common.errors import TeleopError

            raise TeleopError(f"{d / name} not found: is {d} the --out of a live run?")
    m = _states(d / MASTER_FILE, topics.MASTER_STATE)
    s = _states(d / SLAVE_FILE, topics.SLAVE_STATE)
    if not m or not s:
        from common.errors import TeleopError

        raise TeleopError(f"{d}: a node recorded no state (did the run start?)")
    summaries = {}
    for role, name in (("master", MASTER_FILE), ("slave", SLAVE_FILE)):
        md = _metadata(d / name)
        if "summary" in md:
            summaries[role] = json.loads(md["summary"]["json"])
    n = min(_extent(m, summaries.get("master")), _extent(s, summaries.get("slave")))
    mc, fm = _columns(m, n)
    sc, fs = _columns(s, n)
    meta = _metadata(d / MASTER_FILE)
    config = json.loads(meta["config"]["json"])
    period = float(config["sim"]["period_s"])
    delay = measured_delay_s(d)
    if delay is None:  # no message received: the delay the node planned for
        delay = float(np.max(config["sim"]["delay_s"]))
    signals = {k: (mc if k in mc else sc)[k] for k in SIGNALS}
    signals["contact"] = signals["contact"].astype(bool)
    return LiveRun(
        ticks=n,
        period_s=period,
        delay_s=delay,
        config=config,
        env_name=meta.get("node", {}).get("env", "custom"),
        signals=signals,
        master={k: v for k, v in mc.items() if k not in SIGNALS and k not in _BOOKKEEPING},
        slave={k: v for k, v in sc.items() if k not in SIGNALS and k not in _BOOKKEEPING},
        rx_seq_master=mc["rx_seq"][:, 0].astype(np.int64),
        rx_seq_slave=sc["rx_seq"][:, 0].astype(np.int64),
        filled_ticks=fm + fs,
        summaries=summaries,
    )


def ideal_scale_rad(run: LiveRun, steps: int) -> float:
    """std of the ideal link's motion (common.reference) from T on, driven by the operator torque the run
    recorded: the fixed scale `teleop sim` grades the same scenario's position error by."""
    cfg = run.config
    sim = SimParams(run.period_s, int(cfg["sim"]["plant_substeps"]), run.ticks * run.period_s, 0.0)
    master, slave = PlantParams(**cfg["master_plant"]), PlantParams(**cfg["slave_plant"])
    with np.errstate(all="ignore"):
        q = reference.driven_motion(run.signals["tau_h"], env_from_dict(cfg["env"]), sim, master, slave)
    return float(np.std(q[steps:, 0]))


def row(run: LiveRun, cost_us: float = math.nan, steps: int | None = None) -> dict[str, Any]:
    """The run's figures and grades, keyed as `teleop.experiments.rows_of` keys a simulated cell and graded
    alike: position error over the ideal link's motion, force on a wall over the contact window."""
    n_steps = np.asarray([steps]) if steps is not None else delay_steps(run.delay_s, run.period_s)
    env = run.config["env"]
    k = float(np.max(env["stiffness_nm_per_rad"]))
    wall = k > 0.0 or float(np.max(env["damping_nms_per_rad"])) > 0.0
    scale = np.asarray([ideal_scale_rad(run, int(n_steps[0]))])
    m = metrics.compute(run.signals, n_steps, run.period_s, scale, np.asarray([k]))
    chan = math.nan
    if "port_energy_j" in run.master and "port_energy_j" in run.slave:
        chan = float(np.nanmin(metrics.channel_energy(run.master["port_energy_j"], run.slave["port_energy_j"])))
    stable = bool(m.stable[0])
    force_rel = float(m.force_rel_contact[0]) if wall else float(m.force_rel[0])
    shares = [float(x[0]) for x in fuzzy_shares(run.signals, run.master, run.slave)]
    both, share_m, share_s = ("", "", "") if math.isnan(shares[0]) else shares
    return {
        "controller": run.config["controller"],
        "environment": run.env_name,
        "delay_s": run.delay_s,
        "stable": stable,
        "position_rms_rad": float(m.position_rms_rad[0]),
        "position_max_rad": float(m.position_max_rad[0]),
        "force_rms_nm": float(m.force_rms_nm[0]),
        "force_max_nm": float(m.force_max_nm[0]),
        "position_grade": grades.position_grade(stable, float(m.position_rel[0])),
        "force_grade": grades.force_grade(stable, force_rel, wall, float(m.contact_s[0])),
        "contact_s": float(m.contact_s[0]),
        "human_amplitude_nm": float(np.max(run.config["human"]["amplitude_nm"])),
        "us_per_step": cost_us,
        "position_rel": float(m.position_rel[0]),
        "force_rel": float(m.force_rel[0]),
        "envelope_growth": float(m.envelope_growth[0]),
        "max_abs_q_rad": float(m.max_abs_q_rad[0]),
        "coupling_energy_min_j": float(m.coupling_energy_min_j[0]),
        "channel_energy_min_j": chan,
        "note": "live",
        "verdict": "",  # no probes in a live run: bounded or not, never a verdict
        "decay_ratio": math.nan,
        "position_rel_own": float(m.position_rel_own[0]),
        "force_rel_contact": float(m.force_rel_contact[0]) if wall else "",
        "felt_stiffness_ratio": float(m.felt_stiffness_ratio[0]) if wall else "",
        "force_rms_free_nm": float(m.force_rms_free_nm[0]),
        "fuzzy_share": both,
        "fuzzy_share_master": share_m,
        "fuzzy_share_slave": share_s,
    }


# -- delivery ---------------------------------------------------------------------------------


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
    meta = _metadata(path).get("diagnostics")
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
    data = _summary_of(Path(run_dir) / RELAY_FILE)  # unreadable: the relay's figures are simply not shown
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
    node = _summary_of(d / receiver)
    relay = _summary_of(d / RELAY_FILE).get(direction, {})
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


def _summary_of(path: Path) -> dict[str, Any]:
    """A node's (or the relay's) exit summary from its file; empty when there is none."""
    if not path.is_file():
        return {}
    try:
        summary = _metadata(path).get("summary")
    except ValueError:
        return {}
    return dict(json.loads(summary["json"])) if summary is not None else {}


def _nominal_delay_ms(d: Path) -> float:
    try:
        config = json.loads(_metadata(d / MASTER_FILE)["config"]["json"])
        return float(np.max(config["sim"]["delay_s"])) * 1e3
    except (KeyError, ValueError, TypeError):
        return math.nan


def _watchdog_ms(path: Path) -> float:
    """The receiving node's watchdog (its summary), 50 ms when it wrote none."""
    try:
        return float(json.loads(_metadata(path)["summary"]["json"])["watchdog_s"]) * 1e3
    except (KeyError, ValueError, TypeError):
        return 50.0


def effective_delay_ticks(run: LiveRun) -> dict[str, float]:
    """How old, in ticks, the message each side used was (tick - seq used), median over the run."""
    out = {}
    for name, rx in (("m2s", run.rx_seq_slave), ("s2m", run.rx_seq_master)):
        ticks = np.arange(run.ticks)
        used = rx >= 0
        out[name] = float(np.median(ticks[used] - rx[used])) if np.any(used) else math.nan
    return out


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


def report(run_dir: str | Path, cost_us: float | None = None) -> tuple[dict[str, Any], str]:
    """The metrics row and the printout of a live run directory."""
    from teleop import tables

    run = load(run_dir)
    if cost_us is None:
        from teleop.cost import us_per_step

        master_us, slave_us = us_per_step(run.config["controller"], ticks=1000, repeats=3)
        cost_us = master_us + slave_us
    r = row(run, cost_us)
    figures = delivery(run_dir)
    eff = effective_delay_ticks(run)
    lines = [tables.format_table([r]), "", format_delivery(figures, relay_refused(run_dir))]
    lines += format_rejections(run.summaries)
    clocks = clock_offsets(run_dir)
    lines += format_clock(clocks)
    lines.append(
        f"ticks {run.ticks} (period {run.period_s * 1e3:g} ms); age of the message used: "
        f"m2s {eff['m2s']:g} ticks, s2m {eff['s2m']:g} ticks (nominal {int(delay_steps(run.delay_s, run.period_s)[0])})"
    )
    for role, sm in run.summaries.items():
        lines.append(
            f"{role}: missed deadlines {sm.get('missed_deadlines')} (late {sm.get('late')}, skipped "
            f"{sm.get('skipped')}); period p50 {sm.get('period_p50_ms', math.nan):.3f} ms p99 "
            f"{sm.get('period_p99_ms', math.nan):.3f} ms max {sm.get('period_max_ms', math.nan):.3f} ms"
            + (f"; tick work p50 {sm['tick_work_us_p50']:.0f} µs" if "tick_work_us_p50" in sm else "")
            + (f" (its CPU time {sm['tick_cpu_us_p50']:.0f} µs)" if "tick_cpu_us_p50" in sm else "")
            + (f"; first tick {sm['first_tick']} (late start)" if sm.get("first_tick", 0) > 0 else "")
        )
    return {**r, "delivery": figures, "effective_delay_ticks": eff, "clock": clocks}, "\n".join(lines)
