"""Time-domain passivity: observer and controller of one port of the channel.

The time-delay power network (TDPN, Artigas et al. 2011; Ryu, Artigas &
Preusche 2010) treats the channel plus the coupling controller as a network
with one port at each robot.  Each port's passivity observer (PO) splits
its power into the energy it has put into the channel and the energy it has
taken out,

    E_in(k)  = dt * sum over j <= k of max(-P(j), 0),
    E_out(k) = dt * sum over j <= k of max(P(j), 0),   P = tau_act * q'   (power to the robot),

and sends E_in to the far side.  The network is passive when each port never
takes out more than the far side put in, one delay earlier:

    W(k) = E_in_far(k - D) - E_out(k) >= 0,

so E_out_m + E_out_s <= E_in_m + E_in_s at every tick (E_in only grows).
Optionally a port is also credited with what its own arm's viscous friction
dissipated, E_diss = dt * sum of c^ q'^2 with c^ no larger than the real
friction: the network then includes both arms' friction and stays passive
towards the operator and the environment, while the actuator ports alone
may give out up to E_diss more than they received.
The passivity controller (PC) is a variable damper alpha >= 0 on the
port's torque (Hannaford & Ryu 2002, section III: alpha = -W / (dt v^2) when
the observed energy would turn negative), here acting before the period
rather than one period late, on a prediction of the period's energy out.

The prediction: the actuator applies u at the tick's velocity v0 and a local
damping C (the law's own implicit gain c plus alpha), so over the period it
applies u - C (v1 - v0).  The arm's model (inertia D^, viscous friction c_f^,
its weight compensated locally) and the measured external torque e0 held
over the period (the operator's on the master, the wall's on the slave)
give, as the plant integrates it (`common.plant.step`),

    v1 - v0 = g (u + e),  g = dt / (D^ + (C + c_f^) dt),  e = e0 - c_f^ v0,

and the period's energy out f(u) = (u - C g (u + e)) (v0 + g (u + e)) dt,
a convex quadratic in u.
Using the start velocity alone, as a one-step-late PC does, misses the jump
of an arm released from rest by a stretched coupling (f = 0 predicted, a
whole period of full torque applied).  The PC takes alpha = max(0, (tau0 v0 dt
- W) / (v0^2 dt)), capped (an unbounded damper locks the arm while the far
side's energy is on its way), then clips the command u = tau0 - alpha v0 to
the interval where f(u) <= W (to f's minimum when W is too negative for any
u), so the predicted output never exceeds W; with an exact model it is the
energy out, and W stays >= 0.  The PC is one loop over the batch compiled by numba.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from common.params import Scalar, Vec, rows


@dataclass(frozen=True)
class PortEnergy:
    """Cumulative energies of one port (J), both non-decreasing."""

    energy_in_j: Vec  # put into the channel by this port's robot
    energy_out_j: Vec  # taken out of the channel by this port's robot
    dissipated_j: Vec  # credited: what the robot's own viscous friction dissipated (J)


def initial(batch: int) -> PortEnergy:
    z = np.zeros(batch)
    return PortEnergy(z, z.copy(), z.copy())


def figures(port_energy_j: Vec, margin_j: Vec, alpha_nms_per_rad: Vec) -> dict[str, Vec]:
    """A port's figures for the record: its net energy (J, the scheme's sign), the PC's margin and damping."""
    return {"port_energy_j": np.asarray(port_energy_j), "margin_j": margin_j, "alpha_nms_per_rad": alpha_nms_per_rad}


@dataclass(frozen=True)
class Control:
    """The PC's action over one period: command u (N m, at the tick's velocity) and damping alpha."""

    torque_nm: Vec
    alpha_nms_per_rad: Vec


@dataclass(frozen=True)
class ArmModel:
    """What the PC's prediction knows of its own arm."""

    inertia_kgm2: float
    friction_nms_per_rad: float


def tick(
    port: PortEnergy,
    power_to_robot_w: Scalar,
    friction_w: Scalar,
    far_energy_in_j: Scalar,
    tau0_nm: Scalar,
    own_damping_nms_per_rad: Scalar,
    dq_rad_s: Scalar,
    external_nm: Scalar,
    dt_s: float,
    max_nms_per_rad: Scalar,
    arm: ArmModel,
) -> tuple[PortEnergy, Vec, Control]:
    """One tick of a port, per scenario: the PO adds the last period's power (split by its sign) and
    the friction credit, W(k) = E_in_far(k - D) + E_diss(k) - E_out(k) is the energy the port may
    still give out, and the PC acts on tau0 (capped damper alpha, then u clipped to {u : f(u) <= W},
    module docstring).  Returns the port's energies, W and the PC's action.

    Where no u meets f(u) <= W the discriminant is negative, both bounds are
    f's minimiser -q1 / (2 q2), and the clip returns it.
    """
    signals = (
        port.energy_in_j, port.energy_out_j, port.dissipated_j, power_to_robot_w, friction_w, far_energy_in_j,
        tau0_nm, own_damping_nms_per_rad, dq_rad_s, external_nm, max_nms_per_rad, arm.inertia_kgm2,
        arm.friction_nms_per_rad,
    )  # fmt: skip
    out = np.empty((6, np.size(dq_rad_s)))
    _tick(rows(signals, out.shape[1]), float(dt_s), out)
    return PortEnergy(out[0], out[1], out[2]), out[3], Control(out[4], out[5])


PORT = "UniTuple(f8, 6)(" + ", ".join(["f8"] * 14) + ")"


@njit(PORT, cache=True)
def port_one(energy_in, energy_out, dissipated, power, friction_w, far_energy_in, tau0, own, v, external, cap,
             inertia, friction, dt_s):  # type: ignore[no-untyped-def]  # fmt: skip
    """`tick` for one scenario: (E_in, E_out, E_diss, W, u, alpha) after the period's power P, the friction
    power credited, the far side's E_in, tau0, the law's own damping, v0, e0, the alpha cap, D^ and c_f^."""
    energy_in = energy_in + np.maximum(-power, 0.0) * dt_s
    energy_out = energy_out + np.maximum(power, 0.0) * dt_s
    dissipated = dissipated + friction_w * dt_s
    w = far_energy_in + dissipated - energy_out
    v2dt = v * v * dt_s
    excess = tau0 * v * dt_s - w
    alpha = np.minimum(np.maximum(excess, 0.0) / np.maximum(v2dt, 1e-300), cap)
    c = own + alpha
    g = dt_s / (inertia + (c + friction) * dt_s)
    e = external - friction * v
    # f(u) / dt = (a u + b)(g u + v1e) with a = 1 - c g, b = -c g e, v1e = v0 + g e
    a, b_, v1e = 1.0 - c * g, -c * g * e, v + g * e
    q2, q1, q0 = a * g, a * v1e + b_ * g, b_ * v1e - w / dt_s
    root = math.sqrt(np.maximum(q1 * q1 - 4.0 * q2 * q0, 0.0))
    u = np.minimum(np.maximum(tau0 - alpha * v, (-q1 - root) / (2.0 * q2)), (-q1 + root) / (2.0 * q2))
    return energy_in, energy_out, dissipated, w, u, alpha


@njit("void(f8[:, :], f8, f8[:, :])", cache=True)
def _tick(signals, dt_s, out):  # type: ignore[no-untyped-def]
    """`tick` for each scenario b: signals[:, b] = `port_one`'s arguments but dt; out[:, b] its results."""
    for b in range(signals.shape[1]):
        x = signals[:, b]
        out[0, b], out[1, b], out[2, b], out[3, b], out[4, b], out[5, b] = port_one(
            x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11], x[12], dt_s
        )
