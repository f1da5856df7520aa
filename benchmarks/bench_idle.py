"""What the wait between ticks costs the tick: one side's pure tick, by how the loop waits (printed, never asserted).

    .venv/bin/python benchmarks/bench_idle.py [--controller aflc1] [--ticks 3000] [--rounds 3] [--kernels]

Per side (batch of one, the scenario of `teleop up`), `common.tick.control`
and `common.tick.advance` alone (no Zenoh, no recorder, no other thread),
timed at each tick, with five ways of waiting for the next 1 ms deadline:

- ``back-to-back``: no wait;
- ``poll``: polling the clock (no system call: the CPU never idles);
- ``poll+yield``: `channel.loop.spin_until`, polling with `os.sched_yield` at each turn (a system call per turn);
- ``sleep``: the nodes' `channel.loop.LoopTimer` with no spin (the CPU idles until the deadline);
- ``rehearsed``: as ``sleep``, but woken `--lead-us` before the deadline to run `tick.control` once
  (its output dropped), then polling the clock to the deadline (a probe, not what the nodes do).

Prints, per side and wait, the median over ticks (the first 200 left out) of
``control``, ``advance`` and their sum, and of ``again``, `tick.control`
run once more right after the tick (the next tick's, its output dropped),
then the median of those over rounds, in µs; each wait's sum over
back-to-back's (of the same row kind); and ``cpu``, the thread's CPU time
per tick over the round, the wait, the rehearsal and ``again`` included.
``again`` and ``rehearsed`` tell whether what a sleep costs the next tick is
the wake-up or the tick's code found cold.  With ``--kernels``
(aflc1, aflc2) each wait gets a second row, ``kernels``: the side's compiled
loops alone, the controller half's law (`common.controllers.aflc`) and the
plant's integrator (`common.plant`), on arrays built once, so the rest of a
tick (the Python around them) is the difference of the two rows; and a third,
``lean``: the same compiled loops with the least Python a node's tick needs
around them (the operator's torque or the wall's, the law's inputs filled in
place, the torque limit in floats, the message packed, a record built, three
queue puts; the far side at rest, no safety mode).  ``lean`` is a sketch of
what a node tick written around the kernels would cost, not the nodes' tick.
"""

from __future__ import annotations

import argparse
import math
import queue
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from msgpack import Packer  # noqa: E402

from channel.loop import LoopTimer, sleep_then_spin, spin_until  # noqa: E402
from common import environment, plant, tick  # noqa: E402
from common.controllers import aflc, fuzzy  # noqa: E402
from common.params import AFLCParams  # noqa: E402
from common.safety import SafetyParams  # noqa: E402
from runtime.config import build_setup  # noqa: E402

TIMED = ("control", "advance", "tick", "again")
PARTS = (*TIMED, "cpu")
WAITS = ("back-to-back", "poll", "poll+yield", "sleep", "rehearsed")
PERIOD_NS = 1_000_000
WARM_TICKS = 200
TORQUE_MAX_NM = SafetyParams().torque_max_nm


def _poll(due_ns: int) -> None:
    """Wait by reading the clock only (no system call)."""
    while time.monotonic_ns() < due_ns:
        pass


@dataclass(frozen=True)
class _Law:
    """The AFLC half's compiled law of one tick on arrays built once: `own` its inputs of this side
    (the far side's stay at rest), `out` its outputs (row 0 the torque, row 1 the master's damping)."""

    call: Callable[[], None]
    own: np.ndarray
    out: np.ndarray


def _law(side: tick.Side) -> _Law:
    p = side.controller
    assert isinstance(p, AFLCParams), "--kernels times the AFLC halves"
    theta = np.array(tick.initial(side, 1).controller.theta, dtype=float)
    xi, sets = np.empty(theta.shape), fuzzy.sets_of(p.fuzzy).args
    step, xs = aflc._appendix_c_step(p.fuzzy, 1, side.period_s), p.premises == "xs"
    if side.role == "master":
        gains = np.array((p.lam, p.k_dm, p.d_hat, p.c_hat, p.g_hat, p.m_hat_bar, p.b_hat_bar, p.g_hat_bar))
        own, far, out = np.zeros((3, 1)), np.zeros((5, 1)), np.empty((5, 1))
        scope = p.precaution_scope == "fuzzy"
        return _Law(lambda: aflc._master_law(gains, p.precaution, scope, own, far, xs, *sets, theta, xi, step, out),
                    own, out)  # fmt: skip
    gains = np.array((p.lam, p.k_ds, p.d_hat, p.c_hat, p.g_hat))
    own, far, out = np.zeros((4, 1)), np.zeros((3, 1)), np.empty((4, 1))
    return _Law(lambda: aflc._slave_law(gains, own, far, xs, *sets, theta, xi, step, out), own, out)


class _Kernels:
    """The controller's compiled law and the plant's compiled integrator of one tick of a side, alone."""

    def __init__(self, side: tick.Side) -> None:
        self.side, self.law = side, _law(side)
        self.arm, self.wall = plant.arm_table(side.plant, 1), environment.table(side.env, 1)
        self.inputs, self.arm_out = np.zeros((5, 1)), np.empty((4, 1))

    def control(self) -> None:
        self.law.call()

    def idle(self) -> None:
        """Nothing to do between ticks."""

    def advance(self) -> None:
        plant._integrate(self.arm, self.wall, self.inputs, 0.0, self.side.substeps, self.side.period_s, self.arm_out)


class _Lean(_Kernels):
    """`_Kernels` with the least Python a node's tick needs around them: the measurement (operator torque
    or wall), the law's inputs filled in place, the torque limit in floats, the outgoing message packed,
    a record built, three queue puts (the sender's, the recorder's two), the plant's state read back."""

    def __init__(self, side: tick.Side) -> None:
        super().__init__(side)
        self.k, self.q, self.dq, self.ddq, self.felt, self.torque = 0, 0.0, 0.0, 0.0, 0.0, 0.0
        self.sensed, self.contact = np.empty(1), np.empty(1, dtype=bool)
        self.pack = Packer().pack
        self.queues: tuple[queue.SimpleQueue[object], ...] = tuple(queue.SimpleQueue() for _ in range(3))

    def _measure(self, t_s: float) -> float:
        if self.side.operator is not None:
            return float(self.side.operator(t_s, np.array([self.q]), np.array([self.dq]))[0])
        environment._sense(self.wall, False, np.array([self.q]), np.array([self.dq]), self.sensed, self.contact)
        return float(self.sensed[0])

    def control(self) -> None:
        t_s = self.k * self.side.period_s
        self.felt = self._measure(t_s)
        own = self.law.own
        own[0, 0], own[1, 0], own[2, 0] = self.q, self.dq, self.ddq
        if own.shape[0] == 4:  # the slave's law takes tau_e
            own[3, 0] = self.felt
        self.law.call()
        out = self.law.out
        torque = float(out[0, 0])
        self.torque = 0.0 if math.isnan(torque) else min(max(torque, -TORQUE_MAX_NM), TORQUE_MAX_NM)
        wire = {"v": 1, "k": self.side.role, "seq": self.k, "t_send_s": time.time(), "q_rad": self.q,
                "dq_rad_s": self.dq, "ddq_rad_s2": self.ddq, "tau_nm": self.felt, "echo_tau_nm": 0.0}  # fmt: skip
        record = {"t_s": t_s, "q": self.q, "dq": self.dq, "tau": self.felt, "tau_c": torque,
                  "s": float(out[-3, 0]), "fuzzy_nm": float(out[-2, 0]), "theta_norm": float(out[-1, 0]),
                  "mode": 0, "safe": 0, "tau_applied": self.torque, "tick": self.k, "rx_seq": -1,
                  "missed": 0}  # fmt: skip
        payload = self.pack(wire)
        for box, item in zip(self.queues, (payload, payload, record), strict=True):
            box.put(item)
        self.k += 1

    def advance(self) -> None:
        master = self.side.role == "master"
        inputs = self.inputs
        inputs[0, 0], inputs[1, 0], inputs[2, 0] = self.q, self.dq, self.torque
        inputs[3, 0] = float(self.law.out[1, 0]) if master else 0.0
        inputs[4, 0] = self.felt if master else 0.0
        t_s = self.k * self.side.period_s
        plant._integrate(self.arm, self.wall, inputs, t_s, self.side.substeps, self.side.period_s, self.arm_out)
        self.q, self.dq, self.ddq = float(self.arm_out[0, 0]), float(self.arm_out[1, 0]), float(self.arm_out[2, 0])

    def idle(self) -> None:
        """What the sender and the recorder take off in their threads while the loop waits (not timed)."""
        for box in self.queues:
            while not box.empty():
                box.get_nowait()


class _TickParts:
    """`tick.control` and `tick.advance` of one side, each call pair the next tick (the far side silent)."""

    def __init__(self, side: tick.Side) -> None:
        self.side, self.k = side, 0
        self.state, self.rx = tick.initial(side, 1), tick.prior(side, 1)
        self.out: tick.TickOutput | None = None

    def control(self) -> None:
        self.out = tick.control(self.side, self.state, self.k, self.k * self.side.period_s, self.rx)
        self.k += 1

    def advance(self) -> None:
        assert self.out is not None
        self.state = tick.advance(self.side, self.out.state, self.out.actuation)

    def rehearse(self) -> None:
        """`tick.control` of the tick due next, its output dropped (`tick.control` is pure: nothing moves)."""
        tick.control(self.side, self.state, self.k, self.k * self.side.period_s, self.rx)

    def idle(self) -> None:
        """Nothing to do between ticks."""


def one_round(side: tick.Side, ticks: int, wait: str, kind: str = "tick", lead_ns: int = 0) -> dict[str, float]:
    """Median µs of each part over `ticks` ticks of `side`, waiting `wait` before each (`kind`, of `KINDS`:
    the pure tick, the compiled loops alone, or the lean sketch around them; only the pure tick has
    ``again`` and the ``rehearsed`` wait, woken `lead_ns` early), and the CPU time per tick."""
    parts = KINDS[kind](side)
    rehearse = parts.rehearse if isinstance(parts, _TickParts) else None
    control, advance = parts.control, parts.advance
    due_ns = time.monotonic_ns() + 10 * PERIOD_NS
    timer = LoopTimer(PERIOD_NS / 1e9, start_ns=due_ns, spin_s=0.0) if wait == "sleep" else None
    taken: dict[str, list[float]] = {name: [] for name in TIMED}
    clk = time.perf_counter_ns
    cpu0 = 0
    for k in range(ticks + WARM_TICKS):
        if k == WARM_TICKS:
            cpu0 = time.thread_time_ns()
        parts.idle()
        if timer is not None:
            timer.wait_next()
        elif wait == "poll+yield":
            spin_until(due_ns)
            due_ns += PERIOD_NS
        elif wait == "poll":
            _poll(due_ns)
            due_ns += PERIOD_NS
        elif wait == "rehearsed":
            assert rehearse is not None, "only the pure tick is rehearsed"
            sleep_then_spin(due_ns - lead_ns, 0)
            rehearse()
            _poll(due_ns)
            due_ns += PERIOD_NS
        t0 = clk()
        control()
        t1 = clk()
        advance()
        t2 = clk()
        if rehearse is not None:
            rehearse()
        t3 = clk()
        if k >= WARM_TICKS:
            for name, took in (("control", t1 - t0), ("advance", t2 - t1), ("tick", t2 - t0), ("again", t3 - t2)):
                taken[name].append(took / 1e3)
    cpu_us = (time.thread_time_ns() - cpu0) / ticks / 1e3
    medians = {name: statistics.median(values) for name, values in taken.items()}
    return {**medians, "again": medians["again"] if rehearse is not None else math.nan, "cpu": cpu_us}


KINDS: dict[str, Callable[[tick.Side], _TickParts | _Kernels]] = {"tick": _TickParts, "kernels": _Kernels,
                                                                   "lean": _Lean}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", default="aflc1")
    p.add_argument("--ticks", type=int, default=3000)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--kernels", action="store_true", help="also the compiled loops alone and the lean sketch")
    p.add_argument("--lead-us", type=float, default=200.0, help="rehearsed: the wake-up before each deadline")
    args = p.parse_args()
    if args.kernels and not args.controller.startswith("aflc"):
        p.error("--kernels times the AFLC halves' compiled laws: --controller aflc1 or aflc2")
    setup = build_setup(args.controller, "hard", 0.25, (args.ticks + WARM_TICKS) * 1e-3)
    lead_ns = round(args.lead_us * 1e3)
    print(f"{args.controller}, {args.ticks} ticks per round, median over {args.rounds} rounds (µs per tick; "
          f"rehearsed {args.lead_us:g} µs ahead)")  # fmt: skip
    print(f"{'side':8s}{'wait':>22s}" + "".join(f"{name:>10s}" for name in PARTS) + f"{'ratio':>8s}")
    with np.errstate(all="ignore"):
        for side in (tick.master_side(setup), tick.slave_side(setup)):
            base = dict.fromkeys(KINDS, float("nan"))
            for wait in WAITS:
                for kind in KINDS if args.kernels and wait != "rehearsed" else ("tick",):
                    rounds = [one_round(side, args.ticks, wait, kind, lead_ns) for _ in range(args.rounds)]
                    med = {name: statistics.median(r[name] for r in rounds) for name in PARTS}
                    if wait == "back-to-back":
                        base[kind] = med["tick"]
                    cells = "".join(f"{med[name]:10.1f}" for name in PARTS)
                    label = wait if kind == "tick" else f"{wait} {kind}"
                    print(f"{side.role:8s}{label:>22s}{cells}{med['tick'] / base[kind]:8.2f}")


if __name__ == "__main__":
    main()
