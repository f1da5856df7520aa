"""The live-run verbs of the `teleop` command: up (the three processes, then the report) and report.

Each handler returns the exit code; user mistakes raise `TeleopError` (one line, exit 2).
"""

from __future__ import annotations

import argparse
import faulthandler
import json
import os
import signal
import sys
from pathlib import Path
from typing import Any

from channel.loop import DEFAULT_SPIN_S
from channel.realtime import LOOP_RT_PRIORITY
from common.errors import TeleopError
from common.params import CONTROLLERS, ENVIRONMENTS
from teleop.access import RunAccess


def _report(args: argparse.Namespace) -> int:
    from teleop.delivery import MASTER_FILE, SLAVE_FILE, one_way_delays_ms
    from teleop.files import checked_mcap
    from teleop.plots import plot_delays
    from teleop.report import report

    if not Path(args.dir).is_dir():
        raise TeleopError(f"no such directory: {args.dir}")
    for name in (MASTER_FILE, SLAVE_FILE):
        if not (Path(args.dir) / name).is_file():
            raise TeleopError(f"{Path(args.dir) / name} not found: is {args.dir} the --out of a live run?")
        checked_mcap(Path(args.dir) / name)
    row, text = report(args.dir)
    print(text)
    png = plot_delays(one_way_delays_ms(args.dir), Path(args.dir) / "delay.png")
    print(f"wrote {png} (one-way delay distribution of each direction)")
    if args.json:
        Path(args.json).write_text(json.dumps(row, indent=2, default=float))
    return 0


def _check_up(args: argparse.Namespace) -> None:
    """Everything `teleop up` can check before it starts a process: the scenario, the numbers, the port."""
    from channel.announce import read_key
    from channel.relay_cli import check_listen_free
    from common.clock import check_injected_s
    from runtime.config import build_setup, scenario_with_sets
    from runtime.node_options import check_loop_deadline_us

    scenario = scenario_with_sets(args.scenario, args.set)
    setup = build_setup(args.controller, args.env, args.delay, args.duration, args.amplitude, None, scenario)
    if args.spin is not None and args.spin < 0:
        raise TeleopError(f"--spin must be >= 0 s, got {args.spin:g}")
    try:
        check_loop_deadline_us(args.loop_deadline_us, setup.sim.period_s)
    except ValueError as exc:
        raise TeleopError(str(exc)) from None
    read_key(args.control_key)
    try:
        check_injected_s(args.clock_offset_s)
    except ValueError as exc:
        raise TeleopError(str(exc)) from None
    if args.port is not None:
        if not 0 < args.port < 65536:
            raise TeleopError(f"--port must be 1-65535, got {args.port}")
        try:
            check_listen_free(f"tcp/127.0.0.1:{args.port}")
        except ValueError as exc:
            raise TeleopError(f"--port {args.port}: {exc} (another run's relay?)") from None


SECURE_DIR = "secure"  # under --out: the credentials and configs of a secured `teleop up` (its default)


def secure_run(directory: Path, session: str, control_key: str | None) -> dict[str, Path]:
    """`channel.security.init` for one run: fresh passwords, the configs, and the e-stop key
    (the user's --control-key if given)."""
    from channel import security

    try:
        paths = security.init(directory, session, estop_key=control_key is None)
    except OSError as exc:
        raise TeleopError(f"cannot write the run's credentials in {directory}: {exc}") from None
    if control_key is not None:
        paths["estop_key"] = Path(control_key)
    return paths


def run_access(session: str, port: int, secured: dict[str, Path] | None, key: str | None) -> RunAccess:
    """What `--run DIR` reads: the session, the relay on loopback, and (secured) the estop and observer configs
    and the control key, as absolute paths."""
    absolute = None if key is None else str(Path(key).resolve())
    if secured is None:
        return RunAccess(session, f"tcp/127.0.0.1:{port}", control_key=absolute)
    return RunAccess(session, f"tcp/127.0.0.1:{port}", str(secured["estop"].resolve()),
                     str(secured["observer"].resolve()), absolute)  # fmt: skip


def _up(args: argparse.Namespace) -> int:
    from teleop.estop import from_console
    from teleop.report import report
    from teleop.up import events_line, free_port, up

    _check_up(args)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1`: every thread's stack on stderr
    out = Path(args.out)
    node_args = ["--controller", args.controller, "--env", args.env]
    if args.amplitude is not None:
        node_args += ["--amplitude", repr(args.amplitude)]
    if args.scenario:
        node_args += ["--scenario", args.scenario]
    for item in args.set or []:
        node_args += ["--set", item]
    if args.spin is not None:
        node_args += ["--spin", repr(args.spin)]
    if args.loop_deadline_us:
        node_args += ["--loop-deadline-us", repr(args.loop_deadline_us)]
    session = args.session or f"up{os.getpid()}"
    secured = None if args.insecure else secure_run(out / SECURE_DIR, session, args.control_key)
    key = args.control_key if secured is None else str(secured["estop_key"])
    if key is not None:
        node_args += ["--control-key", key]
    extra = {"relay": [] if key is None else ["--control-key", key],  # it signs its clock
             "master": [], "slave": ["--clock-offset-s", repr(args.clock_offset_s)]}  # fmt: skip
    if secured is not None:
        for role in extra:
            extra[role] += ["--zenoh-config", str(secured[role])]
    print(f"teleop up: relay, slave and master ({args.controller}, {args.env}, delay {args.delay:g} s, "
          f"{args.duration:g} s) in {out}, session {session}", flush=True)  # fmt: skip
    args.port = args.port or free_port()  # chosen here: the access file and the printed lines name it
    access = run_access(session, args.port, secured, key)
    access.write(out)
    if secured is not None:
        print(f"teleop up: secured (Zenoh usrpwd, the session's ACL, signed control); credentials in "
              f"{out / SECURE_DIR}", flush=True)  # fmt: skip
    here = "type e and Enter here, or " if from_console(out, sys.stdin) is not None else ""
    files = "" if secured is None else f" and the files in {out / SECURE_DIR}"
    print(f"teleop up: e-stop: {here}teleop estop --run {out}; live view: teleop view --run {out} (or --session "
          f"{session} --connect {access.endpoint}{files})", flush=True)  # fmt: skip
    viewer = None
    if args.view:
        from teleop.view import spawn_beside

        out.mkdir(parents=True, exist_ok=True)
        # below the nodes' priority: they always preempt it; ordinary work does not starve it
        view_rt = 1 if args.rt_priority > 1 else 0
        config = None if secured is None else secured["observer"]
        viewer = spawn_beside(session, f"tcp/127.0.0.1:{args.port}", args.view_port, out / "view.log", view_rt, config)
        print(f"teleop up: live view on ws://127.0.0.1:{args.view_port} (Foxglove, subprotocol foxglove.sdk.v1; "
              f"layout docs/foxglove-layout.json)", flush=True)  # fmt: skip
    try:
        result = up(
            node_args, out, args.delay, session, args.duration, args.port, not args.quiet, nice=args.nice,
            rt_priority=args.rt_priority, extra=extra,
        )  # fmt: skip
    finally:
        if viewer is not None:
            from teleop.view import stop_child

            stop_child(viewer)
    if result["interrupted"]:  # a second signal must not cost the report
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
    for role, summary in result["summaries"].items():
        if summary is not None:
            print(f"{role}: {json.dumps(summary)}")
    bad = {r: c for r, c in result["returncodes"].items() if c not in (0, None)}
    if result["interrupted"]:
        print("teleop up: interrupted; reporting what was recorded", file=sys.stderr)
    if bad:
        print(f"teleop up: exit codes {bad}; see {out}/*.log", file=sys.stderr)
    try:
        row, text = report(out)
    except TeleopError as exc:
        print(f"teleop up: no report: {exc}", file=sys.stderr)
        return 1
    print(text)
    print(events_line(result["safety_events"]))
    row["safety_events"] = result["safety_events"]
    (out / "report.json").write_text(json.dumps(row, indent=2, default=float))
    print(f"wrote {out / 'master.mcap'}, {out / 'slave.mcap'}, {out / 'relay.mcap'}, {out / 'report.json'}")
    return 1 if bad else (130 if result["interrupted"] else 0)


def add_parsers(sub: Any) -> None:
    """The up and report verbs' subparsers, on the `teleop` command's subparsers."""
    u = sub.add_parser("up", help="relay, slave and master as three processes on loopback, then the report")
    u.add_argument("--controller", choices=CONTROLLERS, default="aflc1")
    u.add_argument("--env", choices=ENVIRONMENTS, default="hard")
    u.add_argument("--duration", type=float, default=10.0, help="run length (s), default 10")
    u.add_argument("--delay", type=float, default=0.25, help="one-way delay (s), default 0.25")
    u.add_argument("--amplitude", type=float, default=None, help="operator torque amplitude (N m)")
    u.add_argument("--scenario", default=None, help="JSON file overriding parameter sets")
    u.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE", help="override one parameter")
    u.add_argument("--out", default="runs/up")
    u.add_argument("--session", default=None, help="Zenoh session name (default: up<pid>)")
    u.add_argument("--port", type=int, default=None, help="relay port on 127.0.0.1 (default: a free one)")
    u.add_argument("--nice", type=int, default=0, help="nice increment of the three processes (e.g. -10 as root)")
    u.add_argument(
        "--rt-priority", type=int, default=LOOP_RT_PRIORITY,
        help=f"SCHED_FIFO priority of the three processes (every thread) (default {LOOP_RT_PRIORITY} where "
        "permitted; 0 = off)",
    )  # fmt: skip
    u.add_argument(
        "--spin", type=float, default=None,
        help=f"each node spins this long before a deadline (s; default the nodes' {DEFAULT_SPIN_S:g}: sleep only)",
    )  # fmt: skip
    u.add_argument(
        "--loop-deadline-us", type=float, default=0.0,
        help="each node's loop thread at SCHED_DEADLINE with this much CPU (us) in every period (Linux, root); "
        "the other threads stay as --rt-priority puts them; default 0: off",
    )  # fmt: skip
    u.add_argument(
        "--control-key", default=None, metavar="FILE",
        help="both nodes sign every control message with this key and obey only signed ones (teleop estop --key)",
    )  # fmt: skip
    u.add_argument(
        "--insecure", action="store_true",
        help=f"no authentication and no ACL: any local Zenoh client may reach the control path (the nodes still "
        f"validate and count what they drop); default: the three processes authenticate (Zenoh usrpwd) under the "
        f"session's default-deny ACL and sign control messages, with fresh credentials in OUT/{SECURE_DIR}/",
    )  # fmt: skip
    u.add_argument(
        "--clock-offset-s", type=float, default=0.0,
        help="add this to the slave's clock (s): a second machine simulated; the relay's clock cancels it",
    )  # fmt: skip
    u.add_argument("--quiet", action="store_true", help="no progress line")
    u.add_argument("--view", action="store_true", help="also run `teleop view` (Foxglove live view) beside the run")
    u.add_argument("--view-port", type=int, default=8765, help="WebSocket port of --view (default 8765)")
    u.set_defaults(func=_up)

    r = sub.add_parser("report", help="metrics, loss and delay of a live run from its MCAP files")
    r.add_argument("dir", help="the --out directory of teleop up (master.mcap, slave.mcap)")
    r.add_argument("--json", default=None, help="also write the figures to this JSON file")
    r.set_defaults(func=_report)
