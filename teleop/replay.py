"""`teleop replay FILE.mcap`: republish a recorded run onto Zenoh with its recorded timing.

Plain replay: the messages of the chosen topics (default: the message streams
``m2s/sent``, ``m2s/delivered``, ``s2m/sent``, ``s2m/delivered`` the file
holds; loop-rate state records such as ``master/state`` only when named with
``--topics``) go out on ``teleop/<session>/<topic>`` in log-time order, each
at its recorded log time relative to the first one replayed, the gaps scaled
by ``1/--rate``.  Deadlines are absolute from the replay's start (sleep to
``--spin`` before the deadline, then spin on the monotonic clock), so
sleeping errors never accumulate.  ``--loop`` starts again after the last
message; Ctrl-C (or SIGTERM) stops at once and closes the session.

Bytes: each payload is the recorded one, except that with ``--restamp`` the
``t_send_s`` of a message is rewritten to the wall-clock time of its send
(``time.time_ns() / 1e9``), all other fields and their encoding untouched.
The delay relay holds a message until *its stamp* plus the delay; a stamp
recorded minutes ago is long past, so the relay would release it at once and
the replayed stream would reach the far side with no delay and in bursts.  A
fresh stamp makes the relay hold it the configured delay from the moment it
is replayed.  By default (neither ``--restamp`` nor ``--no-restamp``) the
``*/sent`` streams, the ones a relay takes, are restamped and the others
(``*/delivered``, which go straight to a node) keep their bytes exactly.

Re-drive (``--as-master``): a recorded master stream drives a live slave
through the relay (`teleop.replay_master`).  The records, their checks and
the restamping are `teleop.replay_records`'.

A ``relay.mcap`` holds both ends of each direction (``m2s/sent`` and
``m2s/delivered``): replayed whole into a session with a live relay, each
message would reach the far side twice; pick the ends with ``--topics``.

Exit codes: 0 done, 130 stopped by SIGINT (0 by SIGTERM), 2 a usage error,
3 no slave answered within ``--wait``, 4 no Zenoh session (relay not running).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import zenoh

from channel.announce import read_key
from channel.loop import DEFAULT_SPIN_S, sleep_then_spin
from channel.realtime import prepare_process
from channel.zenoh_config import DEFAULT_ENDPOINT, add_zenoh_args, declare_publisher
from common import topics
from common.errors import TeleopError
from runtime.control import Control
from runtime.node import open_session
from teleop import replay_master
from teleop.files import checked_mcap
from teleop.replay_records import STAMP_TOPICS, load, replay_end_ns, restamp, stream_topics, valid_records

DEFAULT_LEAD_S = 0.3  # plain replay: wait this long after the session opens (subscriptions propagate)
PROGRESS_EVERY_S = 0.25
COARSE_SLEEP_MAX_S = 0.05  # a sleep is cut into pieces of at most this: a signal is seen within it


class Clock:
    """Absolute deadlines on the monotonic clock: sleep in short pieces, then spin."""

    def __init__(self, stop: threading.Event, spin_s: float) -> None:
        self.stop = stop
        self.spin_ns = round(spin_s * 1e9)

    def wait_until(self, deadline_ns: int) -> bool:
        """Return at `deadline_ns` (monotonic), True; or False as soon as the stop is set."""
        now = sleep_then_spin(deadline_ns, self.spin_ns, max_sleep_s=COARSE_SLEEP_MAX_S, abort=self.stop.is_set)
        return now is not None


class Progress:
    """A progress line on stderr: position / total seconds of recorded time, messages sent."""

    def __init__(self, total_s: float, enabled: bool) -> None:
        self.total_s, self.enabled = total_s, enabled
        self._last = 0.0
        self._shown = False

    def show(self, position_s: float, sent: int, passes: int, force: bool = False) -> None:
        now = time.monotonic()
        if not self.enabled or (not force and now - self._last < PROGRESS_EVERY_S):
            return
        self._last = now
        loop = f", pass {passes}" if passes > 1 else ""
        sys.stderr.write(f"\rteleop replay: {position_s:7.2f} / {self.total_s:.2f} s, {sent} messages sent{loop}   ")
        sys.stderr.flush()
        self._shown = True

    def end(self) -> None:
        if self._shown:
            sys.stderr.write("\n")
            sys.stderr.flush()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="teleop replay",
        description="Republish the messages of an MCAP file onto Zenoh with their recorded timing; with "
        "--as-master, drive a live slave node (through the relay) with a recorded master stream. "
        f"Without --listen, --connect or --zenoh-config it connects to {DEFAULT_ENDPOINT} as a client.",
    )
    p.add_argument("file", help="the MCAP file (e.g. runs/up/master.mcap)")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor: recorded gaps are divided by it (default 1)")
    p.add_argument("--loop", action="store_true", help="start again after the last message (plain replay only)")
    p.add_argument(
        "--start-offset", type=float, default=0.0, metavar="S", help="skip the first S seconds of recorded time"
    )
    p.add_argument(
        "--until", type=float, default=None, metavar="S", help="stop before S seconds of recorded time (from the start)"
    )
    p.add_argument(
        "--duration",
        "--playback-duration",
        type=float,
        default=None,
        metavar="S",
        help="replay S seconds of recorded time (after --start-offset), as ros2 bag play --playback-duration",
    )
    p.add_argument(
        "--topics",
        nargs="+",
        default=None,
        metavar="T",
        help="topics to replay, e.g. m2s/sent master/state (default: the message streams in the file)",
    )
    p.add_argument(
        "--session", default=None, help="session name: keys teleop/<session>/<topic> (default: the recorded one)"
    )
    p.add_argument(
        "--restamp",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="rewrite t_send_s to the send time (default: on for */sent streams, which a relay holds by their "
        "stamp; off for the others; always on with --as-master)",
    )
    replay_master.add_options(p)
    p.add_argument(
        "--connect-timeout", type=float, default=10.0, help="give up when the relay cannot be reached in this many s"
    )
    p.add_argument(
        "--lead", type=float, default=DEFAULT_LEAD_S, help="plain replay: pause after opening the session (s)"
    )
    p.add_argument(
        "--spin", type=float, default=DEFAULT_SPIN_S, help=f"spin this long before each send (s; {DEFAULT_SPIN_S:g})"
    )
    p.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority of the sending thread (0 = off)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    add_zenoh_args(p)
    return p


def _check(args: argparse.Namespace) -> tuple[list[str], dict[str, dict[str, str]]]:
    """Validate the options against the file: the topics to replay and the file's metadata."""
    path = Path(args.file)
    if not path.is_file():
        raise TeleopError(f"no such file: {path}")
    if not args.rate > 0 or args.rate == float("inf"):
        raise TeleopError(f"--rate must be a positive finite number, got {args.rate}")
    if args.start_offset < 0:
        raise TeleopError(f"--start-offset must be >= 0, got {args.start_offset}")
    for name in ("until", "duration"):
        value = getattr(args, name)
        if value is not None and not (value > 0 and value != float("inf")):
            raise TeleopError(f"--{name} must be a positive finite number of seconds, got {value}")
    summary = checked_mcap(path)
    held = {t for t, v in summary["topics"].items() if v["count"] > 0}
    if args.as_master:
        wanted = replay_master.checked_topics(args)
    else:
        wanted = list(args.topics) if args.topics else stream_topics(path)
    missing = [t for t in wanted if t not in held]
    if missing or not wanted:
        raise TeleopError(f"{path} holds no messages on {', '.join(missing) or 'any message stream'}")
    meta: dict[str, dict[str, str]] = summary["metadata"]
    if args.session is None:
        args.session = meta.get("node", {}).get("session") or meta.get("relay", {}).get("session") or "run"
    try:
        topics.zenoh_key(args.session, "x")
    except ValueError as exc:
        raise TeleopError(str(exc)) from exc
    return wanted, meta


def run(args: argparse.Namespace) -> int:
    """Replay per the parsed options; the exit code (0 done, 130 stopped by a signal, 3 no slave, 4 no session)."""
    wanted, meta = _check(args)
    control_key = read_key(args.control_key)
    records, skipped = valid_records(load(args.file, wanted))
    if skipped:
        print(f"teleop replay: skipping {skipped} recorded payloads that are not valid messages", file=sys.stderr)
    if not records:
        raise TeleopError(f"{args.file} holds no valid message on {', '.join(wanted)}")
    offset_ns = round(args.start_offset * 1e9)
    first_ns = records[0].log_time_ns
    if args.as_master:
        # offsets from tick 0 of the recorded run: the phase of each message to the start is kept
        first_ns = min(replay_master.recorded_start_ns(meta) or first_ns, first_ns)
    end_ns = replay_end_ns(args.start_offset, args.until, args.duration)
    records = [r for r in records if offset_ns <= r.log_time_ns - first_ns < end_ns]
    if not records:
        raise TeleopError(f"nothing to replay between --start-offset {args.start_offset:g} s and the end asked for")
    base_ns = first_ns + offset_ns
    offsets = [round((r.log_time_ns - base_ns) / args.rate) for r in records]  # wall ns from the replay's start
    stamp = [
        (args.as_master or args.restamp is True or (args.restamp is None and r.topic.endswith("/sent")))
        and r.topic in STAMP_TOPICS
        for r in records
    ]
    total_s = (records[-1].log_time_ns - first_ns) / 1e9

    stop, realtime = prepare_process("teleop replay", 0, args.rt_priority)  # before Zenoh's threads exist
    interrupted = stop.signals
    if realtime and args.rt_priority > 0:
        print(f"teleop replay: {realtime}; running as is", file=sys.stderr)
    try:
        session = open_session(args, args.connect_timeout, stop)
    except zenoh.ZError as exc:
        if stop.is_set():
            return 130 if signal.SIGINT in interrupted else 0
        print(f"teleop replay: cannot open the Zenoh session ({exc}); is the relay running?", file=sys.stderr)
        return 4
    pubs: dict[str, zenoh.Publisher] = {}
    control: Control | None = None
    progress = Progress(total_s, not args.quiet)
    sent = passes = 0
    position_s = args.start_offset
    start_ns: int | None = None
    try:
        for t in wanted:
            pubs[t] = declare_publisher(session, topics.zenoh_key(args.session, t))
        keyed = [pubs[r.topic] for r in records]
        clock = Clock(stop, args.spin)
        if args.as_master:
            control = replay_master.open_control(session, args.session, control_key)
            start_ns = replay_master.agree_start(control, stop, args.wait, args.start_lead)
            if start_ns is None:
                if stop.is_set():
                    return 130 if signal.SIGINT in interrupted else 0
                return 3
            t0 = time.monotonic_ns() + (start_ns - time.time_ns())
        else:
            clock.wait_until(time.monotonic_ns() + round(args.lead * 1e9))
            t0 = time.monotonic_ns()
        while not stop.is_set():
            passes += 1
            for i, r in enumerate(records):
                if not clock.wait_until(t0 + offsets[i]):
                    break
                payload = restamp(r.payload, time.time_ns() / 1e9) if stamp[i] else r.payload
                keyed[i].put(payload)
                sent += 1
                position_s = args.start_offset + offsets[i] * args.rate / 1e9
                progress.show(position_s, sent, passes)
            if not args.loop or stop.is_set():
                break
            # the next pass: one recorded gap after the last message, then the same schedule
            t0 = time.monotonic_ns() + (offsets[1] - offsets[0] if len(offsets) > 1 else 0) - offsets[0]
        progress.show(position_s, sent, passes, force=True)
        if control is not None and start_ns is not None:
            replay_master.send_stop(control, start_ns, meta)
    finally:
        progress.end()
        if control is not None:
            control.close()
        for pub in pubs.values():
            pub.undeclare()
        session.close()
    how = "stopped" if stop.is_set() else "done"
    print(json.dumps({"replay": how, "sent": sent, "passes": passes, "session": args.session}), flush=True)
    return 130 if signal.SIGINT in interrupted else 0


def main(argv: Sequence[str] | None = None) -> int:
    """`teleop replay ...`; user mistakes print one line and exit 2."""
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except TeleopError as exc:
        print(f"teleop replay: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
