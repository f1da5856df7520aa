"""One live node: its side of the run, and the sequence from start-up to summary (options: `runtime.node_options`).

A node builds its `Setup` (`runtime.config`), warms its tick up, prepares
the process, opens a Zenoh session (a client of the delay relay,
``tcp/127.0.0.1:7447`` by default), publishes its stream (``.../m2s/sent``
or ``.../s2m/sent``), keeps the newest message of its delivered stream
(`runtime.inbox`), handshakes (`runtime.control`), runs the loop
(`runtime.loop`), keeps receiving what the relay still holds, and prints a
one-line JSON summary (also recorded as the MCAP metadata "summary").
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from channel.announce import RELAY_KEY, RelayDelay, ask, read_key
from channel.realtime import CpuUsage, GcWatch, cpu_usage, deadline_reserved, prepare_process, settle_heap
from channel.relay import MAX_AGE_MARGIN_S
from channel.zenoh_config import DEFAULT_ENDPOINT, config_from_args, declare_publisher
from common import SCHEMA_VERSION, tick, topics
from common.codec import encode
from common.errors import TeleopError
from common.safety import SafetyParams
from common.simulator import Setup
from common.validation import Limits
from runtime import VERSION
from runtime.clock import synchronise
from runtime.config import setup_to_dict
from runtime.control import Control, handshake
from runtime.inbox import Inbox, InboxCounts
from runtime.loop import LoopFigures, run_loop
from runtime.node_options import check_loop_deadline_us, node_parser, setup_from_args
from runtime.recorder import RecorderThread, SentCopy
from runtime.sender import SenderThread

DRAIN_MARGIN_S = 0.3  # extra time a node keeps receiving after its loop, beyond the delay


@dataclass(frozen=True)
class NodeRole:
    """What differs between the master and the slave node: names, topics, and their side's tick."""

    name: str
    peer: str
    sent_topic: str
    delivered_topic: str
    state_topic: str
    side: Callable[[Setup, argparse.Namespace | None], tick.Side]  # None: the side to warm up with
    add_args: Callable[[argparse.ArgumentParser], None] | None = None  # the role's own options
    extra_summary: Callable[[tick.Side], dict[str, Any]] | None = None  # the role's own summary figures


@dataclass(frozen=True)
class RunSummary:
    """A node's run, for its one-line JSON summary (flat keys, as `to_dict` writes them)."""

    loop: LoopFigures
    gc: dict[str, Any]
    realtime: str
    loop_sched: str  # the loop thread's policy: "as the process", or its SCHED_DEADLINE reservation
    inbox: InboxCounts
    recorder_errors: int
    sender_errors: int
    estop_auth: str  # "hmac-sha256" with a control key (every control message), else "none"
    estop_rejected: dict[str, int]
    control_rejected: dict[str, int]  # "<name>/<reason>" -> count: hello, start, ack, go, stop refused, malformed
    cpu: CpuUsage

    def to_dict(self) -> dict[str, Any]:
        return {
            **self.loop.to_dict(),
            **self.gc,
            "realtime": self.realtime,
            "loop_sched": self.loop_sched,
            **dataclasses.asdict(self.inbox),
            "recorder_errors": self.recorder_errors,
            "sender_errors": self.sender_errors,
            "estop_auth": self.estop_auth,
            "estop_rejected": self.estop_rejected,
            "control_rejected": self.control_rejected,
            **dataclasses.asdict(self.cpu),
        }


@dataclass(frozen=True)
class ChannelDelay:
    """The one-way delay a node plans for: the relay's announced hold and the node's own ``--delay``."""

    relay: RelayDelay | None  # None without a relay (--no-relay)
    node_s: float | None  # --delay, when given

    @property
    def one_way_s(self) -> float:
        """The longest one-way delay to expect: the relay's longest hold, or the node's own if longer
        (a delay below Zenoh, such as `channel.tcp_delay_proxy`, is not the relay's to know)."""
        return max(self.relay.max_delay_s if self.relay else 0.0, self.node_s or 0.0)

    def disagreement(self) -> str | None:
        """Why the node's --delay and the relay's differ, or None when they agree (or one is missing)."""
        if self.relay is None or self.node_s is None or abs(self.node_s - self.relay.delay_s) < 1e-9:
            return None
        return (
            f"--delay {self.node_s:g} s but the relay holds {self.relay.delay_s:g} s; "
            f"the message-age limit and the drain cover {self.one_way_s:g} s"
        )

    def metadata(self) -> dict[str, str]:
        relay = self.relay
        return {
            "one_way_s": repr(self.one_way_s),
            "relay_delay_s": "" if relay is None else repr(relay.delay_s),
            "relay_max_delay_s": "" if relay is None else repr(relay.max_delay_s),
            "relay_profile": "" if relay is None else json.dumps(relay.profile),
            "node_delay_s": "" if self.node_s is None else repr(self.node_s),
        }


def peer_delivered_topic(sent_topic: str) -> str:
    """The stream the peer receives for one this node sends: m2s/sent -> m2s/delivered."""
    return {topics.M2S_SENT: topics.M2S_DELIVERED, topics.S2M_SENT: topics.S2M_DELIVERED}[sent_topic]


def open_session(
    args: argparse.Namespace, timeout_s: float = 10.0, stop: threading.Event | None = None
) -> zenoh.Session:
    """A Zenoh session; by default a client of the relay, retried while the relay is still starting
    (for `timeout_s`, or until `stop` is set)."""
    if args.listen is None and args.connect is None and args.zenoh_config is None:
        args.connect = [DEFAULT_ENDPOINT]
    if args.zenoh_mode is None and args.zenoh_config is None and args.listen is None:
        args.zenoh_mode = "client"  # a client of the relay: it fails to open when the relay is not there
    config = config_from_args(args)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError:
            if time.monotonic() > deadline or (stop is not None and stop.is_set()):
                raise
            time.sleep(0.1)


def warm_up(side: tick.Side, ticks: int = 50) -> None:
    """Run the tick for a few throwaway ticks (first calls import, allocate and fill caches)."""
    rx = tick.prior(side, 1)
    state = tick.initial(side, 1)
    with np.errstate(all="ignore"):
        for k in range(ticks):
            out = tick.control(side, state, k, k * side.period_s, rx)
            encode(dataclasses.replace(out.outgoing, t_send_s=0.0))  # type: ignore[type-var]
            state = tick.hold(side, tick.advance(side, out.state, out.actuation), out.actuation, k * side.period_s)


def run_node(role: NodeRole, argv: Sequence[str] | None = None) -> int:
    """Parse options, run one side for the duration, print a one-line JSON summary; the exit code."""
    name = role.name
    parser = node_parser(name)
    if role.add_args is not None:
        role.add_args(parser)
    args = parser.parse_args(argv)
    try:
        setup = setup_from_args(args)
        check_loop_deadline_us(args.loop_deadline_us, setup.sim.period_s)
        topics.zenoh_key(args.session, "x")
        control_key = read_key(args.control_key)
    except (TeleopError, ValueError) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    stop, realtime = prepare_process(name, args.nice, args.rt_priority)  # SIGTERM from here on: a clean stop
    warm_up(role.side(setup, None))
    try:
        side = role.side(setup, args)
    except (RuntimeError, ValueError) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "node": {
            "role": name,
            "version": VERSION,
            "schema_version": str(SCHEMA_VERSION),
            "session": args.session,
            "env": args.env,
            "controller": args.controller,
        },
    }
    recorder = RecorderThread(out / f"{name}.mcap", meta)
    session = None
    control = None
    sub = None
    pub = None
    state_pub = None
    summary: dict[str, Any] = {}
    try:
        try:
            session = open_session(args, args.connect_timeout, stop)
        except zenoh.ZError as exc:
            if stop.is_set():
                return 0
            print(f"{name}: cannot open the Zenoh session ({exc}); is the relay running?", file=sys.stderr)
            return 4
        relay = None if args.no_relay else ask(session, args.session, args.wait, stop, control_key)
        if relay is None and not args.no_relay:
            if stop.is_set():
                print(f"{name}: stopped before the run started", file=sys.stderr)
                return 0
            print(f"{name}: no relay answered on {RELAY_KEY} within {args.wait:g} s", file=sys.stderr)
            return 3
        injected_ns = round(args.clock_offset_s * 1e9)
        sync = synchronise(None if args.no_relay else session, args.session, name, injected_ns, control_key)
        recorder.metadata("clock", sync.metadata())
        now_ns = sync.clock.now_ns  # every stamp from here on: on the relay's clock
        delay = ChannelDelay(relay, args.delay)
        if (why := delay.disagreement()) is not None:
            print(f"{name}: {why}", file=sys.stderr)
        delay_s = delay.one_way_s
        setup = dataclasses.replace(setup, sim=dataclasses.replace(setup.sim, delay_s=delay_s))
        recorder.metadata("config", {"json": json.dumps(setup_to_dict(setup))})
        recorder.metadata("delay", delay.metadata())
        # A delivered message is one delay old: accept stamps up to the delay + MAX_AGE_MARGIN_S old.
        limits = Limits(max_age_s=delay_s + MAX_AGE_MARGIN_S)
        inbox = Inbox(tick.prior(side, 1), role.delivered_topic, recorder, limits, f"{name}/diagnostics", now_ns)
        # Through the relay a node publishes its "sent" stream; with --no-relay it publishes
        # straight onto the key the peer listens on (the peer's "delivered" stream).
        out_topic = peer_delivered_topic(role.sent_topic) if args.no_relay else role.sent_topic
        pub = declare_publisher(session, topics.zenoh_key(args.session, out_topic))
        sub = session.declare_subscriber(topics.zenoh_key(args.session, role.delivered_topic), inbox.on_sample)
        # The loop state for observers (teleop view): decimated, lowest priority, dropped rather than queued.
        state_pub = declare_publisher(
            session,
            topics.zenoh_key(args.session, role.state_topic),
            priority=zenoh.Priority.DATA_LOW,
            express=False,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        recorder.observe(state_pub.put)
        control = Control(session, args.session, name, role.peer, control_key, now_ns)
        # Before the handshake, not after: the master returns from it 20 ms before the start it proposed,
        # less than a full collection of a node's heap takes.
        settle_heap()  # start-up's objects leave the collector's view: a collection scans only the run's
        start_ns = handshake(control, stop, args.wait, args.start_lead)
        if start_ns is None:
            if stop.is_set():
                print(f"{name}: stopped before the run started", file=sys.stderr)
                return 0
            print(f"{name}: no {role.peer} seen within {args.wait:g} s", file=sys.stderr)
            return 3
        recorder.metadata("start", {"start_ns": str(start_ns)})
        sender = SenderThread(pub, recorder.idle, SentCopy(recorder, role.sent_topic, role.state_topic))
        gc_watch = GcWatch()
        with deadline_reserved(args.loop_deadline_us * 1e-6, side.period_s, name) as loop_sched:
            ended = run_loop(
                side,
                float(setup.sim.duration_s),
                start_ns,
                stop,
                inbox,
                sender,
                control,
                recorder,
                spin_s=args.spin,
                watchdog=SafetyParams(timeout_s=args.watchdog),
                progress=not args.quiet,
                link_delay_s=delay_s,
                clock_ns=now_ns,
            )
        gc_watch.close()
        sender.close()
        # keep receiving what the relay still holds, then say goodbye
        drain_until = time.monotonic() + delay_s + DRAIN_MARGIN_S
        while time.monotonic() < drain_until:
            time.sleep(0.02)
        summary = RunSummary(
            loop=ended.figures(),
            gc=gc_watch.summary(),
            realtime=realtime or f"SCHED_FIFO {args.rt_priority}",
            loop_sched=loop_sched,
            inbox=inbox.counts(),
            recorder_errors=recorder.errors,
            sender_errors=sender.errors,
            estop_auth="hmac-sha256" if control_key is not None else "none",
            estop_rejected=dict(control.estop_rejected),
            control_rejected=dict(control.rejected),
            cpu=cpu_usage(),
        ).to_dict()
        summary.update(sync.summary())
        if role.extra_summary is not None:
            summary.update(role.extra_summary(side))
        recorder.metadata("summary", {"json": json.dumps(summary)})
    finally:
        for thing in (sub, pub, state_pub):
            if thing is not None:
                thing.undeclare()
        if control is not None:
            control.close()
        if session is not None:
            session.close()
        recorder.close()
    print(json.dumps(summary), flush=True)
    return 0
