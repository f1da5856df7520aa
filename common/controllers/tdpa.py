"""Time-domain passivity approach (TDPA) on the PD position-force coupling of 4.2.

The slave tracks the delayed master with the PD law of eq. 4.2 and sends
the coupling torque back, which the master reflects (tau_mc = -tau_sc^dy);
a passivity observer and a variable-damper passivity controller sit at each
port (`common.controllers.passivity`), each side's energies travel in the
messages (`PowerMaster`, `PowerSlave`), as in the time-delay power network
of Artigas et al. 2011 and Ryu, Artigas & Preusche 2010.  With
`passivity_control` off the observers still run (a plain PD coupling whose
energies are recorded).  Each arm holds its own weight locally (G^ of the
arm's model, as the AFLC's estimates do); that potential force is outside
the network, so the observers count the coupling torque only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.controllers import passivity, pd
from common.controllers.base import Actuation, Measurement, zeros
from common.controllers.passivity import PortEnergy
from common.messages import PowerMaster, PowerSlave
from common.params import PDParams, TDPAParams, Vec


@dataclass(frozen=True)
class TDPAState:
    port: PortEnergy
    margin_j: Vec  # W(k): energy this port may still give out
    alpha_nms_per_rad: Vec  # PC damping applied over the coming period
    a_nm: Vec  # slave: the PD torque of eq. 4.2 at zero end velocity (K2 implicit), before the PC
    local_nm: Vec  # the local gravity compensation applied over the coming period (outside the network)


def init(p: TDPAParams, batch: int) -> TDPAState:
    return TDPAState(passivity.initial(batch), zeros(batch), zeros(batch), zeros(batch), zeros(batch))


def gravity_compensation(p: TDPAParams, q_rad: Vec) -> Vec:
    """-G^(q) = G0^ cos q: the arm's own weight held locally (B.30), a potential force outside the network."""
    return np.asarray(p.g_hat_nm * np.cos(q_rad))


def arm(p: TDPAParams) -> passivity.ArmModel:
    return passivity.ArmModel(p.inertia_hat_kgm2, p.friction_hat_nms_per_rad)


def port_power(st: TDPAState, m: Measurement) -> Vec:
    """Power the network gave the robot over the last period: the applied torque less the local term."""
    return np.asarray((m.tau_act_nm - st.local_nm) * m.dq_rad_s)


def master_step(
    p: TDPAParams, st: TDPAState, m: Measurement, rx: PowerSlave, dt_s: float
) -> tuple[TDPAState, Actuation, PowerMaster]:
    """tau_mc = -tau_sc^dy - alpha_m q_m', alpha_m from W_m = E_in_s(k - D) - E_out_m(k)."""
    tau0 = -np.asarray(rx.tau_fb_nm, dtype=float)
    g = gravity_compensation(p, m.q_rad)
    port, w, pc = passivity.tick(
        st.port, port_power(st, m), p.friction_credit_nms_per_rad * m.dq_rad_s**2, rx.energy_in_j,
        tau0, 0.0, m.dq_rad_s, m.tau_nm, dt_s, p.max_damping_nms_per_rad, arm(p),
    )  # fmt: skip
    u, alpha = (pc.torque_nm, pc.alpha_nms_per_rad) if p.passivity_control else (tau0, 0.0 * w)
    tx = PowerMaster(m.seq, m.t_s, m.q_rad, m.dq_rad_s, m.ddq_rad_s2, m.tau_nm, port.energy_in_j, port.energy_out_j)
    return TDPAState(port, w, alpha, st.a_nm, g), Actuation(u + g, alpha), tx


def slave_step(
    p: TDPAParams, st: TDPAState, m: Measurement, rx: PowerMaster, dt_s: float
) -> tuple[TDPAState, Actuation, PowerSlave]:
    """tau_sc = eq. 4.2 - alpha_s q_s', alpha_s from W_s = E_in_m(k - D) - E_out_s(k).

    The torque sent back is the PD torque of eq. 4.2 over the last period
    before the PC (the coupling's pull at the end velocity), so the master
    feels the coupling even while the slave's PC holds the slave back.
    """
    g = gravity_compensation(p, m.q_rad)
    gains = PDParams(p.k1_nm_per_rad, p.k2_nms_per_rad)
    tau0 = np.asarray(pd.slave_torque(gains, m.q_rad, m.dq_rad_s, rx.q_rad, rx.dq_rad_s), dtype=float)
    k2 = p.k2_nms_per_rad
    port, w, pc = passivity.tick(
        st.port, port_power(st, m), p.friction_credit_nms_per_rad * m.dq_rad_s**2, rx.energy_in_j,
        tau0, k2, m.dq_rad_s, m.tau_nm, dt_s, p.max_damping_nms_per_rad, arm(p),
    )  # fmt: skip
    u, alpha = (pc.torque_nm, pc.alpha_nms_per_rad) if p.passivity_control else (tau0, 0.0 * w)
    coupling = st.a_nm - p.k2_nms_per_rad * m.dq_rad_s  # eq. 4.2 over the last period, at its end velocity
    tx = PowerSlave(
        m.seq, m.t_s, m.q_rad, m.dq_rad_s, m.ddq_rad_s2, coupling, m.tau_nm, m.contact,
        port.energy_in_j, port.energy_out_j,
    )  # fmt: skip
    act = Actuation(u + g, k2 + alpha)
    return TDPAState(port, w, alpha, tau0 + p.k2_nms_per_rad * m.dq_rad_s, g), act, tx


def master_internals(st: TDPAState) -> dict[str, Vec]:
    """port_energy_j: net energy into the network at the master port (E_in + E_diss - E_out)."""
    net_j = st.port.energy_in_j + st.port.dissipated_j - st.port.energy_out_j
    return passivity.figures(net_j, st.margin_j, st.alpha_nms_per_rad)


def slave_internals(st: TDPAState) -> dict[str, Vec]:
    """port_energy_j: net energy taken out of the network at the slave port (E_out - E_in - E_diss)."""
    net_j = st.port.energy_out_j - st.port.energy_in_j - st.port.dissipated_j
    return passivity.figures(net_j, st.margin_j, st.alpha_nms_per_rad)
