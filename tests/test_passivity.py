"""Issue 11: the time-domain passivity layer (observer, controller) and the tdpa scheme."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common import metrics
from common.controllers import passivity
from common.params import HARD_STIFFNESS_NM_PER_RAD, EnvParams, SimParams, TDPAParams
from common.simulator import Setup, simulate

IDLE_PC = (0.0, 0.0, np.array([0.0]), 0.0)  # the PC's inputs of an arm at rest: tau0, damping, q', e0
IDLE_CAP = (0.0, passivity.ArmModel(1.0, 0.0))  # no damper, a unit inertia


def observe(port: passivity.PortEnergy, power_w: np.ndarray, dt_s: float) -> passivity.PortEnergy:
    """The port's observer alone (`passivity.tick`, no credit, nothing from the far side)."""
    return passivity.tick(port, power_w, 0.0, 0.0, *IDLE_PC, dt_s, *IDLE_CAP)[0]


def test_observer_energy_is_the_integral_of_port_power() -> None:
    """Power to the robot P = tau v = cos(2 pi t) sin(2 pi t) = sin(4 pi t) / 2 over one second:
    the energy out is the integral of its positive part, 1 / (2 pi), and the energy in that of
    its negative part, also 1 / (2 pi); their difference is the integral of P, 0."""
    dt = 1e-5
    port = passivity.initial(1)
    for k in range(int(round(1.0 / dt))):
        t = (k + 0.5) * dt  # midpoint rule
        port = observe(port, np.array([math.cos(2 * math.pi * t) * math.sin(2 * math.pi * t)]), dt)
    assert float(port.energy_out_j[0]) == pytest.approx(1.0 / (2.0 * math.pi), rel=1e-6)
    assert float(port.energy_in_j[0]) == pytest.approx(1.0 / (2.0 * math.pi), rel=1e-6)


def test_observer_credits_friction_dissipation_to_the_margin() -> None:
    """A port whose arm dissipated E through friction may give out E more than it received."""
    _, margin_j, _ = passivity.tick(passivity.initial(1), np.array([0.0]), 0.2, 0.3, *IDLE_PC, 0.5, *IDLE_CAP)
    assert float(margin_j[0]) == pytest.approx(0.3 + 0.1)


def hard_wall_run(passivity_control: bool, delay_s: float = 1.0) -> tuple[metrics.Metrics, np.ndarray]:
    setup = Setup(
        "tdpa",
        controller_params=TDPAParams(passivity_control=passivity_control),
        env=EnvParams(HARD_STIFFNESS_NM_PER_RAD),
        sim=SimParams(duration_s=20.0, delay_s=delay_s),
    )
    with np.errstate(all="ignore"):
        trace = simulate(setup)
    m = metrics.compute(trace.signals, trace.delay_steps, trace.period_s)
    return m, metrics.channel_energy(trace.master["port_energy_j"], trace.slave["port_energy_j"])[:, 0]


def test_without_the_passivity_controller_the_pd_coupling_on_a_hard_wall_at_1_s_is_unstable() -> None:
    """The reference run for the next test: the PD coupling of 4.2 at 1 s each way generates
    energy (the stored channel energy falls far below zero) and the arms spin away."""
    m, energy = hard_wall_run(passivity_control=False)
    assert not bool(m.stable[0])
    assert float(energy.min()) < -1.0


def test_with_the_passivity_controller_the_channel_never_generates_energy() -> None:
    """Same run with the PC at both ports: what the ports took out never exceeds what they put in
    (the PC's one-period prediction is exact for the arm's own model, so only rounding remains)."""
    m, energy = hard_wall_run(passivity_control=True)
    assert bool(m.stable[0])
    assert float(energy.min()) >= -1e-9


def test_the_margin_each_port_may_still_give_out_is_recorded_every_tick() -> None:
    setup = Setup("tdpa", env=EnvParams(HARD_STIFFNESS_NM_PER_RAD), sim=SimParams(duration_s=1.0))
    trace = simulate(setup)
    for side in (trace.master, trace.slave):
        assert side["margin_j"].shape == (1000, 1)
        assert float(side["margin_j"].min()) >= -1e-9
