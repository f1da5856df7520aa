"""`teleop` command: simulate, compare, sweep, inspect logs.

Every subcommand returns an exit code; user mistakes print one clear line
(no traceback) and exit 2.  The verbs' options and handlers are in
`teleop.experiment_cli` (in-process runs), `teleop.bag_cli` (MCAP files) and
`teleop.live_cli` (live runs); the process verbs (master, slave, relay,
replay, view) are handed their own command lines.  This module wires them.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from typing import Any

from common.errors import TeleopError


def _delegate(command: str, argv: list[str]) -> int:
    """`teleop master|slave|relay|replay ...`: the process's own command line, unchanged."""
    if command in ("master", "slave", "relay"):
        from channel.realtime import exit_on_signal

        exit_on_signal()  # a signal during the process's imports and start-up: exit 0, no traceback
    if command == "master":
        from master_node.node import main as run
    elif command == "slave":
        from slave_node.node import main as run
    elif command == "replay":
        from teleop.replay import main as run
    elif command == "view":
        from teleop.view import main as run
    else:
        from runtime.relay_node import main as run
    return int(run(argv))


DELEGATED = ("master", "slave", "relay", "replay", "view")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teleop", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    from teleop import bag_cli, estop, experiment_cli, live_cli

    experiment_cli.add_parsers(sub)
    bag_cli.add_parsers(sub)
    estop.add_parser(sub)

    for name, text in (
        ("master", "run the master node (python -m master_node; see teleop master --help)"),
        ("slave", "run the slave node (python -m slave_node; see teleop slave --help)"),
        ("relay", "run the delay relay (python -m channel.relay, plus --out DIR to record relay.mcap)"),
        ("replay", "republish an MCAP file onto Zenoh with its timing; --as-master re-drives a live slave"),
        ("view", "a live run in Foxglove: observe a session, serve it on ws://127.0.0.1:8765 (foxglove.sdk.v1)"),
    ):
        d = sub.add_parser(name, help=text, add_help=False)
        d.add_argument("rest", nargs=argparse.REMAINDER)

    live_cli.add_parsers(sub)
    return p


POSITIVE = ("duration", "period", "max_delay", "min_stiffness", "max_stiffness", "rate")  # > 0 where given
AT_LEAST_ONE = ("workers", "delays", "stiffnesses", "chunk", "repeat")


def check_numbers(args: argparse.Namespace) -> None:
    """Every number option finite, and the few with a range in it (TeleopError, one line)."""
    for name, value in vars(args).items():
        option = "--" + name.replace("_", "-")
        if isinstance(value, float) and not math.isfinite(value):
            raise TeleopError(f"{option} must be a finite number, got {value}")
        if name in POSITIVE and isinstance(value, int | float) and not value > 0:
            raise TeleopError(f"{option} must be > 0, got {value:g}")
        if name in AT_LEAST_ONE and isinstance(value, int) and value < 1:
            raise TeleopError(f"{option} must be >= 1, got {value}")
    if isinstance(getattr(args, "delay", None), float) and args.delay < 0:
        raise TeleopError(f"--delay must be >= 0 s, got {args.delay:g}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "estop":  # its own parser: no other verb's imports (on a busy machine they take seconds)
        from channel.realtime import urgent

        urgent("teleop estop")
        from teleop.estop import add_arguments

        return run(add_arguments(argparse.ArgumentParser(prog="teleop estop")).parse_args(argv[1:]))
    if argv and argv[0] in DELEGATED:
        return _delegate(argv[0], argv[1:])
    return run(build_parser().parse_args(argv))


def run(args: argparse.Namespace) -> int:
    """A parsed verb's handler, with the one-line answers to user mistakes (exit 2) and to a closed stdout."""
    try:
        check_numbers(args)
        code: Any = args.func(args)
        sys.stdout.flush()
    except TeleopError as exc:
        print(f"teleop {args.command}: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `teleop info ... | head`: the reader left
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        print(f"teleop {args.command}: stdout was closed before the output was written", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"teleop {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(code)


if __name__ == "__main__":
    sys.exit(main())
