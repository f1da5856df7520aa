"""Adaptive fuzzy logic controller (ch. 3, 4.5, appendix C).

Slave, eq. 4.10: tau_sc = D^ q_r'' + C^ q_r' + G^ - tau_e - K_Ds s + F^(q_r'', q_r', q, q', q'')
Master, eq. 4.12: tau_mc = D^ q_r'' + C^ q_r' + G^ + tau_e^dy - (M^ q'' + B^ q' + G^bar)
                           - K_Dm s + F1^(q_r'', q_r', q, q', q'') + F2^(q'', q', q)
with s = e' + Lambda e, q_r' = q_d' - Lambda e, q_r'' = q_d'' - Lambda e'
(eqs. 3.7-3.13, 3.33-3.39).  q_d is the delayed far-side position.
Every fuzzy approximator is a sum of two-input `flcGauss` blocks (4.5,
appendix C).  Premises "appendix_c": each block takes a signal and its
derivative as X(1), X(2) (appendix C: "position", "velocity"), and s enters
only the update:
    slave F^ (4.10):   (q, q'), (q', q''), (q_r', q_r'')          3 blocks
    master F1^ (4.12): (q, q'), (q', q''), (q_r', q_r'')          3 blocks
    master F2^ (4.12): (q, q'), (q', q'')                         2 blocks
Premises "xs": one block (x_i, s) per argument (5 slave, 5 + 3 master).
Parameters follow theta' = -s xi / (Gamma h) (4.11, 4.13, 4.14).

Precaution (AFLC1, 5.4): while the slave reports no contact, the master
output is forced to zero ("output" scope, the thesis's reading), or only
its fuzzy part ("fuzzy" scope).  Adaptation runs either way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from common.controllers import fuzzy
from common.controllers.base import Actuation, Measurement
from common.messages import MasterState, SlaveState
from common.params import AFLCParams, FuzzyParams, Scalar, Vec, built_once, rows

BLOCKS = {"appendix_c": (3, 5), "xs": (5, 8)}  # (slave, master) blocks per premise reading
# (block, premise) whose signal is an acceleration, the arm's own q'' or q_r'' = q_d'' - Lambda e'
# (premise 0: X(1), 1: X(2)), per reading, (slave, master); kept flat by the robust update's projection:
ACCELERATION_PREMISES = {
    "appendix_c": (((1, 1), (2, 1)), ((1, 1), (2, 1), (4, 1))),
    "xs": (((0, 0), (4, 0)), ((0, 0), (4, 0), (5, 0))),
}


@dataclass(frozen=True)
class Law:
    """A half's constants over a run, from its parameters, batch and period (read, never written):
    the gains of its kernel, the blocks' fixed arrays (`fuzzy.Sets.args`), dt r per scenario, the
    premise reading, whether the robust update adapts, and the half's acceleration premises."""

    params: AFLCParams
    dt_s: float
    gains: Vec
    sets: tuple[Vec, float, float, np.ndarray, np.ndarray]
    step: Vec
    xs: bool
    robust: bool
    flat: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class AFLCState:
    theta: Vec  # (B, blocks, 25) output centres
    s: Vec  # sliding variable of the last tick (for the record)
    fuzzy_nm: Vec  # fuzzy output of the last tick as applied (N m)
    law: Law | None = None  # built on the first step, carried on
    theta_norm: Vec | None = None  # |theta| per scenario, as the step computed it (None: not kept)


SCENARIO = "UniTuple(f8, 4)(f8, f8, f8, f8, f8, f8, f8, b1, b1, f8[:], f8, f8, i8[:], i8[:], f8[:, :], f8[:, :])"


@njit(SCENARIO, cache=True)
def _scenario(lam, q, dq, ddq, q_d, dq_d, ddq_d, master, xs, centres, inv_sigma, scale, first, second, theta, xi):  # type: ignore[no-untyped-def]
    """One scenario: the errors of eqs. 3.7-3.13, each block's premises as the module docstring lists
    them, and the fuzzy output (`fuzzy.block`, xi written per block).  Returns (s, q_r', q_r'', F^)."""
    e, de = q - q_d, dq - dq_d
    s = de + lam * e
    dq_r = dq_d - lam * e
    ddq_r = ddq_d - lam * de
    n = theta.shape[0]
    x1, x2 = np.empty(n), np.empty(n)
    if xs:
        x1[0], x1[1], x1[2], x1[3], x1[4] = ddq_r, dq_r, q, dq, ddq
        if master:
            x1[5], x1[6], x1[7] = ddq, dq, q
        x2[:] = s
    else:
        x1[0], x2[0], x1[1], x2[1], x1[2], x2[2] = q, dq, dq, ddq, dq_r, ddq_r
        if master:
            x1[3], x2[3], x1[4], x2[4] = q, dq, dq, ddq
    f = 0.0
    for k in range(n):
        f += fuzzy.block(x1[k], x2[k], centres, inv_sigma, scale, first, second, theta[k], xi[k])
    return s, dq_r, ddq_r, f


@njit("f8(f8, f8, f8, f8, f8)", cache=True)
def _model(d_hat, c_hat, g_hat, dq_r, ddq_r):  # type: ignore[no-untyped-def]
    """The model term D^ q_r'' + C^ q_r' + G^ of eqs. 4.10 and 4.12 (0 when every estimate is)."""
    return 0.0 if d_hat == 0.0 and c_hat == 0.0 and g_hat == 0.0 else d_hat * ddq_r + c_hat * dq_r + g_hat


@njit("f8(f8, f8, f8, f8, f8, f8, f8, f8, f8)", cache=True)
def eq_4_10(d_hat, c_hat, g_hat, k_d, s, dq_r, ddq_r, f, tau_e):  # type: ignore[no-untyped-def]
    """Eq. 4.10 for one scenario: tau_sc = D^ q_r'' + C^ q_r' + G^ - tau_e - K_Ds s + F^."""
    return _model(d_hat, c_hat, g_hat, dq_r, ddq_r) - tau_e - k_d * s + f


@njit("f8(f8[:, :])", cache=True)
def _norm(theta):  # type: ignore[no-untyped-def]
    """|theta|, the Euclidean norm over one scenario's blocks and rules."""
    total = 0.0
    for k in range(theta.shape[0]):
        for r in range(theta.shape[1]):
            total += theta[k, r] * theta[k, r]
    return math.sqrt(total)


@njit(
    "void(f8[:], f8[:, :], f8[:, :], b1, f8[:], f8, f8, i8[:], i8[:], f8[:, :, :], f8[:, :, :], f8[:], f8[:, :])",
    cache=True,
)
def _slave_law(gains, own, far, xs, centres, inv_sigma, scale, first, second, theta, xi, step, out):  # type: ignore[no-untyped-def]
    """Eq. 4.10 per scenario: out = (tau_sc, s, F^, |theta|); then theta <- theta - step s xi in place
    (4.11; step = dt r, 0 for none), |theta| the norm after it.  gains = (Lambda, K_Ds, D^, C^, G^);
    own = (q, q', q'', tau_e), far (3, B)."""
    lam, k_d, d_hat, c_hat, g_hat = gains[0], gains[1], gains[2], gains[3], gains[4]
    for b in range(own.shape[1]):
        s, dq_r, ddq_r, f = _scenario(
            lam, own[0, b], own[1, b], own[2, b], far[0, b], far[1, b], far[2, b], False, xs,
            centres, inv_sigma, scale, first, second, theta[b], xi[b],
        )  # fmt: skip
        out[0, b], out[1, b], out[2, b] = eq_4_10(d_hat, c_hat, g_hat, k_d, s, dq_r, ddq_r, f, own[3, b]), s, f
        fuzzy.descend(theta[b], xi[b], step[b] * s)
        out[3, b] = _norm(theta[b])


@njit(
    "void(f8[:], b1, b1, f8[:, :], f8[:, :], b1, f8[:], f8, f8, i8[:], i8[:], f8[:, :, :], f8[:, :, :], f8[:],"
    " f8[:, :])",
    cache=True,
)
def _master_law(  # type: ignore[no-untyped-def]
    gains, precaution, scope_fuzzy, own, far, xs, centres, inv_sigma, scale, first, second, theta, xi, step, out
):
    """Eq. 4.12 per scenario with the precaution of 5.4: out = (tau_mc, damping, s, F^ as applied, |theta|);
    then theta <- theta - step s xi in place (4.13-4.14), |theta| the norm after it.  gains = (Lambda,
    K_Dm, D^, C^, G^, M^bar, B^bar, G^bar); with `precaution` no contact zeroes the output (with
    `scope_fuzzy`, its fuzzy part); own = (q, q', q''); far = (q_d, q_d', q_d'', tau_fb, contact)."""
    lam, k_d, d_hat, c_hat, g_hat = gains[0], gains[1], gains[2], gains[3], gains[4]
    m_bar, b_bar, g_bar = gains[5], gains[6], gains[7]
    for b in range(own.shape[1]):
        q, dq, ddq = own[0, b], own[1, b], own[2, b]
        s, dq_r, ddq_r, f = _scenario(
            lam, q, dq, ddq, far[0, b], far[1, b], far[2, b], True, xs,
            centres, inv_sigma, scale, first, second, theta[b], xi[b],
        )  # fmt: skip
        model = _model(d_hat, c_hat, g_hat, dq_r, ddq_r)
        impedance = 0.0 if m_bar == 0.0 and b_bar == 0.0 and g_bar == 0.0 else m_bar * ddq + b_bar * dq + g_bar
        base = model + far[3, b] - impedance - k_d * s
        gate = not precaution or far[4, b] != 0.0
        applied = f if gate else 0.0
        if gate or scope_fuzzy:
            out[0, b], out[1, b] = base + applied, k_d + b_bar
        else:
            out[0, b], out[1, b] = 0.0, 0.0
        out[2, b], out[3, b] = s, applied
        fuzzy.descend(theta[b], xi[b], step[b] * s)
        out[4, b] = _norm(theta[b])


def theta_norm(st: AFLCState) -> Vec:
    """Euclidean norm of all adaptive parameters per scenario, for the record (the step's, when it kept it)."""
    if st.theta_norm is not None:
        return st.theta_norm
    norms = np.empty(st.theta.shape[0])
    _norms(np.asarray(st.theta, dtype=float), norms)
    return norms


@njit("void(f8[:, :, :], f8[:])", cache=True)
def _norms(theta, out):  # type: ignore[no-untyped-def]
    """out[b] = |theta[b]| for every scenario."""
    for b in range(theta.shape[0]):
        out[b] = _norm(theta[b])


def slave_init(p: AFLCParams, batch: int) -> AFLCState:
    z = np.zeros(batch)
    return AFLCState(fuzzy.initial_theta(p.fuzzy, batch, BLOCKS[p.premises][0]), z, z)


def _appendix_c_step(fp: FuzzyParams, batch: int, dt_s: float) -> Vec:
    """dt r per scenario for appendix C's law inside the step kernels; 0 when the robust law (or none) adapts
    (built once per parameter values; read, never written)."""
    return built_once(_cached_step, _build_step, fp, batch, dt_s)


def _build_step(fp: FuzzyParams, batch: int, dt_s: float) -> Vec:
    rate = 0.0 if fuzzy.is_robust(fp) else fuzzy.adaptation_rate(fp)
    return np.multiply(dt_s, rate, out=np.empty(batch))


_cached_step = lru_cache(maxsize=32)(_build_step)


def _law(p: AFLCParams, st: AFLCState, dt_s: float, *, master: bool) -> Law:
    """The state's `Law` when it was built for these parameters and period, else a new one."""
    law = st.law
    if law is not None and law.params is p and law.dt_s == dt_s:
        return law
    gains = (p.lam, p.k_dm, p.d_hat, p.c_hat, p.g_hat, p.m_hat_bar, p.b_hat_bar, p.g_hat_bar) if master else (
        p.lam, p.k_ds, p.d_hat, p.c_hat, p.g_hat)  # fmt: skip
    step = _appendix_c_step(p.fuzzy, st.theta.shape[0], dt_s)
    flat = ACCELERATION_PREMISES[p.premises][1 if master else 0]
    sets = fuzzy.sets_of(p.fuzzy).args
    return Law(p, dt_s, np.array(gains, dtype=float), sets, step, p.premises == "xs", fuzzy.is_robust(p.fuzzy), flat)


def _adapted(
    p: AFLCParams, law: Law, before: Vec, after: Vec, xi: Vec, s: Vec, norm: Vec, dt_s: float
) -> tuple[Vec, Vec | None]:
    """The centres after the step and their norm: the kernel's appendix-C update and the |theta| it wrote,
    or the robust update of the old centres (its norm left to `theta_norm`)."""
    if law.robust:
        return fuzzy.robust_update(p.fuzzy, before, xi, s, dt_s, law.flat), None
    return after, norm


def slave_law(
    gains: Vec,
    xs: bool,
    fp: FuzzyParams,
    theta: Vec,
    own: tuple[Scalar, ...],
    rx: MasterState,
    step: Vec,
    sets: tuple[Vec, float, float, np.ndarray, np.ndarray] | None = None,
) -> tuple[Vec, Vec, Vec]:
    """Eq. 4.10 over the batch: rows (tau_sc, s, F^, |theta| after the update), the centres after
    appendix C's update by `step` (dt r per scenario, 0 for none; in a copy), and the basis xi.
    gains = (Lambda, K_Ds, D^, C^, G^); own = (q, q', q'', tau_e) per scenario; rx the delayed master;
    sets: `fuzzy.sets_of(fp).args`, when the caller keeps them."""
    batch = theta.shape[0]
    signals = rows((*own, rx.q_rad, rx.dq_rad_s, rx.ddq_rad_s2), batch)
    after, xi, out = np.array(theta, dtype=float), np.empty(theta.shape), np.empty((4, batch))
    _slave_law(gains, signals[:4], signals[4:], xs, *(sets or fuzzy.sets_of(fp).args), after, xi, step, out)
    return out, after, xi


def slave_step(
    p: AFLCParams, st: AFLCState, m: Measurement, rx: MasterState, dt_s: float
) -> tuple[AFLCState, Actuation, SlaveState]:
    """Eq. 4.10 with adaptive law 4.11; tau_e is measured and cancelled."""
    law = _law(p, st, dt_s, master=False)
    own = (m.q_rad, m.dq_rad_s, m.ddq_rad_s2, m.tau_nm)
    out, theta, xi = slave_law(law.gains, law.xs, p.fuzzy, st.theta, own, rx, law.step, law.sets)
    tau, s, f, kept = out
    theta, norm = _adapted(p, law, st.theta, theta, xi, s, kept, dt_s)
    tx = SlaveState(m.seq, m.t_s, m.q_rad, m.dq_rad_s, m.ddq_rad_s2, m.tau_nm, m.tau_nm, m.contact)
    return AFLCState(theta, s, f, law, norm), Actuation(tau, p.k_ds), tx


def master_init(p: AFLCParams, batch: int) -> AFLCState:
    z = np.zeros(batch)
    return AFLCState(fuzzy.initial_theta(p.fuzzy, batch, BLOCKS[p.premises][1]), z, z)


def master_step(
    p: AFLCParams, st: AFLCState, m: Measurement, rx: SlaveState, dt_s: float
) -> tuple[AFLCState, Actuation, MasterState]:
    """Eq. 4.12 with laws 4.13-4.14, and the precaution switch of 5.4."""
    batch = st.theta.shape[0]
    law = _law(p, st, dt_s, master=True)
    far_signals = (rx.q_rad, rx.dq_rad_s, rx.ddq_rad_s2, rx.tau_fb_nm, rx.contact)
    signals = rows((m.q_rad, m.dq_rad_s, m.ddq_rad_s2, *far_signals), batch)
    own, far = signals[:3], signals[3:]
    theta, xi, out = np.array(st.theta, dtype=float), np.empty(st.theta.shape), np.empty((5, batch))
    _master_law(
        law.gains, p.precaution, p.precaution_scope == "fuzzy", own, far, law.xs,
        *law.sets, theta, xi, law.step, out,
    )  # fmt: skip
    tau, damping, s, f, kept = out
    theta, norm = _adapted(p, law, st.theta, theta, xi, s, kept, dt_s)
    tx = MasterState(m.seq, m.t_s, m.q_rad, m.dq_rad_s, m.ddq_rad_s2, m.tau_nm, rx.tau_fb_nm)
    return AFLCState(theta, s, f, law, norm), Actuation(tau, damping), tx


def internals(st: AFLCState) -> dict[str, Vec]:
    return {"theta_norm": theta_norm(st), "s": st.s, "fuzzy_nm": st.fuzzy_nm}
