"""A lean AFLC node loop for `bench_lean.py` (a probe, not the nodes' loop): the side's compiled loops on
buffers kept over the run, floats between them, one dataclass per tick (the message).

``TELEOP_BENCH_LEAN`` adds back, in steps, what the nodes' tick has: ``1`` the lean loop alone; ``2`` with
the nodes' per-tick dataclasses built (of floats) and dropped (the measurement, the half's state, the
actuation, the side's state and tick output, the plant's state and the side's state again); ``3`` with,
besides, the nodes' safety layer (`runtime.loop.SafetyWatch`) choosing and limiting the actuation.

Per tick, as `runtime.loop.run_loop` times it: the measurement (the operator's torque or the wall's
sensor), the half's law (`common.controllers.aflc`, the centres adapted in place), the torque limit in
floats, the record, the plant's integrator (`common.plant`), the queue put to the sender.  Left out:
the safety modes' actuation (a link down is only recorded), the velocity cut, the robust update.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from channel.loop import IntRing, LoopTimer
from common import environment, plant, tick
from common.controllers import aflc, fuzzy
from common.controllers.base import Actuation, Measurement
from common.messages import MasterState, Message, SlaveState
from common.params import AFLCParams
from common.safety import SafetyParams
from runtime.loop import PART_EVERY, SLAVE_PHASE, WORK_HISTORY, LoopEnd, PartTimes, SafetyWatch, next_tick

LEVEL = int(os.environ.get("TELEOP_BENCH_LEAN", "1"))


def _float(x: Any) -> float:
    """A message field as a float (the prior's are arrays of one value)."""
    return x if type(x) is float else float(np.asarray(x).reshape(-1)[0])


class LeanSide:
    """One side's buffers and constants over the run, and its tick on them."""

    def __init__(self, side: tick.Side) -> None:
        p = side.controller
        assert isinstance(p, AFLCParams) and not fuzzy.is_robust(p.fuzzy), "the lean loop runs AFLC1/AFLC2"
        start = tick.initial(side, 1)
        assert start.tables is not None
        self.side, self.master, self.dt_s = side, side.role == "master", side.period_s
        self.theta = np.array(start.controller.theta, dtype=float)
        self.xi = np.empty(self.theta.shape)
        self.sets = fuzzy.sets_of(p.fuzzy).args
        self.rate = aflc._appendix_c_step(p.fuzzy, 1, side.period_s)
        self.xs, self.precaution, self.scope = p.premises == "xs", p.precaution, p.precaution_scope == "fuzzy"
        self.arm, self.wall = start.tables.arm, start.tables.wall
        self.inputs, self.arm_out = np.zeros((5, 1)), np.empty((4, 1))
        self.q_buf, self.dq_buf, self.sensed, self.contact = np.zeros(1), np.zeros(1), np.empty(1), np.empty(1, bool)
        self.damped = side.env is not None and not environment._is_zero(side.env.damping_nms_per_rad)
        gains = (p.lam, p.k_dm, p.d_hat, p.c_hat, p.g_hat, p.m_hat_bar, p.b_hat_bar, p.g_hat_bar) if self.master else (
            p.lam, p.k_ds, p.d_hat, p.c_hat, p.g_hat)  # fmt: skip
        self.gains = np.array(gains, dtype=float)
        self.own, self.far = np.zeros((3 if self.master else 4, 1)), np.zeros((5 if self.master else 3, 1))
        self.out = np.empty((5 if self.master else 4, 1))
        self.k_ds = p.k_ds
        self.q = self.dq = self.ddq = self.tau_act = 0.0
        self.felt = 0.0  # tau_h (master) or tau_e (slave) of the tick, N m

    def _operator(self, t_s: float) -> float:
        assert self.side.operator is not None
        self.q_buf[0], self.dq_buf[0] = self.q, self.dq
        return float(self.side.operator(t_s, self.q_buf, self.dq_buf)[0])

    def control(self, k: int, rx: Message) -> tuple[float, float, Message, dict[str, Any]]:
        """The torque, its local damping, the message to send and the signals to record."""
        t_s, own, far, out = k * self.dt_s, self.own, self.far, self.out
        own[0, 0], own[1, 0], own[2, 0] = self.q, self.dq, self.ddq
        if self.master:
            assert isinstance(rx, SlaveState)
            self.felt = self._operator(t_s)
            far[0, 0], far[1, 0], far[2, 0] = _float(rx.q_rad), _float(rx.dq_rad_s), _float(rx.ddq_rad_s2)
            fb = _float(rx.tau_fb_nm)
            far[3, 0], far[4, 0] = fb, _float(rx.contact)
            aflc._master_law(self.gains, self.precaution, self.scope, own, far, self.xs, *self.sets, self.theta,
                             self.xi, self.rate, out)  # fmt: skip
            torque, damping = float(out[0, 0]), float(out[1, 0])
            tx: Message = MasterState(k, t_s, self.q, self.dq, self.ddq, self.felt, fb)
            return torque, damping, tx, {"q_m": self.q, "dq_m": self.dq, "tau_h": self.felt, "tau_mc": torque,
                                         "s": float(out[2, 0]), "fuzzy_nm": float(out[3, 0]),
                                         "theta_norm": float(out[4, 0])}  # fmt: skip
        q_buf, dq_buf = self.q_buf, self.dq_buf
        q_buf[0], dq_buf[0] = self.q, self.dq
        environment._sense(self.wall, self.damped, q_buf, dq_buf, self.sensed, self.contact)
        self.felt, touching = float(self.sensed[0]), bool(self.contact[0])
        own[3, 0] = self.felt
        far[0, 0], far[1, 0], far[2, 0] = _float(rx.q_rad), _float(rx.dq_rad_s), _float(rx.ddq_rad_s2)  # type: ignore[union-attr]
        aflc._slave_law(self.gains, own, far, self.xs, *self.sets, self.theta, self.xi, self.rate, out)
        torque = float(out[0, 0])
        tx = SlaveState(k, t_s, self.q, self.dq, self.ddq, self.felt, self.felt, touching)
        return torque, self.k_ds, tx, {"q_s": self.q, "dq_s": self.dq, "tau_sc": torque, "tau_e": self.felt,
                                       "contact": touching, "s": float(out[1, 0]), "fuzzy_nm": float(out[2, 0]),
                                       "theta_norm": float(out[3, 0])}  # fmt: skip

    def plant_state(self, k: int) -> plant.PlantState:
        """The plant's state as the nodes' tick builds it (of floats)."""
        return plant.PlantState(self.q, self.dq, self.ddq, self.tau_act, (k + 1) * self.dt_s)

    def dataclasses(
        self, k: int, torque: float, damping: float, tx: Message, signals: dict[str, Any], arm: plant.PlantState
    ) -> tick.TickOutput:
        """The nodes' per-tick dataclasses of `control`, of floats: measurement, the half's state, actuation,
        the side's state and the tick's output (`common.tick.control`), on the plant's state `advance` built."""
        t_s = k * self.dt_s
        contact = bool(signals.get("contact", False))
        Measurement(k, t_s, self.q, self.dq, self.ddq, self.felt, contact, self.tau_act)
        half = aflc.AFLCState(self.theta, signals["s"], signals["fuzzy_nm"], None, signals["theta_norm"])
        act = Actuation(torque, damping)
        state = tick.SideState(half, arm, self.felt if self.master else 0.0, None, None)
        return tick.TickOutput(state, act, tx, signals, {})

    def advance(self, k: int, torque_nm: float, damping: float) -> None:
        """The plant over the period of tick k under the torque (`common.plant._integrate`)."""
        inputs = self.inputs
        inputs[0, 0], inputs[1, 0], inputs[2, 0], inputs[3, 0] = self.q, self.dq, torque_nm, damping
        inputs[4, 0] = self.felt if self.master else 0.0
        plant._integrate(self.arm, self.wall, inputs, k * self.dt_s, self.side.substeps, self.dt_s, self.arm_out)
        out = self.arm_out
        self.q, self.dq, self.ddq = float(out[0, 0]), float(out[1, 0]), float(out[2, 0])
        self.tau_act = float(out[3, 0])

    def hold(self, k: int, torque_nm: float, damping: float) -> None:
        """A tick the timer skipped: the plant moves on under the held torque (the master's operator anew)."""
        if self.master:
            self.felt = self._operator(k * self.dt_s)
        self.advance(k, torque_nm, damping)


def run_loop(side: tick.Side, *args: Any, **options: Any) -> LoopEnd:
    """`runtime.loop.run_loop`'s schedule, stamps, timing and hand-over, with `LeanSide`'s tick; called as it is
    (its other arguments in its order, its keyword options; progress lines are not printed)."""
    duration_s, start_ns, stop, inbox, sender, control, recorder = args
    spin_s: float = options["spin_s"]
    watchdog: SafetyParams = options["watchdog"]
    link_delay_s: float = options.get("link_delay_s", 0.0)
    clock_ns: Callable[[], int] = options.get("clock_ns", time.time_ns)
    lean, dt = LeanSide(side), side.period_s
    n, master = int(round(duration_s / dt)), side.role == "master"
    phase_ns = 0 if master else round(dt * 1e9 * SLAVE_PHASE)
    timer = LoopTimer(dt, start_ns=time.monotonic_ns() + (start_ns - clock_ns()) + phase_ns, spin_s=spin_s)
    guard = SafetyWatch(side.role, watchdog, recorder, start_ns + round(link_delay_s * 1e9))
    step_ns, cpu_ns, parts = IntRing(WORK_HISTORY), IntRing(WORK_HISTORY), PartTimes(WORK_HISTORY // PART_EVERY)
    thread_ns, now_ns, send, idle = time.thread_time_ns, time.perf_counter_ns, sender.send, recorder.idle
    first_due_ns, timeout_ns, bound = guard.first_due_ns, watchdog.timeout_s * 1e9, watchdog.torque_max_nm
    sent, k, first, previous, stop_tick, applied, damping = 0, -1, -1, -1, n, 0.0, 0.0
    arm = lean.plant_state(-1)  # the plant at rest, for the dataclasses of the first tick
    while not stop.is_set():
        k, stop_tick = next_tick(timer, idle, control, n, master)
        if k >= stop_tick:
            break
        for j in range(previous + 1 if first >= 0 else k, k):
            lean.hold(j, applied, damping)
            arm = lean.plant_state(j)
        missed = timer.late + timer.skipped
        first, previous = k if first < 0 else first, k
        rx = inbox.newest()
        c0 = now_ns()
        u0 = thread_ns()
        torque, damping, tx, signals = lean.control(k, rx)
        out = lean.dataclasses(k, torque, damping, tx, signals, arm) if LEVEL >= 2 else None
        c1 = now_ns()
        stamp = clock_ns()
        if out is not None and LEVEL >= 3:
            act = guard.apply(k, stamp, inbox.last_fresh_ns, control.estop.is_set(), out)
            applied, damping, down = _float(act.torque_nm), _float(act.damping_nms_per_rad), guard.state.code
        else:
            last = inbox.last_fresh_ns
            down = int(stamp - (first_due_ns if last is None else last) >= timeout_ns)
            applied = 0.0 if math.isnan(torque) else min(max(torque, -bound), bound)
        c2 = now_ns()
        sent += 1
        record = {"t_s": k * dt, **signals, "mode": down, "safe": down, "tau_applied": applied, "tick": k,
                  "rx_seq": rx.seq, "missed": missed}  # fmt: skip
        c3 = now_ns()
        lean.advance(k, applied, damping)
        if out is not None:  # the plant's state, one per tick as the nodes build it, and the side's around it
            arm = lean.plant_state(k)
            tick.SideState(out.state.controller, arm, out.state.external_nm, None, out.state.tables)
        c4 = now_ns()
        send(tx, stamp, record)
        cpu_ns.append(thread_ns() - u0)
        c5 = now_ns()
        step_ns.append(c5 - c0)
        if k % PART_EVERY == 0:
            parts.add(c0, c1, c2, c3, c4, c5)
    idle.set()
    if master:
        at = min(n, k + 1) if stop.is_set() else n
        for _ in range(3):
            control.send("stop", at_tick=at)
    return LoopEnd(side.role, n, sent, stop_tick, stop.is_set(), first, timer, step_ns, cpu_ns, parts,
                   tuple(guard.transitions), guard.state.mode, watchdog.timeout_s)  # fmt: skip
