"""`teleop estop`: the emergency stop of a live run, sent by a process that starts fast, or typed in `teleop up`'s
terminal (`from_console`), where no process has to start at all.

It publishes ``teleop/<session>/@node/control/estop`` a few times; both nodes
hold / zero torque until the run ends.  With a key (``--key FILE``, or the
run's own through ``--run DIR``) the message is signed (HMAC-SHA256,
`common.auth`) and the same signed message is repeated (one nonce).  This
module imports only what sending needs (no numpy, no controllers): a busy
machine gives a starting process little CPU, and the stop must not wait for
imports it does not use.
"""

from __future__ import annotations

import argparse
import json
import secrets
import sys
import threading
import time
from pathlib import Path
from typing import Any, TextIO

import zenoh

from channel.announce import read_key
from channel.zenoh_config import DEFAULT_ENDPOINT, add_zenoh_args, config_from_args
from common import SCHEMA_VERSION, auth, topics
from common.errors import TeleopError
from teleop.access import add_run_args, apply_run

HELP = "emergency stop of a live run: both nodes hold / zero torque until it ends"
CONSOLE_WORDS = ("e", "estop")  # a line of these, typed in `teleop up`'s terminal, sends the e-stop


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The estop verb's options, on its subparser or on its own parser (`teleop.cli.main`'s fast path)."""
    add_run_args(parser, "e-stop credentials and key")
    parser.add_argument("--repeat", type=int, default=5, help="publish this many times, 10 ms apart")
    parser.add_argument("--key", default=None, metavar="FILE", help="sign with this key (the nodes' --control-key)")
    add_zenoh_args(parser)
    parser.set_defaults(func=send, command="estop")
    return parser


def add_parser(sub: Any) -> None:
    """The estop verb's subparser, on the `teleop` command's subparsers."""
    add_arguments(sub.add_parser("estop", help=HELP))


def message(session: str, key: bytes | None) -> dict[str, Any]:
    """The e-stop message: schema version, role, session, wall stamp and a fresh nonce; signed when keyed."""
    fields = {"v": SCHEMA_VERSION, "role": "estop", "session": session, "t_ns": time.time_ns()}
    fields["nonce"] = secrets.token_hex(16)
    return fields if key is None else auth.sign(key, fields)


def send(args: argparse.Namespace) -> int:
    """Publish the e-stop ``--repeat`` times, 10 ms apart; an unreachable run is a TeleopError (one line)."""
    apply_run(args, "estop")
    if args.listen is None and args.connect is None and args.zenoh_config is None:
        args.connect = [DEFAULT_ENDPOINT]
    if args.zenoh_mode is None and args.zenoh_config is None and args.listen is None:
        args.zenoh_mode = "client"
    key = read_key(args.key, "--key")
    try:
        expr = topics.control_key(args.session, "estop")
        session = zenoh.open(config_from_args(args))
    except (ValueError, zenoh.ZError) as exc:
        raise TeleopError(f"cannot send the e-stop: {exc}") from exc
    payload = json.dumps(message(args.session, key)).encode()
    try:
        pub = session.declare_publisher(expr, encoding=zenoh.Encoding.APPLICATION_JSON)
        for _ in range(args.repeat):
            pub.put(payload)
            time.sleep(0.01)
        pub.undeclare()
    finally:
        session.close()
    print(f"e-stop sent on {expr} ({args.repeat} times, {'signed' if key is not None else 'unsigned'})")
    return 0


def from_console(run_dir: Path, stream: TextIO) -> threading.Thread | None:
    """While `teleop up` runs: a line ``e`` typed on its terminal (`stream`, its stdin) sends the run's e-stop
    as ``teleop estop --run run_dir`` would, from this already running process.  None when `stream` is not a
    terminal (a script's pipe or /dev/null is never read)."""
    if not stream.isatty():
        return None

    def watch() -> None:
        for line in stream:
            if line.strip().lower() not in CONSOLE_WORDS:
                print("teleop up: type e and Enter for the e-stop", file=sys.stderr, flush=True)
                continue
            try:
                send(add_arguments(argparse.ArgumentParser()).parse_args(["--run", str(run_dir)]))
            except TeleopError as exc:
                print(f"teleop up: e-stop not sent: {exc}", file=sys.stderr, flush=True)

    thread = threading.Thread(target=watch, name="console-estop", daemon=True)
    thread.start()
    return thread
