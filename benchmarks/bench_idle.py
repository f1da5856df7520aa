"""What the wait between ticks costs the tick: one side's pure tick, by how the loop waits (printed, never asserted).

    .venv/bin/python benchmarks/bench_idle.py [--controller aflc1] [--ticks 3000] [--rounds 3] [--kernels]

Per side (batch of one, the scenario of `teleop up`), `common.tick.control`
and `common.tick.advance` alone (no Zenoh, no recorder, no other thread),
timed at each tick, with four ways of waiting for the next 1 ms deadline:

- ``back-to-back``: no wait;
- ``poll``: polling the clock (no system call: the CPU never idles);
- ``poll+yield``: `channel.loop.spin_until`, polling with `os.sched_yield` at each turn (a system call per turn);
- ``sleep``: the nodes' `channel.loop.LoopTimer` with no spin (the CPU idles until the deadline).

Prints, per side and wait, the median over ticks (the first 200 left out) of
``control``, ``advance`` and their sum, then the median of those over
rounds, in µs, and each wait's sum over back-to-back's (of the same row kind).  With ``--kernels``
(aflc1, aflc2) each wait gets a second row, ``kernels``: the side's compiled
loops alone, the controller half's law (`common.controllers.aflc`) and the
plant's integrator (`common.plant`), on arrays built once, so the rest of a
tick (the Python around them) is the difference of the two rows.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from channel.loop import LoopTimer, spin_until  # noqa: E402
from common import environment, plant, tick  # noqa: E402
from common.controllers import aflc, fuzzy  # noqa: E402
from common.params import AFLCParams  # noqa: E402
from runtime.config import build_setup  # noqa: E402

PARTS = ("control", "advance", "tick")
WAITS = ("back-to-back", "poll", "poll+yield", "sleep")
PERIOD_NS = 1_000_000
WARM_TICKS = 200


def _poll(due_ns: int) -> None:
    """Wait by reading the clock only (no system call)."""
    while time.monotonic_ns() < due_ns:
        pass


def _law(side: tick.Side) -> Callable[[], None]:
    """The AFLC half's compiled law of one tick, on arrays built once (the far side at rest)."""
    p = side.controller
    assert isinstance(p, AFLCParams), "--kernels times the AFLC halves"
    theta = np.array(tick.initial(side, 1).controller.theta, dtype=float)
    xi, sets = np.empty(theta.shape), fuzzy.sets_of(p.fuzzy).args
    step, xs = aflc._appendix_c_step(p.fuzzy, 1, side.period_s), p.premises == "xs"
    if side.role == "master":
        gains = np.array((p.lam, p.k_dm, p.d_hat, p.c_hat, p.g_hat, p.m_hat_bar, p.b_hat_bar, p.g_hat_bar))
        own, far, out = np.zeros((3, 1)), np.zeros((5, 1)), np.empty((4, 1))
        scope = p.precaution_scope == "fuzzy"
        return lambda: aflc._master_law(gains, p.precaution, scope, own, far, xs, *sets, theta, xi, step, out)
    gains = np.array((p.lam, p.k_ds, p.d_hat, p.c_hat, p.g_hat))
    own, far, out = np.zeros((4, 1)), np.zeros((3, 1)), np.empty((3, 1))
    return lambda: aflc._slave_law(gains, own, far, xs, *sets, theta, xi, step, out)


def _kernels(side: tick.Side) -> tuple[Callable[[], None], Callable[[], None]]:
    """(the controller's compiled law, the plant's compiled integrator) of one tick of `side`."""
    arm, wall = plant._arm_table(side.plant, 1), environment.table(side.env, 1)
    inputs, out = np.zeros((5, 1)), np.empty((4, 1))
    return _law(side), lambda: plant._integrate(arm, wall, inputs, 0.0, side.substeps, side.period_s, out)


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


def one_round(side: tick.Side, ticks: int, wait: str, kernels: bool = False) -> dict[str, float]:
    """Median µs of each part over `ticks` ticks of `side`, waiting `wait` before each (`kernels`: the
    compiled loops alone in the places of control and advance)."""
    if kernels:
        control, advance = _kernels(side)
    else:
        parts = _TickParts(side)
        control, advance = parts.control, parts.advance
    due_ns = time.monotonic_ns() + 10 * PERIOD_NS
    timer = LoopTimer(PERIOD_NS / 1e9, start_ns=due_ns, spin_s=0.0) if wait == "sleep" else None
    taken: dict[str, list[float]] = {name: [] for name in PARTS}
    clk = time.perf_counter_ns
    for k in range(ticks + WARM_TICKS):
        if timer is not None:
            timer.wait_next()
        elif wait == "poll+yield":
            spin_until(due_ns)
            due_ns += PERIOD_NS
        elif wait == "poll":
            _poll(due_ns)
            due_ns += PERIOD_NS
        t0 = clk()
        control()
        t1 = clk()
        advance()
        t2 = clk()
        if k >= WARM_TICKS:
            for name, took in (("control", t1 - t0), ("advance", t2 - t1), ("tick", t2 - t0)):
                taken[name].append(took / 1e3)
    return {name: statistics.median(values) for name, values in taken.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", default="aflc1")
    p.add_argument("--ticks", type=int, default=3000)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--kernels", action="store_true", help="also time the compiled loops alone (aflc1, aflc2)")
    args = p.parse_args()
    if args.kernels and not args.controller.startswith("aflc"):
        p.error("--kernels times the AFLC halves' compiled laws: --controller aflc1 or aflc2")
    setup = build_setup(args.controller, "hard", 0.25, (args.ticks + WARM_TICKS) * 1e-3)
    print(f"{args.controller}, {args.ticks} ticks per round, median over {args.rounds} rounds (µs per tick)")
    print(f"{'side':8s}{'wait':>22s}" + "".join(f"{name:>10s}" for name in PARTS) + f"{'ratio':>8s}")
    with np.errstate(all="ignore"):
        for side in (tick.master_side(setup), tick.slave_side(setup)):
            base = {False: float("nan"), True: float("nan")}
            for wait in WAITS:
                for kernels in (False, True) if args.kernels else (False,):
                    rounds = [one_round(side, args.ticks, wait, kernels) for _ in range(args.rounds)]
                    med = {name: statistics.median(r[name] for r in rounds) for name in PARTS}
                    if wait == "back-to-back":
                        base[kernels] = med["tick"]
                    cells = "".join(f"{med[name]:10.1f}" for name in PARTS)
                    label = f"{wait} kernels" if kernels else wait
                    print(f"{side.role:8s}{label:>22s}{cells}{med['tick'] / base[kernels]:8.2f}")


if __name__ == "__main__":
    main()
