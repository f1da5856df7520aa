"""One side's control tick, pure: measure, step the controller half, actuate, step the plant.

A tick of side s at index k and scenario time t = k * period:

1. `control`: measure (the master: the operator torque tau_h from the
   `Operator` at (t, q_m, q̇_m); the slave: the environment torque tau_e and
   the contact sensor at q_s, q̇_s), step the controller half with the
   message last delivered, and return the actuation, the message to send and
   the signals to record;
2. `advance`: step the plant over the period under that actuation (or the
   one a safety layer put in its place), with the operator torque held on
   the master and the environment on the slave.

The simulator calls both with arrays of shape (B,); a live node with B = 1.
Only where the delivered message and the time come from differs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from common import environment, human, plant
from common.controllers import Scheme, scheme
from common.controllers.base import Actuation, Measurement
from common.messages import Message
from common.params import ControllerParams, EnvParams, HumanParams, PlantParams, Vec

if TYPE_CHECKING:
    from common.simulator import Setup

Role = Literal["master", "slave"]
MASTER_SIGNALS = ("q_m", "dq_m", "tau_h", "tau_mc")
SLAVE_SIGNALS = ("q_s", "dq_s", "tau_sc", "tau_e", "contact")

Operator = Callable[[float, Vec, Vec], Vec]
"""tau_h (N m) from (t_s, the master's measured q_rad, dq_rad_s); an array of q's shape."""


@dataclass(frozen=True)
class ProfileOperator:
    """The operator of 4.1: a torque profile of time alone (`common.human.torque`)."""

    params: HumanParams

    def __call__(self, t_s: float, q_rad: Vec, dq_rad_s: Vec) -> Vec:
        tau = human.torque(self.params, t_s, q_rad, dq_rad_s)
        shape = np.shape(q_rad)
        if tau.shape == shape:
            return tau
        out = np.empty(shape)
        out[...] = tau  # one torque for the batch, or one per scenario broadcast to it
        return out


@dataclass(frozen=True)
class Side:
    """What one side's tick needs besides its state; constant over a run."""

    role: Role
    scheme: Scheme
    controller: ControllerParams
    plant: PlantParams
    period_s: float
    substeps: int
    env: EnvParams | None = None  # the slave's environment
    operator: Operator | None = None  # the master's operator


@dataclass(frozen=True)
class Tables:
    """The side's arm and wall as the compiled loops read them (`plant.arm_table`, `environment.table`),
    built once for the run's batch (read, never written)."""

    arm: Vec
    wall: Vec
    no_contact: Vec  # the master's contact sensor: none, (B,) bool


@dataclass(frozen=True)
class SideState:
    """The controller half's state, the plant's, the external torque held over the period (tau_h),
    the slave's environment in force over the period (a stiffness schedule's, or None: the side's),
    and the side's `Tables`."""

    controller: Any
    plant: plant.PlantState
    external_nm: Vec | float = 0.0
    env_now: EnvParams | None = None
    tables: Tables | None = None


@dataclass(frozen=True)
class TickOutput:
    """One `control` step: the new state, the actuation, the message to send, what to record."""

    state: SideState
    actuation: Actuation
    outgoing: Message
    signals: dict[str, Vec]  # MASTER_SIGNALS or SLAVE_SIGNALS
    internals: dict[str, Vec]  # the controller half's


def master_side(setup: Setup, operator: Operator | None = None) -> Side:
    """The master of a `common.simulator.Setup`; `operator` defaults to its human profile."""
    return Side(
        "master",
        scheme(setup.controller),
        setup.params(),
        setup.master_plant,
        float(setup.sim.period_s),
        setup.sim.plant_substeps,
        operator=operator or ProfileOperator(setup.human),
    )


def slave_side(setup: Setup) -> Side:
    """The slave of a `common.simulator.Setup`, against its environment."""
    return Side(
        "slave",
        scheme(setup.controller),
        setup.params(),
        setup.slave_plant,
        float(setup.sim.period_s),
        setup.sim.plant_substeps,
        env=setup.env,
    )


def initial(side: Side, batch: int) -> SideState:
    """The side at rest, its controller half fresh."""
    init = side.scheme.master_init if side.role == "master" else side.scheme.slave_init
    tables = Tables(plant.arm_table(side.plant, batch), environment.table(side.env, batch), np.zeros(batch, bool))
    return SideState(init(side.controller, batch), plant.initial_state(batch), tables=tables)


def prior(side: Side, batch: int) -> Message:
    """What the side assumes of the far side before its first message."""
    return side.scheme.prior_to_master(batch) if side.role == "master" else side.scheme.prior_to_slave(batch)


def _operator_torque(side: Side, t_s: float, arm: plant.PlantState) -> Vec:
    assert side.operator is not None, "a master side needs an operator"
    return side.operator(t_s, arm.q_rad, arm.dq_rad_s)


def control(side: Side, state: SideState, k: int, t_s: float, received: Message) -> TickOutput:
    """Measure, step the controller half with the message last delivered; nothing moves yet."""
    arm = state.plant
    if side.role == "master":
        tau_h = _operator_torque(side, t_s, arm)
        none = _no_contact(arm) if state.tables is None else state.tables.no_contact
        meas = Measurement(k, t_s, arm.q_rad, arm.dq_rad_s, arm.ddq_rad_s2, tau_h, none, arm.tau_act_nm)
        half, act, tx = side.scheme.master_step(side.controller, state.controller, meas, received, side.period_s)
        signals = {"q_m": arm.q_rad, "dq_m": arm.dq_rad_s, "tau_h": tau_h, "tau_mc": act.torque_nm}
        out = SideState(half, arm, tau_h, tables=state.tables)
        return TickOutput(out, act, tx, signals, side.scheme.master_internals(half))
    assert side.env is not None, "a slave side needs an environment"
    env = environment.at(side.env, t_s)
    wall = state.tables.wall if state.tables is not None and env is side.env else None
    tau_e, contact = environment.sense(env, arm.q_rad, arm.dq_rad_s, wall)
    meas = Measurement(k, t_s, arm.q_rad, arm.dq_rad_s, arm.ddq_rad_s2, tau_e, contact, arm.tau_act_nm)
    half, act, tx = side.scheme.slave_step(side.controller, state.controller, meas, received, side.period_s)
    signals = {"q_s": arm.q_rad, "dq_s": arm.dq_rad_s, "tau_sc": act.torque_nm, "tau_e": tau_e, "contact": contact}
    now = None if env is side.env else env
    out = SideState(half, arm, env_now=now, tables=state.tables)
    return TickOutput(out, act, tx, signals, side.scheme.slave_internals(half))


def _no_contact(arm: plant.PlantState) -> Vec:
    return np.zeros(np.shape(arm.q_rad), dtype=bool)


def advance(side: Side, state: SideState, actuation: Actuation) -> SideState:
    """The plant over one period under `actuation` (`common.plant.step`, B.30)."""
    tables = state.tables
    kept = None if tables is None or state.env_now is not None else (tables.arm, tables.wall)
    arm = plant.step(
        side.plant,
        state.plant,
        np.asarray(actuation.torque_nm, dtype=float),
        actuation.damping_nms_per_rad,
        side.period_s,
        side.substeps,
        side.env if state.env_now is None else state.env_now,
        state.external_nm,
        kept,
    )
    return SideState(state.controller, arm, state.external_nm, state.env_now, tables)


def hold(side: Side, state: SideState, actuation: Actuation, t_s: float) -> SideState:
    """A tick that never ran (the loop was a period behind): the plant moves on under the held actuation,
    the master's operator torque taken anew at t_s."""
    if side.role == "master":
        tau_h = _operator_torque(side, t_s, state.plant)
        state = SideState(state.controller, state.plant, tau_h, state.env_now, state.tables)
    return advance(side, state, actuation)
