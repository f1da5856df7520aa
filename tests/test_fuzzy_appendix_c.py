"""The fuzzy blocks as appendix C's flcGauss computes them, and the AFLC's adaptation rate."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from common import metrics
from common.controllers import fuzzy
from common.params import AFLCParams, EnvParams, FuzzyParams, HumanParams, SimParams
from common.simulator import Setup, simulate

FP = FuzzyParams()


def flc_gauss_reference(x1: float, x2: float) -> np.ndarray:
    """Appendix C's loop over the 25 rules, transcribed: xi = mu / den."""
    centres = np.linspace(-1.0, 1.0, 5)
    mu = np.zeros(25)
    for k, (r1, r2) in enumerate(fuzzy.RULES):
        mu1 = math.exp(-(((x1 - centres[r1 - 1]) / 0.2) ** 2))
        if (r1 == 1 and x1 < -1.0) or (r1 == 5 and x1 > 1.0):
            mu1 = 1.0
        mu2 = math.exp(-(((x2 - centres[r2 - 1]) / 0.2) ** 2))
        if (r2 == 1 and x2 < -1.0) or (r2 == 5 and x2 > 1.0):
            mu2 = 1.0
        mu[k] = mu1 * mu2
    return mu / mu.sum()


def test_rules_table_pairs_every_set_of_both_inputs_once():
    """Appendix C's 25 rules are the full 5 x 5 grid, each pair once."""
    assert sorted(fuzzy.RULES) == [(a, b) for a in range(1, 6) for b in range(1, 6)]


def test_basis_matches_appendix_c_loop_on_a_grid_including_beyond_the_ends():
    """Product inference, centre average and the end sets held at 1 past +-1, rule by rule."""
    grid = np.array([-2.5, -1.2, -1.0, -0.7, -0.3, 0.0, 0.1, 0.45, 0.9, 1.0, 1.05, 3.0])
    x1, x2 = (g.ravel() for g in np.meshgrid(grid, grid))
    xi = fuzzy.basis(FP, x1[:, None], x2[:, None])[:, 0, :]
    expected = np.array([flc_gauss_reference(a, b) for a, b in zip(x1, x2, strict=True)])
    np.testing.assert_allclose(xi, expected, rtol=1e-12, atol=1e-15)


def test_per_call_update_steps_each_centre_by_minus_s_xi_over_gamma():
    """With h = dt, one step is appendix C's tempOutput = y_bar - s Xi / capGamma."""
    fp = dataclasses.replace(FP, update_period_s=0.001)
    xi = fuzzy.basis(fp, np.array([[0.3]]), np.array([[0.1]]))
    theta = np.zeros((1, 1, 25))
    s = np.array([0.7])
    nxt = fuzzy.adapt(fp, theta, xi, s, 0.001)
    np.testing.assert_allclose(nxt, theta - 0.7 * xi / 100.0)


def test_block_output_moves_toward_minus_s_xi_at_the_documented_rate():
    """theta' = -s xi / (Gamma h): after t seconds at fixed xi and s the output has moved by -s |xi|^2 t / (Gamma h)."""
    fp = dataclasses.replace(FP, update_period_s=0.1)
    xi = fuzzy.basis(fp, np.array([[0.3]]), np.array([[-0.2]]))
    theta = np.zeros((1, 1, 25))
    s, dt, n = np.array([0.5]), 0.001, 2000
    for _ in range(n):
        theta = fuzzy.adapt(fp, theta, xi, s, dt)
    moved = float(fuzzy.evaluate(fp, theta, np.array([[[0.3]], [[-0.2]]]))[1][0])
    predicted = -0.5 * float((xi**2).sum()) * n * dt / (fp.gamma * fp.update_period_s)
    assert math.isclose(moved, predicted, rel_tol=1e-9)
    assert fuzzy.adaptation_rate(fp) == 1.0 / (100.0 * 0.1)


def _aflc_run(fp: FuzzyParams, premises: str = "appendix_c"):
    cp = AFLCParams(precaution=False, premises=premises, fuzzy=fp)  # type: ignore[arg-type]
    setup = Setup(
        "aflc2", 1, controller_params=cp, env=EnvParams(1.8), human=HumanParams(), sim=SimParams(duration_s=3.0)
    )
    with np.errstate(all="ignore"):
        tr = simulate(setup)
    return (
        metrics.fuzzy_share(tr.master["fuzzy_nm"], tr.signals["tau_mc"])[0],
        metrics.fuzzy_share(tr.slave["fuzzy_nm"], tr.signals["tau_sc"])[0],
    )


def test_fuzzy_share_is_zero_when_gamma_is_infinite():
    """Gamma = inf freezes the output centres at 0: the fuzzy part adds no torque on either side."""
    assert _aflc_run(dataclasses.replace(FP, gamma=math.inf)) == (0.0, 0.0)


def test_faster_adaptation_gives_the_fuzzy_part_a_larger_share():
    """The share is what the rate buys: 10x the rate, a larger fuzzy share on both sides."""
    slow = _aflc_run(dataclasses.replace(FP, update_period_s=1.0))
    fast = _aflc_run(dataclasses.replace(FP, update_period_s=0.1))
    assert fast[0] > slow[0] and fast[1] > slow[1]


def test_the_xs_reading_is_kept_as_an_option():
    """premises='xs' (one (x_i, s) block per argument) still runs and adapts."""
    share = _aflc_run(dataclasses.replace(FP, update_period_s=0.1), premises="xs")
    assert share[1] > 0.0
