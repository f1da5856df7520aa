"""A robust adaptation law for the fuzzy output centres (replaces eqs. 4.11, 4.13-4.14 in aflcp).

The thesis's law theta' = -r s xi (r = 1 / (Gamma h), eq. 4.11) is a pure
integrator of s xi: with a persistent s (a delayed reference that the slave
cannot follow, a wall) the centres drift without bound (parameter drift,
Ioannou & Sun, Robust Adaptive Control, ch. 8).  Three standard fixes, each
optional:

    dead zone      s_D = s - delta sat(s / delta)    (no adaptation while |s| <= delta)
    leakage        sigma-modification: - sigma theta;  e-modification: - sigma |s| theta
    projection     theta onto the box |theta_j| <= theta_max after every step

    theta(k+1) = Proj( theta(k) - dt r (s_D xi + leak(theta, s)) )

With a diagonal gain the Euclidean projection onto a box is the clip of each
centre, so every centre stays in [-theta_max, theta_max] whatever s does,
and |F^| <= n_blocks theta_max since the rule weights xi sum to 1.
The step is one loop over the batch compiled by numba (eager signature, cached).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from common.params import RobustAdaptParams, Scalar, Vec, rows


def leaks(rp: RobustAdaptParams) -> bool:
    """Whether the leakage term applies, some sigma > 0 (one value, or one per scenario): `update_one`'s `leak_on`."""
    sigma = rp.sigma
    return sigma > 0.0 if isinstance(sigma, float | int) else bool(np.any(np.asarray(sigma) > 0.0))


def update(rp: RobustAdaptParams, theta: Vec, xi: Vec, s: Vec, rate: Scalar, dt_s: float) -> Vec:
    """One step of theta' = Proj(-r (s_D xi + leak)) (module docstring); theta (B, blocks, rules).
    Every field of `rp` and the rate may hold one value per scenario of the batch.
    """
    theta = np.ascontiguousarray(theta, dtype=float)
    batch = theta.shape[0]
    out = np.empty(theta.shape)
    _update(
        rows((rp.dead_zone, rp.sigma, rp.theta_max_nm, rate), batch), leaks(rp), rp.modification == "e",
        theta, np.ascontiguousarray(xi, dtype=float), np.ascontiguousarray(s, dtype=float), float(dt_s), out,
    )  # fmt: skip
    return out


@njit("void(f8, f8, f8, f8, b1, b1, f8[:, :], f8[:, :], f8, f8, f8[:, :])", cache=True)
def update_one(delta, sigma, bound, rate, leak_on, e_mod, theta, xi, s, dt_s, out):  # type: ignore[no-untyped-def]
    """`update` for one scenario: theta, xi and out (blocks, rules); the leakage applies when `leak_on`
    (some sigma > 0), e-modification when `e_mod`; the clip to +-theta_max leaves a centre as it is
    for an infinite bound."""
    s_d = s
    if delta > 0.0:
        s_d = math.copysign(1.0, s) * np.maximum(abs(s) - delta, 0.0) if s != 0.0 else 0.0 * s
    gain = sigma * abs(s) if e_mod else sigma
    step = dt_s * rate
    for k in range(theta.shape[0]):
        for r in range(theta.shape[1]):
            leak = gain * theta[k, r] if leak_on else 0.0
            moved = theta[k, r] - step * (s_d * xi[k, r] + leak)
            out[k, r] = np.minimum(np.maximum(moved, -bound), bound)


@njit("void(f8[:, :], b1, b1, f8[:, :, :], f8[:, :, :], f8[:], f8, f8[:, :, :])", cache=True)
def _update(params, leak_on, e_mod, theta, xi, s, dt_s, out):  # type: ignore[no-untyped-def]
    """`update` per scenario b: params[:, b] = (delta, sigma, theta_max, r)."""
    for b in range(theta.shape[0]):
        update_one(params[0, b], params[1, b], params[2, b], params[3, b], leak_on, e_mod, theta[b], xi[b], s[b],
                   dt_s, out[b])  # fmt: skip
