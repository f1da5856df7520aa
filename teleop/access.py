"""How another terminal reaches a `teleop up` run: its session, relay endpoint and credentials.

`teleop up` writes ``<out>/connect.json`` before it starts the processes;
``teleop estop --run DIR`` and ``teleop view --run DIR`` read it, so that a
secured run (the default) is reached with its estop or observer config and
its control key without copying them from the console.  An option given on
the command line wins over the file.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

from common.errors import TeleopError
from common.topics import DEFAULT_SESSION

ACCESS_FILE = "connect.json"
Who = Literal["estop", "observer"]
OPTIONAL = ("estop_config", "observer_config", "control_key")


@dataclass(frozen=True)
class RunAccess:
    """A run's session, its relay's endpoint, and (secured) the estop and observer configs and the control key."""

    session: str
    endpoint: str
    estop_config: str | None = None
    observer_config: str | None = None
    control_key: str | None = None

    def write(self, out: Path) -> Path:
        path = out / ACCESS_FILE
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(asdict(self), indent=2) + "\n")
        return path

    @classmethod
    def read(cls, directory: str | Path) -> RunAccess:
        """The access file of a `teleop up` --out directory; TeleopError if it is missing or not one."""
        path = Path(directory) / ACCESS_FILE
        try:
            data = json.loads(path.read_text())
            optional = {k: None if data.get(k) is None else str(data[k]) for k in OPTIONAL}
            return cls(str(data["session"]), str(data["endpoint"]), **optional)
        except FileNotFoundError:
            raise TeleopError(f"{path} not found: is {directory} the --out of a teleop up run?") from None
        except (OSError, ValueError, TypeError, AttributeError, KeyError) as exc:
            raise TeleopError(f"{path} is not a teleop up access file: {exc}") from None


def add_run_args(parser: argparse.ArgumentParser, what: str) -> None:
    """--session and --run DIR (`apply_run` fills and defaults them) on a verb that reaches a live run;
    `what`: what the access file gives it besides the session and the relay."""
    parser.add_argument("--session", default=None, help=f"the run's session name (default: {DEFAULT_SESSION})")
    parser.add_argument(
        "--run", default=None, metavar="DIR",
        help=f"the --out of a teleop up run: its session, relay and {what} (options given win)",
    )  # fmt: skip


def apply_run(args: argparse.Namespace, who: Who) -> None:
    """Fill --session, --connect and --zenoh-config (the estop's also --key) from ``--run DIR``
    where the command line left them unset; the session defaults to DEFAULT_SESSION."""
    if args.run is not None:
        _fill(args, who, RunAccess.read(args.run))
    args.session = args.session or DEFAULT_SESSION


def _fill(args: argparse.Namespace, who: Who, access: RunAccess) -> None:
    if args.session is None:
        args.session = access.session
    if args.connect is None and args.listen is None:
        args.connect = [access.endpoint]
    config = access.estop_config if who == "estop" else access.observer_config
    if args.zenoh_config is None and config is not None:
        args.zenoh_config = config
    if who == "estop" and args.key is None:
        args.key = access.control_key
