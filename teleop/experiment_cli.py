"""The in-process verbs of the `teleop` command: sim, compare, sweep, decompose, rates, adapt.

Each handler returns the exit code; user mistakes raise `TeleopError` (one line, exit 2).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import TeleopError
from common.params import CONTROLLERS, ENVIRONMENTS, HAND, OPERATORS, TORQUE


def _sim(args: argparse.Namespace) -> int:
    from common import metrics
    from common.evaluation import with_probes
    from common.simulator import simulate
    from runtime.config import build_setup, scenario_with_sets, setup_to_dict
    from teleop import experiments as ex
    from teleop import mcap_log, tables
    from teleop.cost import us_per_step
    from teleop.plots import plot_run

    scenario = scenario_with_sets(args.scenario, args.set)
    setup = build_setup(args.controller, args.env, args.delay, args.duration, args.amplitude, args.human_csv, scenario)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    probed = with_probes(setup)
    with np.errstate(all="ignore"):
        probed_trace = simulate(probed, record_messages=True)
    trace = probed_trace.column(0)
    master_us, slave_us = us_per_step(args.controller, ticks=1000, repeats=3)
    cell = ex.Cell(args.env, float(setup.sim.delay_s), float(setup.human.amplitude_nm), "sim")  # type: ignore[arg-type]
    row = ex.rows_of(args.controller, [cell], probed, probed_trace, master_us + slave_us)[0]
    config = setup_to_dict(setup)
    name = f"{args.controller}_{args.env}"
    mcap_path = out / f"{name}.mcap"
    mcap_log.write_trace(trace, mcap_path, {"config": {"json": json.dumps(config)}})
    png = plot_run(trace, f"{args.controller}, {args.env}, T = {row['delay_s']:g} s", out / f"{name}.png")
    summary = {"metrics": row, "us_per_step_master": master_us, "us_per_step_slave": slave_us, "config": config,
               "files": {"mcap": mcap_path.name, "plot": png.name}}  # fmt: skip
    env = setup.env
    stage_rows: list[dict[str, Any]] = []
    if env.schedule_times_s:  # the stiffness schedule's stretches, each with its figures and the adaptation over it
        ks = (float(np.asarray(env.stiffness_nm_per_rad)), *env.schedule_stiffness_nm_per_rad)
        stretches = metrics.stages(trace.signals, trace.delay_steps, trace.period_s, env.schedule_times_s, ks)
        stage_rows = tables.stage_rows(stretches, trace.slave, trace.t_s)
        summary["stages"] = stage_rows
    (out / f"{name}.json").write_text(json.dumps(summary, indent=2, default=float))
    print(tables.format_table([row]))
    if stage_rows:
        print(tables.format_stages(stage_rows))
    print(f"wrote {mcap_path}, {png}, {out / (name + '.json')}")
    return 0


def _known_columns(names: Iterable[str], columns: Mapping[str, object]) -> None:
    """Raise TeleopError (one line, exit 2) on a name that is no column of the comparison."""
    unknown = [c for c in names if c not in columns]
    if unknown:
        raise TeleopError(f"unknown column {unknown[0]!r}; choose from {', '.join(columns)}")


def _compare(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from common.grades import thresholds_markdown
    from teleop import experiments as ex
    from teleop import tables

    columns = tuple(args.controllers or ex.COLUMNS)
    _known_columns(columns, ex.COLUMNS)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tqdm(total=len(columns), desc="compare", unit="column", disable=args.quiet) as bar:
        rows, seconds = ex.timed(
            lambda: ex.run_compare(
                out,
                args.duration,
                args.period,
                args.delay,
                args.workers,
                not args.no_plots,
                columns,
                progress=lambda c: bar.update(1),
                operators=tuple(args.operators),
            )  # fmt: skip
        )
    grids = {TORQUE: ("", "thesis input"), HAND: ("The same cells with the hand operator", HAND)}
    shown = [(title, tables.summary_grid(rows, note)) for op, (title, note) in grids.items() if op in args.operators]
    table = tables.format_table(rows)
    tables.write_csv(rows, out / "compare.csv", ex.CSV_COLUMNS)
    md = f"# Table 5.1 by numbers\n\n{args.duration:g} s per run, message period {args.period * 1e3:g} ms.\n\n"
    for title, grid in shown:
        md += (f"## {title}\n\n" if title else "") + f"{grid}\n\n"
    md += f"## Numbers behind each grade\n\n{table}\n\n## Thresholds\n\n{thresholds_markdown()}\n"
    (out / "compare.md").write_text(md)
    for title, grid in shown:
        print(f"{title}:\n{grid}\n" if title else f"{grid}\n")
    print(table)
    print(
        f"\n{len(rows)} scenarios in {seconds:.1f} s; wrote {out / 'compare.csv'}, {out / 'compare.md'} and the plots"
    )
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from teleop import experiments as ex
    from teleop import tables
    from teleop.plots import plot_frequency_map, plot_sweep

    if args.frequency_map and args.operator != TORQUE:
        raise TeleopError("--frequency-map maps the torque source's frequency; it takes no --operator hand")
    controllers = args.controllers or list(CONTROLLERS)
    _known_columns(controllers, ex.COLUMNS)
    delays = np.linspace(0.0, args.max_delay, args.delays)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.frequency_map:
        freqs = np.linspace(args.min_frequency, args.max_frequency, args.frequencies)
        jobs = ex.frequency_map_jobs(controllers[0], delays, freqs, args.duration, args.period)
        with tqdm(total=len(jobs) * len(delays), desc="map", unit="scenario", disable=args.quiet) as bar:
            rows, seconds = ex.timed(lambda: ex.run_sweep(jobs, args.workers, progress=bar.update))
        tables.write_csv(rows, out / "frequency_map.csv", list(rows[0]))
        png = plot_frequency_map(rows, out / "frequency_map.png")
        verdicts = sorted({r["verdict"] for r in rows})
        print(
            f"{controllers[0]}: verdicts over the map {', '.join(verdicts)}; {len(rows)} scenarios in {seconds:.1f} s"
        )
        print(f"wrote {out / 'frequency_map.csv'} and {png}")
        return 0
    stiffness = np.logspace(np.log10(args.min_stiffness), np.log10(args.max_stiffness), args.stiffnesses)
    jobs = ex.sweep_jobs(controllers, delays, stiffness, args.duration, args.period, args.chunk, args.operator)
    total = len(controllers) * len(delays) * len(stiffness)
    with tqdm(total=total, desc="sweep", unit="scenario", disable=args.quiet) as bar:
        rows, seconds = ex.timed(lambda: ex.run_sweep(jobs, args.workers, progress=bar.update))
    tables.write_csv(rows, out / "sweep.csv", list(rows[0]))
    png = plot_sweep(rows, out / "sweep.png")
    for c in controllers:
        mine = [r for r in rows if r["controller"] == c]
        counts = {v: sum(r["verdict"] == v for r in mine) for v in ("stable", "marginal", "unstable")}
        print(
            f"{c:6s} " + ", ".join(f"{v} {n}" for v, n in counts.items()) + f" of {len(mine)} (delay, stiffness) pairs"
        )
    print(f"{total} scenarios of {args.duration:g} s in {seconds:.1f} s; wrote {out / 'sweep.csv'} and {png}")
    return 0


def _decompose(args: argparse.Namespace) -> int:
    from runtime.config import build_setup, scenario_with_sets
    from teleop.decompose import decompose

    scenario = scenario_with_sets(args.scenario, args.set)
    setup = build_setup(args.controller, args.env, args.delay, args.duration, None, None, scenario)
    try:
        parts, residual = decompose(setup)
    except ValueError as exc:
        raise TeleopError(str(exc)) from exc
    text = ", ".join(f"{name} {share:.1%}" for name, share in parts.items())
    print(f"{args.controller} {args.env}: share of sum(e_f^2): {text}; split residual rms {residual:.2e} N·m")
    return 0


def _rates(args: argparse.Namespace) -> int:
    from teleop import rates

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    periods = tuple(args.update_periods) if args.update_periods else rates.UPDATE_PERIODS_S
    rows = rates.run_rates(periods, args.duration, args.workers)
    rates.write(rows, out)
    print(rates.format_rates(rows))
    print(f"wrote {out / 'rates.csv'} and {out / 'rates.md'}")
    return 0


def _adapt(args: argparse.Namespace) -> int:
    from teleop import adapt
    from teleop.experiments import timed

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    controllers = tuple(args.controllers) if args.controllers else adapt.CONTROLLERS
    names = {c.name: c for c in adapt.CASES}
    unknown = [c for c in (args.cases or []) if c not in names]
    bad = [c for c in controllers if c not in adapt.CONTROLLERS]
    if unknown or bad:
        print(f"unknown {'case' if unknown else 'controller'} {(unknown or bad)[0]!r}", file=sys.stderr)
        return 2
    cases = tuple(names[c] for c in args.cases) if args.cases else adapt.CASES
    plot_dir = None if args.no_plots else str(out)
    rows, seconds = timed(lambda: adapt.run_adapt(controllers, cases, args.workers, plot_dir, args.duration))
    adapt.write(rows, out)
    print(adapt.format_adapt(rows))
    print(f"wrote {out / 'adapt.csv'} and {out / 'adapt.md'} in {seconds:.1f} s")
    return 0


def add_parsers(sub: Any) -> None:
    """The verbs' subparsers, on the `teleop` command's subparsers."""
    s = sub.add_parser("sim", help="one in-process run: MCAP, JSON summary and plot")
    s.add_argument("--controller", choices=CONTROLLERS, default="aflc1")
    s.add_argument("--env", choices=ENVIRONMENTS, default="hard")
    s.add_argument("--delay", type=float, default=None, help="one-way delay (s), default 0.25")
    s.add_argument("--duration", type=float, default=None, help="run length (s), default 20")
    s.add_argument("--amplitude", type=float, default=None, help="operator torque amplitude (N m)")
    s.add_argument("--human-csv", default=None, help="recorded operator torque: CSV time_s,torque_nm")
    s.add_argument("--scenario", default=None, help="JSON file overriding parameter sets")
    s.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE", help="override one parameter")
    s.add_argument("--out", default="runs/sim")
    s.set_defaults(func=_sim)

    c = sub.add_parser("compare", help="every cell of Table 5.1, graded by numbers")
    c.add_argument("--out", default="runs/compare")
    c.add_argument("--controllers", nargs="*", metavar="COLUMN", help="a subset of the columns (default: all)")
    c.add_argument(
        "--operators", nargs="+", choices=OPERATORS, default=list(OPERATORS),
        help="the thesis's torque source (4.1), the hand impedance, or both (default)",
    )  # fmt: skip
    c.add_argument("--duration", type=float, default=20.0)
    c.add_argument("--period", type=float, default=0.001)
    c.add_argument("--delay", type=float, default=0.25)
    c.add_argument("--workers", type=int, default=2)
    c.add_argument("--no-plots", action="store_true")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=_compare)

    w = sub.add_parser("sweep", help="stability map per controller over delay x stiffness")
    w.add_argument("--out", default="runs/sweep")
    w.add_argument("--controllers", nargs="*", metavar="COLUMN", help="schemes or compare columns (default: schemes)")
    w.add_argument("--max-delay", type=float, default=1.0)
    w.add_argument("--delays", type=int, default=10)
    w.add_argument("--min-stiffness", type=float, default=0.1)
    w.add_argument("--max-stiffness", type=float, default=100.0)
    w.add_argument("--stiffnesses", type=int, default=20)
    w.add_argument("--duration", type=float, default=20.0, help="run length (s); slow PD growth needs ~20 s")
    w.add_argument("--period", type=float, default=0.001)
    w.add_argument("--workers", type=int, default=2)
    w.add_argument("--chunk", type=int, default=100, help="scenarios per batch")
    w.add_argument(
        "--operator", choices=OPERATORS, default=TORQUE,
        help="the thesis's torque source (4.1) or the hand impedance (not with --frequency-map)",
    )  # fmt: skip
    w.add_argument("--quiet", action="store_true")
    w.add_argument(
        "--frequency-map", action="store_true", help="free space over delay x operator frequency (first controller)"
    )
    w.add_argument("--min-frequency", type=float, default=0.25)
    w.add_argument("--max-frequency", type=float, default=3.0)
    w.add_argument("--frequencies", type=int, default=23)
    w.set_defaults(func=_sweep)

    de = sub.add_parser("decompose", help="an AFLC run's force error split by term of the master torque")
    de.add_argument("--controller", choices=("aflc1", "aflc2"), default="aflc1")
    de.add_argument("--env", choices=ENVIRONMENTS, default="hard")
    de.add_argument("--delay", type=float, default=0.25)
    de.add_argument("--duration", type=float, default=20.0)
    de.add_argument("--scenario", default=None)
    de.add_argument("--set", action="append", help="SECTION.FIELD=VALUE, as for sim")
    de.set_defaults(func=_decompose)

    ra = sub.add_parser("rates", help="AFLC1 and AFLC2 over the adaptation rate: errors, fuzzy share, verdict")
    ra.add_argument("--out", default="runs/rates")
    ra.add_argument("--update-periods", type=float, nargs="*", default=None, help="h values (s); default a ladder")
    ra.add_argument("--duration", type=float, default=20.0)
    ra.add_argument("--workers", type=int, default=2)
    ra.set_defaults(func=_rates)

    ad = sub.add_parser("adapt", help="every scheme on plants it does not know: adaptation on and off, learning")
    ad.add_argument("--out", default="runs/adapt")
    ad.add_argument("--controllers", nargs="*", default=None)
    ad.add_argument("--cases", nargs="*", default=None, help="payload, coulomb, ... (default: all)")
    ad.add_argument("--no-plots", action="store_true", help="skip the learning-curve PNGs")
    ad.add_argument("--duration", type=float, default=20.0, help="s per run (the payload is picked up at 5 s)")
    ad.add_argument("--workers", type=int, default=2)
    ad.set_defaults(func=_adapt)
