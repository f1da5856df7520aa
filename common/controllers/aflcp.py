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

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from common.controllers import aflc, fuzzy, passivity, robust_adapt
from common.controllers.base import Actuation, Measurement, zeros
from common.controllers.passivity import PortEnergy
from common.messages import PowerMaster, PowerSlave
from common.params import AFLCPParams, Vec, built_once, rows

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
    batch = st.theta.shape[0]
    signals = rows(
        (m.q_rad, m.dq_rad_s, m.ddq_rad_s2, m.tau_nm, rx.q_rad, rx.dq_rad_s, rx.ddq_rad_s2, m.tau_act_nm,
         st.local_nm, st.port.energy_in_j, st.port.energy_out_j, st.port.dissipated_j, rx.energy_in_j),
        batch,
    )  # fmt: skip
    theta, xi, out = np.empty(st.theta.shape), np.empty(st.theta.shape), np.empty((9, batch))
    _slave(
        np.array((p.lam, p.k_ds, p.d_hat, p.c_hat)), signals, built_once(_cached_constants, _constants, p, batch),
        robust_adapt.leaks(p.robust), p.robust.modification == "e", *fuzzy.sets_of(p.fuzzy).args,
        np.ascontiguousarray(st.theta, dtype=float), xi, theta, float(dt_s), out,
    )  # fmt: skip
    port = PortEnergy(out[0], out[1], out[2])
    nxt = SlaveState(port, out[3], out[5], out[6], theta, out[7], out[8])
    tx = PowerSlave(
        m.seq, m.t_s, m.q_rad, m.dq_rad_s, m.ddq_rad_s2, m.tau_nm, m.tau_nm, m.contact,
        port.energy_in_j, port.energy_out_j,
    )  # fmt: skip
    return nxt, Actuation(out[4] + out[6], p.k_ds + out[5]), tx


def _constants(p: AFLCPParams, batch: int) -> Vec:
    """The slave kernel's per-scenario parameters (built once per parameter values): friction credit c^,
    c_e, E0, alpha cap, D^ and c_f^ of the PC, the robust law's delta, sigma, theta_max and rate, g^."""
    rp = p.robust
    values = (p.slave_friction_credit_nms_per_rad, p.tau_e_cancel, p.initial_energy_j, p.max_damping_nms_per_rad,
              p.d_hat, p.friction_hat_nms_per_rad, rp.dead_zone, rp.sigma, rp.theta_max_nm,
              fuzzy.adaptation_rate(p.fuzzy), p.g_hat_nm)  # fmt: skip
    return rows(values, batch)


_cached_constants = lru_cache(maxsize=16)(_constants)


@njit(
    "void(f8[:], f8[:, :], f8[:, :], b1, b1, f8[:], f8, f8, i8[:], i8[:], f8[:, :, :], f8[:, :, :], f8[:, :, :], f8,"
    " f8[:, :])",
    cache=True,
)
def _slave(gains, signals, constants, leak_on, e_mod, centres, inv_sigma, scale, first, second, theta, xi, after,
           dt_s, out):  # type: ignore[no-untyped-def]  # fmt: skip
    """`slave_step` per scenario b: the errors and F^ (`aflc._scenario`), tau0 of eq. 4.10 without G^,
    the port (`passivity.port_one`), the weight g^ cos q, and the robust law into `after`.
    gains = (Lambda, K_Ds, D^, C^); signals[:, b] = (q, q', q'', tau_e, q_d, q_d', q_d'', the torque
    applied, the local part of it, the port's E_in, E_out, E_diss, the master's E_in); constants as
    `_constants`; out[:, b] = (E_in, E_out, E_diss, W, u, alpha, the weight, s, F^)."""
    lam, k_ds, d_hat, c_hat = gains[0], gains[1], gains[2], gains[3]
    for b in range(signals.shape[1]):
        x, c = signals[:, b], constants[:, b]
        q, dq = x[0], x[1]
        s, dq_r, ddq_r, f = aflc._scenario(
            lam, q, dq, x[2], x[4], x[5], x[6], False, False, centres, inv_sigma, scale, first, second, theta[b], xi[b]
        )
        tau0 = aflc.eq_4_10(d_hat, c_hat, 0.0, k_ds, s, dq_r, ddq_r, f, c[1] * x[3])
        port = passivity.port_one(
            x[9], x[10], x[11], (x[7] - x[8]) * dq, c[0] * dq**2, x[12] + c[2], tau0, k_ds, dq, x[3], c[3], c[4], c[5],
            dt_s,
        )  # fmt: skip
        out[0, b], out[1, b], out[2, b], out[3, b], out[4, b], out[5, b] = port
        out[6, b], out[7, b], out[8, b] = c[10] * math.cos(q), s, f
        robust_adapt.update_one(c[6], c[7], c[8], c[9], leak_on, e_mod, theta[b], xi[b], s, dt_s, after[b])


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
