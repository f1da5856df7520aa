"""Link watchdog, safe states and actuator limits of the live nodes.

Pure: no clocks, no I/O; every time is passed in (seconds, any one clock per
call site: the live nodes use the local wall clock `time.time_ns() / 1e9`,
the clock their inbox stamps receive times with).

Watchdog timing.  A fresh message (a newer seq than any before) reaches each
node every period (1 ms) once the link runs, whatever the one-way delay: the
delay shifts the stream, it does not space it.  So silence, not lateness,
tells a dead link, and the watchdog asks "no fresh message for more than
`timeout_s`" measured from the local *receive* time of the newest fresh
message.  `timeout_s` = 50 ms by default: 50 expected inter-arrivals, well over the
delivery jitter of a loaded loopback (tests/test_distributed.py prints it),
yet short enough that a node is in its safe state within 100 ms of the last
message it received (50 ms + one tick).
The alternative "expected one-way delay + margin" (0.25 + 0.05 = 0.30 s)
would only matter if messages could be *late* without the link being down;
it cannot meet the 100 ms bound, so it is not the default (set
`timeout_s=delay_s + 0.05` with `SafetyParams.for_delay` to get it).

Safe states:

* slave, link down or e-stop: hold the position it had when the link went
  down, PD with stiffness `k_hold` and local damping `c_safe` (implicit in the
  plant integrator), the holding torque bounded by `hold_torque_max_nm`;
* master, link down: the force reflection decays from its last value to zero
  with time constant `decay_tau_s`; e-stop: zero torque at once;
* always (`limit`): |tau| <= `torque_max_nm` (above the nominal peaks of
  every controller, so that the limit never changes a nominal run); above
  `velocity_max_rad_s` the actuation is cut to damping only (zero torque,
  damping `c_safe`).

Modes: "run" -> "safe" when the link, once alive, goes silent; "safe" ->
"run" as soon as fresh messages return; "estop" is entered from either and
kept until the run ends.  The e-stop arrives as ``teleop/<session>/control/estop``
(`teleop estop`); a node started with ``--estop-key`` obeys only an e-stop
signed with that key (`common.auth`), otherwise any participant of the
session can send one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from common.controllers.base import Actuation

Mode = Literal["run", "safe", "estop"]
MODE_CODE: dict[str, int] = {"run": 0, "safe": 1, "estop": 2}  # the numeric `mode` of the state records


@dataclass(frozen=True)
class SafetyParams:
    """Limits and timings of the safety layer (SI units)."""

    timeout_s: float = 0.05  # no fresh message for longer than this: link down (see the module docstring)
    c_safe_nms_per_rad: float = 0.5  # local damping of the safe states and of the velocity cut
    k_hold_nm_per_rad: float = 5.0  # slave's position hold stiffness
    hold_torque_max_nm: float = 2.0  # bound of the slave's holding torque
    # |tau| on both robots, always: above the nominal peaks (AFLC1 against the hard wall needs the most,
    # `teleop sim` prints force_max_nm), so that the limit never changes a nominal run.
    torque_max_nm: float = 20.0
    velocity_max_rad_s: float = 20.0  # above it: damping only
    decay_tau_s: float = 0.05  # master's force reflection time constant once the link is down
    # After the node's own loop stalled (no tick for stall_s), the watchdog waits settle_s before it trips:
    # the stalled process's subscriber callbacks were starved too, and the messages they hold are not silence.
    stall_s: float = 0.005
    settle_s: float = 0.005

    @classmethod
    def for_delay(cls, delay_s: float, margin_s: float = 0.05) -> SafetyParams:
        """The "expected one-way delay + margin" watchdog (0.30 s at 0.25 s): slower, not the default."""
        return cls(timeout_s=delay_s + margin_s)


@dataclass(frozen=True)
class SafetyState:
    """The node's mode, since when (s), and what it holds: the slave's position, the master's last torque."""

    mode: Mode = "run"
    since_s: float = 0.0
    q_hold: float = 0.0
    tau_hold: float = 0.0

    @property
    def code(self) -> int:
        return MODE_CODE[self.mode]


def link_alive(last_rx_local_s: float | None, now_s: float, params: SafetyParams) -> bool:
    """Whether a fresh message arrived (local receive time) within the timeout; never one: not alive."""
    return last_rx_local_s is not None and now_s - last_rx_local_s <= params.timeout_s


def _scalar(x: object) -> float:
    """The first value of a batch of one (or a number) as a float."""
    if isinstance(x, np.ndarray):
        return float(x.item(0))
    if isinstance(x, float | int):
        return float(x)
    return float(np.asarray(x, dtype=float).reshape(-1)[0])


def slave_safe_actuation(q: object, dq: object, q_hold: float, params: SafetyParams) -> Actuation:
    """PD hold at q_hold with damping c_safe; the torque at this state bounded by hold_torque_max_nm."""
    c = params.c_safe_nms_per_rad
    q_, dq_ = _scalar(q), _scalar(dq)
    tau = params.k_hold_nm_per_rad * (q_hold - q_) - c * dq_
    tau = float(np.clip(tau, -params.hold_torque_max_nm, params.hold_torque_max_nm))
    return Actuation(torque_nm=np.array([tau]), damping_nms_per_rad=c)


def master_safe_actuation(last_torque: float, since_s: float, params: SafetyParams) -> Actuation:
    """Force reflection decaying from `last_torque` with decay_tau_s, `since_s` after the link went down; bounded."""
    tau = last_torque * float(np.exp(-max(since_s, 0.0) / params.decay_tau_s))
    tau = float(np.clip(tau, -params.torque_max_nm, params.torque_max_nm))
    return Actuation(torque_nm=np.array([tau]), damping_nms_per_rad=0.0)


def zero_actuation() -> Actuation:
    """No torque, no damping: the master under e-stop."""
    return Actuation(torque_nm=np.array([0.0]), damping_nms_per_rad=0.0)


def limit(actuation: Actuation, dq: object, params: SafetyParams) -> Actuation:
    """Torque saturated to +-torque_max_nm; above velocity_max_rad_s, damping c_safe only (no torque).

    The saturation bounds the torque at the tick's state; the implicit damping
    adds c (v - v0) over the period, a fraction of a tick's velocity change.
    """
    if abs(_scalar(dq)) > params.velocity_max_rad_s:
        c = max(_scalar(actuation.damping_nms_per_rad), params.c_safe_nms_per_rad)
        return Actuation(torque_nm=np.zeros(np.shape(actuation.torque_nm) or (1,)), damping_nms_per_rad=c)
    bound = params.torque_max_nm
    torque = actuation.torque_nm
    tau = _scalar(torque)
    if -bound <= tau <= bound and type(torque) is np.ndarray and torque.shape == (1,) and torque.dtype == float:
        return actuation  # within the limit (NaN is not), already a batch of one
    tau = 0.0 if math.isnan(tau) else min(max(tau, -bound), bound)  # a diverged controller: nothing, rather than NaN
    return Actuation(torque_nm=np.array([tau]), damping_nms_per_rad=actuation.damping_nms_per_rad)


def step(
    state: SafetyState,
    now_s: float,
    last_rx_local_s: float | None,
    estop: bool,
    q: object,
    last_torque: object,
    params: SafetyParams,
    awake_s: float = float("inf"),
) -> SafetyState:
    """The next mode: estop is kept; run -> safe when the link (once alive) is silent; safe -> run when fresh again.

    On entering a safe mode the state keeps the position `q` (slave hold) and
    `last_torque` (the master's decay starts from it).  `awake_s`: how long the
    node's loop has run without a stall of its own (see `SafetyParams.settle_s`).
    """
    if state.mode == "estop":
        return state
    if estop:
        return SafetyState("estop", now_s, _scalar(q), _scalar(last_torque))
    if last_rx_local_s is None:  # the link was never alive: nothing to lose yet
        return state
    alive = link_alive(last_rx_local_s, now_s, params)
    if state.mode == "run" and not alive and awake_s >= params.settle_s:
        return SafetyState("safe", now_s, _scalar(q), _scalar(last_torque))
    if state.mode == "safe" and alive:
        return replace(state, mode="run", since_s=now_s)
    return state


def actuation(
    role: str, state: SafetyState, now_s: float, q: object, dq: object, run: Actuation, params: SafetyParams
) -> Actuation:
    """What the actuator gets this tick: the controller's in run mode, else the role's safe state; always limited."""
    if state.mode == "run":
        act = run
    elif role == "slave":
        act = slave_safe_actuation(q, dq, state.q_hold, params)
    elif state.mode == "estop":
        act = zero_actuation()
    else:
        act = master_safe_actuation(state.tau_hold, now_s - state.since_s, params)
    return limit(act, dq, params)
