"""The compiled AFLC halves against eqs. 4.10 and 4.12 written out in numpy, and against the node's inputs."""

import dataclasses

import numpy as np
import pytest

from common.codec import decode, encode
from common.controllers import aflc, fuzzy
from common.controllers.base import Measurement
from common.messages import MasterState, SlaveState
from common.params import AFLCParams, FuzzyParams

DT = 1e-3
ESTIMATES = dict(d_hat=0.002, c_hat=0.1, g_hat=0.3, m_hat_bar=0.01, b_hat_bar=0.4, g_hat_bar=-0.2)
RNG = np.random.default_rng(7)
B = 6


def _signals() -> tuple[np.ndarray, ...]:
    return tuple(RNG.normal(scale=0.6, size=B) for _ in range(5))


def _measurement(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, tau: np.ndarray) -> Measurement:
    return Measurement(0, 0.0, q, dq, ddq, tau, np.zeros(B, bool), np.zeros(B))


def _errors(lam: float, own: tuple, far: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eqs. 3.7-3.13: s = e' + Lambda e, q_r' = q_d' - Lambda e, q_r'' = q_d'' - Lambda e'."""
    e, de = own[0] - far[0], own[1] - far[1]
    return de + lam * e, far[1] - lam * e, far[2] - lam * de


def _premises(own: tuple, dq_r: np.ndarray, ddq_r: np.ndarray, master: bool) -> np.ndarray:
    """Appendix C's blocks (q, q'), (q', q''), (q_r', q_r''), and on the master (q, q'), (q', q'') again."""
    q, dq, ddq = own
    pairs = [(q, dq), (dq, ddq), (dq_r, ddq_r)] + ([(q, dq), (dq, ddq)] if master else [])
    return np.array([[a for a, _ in pairs], [b for _, b in pairs]]).transpose(0, 2, 1)


@pytest.mark.parametrize("scope", ["output", "fuzzy"])
def test_the_master_half_is_eq_4_12_with_the_precaution_and_law_4_13(scope: str) -> None:
    """tau_mc = D^ q_r'' + C^ q_r' + G^ + tau_fb - (M^ q'' + B^ q' + G^bar) - K_Dm s + F^, gated by contact."""
    p = AFLCParams(precaution=True, precaution_scope=scope, **ESTIMATES)  # type: ignore[arg-type]
    theta = RNG.normal(size=(B, 5, 25))
    q, dq, ddq, q_d, dq_d = _signals()
    ddq_d, tau_fb = RNG.normal(size=B), RNG.normal(size=B)
    contact = np.array([True, False] * (B // 2))
    rx = SlaveState(0, 0.0, q_d, dq_d, ddq_d, tau_fb, tau_fb, contact)
    st, act, _ = aflc.master_step(
        p, aflc.AFLCState(theta, np.zeros(B), np.zeros(B)), _measurement(q, dq, ddq, 0 * q), rx, DT
    )
    s, dq_r, ddq_r = _errors(p.lam, (q, dq), (q_d, dq_d, ddq_d))
    xi, f = fuzzy.evaluate(p.fuzzy, theta, _premises((q, dq, ddq), dq_r, ddq_r, master=True))
    base = p.d_hat * ddq_r + p.c_hat * dq_r + p.g_hat + tau_fb - (p.m_hat_bar * ddq + p.b_hat_bar * dq + p.g_hat_bar)
    base = base - p.k_dm * s
    applied = np.where(contact, f, 0.0)
    if scope == "output":
        torque, damping = np.where(contact, base + f, 0.0), np.where(contact, p.k_dm + p.b_hat_bar, 0.0)
    else:
        torque, damping = base + applied, np.full(B, p.k_dm + p.b_hat_bar)
    np.testing.assert_allclose(act.torque_nm, torque, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(act.damping_nms_per_rad, damping, rtol=0, atol=0)
    np.testing.assert_allclose(st.fuzzy_nm, applied, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(st.s, s, rtol=1e-12, atol=1e-12)
    rate = fuzzy.adaptation_rate(p.fuzzy)
    np.testing.assert_allclose(st.theta, theta - (DT * rate * s)[:, None, None] * xi, rtol=1e-12, atol=1e-15)


def test_the_slave_half_is_eq_4_10_with_law_4_11() -> None:
    """tau_sc = D^ q_r'' + C^ q_r' + G^ - tau_e - K_Ds s + F^, and theta <- theta - dt r s xi."""
    p = AFLCParams(**ESTIMATES)  # type: ignore[arg-type]
    theta = RNG.normal(size=(B, 3, 25))
    q, dq, ddq, q_d, dq_d = _signals()
    ddq_d, tau_e = RNG.normal(size=B), RNG.normal(size=B)
    rx = MasterState(0, 0.0, q_d, dq_d, ddq_d, np.zeros(B), np.zeros(B))
    st, act, _ = aflc.slave_step(
        p, aflc.AFLCState(theta, np.zeros(B), np.zeros(B)), _measurement(q, dq, ddq, tau_e), rx, DT
    )
    s, dq_r, ddq_r = _errors(p.lam, (q, dq), (q_d, dq_d, ddq_d))
    xi, f = fuzzy.evaluate(p.fuzzy, theta, _premises((q, dq, ddq), dq_r, ddq_r, master=False))
    torque = p.d_hat * ddq_r + p.c_hat * dq_r + p.g_hat - tau_e - p.k_ds * s + f
    np.testing.assert_allclose(act.torque_nm, torque, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(st.fuzzy_nm, f, rtol=1e-12, atol=1e-12)
    rate = fuzzy.adaptation_rate(p.fuzzy)
    np.testing.assert_allclose(st.theta, theta - (DT * rate * s)[:, None, None] * xi, rtol=1e-12, atol=1e-15)


def test_the_step_leaves_the_state_it_was_given_unchanged() -> None:
    """States are values: the update writes new centres, never the old state's."""
    p = AFLCParams()
    theta = RNG.normal(size=(1, 3, 25))
    before = theta.copy()
    one = np.array([0.3])
    m = Measurement(0, 0.0, one, one, one, one, np.zeros(1, bool), np.zeros(1))
    aflc.slave_step(
        p,
        aflc.AFLCState(theta, np.zeros(1), np.zeros(1)),
        m,
        MasterState(0, 0.0, 0 * one, 0 * one, 0 * one, 0 * one, 0 * one),
        DT,
    )
    np.testing.assert_array_equal(theta, before)


@pytest.mark.parametrize("robust", [False, True])
def test_a_decoded_message_of_floats_drives_each_half_as_the_simulators_arrays_do(robust: bool) -> None:
    """A node's received message holds Python floats (codec), the simulator's arrays of one: same step, bit for bit."""
    fp = FuzzyParams(update_period_s=0.01, flat_in_acceleration=robust)
    p = AFLCParams(fuzzy=fp, **ESTIMATES)  # type: ignore[arg-type]
    m = Measurement(
        3, 0.003, np.array([0.2]), np.array([-0.4]), np.array([1.1]), np.array([0.3]), np.array([True]), np.zeros(1)
    )
    to_slave = MasterState(
        3, 0.003, np.array([0.1]), np.array([0.5]), np.array([-0.7]), np.array([0.2]), np.array([0.9])
    )
    to_master = SlaveState(
        3, 0.003, np.array([0.1]), np.array([0.5]), np.array([-0.7]), np.array([0.2]), np.array([0.9]), np.array([True])
    )
    for step, init, rx in (
        (aflc.slave_step, aflc.slave_init, to_slave),
        (aflc.master_step, aflc.master_init, to_master),
    ):
        st = init(p, 1)
        st = dataclasses.replace(st, theta=RNG.normal(size=st.theta.shape))
        wire = decode(encode(rx))
        assert isinstance(wire.q_rad, float)
        a_st, a_act, _ = step(p, st, m, rx, DT)
        b_st, b_act, _ = step(p, st, m, wire, DT)
        np.testing.assert_array_equal(a_act.torque_nm, b_act.torque_nm)
        np.testing.assert_array_equal(a_st.theta, b_st.theta)
        assert not np.array_equal(a_st.theta, st.theta)  # the law moved the centres


def test_a_state_stepped_with_other_parameters_follows_them_not_the_ones_its_law_was_built_for() -> None:
    # The half carries its gains from step to step; a change of parameters (a sweep's next point) must reach it.
    p1, p2 = AFLCParams(**ESTIMATES), AFLCParams(k_dm=0.9, **ESTIMATES)  # type: ignore[arg-type]
    q, dq, ddq, q_d, dq_d = _signals()
    rx = SlaveState(0, 0.0, q_d, dq_d, q_d, dq_d, dq_d, np.ones(B, bool))
    m = _measurement(q, dq, ddq, 0 * q)
    carried, _, _ = aflc.master_step(p1, aflc.master_init(p1, B), m, rx, DT)
    assert carried.law is not None and carried.law.params is p1
    fresh = aflc.AFLCState(carried.theta, carried.s, carried.fuzzy_nm)  # the same state without its law
    _, with_law, _ = aflc.master_step(p2, carried, m, rx, DT)
    _, without_law, _ = aflc.master_step(p2, fresh, m, rx, DT)
    _, with_p1, _ = aflc.master_step(p1, carried, m, rx, DT)
    np.testing.assert_array_equal(with_law.torque_nm, without_law.torque_nm)
    assert not np.allclose(with_law.torque_nm, with_p1.torque_nm)


def test_the_recorded_theta_norm_is_the_norm_of_the_centres_after_the_step() -> None:
    # The kernel writes |theta| after its update; the record must show the centres the next tick starts from.
    p = AFLCParams(**ESTIMATES)  # type: ignore[arg-type]
    q, dq, ddq, q_d, dq_d = _signals()
    rx = MasterState(0, 0.0, q_d, dq_d, q_d, dq_d, dq_d)
    st, _, _ = aflc.slave_step(p, aflc.slave_init(p, B), _measurement(q, dq, ddq, 0 * q), rx, DT)
    assert st.theta_norm is not None
    np.testing.assert_allclose(aflc.theta_norm(st), np.sqrt((st.theta**2).sum(axis=(1, 2))), rtol=1e-12)
