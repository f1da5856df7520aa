"""The fixed-period loop of a node: per tick, `common.tick` between the inbox and the publisher.

Each tick k, due at the agreed start + k * period (the slave half a period
later): take the newest delivered message (or the prior), `tick.control`,
let the safety layer (`common.safety`) choose and limit the actuation,
stamp and publish the outgoing message, queue the records, `tick.advance`.
A tick the timer skipped moves the plant on under the held actuation
(`tick.hold`).  The controller's time is the scenario time k * period;
message stamps and log times are wall-clock (`time.time_ns`, corrected to the
relay's clock by the node, `runtime.clock`), the clock the relay holds messages by.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from channel.loop import IntRing, LoopTimer, percentile
from common import safety, tick
from common.controllers.base import Actuation
from common.safety import SafetyParams, SafetyState
from runtime.control import Control
from runtime.inbox import Inbox
from runtime.recorder import RecorderThread
from runtime.sender import SenderThread

PROGRESS_EVERY_S = 1.0
# What a safety transition's stderr line says, by the mode entered (`teleop up` shows and counts these).
SAFETY_EVENTS = {"safe": "link down: safe state", "run": "link up again: run", "estop": "e-stop"}
SLAVE_PHASE = 0.5  # of a period: the slave loop's offset from the master's
WORK_HISTORY = 60_000  # tick work times kept for the summary's percentiles (the last minute at 1 kHz)
PART_EVERY = 7  # ticks between two samples of a tick's parts: a prime, so no power-of-two or decimal cadence aliases


@dataclass(frozen=True)
class SafetyTransition:
    """A change of safety mode: at which tick and wall time, from and to, the last fresh message (ns)."""

    tick: int
    t_ns: int
    from_mode: str
    to_mode: str
    last_rx_ns: int | None

    def to_dict(self) -> dict[str, Any]:
        return {"tick": self.tick, "t_ns": self.t_ns, "from": self.from_mode, "to": self.to_mode,
                "last_rx_ns": self.last_rx_ns}  # fmt: skip


@dataclass(frozen=True)
class TickParts:
    """Median µs of each part of a tick, over every `PART_EVERY`-th tick, in the loop's order: the measurement
    and controller half (`tick.control`), the safety layer, the state record's fields (`message`), the plant
    step (`tick.advance`), the queue put (message and record to the sender, which encodes and records); and
    the whole of those same ticks."""

    control_us: float
    safety_us: float
    message_us: float
    advance_us: float
    queues_us: float
    whole_us: float


class PartTimes:
    """The last `capacity` sampled ticks' part durations (ns), for the summary's `TickParts`."""

    def __init__(self, capacity: int) -> None:
        self._rings = tuple(IntRing(capacity) for _ in range(6))

    def add(
        self, start_ns: int, control_ns: int, safety_ns: int, message_ns: int, advance_ns: int, end_ns: int
    ) -> None:
        """The tick's start and the end of each of its five parts (clock stamps, ns)."""
        control, safety, message, advance, queues, whole = self._rings
        control.append(control_ns - start_ns)
        safety.append(safety_ns - control_ns)
        message.append(message_ns - safety_ns)
        advance.append(advance_ns - message_ns)
        queues.append(end_ns - advance_ns)
        whole.append(end_ns - start_ns)

    def medians(self) -> TickParts:
        return TickParts(*(percentile(ring.sorted(), 50) / 1e3 for ring in self._rings))


@dataclass(frozen=True)
class LoopFigures:
    """What the loop reports: its ticks and deadlines, periods, tick work, and the safety modes."""

    role: str
    ticks: int
    scheduled_ticks: int
    missed_deadlines: int
    late: int
    skipped: int
    sent: int
    period_p50_ms: float
    period_p99_ms: float
    period_max_ms: float
    lateness_p99_ms: float
    tick_work_us_p50: float
    tick_work_us_p99: float
    tick_cpu_us_p50: float  # the loop thread's CPU time within each tick's wall span: what it computed, not waited
    tick_parts_us_p50: TickParts
    stopped_by_signal: bool
    safety_transitions: tuple[SafetyTransition, ...]
    final_mode: str
    watchdog_s: float
    first_tick: int  # the first tick the loop ran (0: on time; before it the arm sat at rest; -1: none ran)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["safety_transitions"] = [t.to_dict() for t in self.safety_transitions]
        return out


@dataclass(frozen=True)
class LoopEnd:
    """What the loop kept, for its figures: sorting a run's timings takes milliseconds, so it waits
    (`figures`) until the messages still due, one delay's worth after the last tick, have arrived."""

    role: str
    scheduled_ticks: int
    sent: int
    stop_tick: int
    stopped_by_signal: bool
    first_tick: int
    timer: LoopTimer
    step_ns: IntRing
    cpu_ns: IntRing
    parts: PartTimes
    safety_transitions: tuple[SafetyTransition, ...]
    final_mode: str
    watchdog_s: float

    def figures(self) -> LoopFigures:
        st = self.timer.stats(end_tick=self.stop_tick)  # the wait that ended the run may have skipped past its end
        work = self.step_ns.sorted()
        return LoopFigures(
            role=self.role,
            ticks=self.sent,
            scheduled_ticks=self.scheduled_ticks,
            missed_deadlines=st.missed,
            late=st.late,
            skipped=st.skipped,
            sent=self.sent,
            period_p50_ms=st.period_p50_s * 1e3,
            period_p99_ms=st.period_p99_s * 1e3,
            period_max_ms=st.period_max_s * 1e3,
            lateness_p99_ms=st.lateness_p99_s * 1e3,
            tick_work_us_p50=percentile(work, 50) / 1e3,
            tick_work_us_p99=percentile(work, 99) / 1e3,
            tick_cpu_us_p50=percentile(self.cpu_ns.sorted(), 50) / 1e3,
            tick_parts_us_p50=self.parts.medians(),
            stopped_by_signal=self.stopped_by_signal,
            safety_transitions=self.safety_transitions,
            final_mode=self.final_mode,
            watchdog_s=self.watchdog_s,
            first_tick=self.first_tick,
        )


class SafetyWatch:
    """The safety layer of one node over a run: the mode, its transitions, and the loop's own stalls.

    The controller has stepped with the newest message as always; `apply` moves
    the mode on (link alive = an accepted message within the watchdog timeout,
    local receive time), and returns the actuation of the mode (run: the
    controller's; safe/estop: the side's safe state), always limited.  The
    watchdog runs from the agreed start: until the first message arrives,
    `first_due_ns` (the start plus the one-way delay, when the peer's tick 0
    is due) stands in for it, so a link that never comes up is down one
    timeout after that.  A transition is printed on stderr and
    recorded as metadata ``safety_<n>``.
    """

    def __init__(self, role: str, params: SafetyParams, recorder: RecorderThread, first_due_ns: int) -> None:
        self.role = role
        self.params = params
        self.first_due_ns = first_due_ns
        self.state = SafetyState()
        self.transitions: list[SafetyTransition] = []
        self._recorder = recorder
        self._previous_ns = 0  # the previous tick's wall time
        self._awake_since_ns = 0  # since when the loop has run without a stall of its own

    def apply(self, k: int, now_ns: int, last_rx_ns: int | None, estop: bool, out: tick.TickOutput) -> Actuation:
        if now_ns - self._previous_ns > self.params.stall_s * 1e9:
            self._awake_since_ns = now_ns
        self._previous_ns = now_ns
        ps = out.state.plant
        last_s = (self.first_due_ns if last_rx_ns is None else last_rx_ns) / 1e9  # silence from the start
        awake_s = (now_ns - self._awake_since_ns) / 1e9
        new = safety.step(
            self.state, now_ns / 1e9, last_s, estop, ps.q_rad, out.actuation.torque_nm, self.params, awake_s
        )
        if new.mode != self.state.mode:
            self._transition(SafetyTransition(k, now_ns, self.state.mode, new.mode, last_rx_ns))
        self.state = new
        return safety.actuation(self.role, new, now_ns / 1e9, ps.q_rad, ps.dq_rad_s, out.actuation, self.params)

    def _transition(self, event: SafetyTransition) -> None:
        self.transitions.append(event)
        record = {key: str(v) for key, v in event.to_dict().items()}
        self._recorder.metadata(f"safety_{len(self.transitions)}", record)
        what = SAFETY_EVENTS[event.to_mode]
        last = event.last_rx_ns
        if last is None:
            after = f"no message {(event.t_ns - self.first_due_ns) / 1e6:.1f} ms after the first was due"
        else:
            after = f"{(event.t_ns - last) / 1e6:.1f} ms after the last fresh message"
        print(f"{self.role}: {what} at tick {event.tick} ({after})", file=sys.stderr, flush=True)


def say_progress(line: str) -> bool:
    """Print a progress line; False once stdout is gone (a reader that quit must not stop the loop)."""
    try:
        print(line, flush=True)
    except (BrokenPipeError, OSError):
        with contextlib.suppress(OSError):
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - for the rest of the process
        return False
    return True


def next_tick(timer: LoopTimer, idle: threading.Event, control: Control, n: int, master: bool) -> tuple[int, int]:
    """Sleep to the next tick, `idle` set meanwhile (the recorder writes then); the tick and the tick the run
    stops at (`n`, or for the slave the master's stop tick once heard)."""
    idle.set()
    k = timer.wait_next()
    idle.clear()
    return k, n if master or control.stop_tick is None else min(n, control.stop_tick)


def run_loop(
    side: tick.Side,
    duration_s: float,
    start_ns: int,
    stop: threading.Event,
    inbox: Inbox,
    sender: SenderThread,
    control: Control,
    recorder: RecorderThread,
    *,
    spin_s: float,
    watchdog: SafetyParams,
    progress: bool,
    link_delay_s: float = 0.0,
    clock_ns: Callable[[], int] = time.time_ns,
) -> LoopEnd:
    """The fixed-period loop from the agreed wall-clock start `start_ns`; what it kept, for its figures.  The peer's
    first message is due `link_delay_s` (the one-way delay) after the start: the watchdog counts from then.
    `clock_ns`: the wall clock of the start and the stamps (the relay's, `runtime.clock.NodeClock.now_ns`)."""
    dt = side.period_s
    n = int(round(duration_s / dt))
    master = side.role == "master"
    # The slave ticks half a period after the master, so that the two loops (and the relay's
    # releases, which follow the senders' stamps) do not all wake at the same instant.
    phase_ns = 0 if master else round(dt * 1e9 * SLAVE_PHASE)
    timer = LoopTimer(dt, start_ns=time.monotonic_ns() + (start_ns - clock_ns()) + phase_ns, spin_s=spin_s)
    guard = SafetyWatch(side.role, watchdog, recorder, start_ns + round(link_delay_s * 1e9))
    state = tick.initial(side, 1)
    applied: Actuation | None = None
    step_ns = IntRing(WORK_HISTORY)  # bounded: a long run must not grow the process
    cpu_ns = IntRing(WORK_HISTORY)
    parts = PartTimes(WORK_HISTORY // PART_EVERY)
    thread_ns = time.thread_time_ns
    now_ns = time.perf_counter_ns
    send = sender.send
    sent = 0
    previous = -1
    last_progress = time.monotonic()
    k = -1
    first = -1
    stop_tick = n
    idle = recorder.idle
    while not stop.is_set():
        k, stop_tick = next_tick(timer, idle, control, n, master)
        if k >= stop_tick:
            break
        if applied is not None:  # ticks the timer skipped: the plant moves on under the held actuation
            for j in range(previous + 1, k):
                state = tick.hold(side, state, applied, j * dt)
        missed = timer.late + timer.skipped
        first = k if first < 0 else first
        previous = k
        rx = inbox.newest()
        c0 = now_ns()
        u0 = thread_ns()  # inside the wall span, so a tick's CPU time never exceeds it
        out = tick.control(side, state, k, k * dt, rx)
        c1 = now_ns()
        stamp = clock_ns()
        applied = guard.apply(k, stamp, inbox.last_fresh_ns, control.estop.is_set(), out)
        c2 = now_ns()
        sent += 1
        record: dict[str, Any] = {"t_s": k * dt, **out.signals, **out.internals}
        record["mode"] = guard.state.code
        record["safe"] = int(guard.state.mode != "run")
        record["tau_applied"] = applied.torque_nm
        record["tick"] = k
        record["rx_seq"] = rx.seq
        record["missed"] = missed
        c3 = now_ns()
        state = tick.advance(side, out.state, applied)
        c4 = now_ns()
        # Queued last: the put wakes the sender's thread, which then wants the GIL; the loop goes back to
        # sleep right after, so it takes it then, not in the middle of the tick.  The sender encodes the
        # message with `stamp` (the wall-clock send stamp the relay holds it by) and records it and `record`.
        send(out.outgoing, stamp, record)
        cpu_ns.append(thread_ns() - u0)
        c5 = now_ns()
        step_ns.append(c5 - c0)
        if k % PART_EVERY == 0:
            parts.add(c0, c1, c2, c3, c4, c5)
        if master and progress and time.monotonic() - last_progress >= PROGRESS_EVERY_S:
            last_progress = time.monotonic()
            progress = say_progress(f"progress {k * dt:.1f} {n * dt:.1f} missed {missed}")
    idle.set()
    if master:
        at = min(n, k + 1) if stop.is_set() else n
        for _ in range(3):
            control.send("stop", at_tick=at)
    return LoopEnd(
        role=side.role,
        scheduled_ticks=n,
        sent=sent,
        stop_tick=stop_tick,
        stopped_by_signal=stop.is_set(),
        first_tick=first,
        timer=timer,
        step_ns=step_ns,
        cpu_ns=cpu_ns,
        parts=parts,
        safety_transitions=tuple(guard.transitions),
        final_mode=guard.state.mode,
        watchdog_s=watchdog.timeout_s,
    )
