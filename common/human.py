"""Operator torque tau_h (4.1): torque profiles of time (sine, step, chirp,
recorded series) and a hand impedance that depends on the master's q, q'."""

from __future__ import annotations

import math

import numpy as np

from common.params import HumanParams, Scalar, Vec

# Multisine probe: incommensurate frequencies over 0.2-4 Hz, Schroeder phases (low crest factor).
MULTISINE_HZ = (0.23, 0.37, 0.61, 0.97, 1.53, 2.41, 3.79)
_N = len(MULTISINE_HZ)
MULTISINE_PHASES = tuple(-math.pi * k * (k - 1) / _N for k in range(1, _N + 1))


def multisine(t_s: float) -> float:
    """Mean of unit sines at MULTISINE_HZ: |value| <= 1 at all times."""
    total = sum(math.sin(2.0 * math.pi * f * t_s + p) for f, p in zip(MULTISINE_HZ, MULTISINE_PHASES, strict=True))
    return total / _N


def _on(amplitude_nm: Scalar) -> bool:
    """Whether a component is applied: a single amplitude when non-zero; one per scenario always
    (adding its zeros costs less than looking for them)."""
    return amplitude_nm != 0.0 if isinstance(amplitude_nm, float | int) else True


def _num(value: Scalar) -> Vec | float:
    """A parameter as a number to compute with: a float as it is, anything else as a float array."""
    return value if isinstance(value, float) else np.asarray(value, dtype=float)


def probes(h: HumanParams, t_s: float) -> Vec | float:
    """Bias + pulse + multisine components of a profile (0 when all are off)."""
    out: Vec | float = 0.0
    if _on(h.bias_nm):
        out = out + _num(h.bias_nm)
    if _on(h.pulse_nm) and h.pulse_start_s <= t_s < h.pulse_start_s + h.pulse_width_s:
        out = out + _num(h.pulse_nm)
    if _on(h.multisine_nm):
        out = out + _num(h.multisine_nm) * multisine(t_s)
    return out


def hand_torque(h: HumanParams, t_s: float, q_rad: Scalar, dq_rad_s: Scalar) -> Vec:
    """tau_h = k_h (q_int - q) + b_h (q_int' - q') + A_int sin(2 pi f t), q_int = a_int sin(2 pi f t).

    With a_int = A_int = 0 it is a spring-damper to rest at q = 0: passive (it only
    ever gives back the spring energy it stored).
    """
    w = 2.0 * math.pi * h.frequency_hz
    a_int = _num(h.intent_amplitude_rad)
    q_int, dq_int = a_int * math.sin(w * t_s), a_int * w * math.cos(w * t_s)
    intended = _num(h.intent_torque_nm) * math.sin(w * t_s)
    spring = _num(h.hand_stiffness_nm_per_rad) * (q_int - np.asarray(q_rad))
    damper = _num(h.hand_damping_nms_per_rad) * (dq_int - np.asarray(dq_rad_s))
    return np.asarray(spring + damper + intended)


def torque(h: HumanParams, t_s: float, q_rad: Scalar = 0.0, dq_rad_s: Scalar = 0.0) -> Vec:
    """Operator torque at time t (N m) on a master at q, q': the profile (or the hand
    impedance) plus its probe components; broadcasts over a batch of amplitudes."""
    if h.kind == "hand":
        return np.asarray(hand_torque(h, t_s, q_rad, dq_rad_s) + probes(h, t_s))
    return np.asarray(_profile(h, t_s) + probes(h, t_s))


def _profile(h: HumanParams, t_s: float) -> Vec | float:
    a = _num(h.amplitude_nm)
    if h.kind == "sine":
        return a * math.sin(2.0 * math.pi * h.frequency_hz * t_s)
    if h.kind == "step":
        return a * (1.0 if t_s >= h.step_time_s else 0.0)
    if h.kind == "chirp":
        tc = min(t_s, h.chirp_duration_s)
        rate = (h.chirp_f1_hz - h.frequency_hz) / h.chirp_duration_s
        phase = 2.0 * math.pi * (h.frequency_hz * tc + 0.5 * rate * tc * tc)
        if t_s > h.chirp_duration_s:
            phase += 2.0 * math.pi * h.chirp_f1_hz * (t_s - h.chirp_duration_s)
        return a * math.sin(phase)
    if h.kind == "recorded":
        if not h.times_s:
            raise ValueError("a recorded human profile needs at least one (time, torque) sample")
        return a * float(np.interp(t_s, h.times_s, h.torques_nm))
    raise ValueError(f"unknown human profile {h.kind!r}")


def recorded(times_s: list[float], torques_nm: list[float]) -> HumanParams:
    """A recorded operator torque (amplitude 1 scales it), checked for order."""
    if len(times_s) != len(torques_nm) or not times_s:
        raise ValueError("a recorded profile needs equally many times and torques, at least one")
    if any(b <= a for a, b in zip(times_s, times_s[1:], strict=False)):
        raise ValueError("recorded profile times must increase strictly")
    if not all(math.isfinite(x) for x in [*times_s, *torques_nm]):
        raise ValueError("recorded profile holds a non-finite value")
    return HumanParams(kind="recorded", amplitude_nm=1.0, times_s=tuple(times_s), torques_nm=tuple(torques_nm))
