"""Two-input adaptive fuzzy blocks of 3.1 and appendix C (`flcGauss`), compiled.

A block fuzzifies two premise signals X(1), X(2) with 5 Gaussian sets each
(centres evenly spaced on [low, high], sigma 0.2, an end set held at 1 beyond
its end of the universe), combines them by product inference over the 25
rules of appendix C's `Rules` table, and defuzzifies by centre average:
f = theta^T xi(X) (eqs. 3.1-3.3), one output centre per rule.  The sliding
variable s enters only the update, theta <- theta - s xi / Gamma per call.
Shapes: premises (2, B, n_blocks), s (B,), theta (B, n_blocks, 25).

The basis, the output and appendix C's update are loops compiled by numba
(eager signatures, cached beside this file): one call per tick whatever the
batch, where the same arithmetic in numpy takes some thirty calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit

from common.controllers import robust_adapt
from common.params import FuzzyParams, RobustAdaptParams, Scalar, Vec

# Appendix C's `Rules` table: (set of X(1), set of X(2)) of rules 1..25, 1-based.
RULES: tuple[tuple[int, int], ...] = (
    (1, 1), (2, 1), (1, 2), (3, 1), (1, 3), (2, 2), (4, 1), (1, 4), (3, 2), (2, 3),
    (5, 1), (1, 5), (4, 2), (2, 4), (3, 3), (5, 2), (2, 5), (4, 3), (3, 4), (5, 3),
    (3, 5), (4, 4), (5, 4), (4, 5), (5, 5),
)  # fmt: skip


@njit("f8(f8, f8, f8[:], f8, f8, i8[:], i8[:], f8[:], f8[:])", cache=True)
def block(x1, x2, centres, inv_sigma, scale, first, second, theta, xi):  # type: ignore[no-untyped-def]
    """One block at premises X(1) = x1, X(2) = x2: its xi (eq. 3.3) written into `xi` (rules,),
    and theta^T xi (eq. 3.2) returned.  The arguments after x2 are `Sets.args`."""
    sets = centres.shape[0]
    mu = np.empty((2, sets))
    for i in range(2):
        z = scale * (x1 if i == 0 else x2)
        norm = 0.0
        for j in range(sets):
            d = (z - centres[j]) * inv_sigma
            if j == 0:
                d = max(d, 0.0)  # beyond `low` the first set is 1
            if j == sets - 1:
                d = min(d, 0.0)  # beyond `high` the last set is 1
            mu[i, j] = math.exp(-d * d)
            norm += mu[i, j]
        for j in range(sets):
            mu[i, j] /= norm  # the sum over the full rule grid factorises
    out = 0.0
    for r in range(first.shape[0]):
        w = mu[0, first[r]] * mu[1, second[r]]
        xi[r] = w
        out += theta[r] * w
    return out


@njit("void(f8[:, :, :], f8[:], f8, f8, i8[:], i8[:], f8[:, :, :], f8[:, :, :], f8[:])", cache=True)
def _evaluate(x, centres, inv_sigma, scale, first, second, theta, xi, f):  # type: ignore[no-untyped-def]
    """`block` over every block of every scenario: xi into `xi`, the sum of the blocks' outputs into `f`."""
    for b in range(x.shape[1]):
        total = 0.0
        for k in range(x.shape[2]):
            total += block(x[0, b, k], x[1, b, k], centres, inv_sigma, scale, first, second, theta[b, k], xi[b, k])
        f[b] = total


@njit("void(f8[:, :], f8[:, :], f8)", cache=True)
def descend(theta, xi, gain):  # type: ignore[no-untyped-def]
    """theta <- theta - gain xi in place, one scenario's blocks (gain = dt r s): an Euler step of eq. 3.29."""
    for k in range(theta.shape[0]):
        for r in range(theta.shape[1]):
            theta[k, r] -= gain * xi[k, r]


@njit("void(f8[:, :, :], f8[:, :, :], f8[:])", cache=True)
def _descend_all(theta, xi, gain):  # type: ignore[no-untyped-def]
    """`descend` for every scenario b with its gain[b]."""
    for b in range(theta.shape[0]):
        descend(theta[b], xi[b], gain[b])


@lru_cache(maxsize=32)
def _centres(low: float, high: float, sets: int) -> Vec:
    return np.linspace(low, high, sets)


@lru_cache(maxsize=32)
def _rule_order(sets: int) -> np.ndarray:
    """Flat index r1 * sets + r2 of each rule, in the order of the rules table."""
    if sets == 5:
        return np.array([(r1 - 1) * sets + (r2 - 1) for r1, r2 in RULES], dtype=np.int64)
    return np.arange(sets * sets, dtype=np.int64)


@lru_cache(maxsize=8)
def _rule_sets(sets: int) -> tuple[np.ndarray, np.ndarray]:
    """The set of X(1) and the set of X(2) (0-based) of each rule, in rules-table order."""
    flat = _rule_order(sets)
    return flat // sets, flat % sets


def centres(fp: FuzzyParams) -> Vec:
    """Membership centres, evenly spaced on [low, high] (a documented choice)."""
    return _centres(fp.low, fp.high, fp.sets_per_input).copy()


@dataclass(frozen=True)
class Sets:
    """The fixed arrays of `block`: centres, 1 / sigma, input scale, and each rule's two sets."""

    centres: Vec
    inv_sigma: float
    scale: float
    first: np.ndarray
    second: np.ndarray

    @property
    def args(self) -> tuple[Vec, float, float, np.ndarray, np.ndarray]:
        return self.centres, self.inv_sigma, self.scale, self.first, self.second


def sets_of(fp: FuzzyParams) -> Sets:
    """The fixed arrays of `fp`'s blocks, built once per distinct set of values (read, never written)."""
    return _sets(fp.low, fp.high, fp.sets_per_input, fp.sigma, fp.input_scale)


@lru_cache(maxsize=32)
def _sets(low: float, high: float, sets: int, sigma: float, scale: float) -> Sets:
    first, second = _rule_sets(sets)
    return Sets(_centres(low, high, sets), 1.0 / sigma, scale, first, second)


def evaluate(fp: FuzzyParams, theta: Vec, x: Vec) -> tuple[Vec, Vec]:
    """xi of eq. 3.3 for every block, in rules-table order, and the output f = sum of theta^T xi (eq. 3.2).

    x stacks the premises, x[0] = X(1) and x[1] = X(2), shape (2, B, n_blocks);
    Gaussian degrees exp(-((x - c) / sigma)^2), the first set 1 below `low` and
    the last 1 above `high` as in appendix C, mu1 mu2 over their sum.
    """
    x = np.asarray(x, dtype=float)
    xi = np.empty((*x.shape[1:], fp.sets_per_input**2))
    f = np.empty(x.shape[1])
    _evaluate(x, *sets_of(fp).args, np.asarray(theta, dtype=float), xi, f)
    return xi, f


def basis(fp: FuzzyParams, x1: Vec, x2: Vec) -> Vec:
    """xi of eq. 3.3 alone, the premises X(1), X(2) of each block given apart, shape (B, n_blocks)."""
    x = np.array((x1, x2), dtype=float)
    return evaluate(fp, np.zeros((*x.shape[1:], fp.sets_per_input**2)), x)[0]


def adaptation_rate(fp: FuzzyParams) -> Scalar:
    """Continuous rate r of theta' = -r s xi: appendix C's per-call step 1/Gamma
    applied once every `update_period_s`, so r = 1 / (Gamma h); 0 for Gamma = inf (or h = inf)."""
    return 0.0 if not math.isfinite(fp.gamma) else 1.0 / (fp.gamma * fp.update_period_s)


def is_robust(fp: FuzzyParams) -> bool:
    """True if the robust update is chosen (else appendix C's law)."""
    return fp.robust is not None or isinstance(fp.flat_in_acceleration, np.ndarray) or bool(fp.flat_in_acceleration)


def adapt(fp: FuzzyParams, theta: Vec, xi: Vec, s: Vec, dt_s: float, flat: tuple[tuple[int, int], ...] = ()) -> Vec:
    """theta' = -s xi / (Gamma h) (eqs. 3.29, 4.11, 4.13, 4.14), one Euler step of dt.

    With h = dt this is appendix C's per-call update theta - s xi / Gamma.
    With a robust option set, `robust_update` instead (`flat`: its acceleration blocks).
    """
    if is_robust(fp):
        return robust_update(fp, theta, xi, s, dt_s, flat)
    rate = adaptation_rate(fp)
    if np.ndim(rate) == 0 and rate == 0.0:
        return theta
    out = np.array(theta, dtype=float)
    _descend_all(out, np.asarray(xi, dtype=float), np.multiply(dt_s * rate, s, dtype=float))
    return out


NO_ROBUST = RobustAdaptParams(theta_max_nm=math.inf, sigma=0.0, dead_zone=0.0)  # the robust law with nothing on


def robust_update(
    fp: FuzzyParams, theta: Vec, xi: Vec, s: Vec, dt_s: float, flat: tuple[tuple[int, int], ...] = ()
) -> Vec:
    """The law of eq. 3.29 made robust, one Euler step of dt: common.controllers.robust_adapt's

        theta' = Proj_box( -r (s_D xi + sigma theta) ),   r = 1 / (Gamma h)

    (dead zone, sigma- or e-modification, projection onto |theta_j| <= theta_max),
    then, with flat_in_acceleration, each block of `flat` = ((block, premise), ...)
    averaged over the sets of that premise: an orthogonal projection onto the
    centres constant along it (the box is kept: a mean of centres in the box is
    in the box).  A block whose premise is an acceleration (the arm's own
    measured q'', or q_r'' = q_d'' - Lambda e', which holds the arm's own
    velocity) closes a loop through the arm within one tick, e.g.
    D q''(k+1) = dF/dq'' q''(k) + ..., unstable at the sampling rate once the
    slope exceeds the inertia (D = 1.3e-3 kg m^2): kept flat along that
    premise, the block's output cannot depend on it.  Gamma = inf: no learning.
    """
    nxt = robust_adapt.update(fp.robust or NO_ROBUST, theta, xi, s, adaptation_rate(fp), dt_s)
    if flat and (isinstance(fp.flat_in_acceleration, np.ndarray) or fp.flat_in_acceleration):
        on = np.reshape(np.asarray(fp.flat_in_acceleration, dtype=bool), (-1, 1, 1))
        for premise in sorted({p for _, p in flat}):
            blocks = [b for b, p in flat if p == premise]
            sub = nxt[:, blocks]
            nxt[:, blocks] = np.where(on, flatten(sub, fp.sets_per_input, premise), sub)
    return nxt


@lru_cache(maxsize=8)
def _flat_groups(sets: int, premise: int) -> np.ndarray:
    """Positions (rules-table order) of the rules sharing each set of the other premise, shape (sets, sets)."""
    flat = _rule_order(sets)
    other = (flat % sets) if premise == 0 else (flat // sets)  # the other premise's set of each rule
    return np.array([np.flatnonzero(other == g) for g in range(sets)])


def flatten(theta_block: Vec, sets: int, premise: int) -> Vec:
    """Orthogonal projection of blocks' centres (..., rules) onto those constant along premise
    `premise` (0: X(1), 1: X(2)): each centre replaced by the mean over that premise's sets."""
    groups = _flat_groups(sets, premise)
    out = np.empty_like(theta_block)
    out[..., groups] = theta_block[..., groups].mean(axis=-1, keepdims=True)
    return out


def initial_theta(fp: FuzzyParams, batch: int, n_blocks: int) -> Vec:
    """Output centres at the start (appendix C leaves them open; all equal here)."""
    return np.full((batch, n_blocks, fp.sets_per_input**2), fp.initial_centre)
