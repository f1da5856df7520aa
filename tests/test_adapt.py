"""Adaptation you can watch: the model error, the laws, and `teleop adapt`."""

import csv
import math

import numpy as np
import pytest

from common import learning, plant
from common.controllers import aflc, fuzzy
from common.controllers.base import Measurement
from common.messages import MasterState, prior_master
from common.params import AFLCParams, FuzzyParams, PlantParams, RobustAdaptParams, SimParams, env_preset
from common.simulator import Setup, simulate
from teleop import adapt, cli

DT = 1e-3


def test_model_error_is_the_command_the_true_arm_needed():
    """From the recorded motion and the true plant alone, tau* equals the torque that was commanded
    plus the external torque (payload, Coulomb friction and a 30 % weak actuator all unknown)."""
    p = PlantParams(payload_kg=0.2, payload_time_s=0.3, coulomb_nm=0.05, stribeck_nm=0.03, actuator_gain=0.7)
    rng = np.random.default_rng(1)
    n = 1000
    tau, ext = 0.6 * np.sin(np.arange(n) * 0.02)[:, None], rng.normal(0.0, 0.05, (n, 1))
    s = plant.initial_state(1)
    q, dq = np.zeros((n, 1)), np.zeros((n, 1))
    for k in range(n):
        q[k], dq[k] = s.q_rad, s.dq_rad_s
        s = plant.step(p, s, tau[k], 0.0, DT, external_nm=ext[k])
    t = np.arange(n) * DT
    need = learning.model_error_nm(p, t, q, dq, ext, DT)
    moving = dq[1:, 0] != 0.0  # stuck, any torque within the static friction would have held it: no single need
    assert moving.mean() > 0.9
    np.testing.assert_allclose(need[:-1][moving], (tau + ext)[:-1][moving], atol=1e-9)


def _slave_holding(fp: FuzzyParams, payload_kg: float, seconds: float) -> tuple[np.ndarray, float]:
    """The AFLC slave alone, no delay, holding q = 0 (a still master) under an unknown payload."""
    p, arm = AFLCParams(fuzzy=fp), PlantParams(payload_kg=payload_kg)
    st, s = aflc.slave_init(p, 1), plant.initial_state(1)
    still = MasterState(0, 0.0, np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
    out = []
    for k in range(int(round(seconds / DT))):
        m = Measurement(k, k * DT, s.q_rad, s.dq_rad_s, s.ddq_rad_s2, np.zeros(1), np.zeros(1, bool), s.tau_act_nm)
        st, act, _ = aflc.slave_step(p, st, m, still, DT)
        out.append(st.fuzzy_nm[0])
        s = plant.step(arm, s, np.asarray(act.torque_nm), act.damping_nms_per_rad, DT)
    return np.array(out), float(-plant.gravity_torque(arm, np.zeros(1))[0])


def test_adaptive_block_converges_to_a_known_model_error_at_the_rate_its_law_predicts():
    """Holding still under a payload, the unknown is the weight tau* = -G(0).  With F~ = F^ - tau*,
    theta' = -r s xi gives F~' = -r |xi|^2 s, and the arm (K + c) q' = -K Lambda q + F~ (its inertia
    negligible at these rates), s = q' + Lambda q: a linear pair whose solution F^ must follow."""
    fp = FuzzyParams(update_period_s=0.1)  # r = 1 / (Gamma h) = 0.1 1/s
    f_hat, target = _slave_holding(fp, 0.05, 12.0)
    rest, gains = _rest(), np.array((2.0, 2.0, 0.0, 0.0, 0.0))  # Lambda = 2; xi does not depend on the gains
    own = (rest.q_rad, rest.dq_rad_s, rest.ddq_rad_s2, rest.tau_nm)
    _, _, xi = aflc.slave_law(gains, False, fp, fuzzy.initial_theta(fp, 1, 3), own, prior_master(1), np.zeros(1))
    kappa = fuzzy.adaptation_rate(fp) * float((xi**2).sum())
    k_d, c, lam = 2.0, 0.15, 2.0
    a = np.array([[-k_d * lam, 1.0], [-kappa * lam * c, -kappa]]) / (k_d + c)
    for t in (2.0, 6.0, 12.0):
        _, f_err = _expm(a * t) @ np.array([0.0, -target])
        assert f_hat[int(round(t / DT)) - 1] == pytest.approx(target + f_err, abs=0.03 * target)
    assert f_hat[-1] > 0.3 * target  # it has learnt a good part of the weight, not drifted elsewhere


def _expm(a: np.ndarray) -> np.ndarray:
    """exp(A) of a diagonalisable matrix."""
    w, v = np.linalg.eig(a)
    return np.real(v @ np.diag(np.exp(w)) @ np.linalg.inv(v))


def _rest() -> Measurement:
    z = np.zeros(1)
    return Measurement(0, 0.0, z, z, z, z, np.zeros(1, bool), z)


def _aflc_trace(fp: FuzzyParams, batch: int = 1):
    setup = Setup("aflc2", batch, AFLCParams(precaution=False, fuzzy=fp), env=env_preset("soft"),
                  sim=SimParams(duration_s=1.5))  # fmt: skip
    return simulate(setup)


def test_adaptation_off_is_exactly_the_controller_without_its_fuzzy_part():
    """Gamma = inf: theta stays at its initial zero, so the slave applies -tau_e - K_Ds s and nothing more."""
    trace = _aflc_trace(FuzzyParams(gamma=math.inf))
    assert np.all(trace.slave["fuzzy_nm"] == 0.0) and np.all(trace.master["fuzzy_nm"] == 0.0)
    s_prev = trace.slave["s"]
    np.testing.assert_array_equal(trace.signals["tau_sc"], -trace.signals["tau_e"] - 2.0 * s_prev)


def test_laws_batched_side_by_side_equal_each_law_run_alone():
    """The study runs off, thesis and robust in one batch: every column must be that law run alone
    in a batch of its own, bit for bit (no scenario leaks into another)."""
    laws = ("off", "thesis", "robust")
    batched = _aflc_trace(adapt.batched_fuzzy(FuzzyParams(), laws), batch=3 * len(laws))
    for j, law in enumerate(laws):
        alone = _aflc_trace(adapt.batched_fuzzy(FuzzyParams(), (law,)), batch=3)
        np.testing.assert_array_equal(batched.signals["q_s"][:, j], alone.signals["q_s"][:, 0])


def test_robust_update_with_nothing_on_is_appendix_c_law():
    """No leakage, no dead zone, an infinite box and no flattening: the same step as eq. 3.29's,
    to rounding (the product is associated differently)."""
    law = adapt.law_params(FuzzyParams(), "thesis_1khz")
    rng = np.random.default_rng(3)
    theta, xi, s = rng.normal(size=(4, 3, 25)), rng.random((4, 3, 25)), rng.normal(size=4)
    robust = fuzzy.robust_update(law, theta, xi, s, DT)
    np.testing.assert_allclose(robust, fuzzy.adapt(law, theta, xi, s, DT), rtol=0, atol=1e-15)
    assert not np.array_equal(robust, theta)


def test_projection_keeps_every_centre_in_its_box():
    """However large s grows, the box projection holds each output centre within +-theta_max."""
    fp = FuzzyParams(update_period_s=0.001, robust=RobustAdaptParams(theta_max_nm=0.5, sigma=0.0))
    theta, xi = np.zeros((1, 3, 25)), np.full((1, 3, 25), 1 / 25)
    for _ in range(200):
        theta = fuzzy.adapt(fp, theta, xi, np.array([1e3]), DT)
    assert np.max(np.abs(theta)) == pytest.approx(0.5)


def test_leakage_pulls_the_centres_back_at_rate_sigma_without_error():
    """sigma-modification with s = 0: theta' = -r sigma theta, so after 1 s at r sigma = 1 it is e^-1 of itself."""
    fp = FuzzyParams(update_period_s=0.001, robust=RobustAdaptParams(theta_max_nm=math.inf, sigma=0.1))
    theta = np.ones((1, 3, 25))
    for _ in range(1000):
        theta = fuzzy.adapt(fp, theta, np.full((1, 3, 25), 1 / 25), np.zeros(1), DT)
    assert theta[0, 0, 0] == pytest.approx(math.exp(-1.0), rel=1e-3)


def test_flat_projection_makes_a_block_blind_to_the_arms_own_acceleration():
    """Kept flat along q'', a block's output is the same for any q'': it cannot close the one-tick loop
    D q''(k+1) = dF/dq'' q''(k) through the arm."""
    fp = FuzzyParams(flat_in_acceleration=True)
    rng = np.random.default_rng(0)
    theta = fuzzy.adapt(fp, rng.normal(size=(1, 3, 25)), rng.random((1, 3, 25)), np.ones(1), DT, ((1, 1),))
    outs = {float(fuzzy.evaluate(fp, theta[:, 1:2], np.array([[[0.3]], [[a]]]))[1][0]) for a in (-2, 0, 0.4)}
    assert max(outs) - min(outs) < 1e-12


def test_teleop_adapt_writes_the_csv_with_its_columns(tmp_path):
    """The study's table is read by others: adapt.csv holds the columns the issue names, one row per run."""
    code = cli.main(["adapt", "--out", str(tmp_path), "--controllers", "pd", "--cases", "coulomb", "--duration", "1",
                     "--no-plots", "--workers", "1"])  # fmt: skip
    assert code == 0
    with open(tmp_path / "adapt.csv") as f:
        rows = list(csv.DictReader(f))
    need = {"controller", "case", "adaptation", "position_rms_rad", "force_rel_contact", "verdict", "learn_s",
            "fuzzy_share"}  # fmt: skip
    assert need <= set(rows[0]) and [(r["controller"], r["case"]) for r in rows] == [("pd", "coulomb")]
    assert (tmp_path / "adapt.md").read_text().startswith("| controller |")


def test_teleop_adapt_rejects_an_unknown_case_in_one_line(capsys):
    assert cli.main(["adapt", "--cases", "anvil", "--no-plots"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
