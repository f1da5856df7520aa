"""Table 5.1 by numbers (`compare`) and stability maps (`sweep`).

Scenarios of one controller run as one batch of the simulator, each with
its verdict probes (common.evaluation); controllers run in parallel worker
processes.  The comparison's columns are the schemes, and wave variables
once more with impedance matching; its rows are the thesis's cells with
its torque-source operator, then the same cells with the hand operator.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common import metrics
from common.evaluation import Result, evaluate, premises_of, with_probes
from common.params import (
    CONTROLLERS,
    ENVIRONMENTS,
    HAND,
    OPERATORS,
    TORQUE,
    AFLCPParams,
    ControllerParams,
    EnvParams,
    HumanParams,
    SimParams,
    WaveParams,
    env_preset,
)
from common.simulator import Setup, Trace, simulate
from runtime.config import default_amplitude
from teleop.cost import us_per_step

RAISE_FACTORS = (2.0, 5.0, 10.0)  # operator amplitude multipliers tried when a contact run never touches
CSV_COLUMNS = (
    "controller", "environment", "delay_s", "stable", "position_rms_rad", "position_max_rad",
    "force_rms_nm", "force_max_nm", "position_grade", "force_grade", "contact_s",
    "human_amplitude_nm", "us_per_step", "position_rel", "force_rel", "envelope_growth",
    "max_abs_q_rad", "coupling_energy_min_j", "channel_energy_min_j", "note",
    "verdict", "free_response", "decay_ratio", "forced_bounded", "position_rel_own", "fuzzy_share",
    "fuzzy_share_master", "fuzzy_share_slave", "force_rel_contact", "force_rms_free_nm",
    "felt_stiffness_ratio", "premises", "operator",
)  # fmt: skip


@dataclass(frozen=True)
class Column:
    """One column of the comparison: its label, its scheme, and the parameters it runs with (None: the preset)."""

    label: str
    controller: str
    params: ControllerParams | None = None


# issue 11: aflcp with a master damper the operator pushes through (it funds the channel) and a faster sliding
# surface, beside the transparent default; the README gives the price and the window it holds in
AFLCP_DAMPED = AFLCPParams(lam=20.0, master_damping_nms_per_rad=0.185)


def _columns() -> dict[str, Column]:
    out = {}
    for c in CONTROLLERS:
        out[c] = Column(c, c)
        if c == "wave":  # issue 11: the matched row beside the thesis's unmatched one
            out["wave_matched"] = Column("wave_matched", "wave", WaveParams(matching="impedance"))
    out["aflcp_damped"] = Column("aflcp_damped", "aflcp", AFLCP_DAMPED)
    return out


COLUMNS = _columns()


@dataclass(frozen=True)
class Cell:
    """One scenario of a batch: environment name, delay, operator amplitude, label; `hand`: the operator is
    the hand impedance (its intended motion the HumanParams default; the amplitude then scales the probes only)."""

    environment: str
    delay_s: float
    amplitude_nm: float
    note: str
    hand: bool = False


def _operator(cells: list[Cell]) -> HumanParams:
    """The cells' operators in one HumanParams: the sine torque source of 4.1, or, when any cell has the
    hand, the hand model for all, a torque-source cell's hand with no impedance and no intended motion,
    its intended torque A sin(2 pi f t) (the same torque while the master's state is finite: 0 * NaN is NaN;
    `common.params.HumanParams`)."""
    amplitude = np.array([c.amplitude_nm for c in cells])
    if not any(c.hand for c in cells):
        return HumanParams(amplitude_nm=amplitude)
    hand, default = np.array([c.hand for c in cells]), HumanParams(kind="hand")
    return HumanParams(
        kind="hand",
        amplitude_nm=amplitude,
        intent_amplitude_rad=np.where(hand, default.intent_amplitude_rad, 0.0),
        intent_torque_nm=np.where(hand, default.intent_torque_nm, amplitude),
        hand_stiffness_nm_per_rad=np.where(hand, default.hand_stiffness_nm_per_rad, 0.0),
        hand_damping_nms_per_rad=np.where(hand, default.hand_damping_nms_per_rad, 0.0),
    )


def batch_setup(
    controller: str, cells: list[Cell], duration_s: float, period_s: float, params: ControllerParams | None = None
) -> Setup:
    """One simulator batch holding every cell of a controller."""
    envs = [env_preset(c.environment) for c in cells]
    env = EnvParams(
        np.array([e.stiffness_nm_per_rad for e in envs], dtype=float),
        np.array([e.damping_nms_per_rad for e in envs], dtype=float),
    )
    sim = SimParams(period_s=period_s, duration_s=duration_s, delay_s=np.array([c.delay_s for c in cells]))
    return Setup(controller, len(cells), params, env=env, human=_operator(cells), sim=sim)


def row_of(controller: str, cell: Cell, r: Result, cost_us: float, premises: str) -> dict[str, Any]:
    """One CSV row: the cell, its figures, verdict and grades."""
    wall = r.has_wall
    return {
        "controller": controller,
        "environment": cell.environment,
        "delay_s": cell.delay_s,
        "stable": r.stable,
        "position_rms_rad": r.position_rms_rad,
        "position_max_rad": r.position_max_rad,
        "force_rms_nm": r.force_rms_nm,
        "force_max_nm": r.force_max_nm,
        "position_grade": r.position_grade,
        "force_grade": r.force_grade,
        "contact_s": r.contact_s,
        "human_amplitude_nm": cell.amplitude_nm,
        "us_per_step": cost_us,
        "position_rel": r.position_rel,
        "force_rel": r.force_rel,
        "envelope_growth": r.envelope_growth,
        "max_abs_q_rad": r.max_abs_q_rad,
        "coupling_energy_min_j": r.coupling_energy_min_j,
        "channel_energy_min_j": r.channel_energy_min_j,
        "note": cell.note,
        "verdict": r.verdict.value,
        "free_response": r.free_response.value,
        "decay_ratio": r.decay_ratio,
        "forced_bounded": r.forced_bounded,
        "position_rel_own": r.position_rel_own,
        "fuzzy_share": r.fuzzy_share if premises else "",
        "fuzzy_share_master": r.fuzzy_share_master if premises else "",
        "fuzzy_share_slave": r.fuzzy_share_slave if premises else "",
        "force_rel_contact": r.force_rel_contact if wall else "",
        "force_rms_free_nm": r.force_rms_free_nm,
        "felt_stiffness_ratio": r.felt_stiffness_ratio if wall else "",
        "premises": premises,
        "operator": HAND if cell.hand else TORQUE,
    }


def rows_of(controller: str, cells: list[Cell], probed: Setup, trace: Trace, cost_us: float) -> list[dict[str, Any]]:
    """One CSV row per cell of a probed batch (common.evaluation.with_probes)."""
    results = evaluate(probed, trace)
    return [row_of(controller, c, r, cost_us, premises_of(probed)) for c, r in zip(cells, results, strict=True)]


def run_rows(controller: str, cells: list[Cell], trace: Trace, cost_us: float) -> list[dict[str, Any]]:
    """Rows of single runs without probes (as a live run is graded): the figures, and
    `stable` = bounded over this run (finite, within a turn, no envelope growth); no verdict."""
    m = metrics.compute(trace.signals, trace.delay_steps, trace.period_s)
    keys = ("position_rms_rad", "position_max_rad", "force_rms_nm", "force_max_nm", "contact_s", "position_rel",
            "force_rel", "envelope_growth", "max_abs_q_rad", "coupling_energy_min_j")  # fmt: skip
    rows = []
    for j, cell in enumerate(cells):
        row: dict[str, Any] = {"controller": controller, "environment": cell.environment, "delay_s": cell.delay_s}
        row.update({k: float(getattr(m, k)[j]) for k in keys})
        row.update(stable=bool(m.stable[j]), verdict="", us_per_step=cost_us, note=cell.note)
        rows.append(row)
    return rows


def run_cells(
    column: Column, cells: list[Cell], duration_s: float, period_s: float, cost_us: float = float("nan")
) -> tuple[list[dict[str, Any]], Trace]:
    """Simulate cells with their probes; the rows (under the column's label) and the probed trace."""
    probed = with_probes(batch_setup(column.controller, cells, duration_s, period_s, column.params))
    with np.errstate(all="ignore"):
        trace = simulate(probed)
    return rows_of(column.label, cells, probed, trace, cost_us), trace


def compare_cells(controller: str, delay_s: float) -> list[Cell]:
    """Table 5.1's cells of one controller plus raised-input reruns (and PD without delay)."""
    a = default_amplitude(controller)
    cells = [Cell(env, delay_s, a, "thesis input") for env in ENVIRONMENTS]
    cells += [Cell(env, delay_s, a * f, f"raised input x{f:g}") for env in ("hard", "soft") for f in RAISE_FACTORS]
    if controller == "pd":
        cells.append(Cell("free", 0.0, a, "no delay"))
    return cells


def hand_cells(controller: str, delay_s: float) -> list[Cell]:
    """Table 5.1's three cells with the hand operator."""
    return [Cell(env, delay_s, default_amplitude(controller), HAND, hand=True) for env in ENVIRONMENTS]


def select_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Keep the thesis-input rows, and for a contact cell that never touched the
    wall, the first raised-input row that did (or the largest tried)."""
    kept = [r for r in rows if r["note"] in ("thesis input", "no delay")]
    for base in [r for r in kept if r["environment"] != "free" and r["contact_s"] <= 0.0 and r["note"] != "no delay"]:
        raised = [r for r in rows if r["note"].startswith("raised") and r["environment"] == base["environment"]]
        touching = [r for r in raised if r["contact_s"] > 0.0]
        kept.append(touching[0] if touching else raised[-1])
    return kept


@dataclass(frozen=True)
class CompareJob:
    column: Column
    duration_s: float
    period_s: float
    delay_s: float
    plot_dir: str | None
    operators: tuple[str, ...] = OPERATORS


def run_compare_job(job: CompareJob) -> list[dict[str, Any]]:
    """Simulate one column's cells with both operators (one batch), grade them, and draw the kept cells."""
    col = job.column
    torque = compare_cells(col.controller, job.delay_s) if TORQUE in job.operators else []
    hand = hand_cells(col.controller, job.delay_s) if HAND in job.operators else []
    rows, trace = run_cells(col, torque + hand, job.duration_s, job.period_s)
    kept = select_rows(rows[: len(torque)]) + rows[len(torque) :]
    if job.plot_dir:
        from teleop.plots import plot_run

        cells = torque + hand
        for r in kept:
            j = next(i for i, c in enumerate(cells) if (c.environment, c.note) == (r["environment"], r["note"]))
            name = f"{col.label}_{r['environment']}" + ("" if r["note"] == "thesis input" else "_" + slug(r["note"]))
            amp = "" if r["note"] == HAND else f" ({r['human_amplitude_nm']:g} N m)"
            title = f"{col.label}, {r['environment']}, T = {r['delay_s']:g} s, {r['note']}{amp}"
            r["plot"] = str(plot_run(trace, title, Path(job.plot_dir) / f"{name}.png", j).name)
    return kept


def slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in text).strip("_")


def run_compare(
    out_dir: Path | None,
    duration_s: float = 20.0,
    period_s: float = 0.001,
    delay_s: float = 0.25,
    workers: int = 2,
    plots: bool = True,
    columns: tuple[str, ...] = tuple(COLUMNS),
    progress: Callable[[str], None] | None = None,
    operators: tuple[str, ...] = OPERATORS,
) -> list[dict[str, Any]]:
    """Every cell of Table 5.1 (plus PD without delay) with each operator, graded; ordered by column."""
    plot_dir = str(out_dir) if (out_dir and plots) else None
    jobs = [CompareJob(COLUMNS[c], duration_s, period_s, delay_s, plot_dir, operators) for c in columns]
    results: dict[str, list[dict[str, Any]]] = {}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for job, rows in zip(jobs, pool.map(run_compare_job, jobs), strict=True):
            results[job.column.label] = rows
            if progress:
                progress(job.column.label)
    for c in columns:  # measured after the pool, one at a time, so no worker competes for a core
        master_us, slave_us = us_per_step(COLUMNS[c].controller, ticks=1000, repeats=3, params=COLUMNS[c].params)
        for r in results[c]:
            r["us_per_step"] = master_us + slave_us
    return [r for c in columns for r in results[c]]


# --------------------------------------------------------------------------- sweep


@dataclass(frozen=True)
class SweepJob:
    controller: str  # a column of the comparison (`COLUMNS`): a scheme, or a scheme with other parameters
    delays_s: tuple[float, ...]
    stiffness_nm_per_rad: tuple[float, ...]
    duration_s: float
    period_s: float
    frequency_hz: float = 1.0  # of the thesis's sine operator
    operator: str = TORQUE  # or HAND: the hand impedance (its amplitude then scales the probes only)


def run_sweep_job(job: SweepJob) -> list[dict[str, Any]]:
    """Every (delay, stiffness) pair of one controller as one batch, with its verdict probes."""
    pairs = [(d, k) for d in job.delays_s for k in job.stiffness_nm_per_rad]
    column = COLUMNS[job.controller]
    a = default_amplitude(column.controller)
    setup = Setup(
        column.controller,
        len(pairs),
        column.params,
        env=EnvParams(np.array([k for _, k in pairs])),
        human=HumanParams(
            kind="hand" if job.operator == HAND else "sine", amplitude_nm=a, frequency_hz=job.frequency_hz
        ),
        sim=SimParams(period_s=job.period_s, duration_s=job.duration_s, delay_s=np.array([d for d, _ in pairs])),
    )
    probed = with_probes(setup)
    with np.errstate(all="ignore"):
        results = evaluate(probed, simulate(probed))
    return [
        {
            "controller": job.controller,
            "delay_s": d,
            "stiffness_nm_per_rad": k,
            "frequency_hz": job.frequency_hz,
            "operator": job.operator,
            "verdict": r.verdict.value,
            "stable": r.stable,
            "decay_ratio": r.decay_ratio,
            "forced_bounded": r.forced_bounded,
            "position_rel": r.position_rel,
            "force_rel": r.force_rel,
            "envelope_growth": r.envelope_growth,
            "max_abs_q_rad": r.max_abs_q_rad,
            "contact_s": r.contact_s,
        }
        for (d, k), r in zip(pairs, results, strict=True)
    ]


def frequency_map_jobs(
    controller: str, delays: np.ndarray, frequencies_hz: np.ndarray, duration_s: float, period_s: float
) -> list[SweepJob]:
    """Free space over delay x operator frequency, one batch per frequency."""
    return [
        SweepJob(controller, tuple(map(float, delays)), (0.0,), duration_s, period_s, float(f)) for f in frequencies_hz
    ]


def sweep_jobs(
    controllers: Iterable[str],
    delays: np.ndarray,
    stiffness: np.ndarray,
    duration_s: float,
    period_s: float,
    chunk: int,
    operator: str = TORQUE,
) -> list[SweepJob]:
    """Split each controller's grid into batches of about `chunk` scenarios (by delay rows)."""
    rows_per = max(1, chunk // len(stiffness))
    ks = tuple(map(float, stiffness))
    jobs = []
    for c in controllers:
        for i in range(0, len(delays), rows_per):
            rows = tuple(map(float, delays[i : i + rows_per]))
            jobs.append(SweepJob(c, rows, ks, duration_s, period_s, operator=operator))
    return jobs


def run_sweep(
    jobs: list[SweepJob], workers: int = 2, progress: Callable[[int], None] | None = None
) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for rows in pool.map(run_sweep_job, jobs):
            out.extend(rows)
            if progress:
                progress(len(rows))
    return out


def timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    result = fn()
    return result, time.perf_counter() - t0
