"""The remote environment: free space or a torsional wall (eq. 4.1).

tau_e = k (q_c - q_s) while q_s > q_c, else 0 (<= 0: it opposes the motion
into the wall); free space is k = 0.  With a damping coefficient the wall is
a Kelvin-Voigt spring-damper, tau_e = k (q_c - q_s) - c q_s', clipped at
zero so that the wall can push but never pull.  A stiffness schedule (e.g.
free -> soft -> hard, tissue over bone) changes k at stated times: `at(env, t)`
is the environment in force at t.
"""

from __future__ import annotations

import bisect
import dataclasses
from functools import lru_cache

import numpy as np
from numba import njit

from common.params import EnvParams, Vec, built_once, rows


def _is_zero(value: Vec | float) -> bool:
    return isinstance(value, float | int) and value == 0.0


def _build_table(env: EnvParams | None, batch: int) -> Vec:
    if env is None:
        return np.zeros((3, batch))
    return rows((env.contact_rad, env.stiffness_nm_per_rad, env.damping_nms_per_rad), batch)


_cached_table = lru_cache(maxsize=64)(_build_table)


def table(env: EnvParams | None, batch: int) -> Vec:
    """(3, B) float64: the wall's contact position, stiffness and damping per scenario (none: zeros),
    built once per parameter values (read, never written)."""
    return built_once(_cached_table, _build_table, env, batch)


@njit("void(f8[:, :], b1, f8[:], f8[:], f8[:], b1[:])", cache=True)
def _sense(wall, damped, q, dq, tau, contact):  # type: ignore[no-untyped-def]
    """Per scenario b: tau[b] = eq. 4.1, with the wall's damping term when `damped` (`sense`), and
    contact[b]; min(push, 0) as numpy's (NaN kept, -0 -> 0)."""
    for b in range(q.shape[0]):
        position, stiffness, damping = wall[0, b], wall[1, b], wall[2, b]
        penetration = q[b] - position
        push = -stiffness * penetration
        if damped:
            push = push - damping * dq[b]
        tau[b] = (push if push < 0.0 or push != push else 0.0) if penetration > 0.0 else 0.0
        contact[b] = q[b] > position and (stiffness > 0.0 or damping > 0.0)


def sense(env: EnvParams, q_rad: Vec, dq_rad_s: Vec | float = 0.0, wall: Vec | None = None) -> tuple[Vec, Vec]:
    """The environment torque on the slave (N m, eq. 4.1 plus the wall's damping unless it is a single 0;
    <= 0) and its contact sensor (past the contact position of a wall), per scenario, shaped as q.
    `wall`: `table(env, q.size)`, when the caller keeps it."""
    q, dq = _writable(q_rad), np.asarray(dq_rad_s, dtype=float)
    dq = _writable(dq) if dq.shape == q.shape else np.full(q.shape, dq)
    n = q.size
    tau, contact = np.empty(n), np.empty(n, dtype=bool)
    wall = table(env, n) if wall is None else wall
    _sense(wall, not _is_zero(env.damping_nms_per_rad), q.reshape(-1), dq.reshape(-1), tau, contact)
    return tau.reshape(q.shape), contact.reshape(q.shape)


def _writable(x: Vec | float) -> Vec:
    """x as a C-contiguous float array the kernels accept (a copy only where it is read-only or strided)."""
    a = np.ascontiguousarray(x, dtype=float)
    return a if a.flags.writeable else a.copy()


def in_contact(env: EnvParams, q_rad: Vec) -> Vec:
    """The slave's contact sensor: past the contact position of a wall (`sense`)."""
    return sense(env, q_rad)[1]


def torque(env: EnvParams, q_rad: Vec, dq_rad_s: Vec) -> Vec:
    """Environment torque on the slave (N m), eq. 4.1 (plus damping if set) (`sense`)."""
    return sense(env, q_rad, dq_rad_s)[0]


def damping(env: EnvParams, q_rad: Vec) -> Vec | float:
    """Local damping -d tau_e / d q' of the wall (N m s/rad), for implicit integration."""
    if _is_zero(env.damping_nms_per_rad):
        return 0.0
    return np.asarray(np.where(q_rad > env.contact_rad, env.damping_nms_per_rad, 0.0))


def stiffness_at(env: EnvParams, t_s: float) -> Vec | float:
    """k in force at t: the last scheduled stiffness whose time is <= t (the base one before)."""
    i = bisect.bisect_right(env.schedule_times_s, t_s)
    return env.stiffness_nm_per_rad if i == 0 else env.schedule_stiffness_nm_per_rad[i - 1]


def at(env: EnvParams, t_s: float) -> EnvParams:
    """The environment in force at t (itself when it has no schedule)."""
    if not env.schedule_times_s:
        return env
    return dataclasses.replace(
        env, stiffness_nm_per_rad=stiffness_at(env, t_s), schedule_times_s=(), schedule_stiffness_nm_per_rad=()
    )


def check_schedule(env: EnvParams) -> None:
    """Raise ValueError unless the schedule's times increase strictly and match its stiffnesses (>= 0)."""
    times, ks = env.schedule_times_s, env.schedule_stiffness_nm_per_rad
    if len(times) != len(ks):
        raise ValueError(f"a stiffness schedule needs as many times as stiffnesses ({len(times)} != {len(ks)})")
    if any(b <= a for a, b in zip(times, times[1:], strict=False)):
        raise ValueError("stiffness schedule times must increase strictly")
    if any(k < 0 for k in ks):
        raise ValueError("a scheduled stiffness must be >= 0 N m/rad")
