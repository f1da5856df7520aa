"""The one-link arm of appendix B, integrated with the local damping implicit.

State is held in arrays so that a batch of scenarios (shape (B,)) steps at
once; a later n-link arm replaces `inertia` and `gravity_torque` only.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numba import njit

from common import environment
from common.params import EnvParams, PlantParams, RigidArms, Vec, built_once, rows


@dataclass(frozen=True)
class PlantState:
    """Joint position q (rad), velocity (rad/s), the mean acceleration over the
    last period (rad/s^2), the actuator torque at its end (N m), and the arm's
    own clock (s since `initial_state`: when a payload is picked up)."""

    q_rad: Vec
    dq_rad_s: Vec
    ddq_rad_s2: Vec
    tau_act_nm: Vec
    t_s: float = 0.0


Arm = PlantParams | RigidArms


def initial_state(batch: int = 1, q0_rad: float = 0.0) -> PlantState:
    """Arm at rest at q0 (the thesis starts horizontal, q = 0, fig. 4.2)."""
    zeros = np.zeros(batch)
    return PlantState(zeros + q0_rad, zeros.copy(), zeros.copy(), zeros.copy())


def _on(value: Vec | float) -> bool:
    """True if a plant parameter (one value, or one per scenario) is non-zero anywhere."""
    return value != 0.0 if isinstance(value, float | int) else bool(np.any(value))


def batch_of(arms: list[PlantParams]) -> PlantParams:
    """One arm per scenario as one PlantParams: a parameter that differs holds an array of shape (B,)."""
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(PlantParams):
        values = [getattr(a, f.name) for a in arms]
        fields[f.name] = values[0] if all(v == values[0] for v in values) else np.asarray(values, dtype=float)
    return PlantParams(**fields)


def arms(p: Arm) -> tuple[PlantParams, ...]:
    """The arms on the joint: one, or the ideal link's pair."""
    return p.arms if isinstance(p, RigidArms) else (p,)


def payload_kg(p: PlantParams, t_s: float) -> Vec | float:
    """Tip mass carried at time t (0 before payload_time_s); per scenario if the payloads are."""
    if isinstance(p.payload_kg, float | int) and isinstance(p.payload_time_s, float | int):
        return p.payload_kg if t_s >= p.payload_time_s else 0.0
    return np.asarray(np.where(t_s >= np.asarray(p.payload_time_s), p.payload_kg, 0.0))


def inertia(p: Arm, t_s: float = 0.0) -> Vec | float:
    """D = m L^2 / 3 (B.28) plus m_p L^2 of a carried payload, summed over the arms."""
    total: Vec | float = 0.0
    for a in arms(p):
        m_p = payload_kg(a, t_s)
        total = total + a.inertia_kgm2 + (m_p * a.length_m**2 if _on(m_p) else 0.0)
    return total


def gravity_torque(p: Arm, q_rad: Vec, t_s: float = 0.0) -> Vec:
    """G(q) = (L/2) m g cos q (B.30 code) plus m_p g L cos q of a payload, summed over the arms."""
    total: Vec | None = None
    for a in arms(p):
        g = 0.5 * a.length_m * a.mass_kg * a.gravity_m_s2 * np.cos(q_rad)
        m_p = payload_kg(a, t_s)
        if _on(m_p):
            g = g + m_p * a.gravity_m_s2 * a.length_m * np.cos(q_rad)
        total = g if total is None else total + g
    return np.asarray(total)


def viscous_nms_per_rad(p: Arm) -> Vec | float:
    """Viscous friction coefficient c (0.15 in B.30), summed over the arms."""
    c = arms(p)
    return c[0].friction_nms_per_rad if len(c) == 1 else sum(a.friction_nms_per_rad for a in c)


def dry_friction_limit_nm(p: Arm, dq_rad_s: Vec) -> Vec | float:
    """Magnitude of the dry friction at velocity q': F_c + (F_s - F_c) exp(-(q'/v_s)^2) (Stribeck),
    the static limit F_s at rest; summed over the arms (0 for the thesis's arm)."""
    total: Vec | float = 0.0
    for a in arms(p):
        if _on(a.stribeck_nm):
            total = total + a.coulomb_nm + a.stribeck_nm * np.exp(-((dq_rad_s / a.stribeck_velocity_rad_s) ** 2))
        elif _on(a.coulomb_nm):
            total = total + a.coulomb_nm
    return total


def actuator_gain(p: Arm) -> Vec | float:
    """Torque applied per torque commanded (1 for the thesis's arm); the first arm's actuator drives."""
    return arms(p)[0].actuator_gain


def potential_energy(p: Arm, q_rad: Vec, t_s: float = 0.0) -> Vec:
    """V(q) with G = -dV/dq: V = -(L/2) m g sin q (J), payload and arms included."""
    return np.asarray(-gravity_torque(p, np.asarray(q_rad) * 0.0, t_s) * np.sin(q_rad))


def mechanical_energy(p: Arm, s: PlantState) -> Vec:
    """Kinetic plus potential energy (J)."""
    return np.asarray(0.5 * inertia(p, s.t_s) * s.dq_rad_s**2 + potential_energy(p, s.q_rad, s.t_s))


def _build_arm_table(p: Arm, batch: int) -> Vec:
    tables = []
    for a in arms(p):
        values = (a.inertia_kgm2, a.length_m, a.mass_kg, a.gravity_m_s2, a.payload_kg, a.payload_time_s,
                  a.friction_nms_per_rad, a.coulomb_nm, a.stribeck_nm, a.stribeck_velocity_rad_s,
                  a.actuator_gain)  # fmt: skip
        tables.append(rows(values, batch))
    return np.array(tables)


_cached_arm_table = lru_cache(maxsize=64)(_build_arm_table)


def arm_table(p: Arm, batch: int) -> Vec:
    """(arms, 11, B) float64, the arms' parameters per scenario (built once per parameter values), rows:
    0 D = m L^2 / 3, 1 L, 2 m, 3 g, 4 payload m_p, 5 its pick-up time, 6 viscous c, 7 F_c, 8 F_s - F_c,
    9 v_s, 10 the actuator gain k_a."""
    return built_once(_cached_arm_table, _build_arm_table, p, batch)


@njit("void(f8[:, :, :], f8[:, :], f8[:, :], f8, i8, f8, f8[:, :])", cache=True)
def _integrate(arm, wall, inputs, t0_s, substeps, dt_s, out):  # type: ignore[no-untyped-def]
    """`step`'s substeps for each scenario b: out[:, b] = q, q', mean q'', the torque commanded at the end;
    inputs[:, b] = the start q, q', the torque, its local damping and the external torque.

    Per substep: D and G(q) with the payload at the substep's time, the wall's torque and local
    damping at its start, then den v = rhs - sign(v) F solved for the new velocity, F the dry
    friction at the start velocity, set-valued at rest (v = 0 while |rhs| <= F)."""
    h = dt_s / substeps
    for b in range(inputs.shape[1]):
        q, v, start = inputs[0, b], inputs[1, b], inputs[1, b]
        torque, c_ctrl, external = inputs[2, b], inputs[3, b], inputs[4, b]
        k_a = arm[0, 10, b]  # the first arm's actuator drives
        drive, c_drive = k_a * torque, k_a * c_ctrl
        contact, stiffness, damping = wall[0, b], wall[1, b], wall[2, b]
        applied = torque
        t = t0_s
        for _ in range(substeps):
            inertia, gravity, viscous, dry = 0.0, 0.0, 0.0, 0.0
            for a in range(arm.shape[0]):
                mp = arm[a, 4, b] if t >= arm[a, 5, b] else 0.0
                inertia = inertia + arm[a, 0, b] + (mp * arm[a, 1, b] ** 2 if mp != 0.0 else 0.0)
                g = 0.5 * arm[a, 1, b] * arm[a, 2, b] * arm[a, 3, b] * math.cos(q)
                if mp != 0.0:
                    g = g + mp * arm[a, 3, b] * arm[a, 1, b] * math.cos(q)
                gravity = g if a == 0 else gravity + g
                viscous = viscous + arm[a, 6, b]
                if arm[a, 8, b] != 0.0:
                    dry = dry + arm[a, 7, b] + arm[a, 8, b] * math.exp(-((v / arm[a, 9, b]) ** 2))
                elif arm[a, 7, b] != 0.0:
                    dry = dry + arm[a, 7, b]
            penetration = q - contact
            tau_ext, c_ext = 0.0, 0.0
            if penetration > 0.0:
                tau_ext = min(-stiffness * penetration - damping * v, 0.0)
                c_ext = damping
            rhs = inertia * v / h + drive + external + c_drive * start + tau_ext + c_ext * v + gravity
            den = inertia / h + c_drive + c_ext + viscous
            if dry == 0.0:
                v = rhs / den
            else:
                slide = abs(rhs) - dry
                v = math.copysign(1.0, rhs) * slide / den if slide > 0.0 else 0.0
            q = q + h * v
            applied = torque - c_ctrl * (v - start)
            t = t + h
        out[0, b], out[1, b], out[2, b], out[3, b] = q, v, (v - start) / dt_s, applied


def step(
    p: Arm,
    s: PlantState,
    torque_nm: Vec,
    damping_nms_per_rad: Vec | float,
    dt_s: float,
    substeps: int = 1,
    env: EnvParams | None = None,
    external_nm: Vec | float = 0.0,
    tables: tuple[Vec, Vec] | None = None,
) -> PlantState:
    """Advance the arm by dt under a held actuator torque (plus a held external
    torque such as the operator's, and the environment's).

    The actuator torque was evaluated at the step's start velocity v0; its
    local velocity feedback `damping` (c = -d tau / d q') is applied
    implicitly, tau(v) = torque - c (v - v0), together with the friction and
    the damping of the environment (Kelvin-Voigt wall).  The actuator applies
    k_a tau(v) (k_a = actuator_gain).  Dry friction is implicit in its
    direction (a set-valued law: stuck while the other torques stay within the
    static limit) and takes its Stribeck magnitude at the substep's start
    velocity.  Positions are then updated with the new velocity (symplectic
    Euler).  The torque the actuator was commanded to apply at the period's
    end, torque - c (v - v0), is returned for the next tick's measurement (a
    motor-torque reading through the nominal torque constant).  This keeps the
    PD loop of 4.2 (K2 / D = 7.5e4 1/s) stable at a 1 ms step, where explicit
    Euler diverges.  `tables`: `arm_table(p, B)` and `environment.table(env, B)`, when the caller keeps them.
    """
    batch = np.shape(s.q_rad)[0]
    out = np.empty((4, batch))
    signals = (s.q_rad, s.dq_rad_s, torque_nm, damping_nms_per_rad, external_nm)
    arm, wall = (arm_table(p, batch), environment.table(env, batch)) if tables is None else tables
    _integrate(
        arm,
        wall,
        rows(signals, batch),
        float(s.t_s),
        int(substeps),
        float(dt_s),
        out,
    )
    return PlantState(out[0], out[1], out[2], out[3], s.t_s + dt_s)
