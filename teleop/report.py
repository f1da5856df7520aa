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

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common import grades, metrics, reference, topics
from common.delay import delay_steps
from common.evaluation import fuzzy_shares
from common.params import PlantParams, SimParams
from common.simulator import SIGNALS
from runtime.config import env_from_dict
from teleop import mcap_log
from teleop.clocks import clock_offsets, format_clock
from teleop.delivery import (
    MASTER_FILE,
    SLAVE_FILE,
    delivery,
    format_delivery,
    format_rejections,
    measured_delay_s,
    metadata,
    relay_refused,
)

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
        md = metadata(d / name)
        if "summary" in md:
            summaries[role] = json.loads(md["summary"]["json"])
    n = min(_extent(m, summaries.get("master")), _extent(s, summaries.get("slave")))
    mc, fm = _columns(m, n)
    sc, fs = _columns(s, n)
    meta = metadata(d / MASTER_FILE)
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


def effective_delay_ticks(run: LiveRun) -> dict[str, float]:
    """How old, in ticks, the message each side used was (tick - seq used), median over the run."""
    out = {}
    for name, rx in (("m2s", run.rx_seq_slave), ("s2m", run.rx_seq_master)):
        ticks = np.arange(run.ticks)
        used = rx >= 0
        out[name] = float(np.median(ticks[used] - rx[used])) if np.any(used) else math.nan
    return out


def format_parts(parts: dict[str, float]) -> str:
    """A tick's parts as the node's summary gives them (`runtime.loop.TickParts`), medians in µs."""
    return ", ".join(f"{name.removesuffix('_us')} {us:.0f}" for name, us in parts.items()) + " µs"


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
            + (f" [{format_parts(sm['tick_parts_us_p50'])}]" if "tick_parts_us_p50" in sm else "")
            + (f"; first tick {sm['first_tick']} (late start)" if sm.get("first_tick", 0) > 0 else "")
        )
    return {**r, "delivery": figures, "effective_delay_ticks": eff, "clock": clocks}, "\n".join(lines)
