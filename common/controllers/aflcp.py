"""A passive AFLC without the precaution switch (issue 11): the thesis's slave on a TDPA layer.

Slave, eq. 4.10 kept:  tau_sc = D^ q_r'' + C^ q_r' + G^ - c_e tau_e - K_Ds s + F^
with s, q_r', q_r'' of eqs. 3.7-3.13 against the delayed master, and F^ the
appendix-C fuzzy approximator (premise pairs (q, q'), (q', q''), (q_r', q_r''),
s only in the update).  Replaced: the law 4.11 by the robust law of
`robust_adapt` (projection, sigma-/e-modification, dead zone), because the
pure integrator drifts under a persistent s; and the coupling part of
tau_sc (all but G^, which holds the arm's weight locally) goes through the
passivity controller of `passivity` at the slave port, W_s = E_in_m(k - D)
+ E_diss_s + E0 - E_out_s, so no gain or adaptation can make the channel
generate energy.

Master, eq. 4.12 replaced by tau_mc = PC(tau_e^dy - b_m q_m'): the delayed
contact torque that 4.12 already reflects, and a light damper b_m through
which the operator funds the channel (in free space nothing else puts energy
in at the master, and the slave would live on its credits), under the PC at
the master port
(W_m = E_in_s(k - D) + E0 - E_out_m).  Dropped from 4.12: -K_Dm s_m (95-98 % of
AFLC1's force error: it fights the operator whenever the delayed slave is far
away), the desired impedance M^ q'' + B^ q' and the fuzzy parts F1^, F2^ with
laws 4.13-4.14 (they adapt on that same s_m); dropped with them, the
precaution switch of 5.4, which existed to stop that fight in free space.

Credits: the slave port may also give out what its own viscous friction
dissipated (c^ <= the real friction, so the slave arm plus its port stays
passive), and each port starts with a small budget E0 (passivity with an
initial stored energy), without which an arm at rest could never start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.controllers import aflc, fuzzy, passivity, robust_adapt
from common.controllers.base import Actuation, Measurement, zeros
from common.controllers.passivity import PortEnergy
from common.messages import PowerMaster, PowerSlave
from common.params import AFLCPParams, Vec

SLAVE_BLOCKS = 3  # appendix C: (q, q'), (q', q''), (q_r', q_r'')


@dataclass(frozen=True)
class MasterState:
    port: PortEnergy
    margin_j: Vec  # W_m(k): energy the master port may still give out
    alpha_nms_per_rad: Vec  # PC damping over the coming period
    local_nm: Vec  # gravity compensation applied over the coming period (outside the network)


@dataclass(frozen=True)
class SlaveState:
    port: PortEnergy
    margin_j: Vec
    alpha_nms_per_rad: Vec
    local_nm: Vec
    theta: Vec  # (B, 3, 25) output centres
    s: Vec
    fuzzy_nm: Vec


def arm(p: AFLCPParams) -> passivity.ArmModel:
    return passivity.ArmModel(p.d_hat, p.friction_hat_nms_per_rad)


def weight(p: AFLCPParams, q_rad: Vec) -> Vec:
    """-G^(q) = g^ cos q (B.30), held locally."""
    return np.asarray(p.g_hat_nm * np.cos(q_rad))


def master_init(p: AFLCPParams, batch: int) -> MasterState:
    return MasterState(passivity.initial(batch), zeros(batch), zeros(batch), zeros(batch))


def master_step(
    p: AFLCPParams, st: MasterState, m: Measurement, rx: PowerSlave, dt_s: float
) -> tuple[MasterState, Actuation, PowerMaster]:
    """tau_mc = PC(tau_e^dy) (+ g^ cos q_m if compensated); tau_h and the arm's weight are the
    external torques of the PC's prediction."""
    tau0 = np.asarray(rx.tau_fb_nm, dtype=float) - p.master_damping_nms_per_rad * m.dq_rad_s
    g = weight(p, m.q_rad) if p.master_weight_compensation else 0.0 * m.dq_rad_s
    external = m.tau_nm - weight(p, m.q_rad) + g  # tau_h and the weight left uncompensated
    port, w, pc = passivity.tick(
        st.port, (m.tau_act_nm - st.local_nm) * m.dq_rad_s, 0.0, np.asarray(rx.energy_in_j) + p.initial_energy_j,
        tau0, p.master_damping_nms_per_rad, m.dq_rad_s, external, dt_s, p.max_damping_nms_per_rad, arm(p),
    )  # fmt: skip
    tx = PowerMaster(m.seq, m.t_s, m.q_rad, m.dq_rad_s, m.ddq_rad_s2, m.tau_nm, port.energy_in_j, port.energy_out_j)
    damping = p.master_damping_nms_per_rad + pc.alpha_nms_per_rad
    return MasterState(port, w, pc.alpha_nms_per_rad, g), Actuation(pc.torque_nm + g, damping), tx


def slave_init(p: AFLCPParams, batch: int) -> SlaveState:
    z = zeros(batch)
    theta = fuzzy.initial_theta(p.fuzzy, batch, SLAVE_BLOCKS)
    return SlaveState(passivity.initial(batch), z, z, z, theta, z, z)


def slave_step(
    p: AFLCPParams, st: SlaveState, m: Measurement, rx: PowerMaster, dt_s: float
) -> tuple[SlaveState, Actuation, PowerSlave]:
    """Eq. 4.10 (appendix-C premises) under the slave port's PC; the robust law updates theta."""
    credit = p.slave_friction_credit_nms_per_rad * m.dq_rad_s**2
    gains = np.array((p.lam, p.k_ds, p.d_hat, p.c_hat, 0.0))  # G^ is held locally, outside the port
    own = (m.q_rad, m.dq_rad_s, m.ddq_rad_s2, p.tau_e_cancel * m.tau_nm)
    law, _, xi = aflc.slave_law(gains, False, p.fuzzy, st.theta, own, rx, 0.0)
    tau0, s, f_hat = law
    port, w, pc = passivity.tick(
        st.port, (m.tau_act_nm - st.local_nm) * m.dq_rad_s, credit, np.asarray(rx.energy_in_j) + p.initial_energy_j,
        tau0, p.k_ds, m.dq_rad_s, m.tau_nm, dt_s, p.max_damping_nms_per_rad, arm(p),
    )  # fmt: skip
    g = weight(p, m.q_rad)
    theta = robust_adapt.update(p.robust, st.theta, xi, s, fuzzy.adaptation_rate(p.fuzzy), dt_s)
    nxt = SlaveState(port, w, pc.alpha_nms_per_rad, g, theta, s, f_hat)
    tx = PowerSlave(
        m.seq, m.t_s, m.q_rad, m.dq_rad_s, m.ddq_rad_s2, m.tau_nm, m.tau_nm, m.contact,
        port.energy_in_j, port.energy_out_j,
    )  # fmt: skip
    return nxt, Actuation(pc.torque_nm + g, p.k_ds + pc.alpha_nms_per_rad), tx


def master_internals(st: MasterState) -> dict[str, Vec]:
    """port_energy_j: net energy into the network at the master port (E_in - E_out)."""
    return passivity.figures(st.port.energy_in_j - st.port.energy_out_j, st.margin_j, st.alpha_nms_per_rad)


def slave_internals(st: SlaveState) -> dict[str, Vec]:
    """port_energy_j: net energy out of the network at the slave port, less its friction credit."""
    net_j = st.port.energy_out_j - st.port.energy_in_j - st.port.dissipated_j
    return {
        **passivity.figures(net_j, st.margin_j, st.alpha_nms_per_rad),
        "theta_norm": np.asarray(np.sqrt((st.theta**2).sum(axis=(1, 2)))),
        "theta_max_abs": np.asarray(np.abs(st.theta).max(axis=(1, 2))),
        "s": st.s,
        "fuzzy_nm": st.fuzzy_nm,
    }
