"""Every parameter set of the project, in one place, with the thesis values as defaults.

Each dataclass is frozen: a parameter set is a value.  Fields that a batch run
may vary per scenario (stiffness, delay, human amplitude) accept a float or a
NumPy array that broadcasts over the batch.  Units are in the field names.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

import numpy as np
import numpy.typing as npt

Vec = npt.NDArray[np.float64]
Scalar = float | Vec

T = TypeVar("T")


def built_once(cached: Callable[..., T], build: Callable[..., T], *args: Any) -> T:
    """`cached(*args)`, an `lru_cache` of `build`, for parameter values that hash; `build(*args)` for
    parameters holding per-scenario arrays (which do not)."""
    try:
        return cached(*args)
    except TypeError:
        return build(*args)


def _all_arrays(values: tuple[Any, ...]) -> bool:
    """Whether every value is an ndarray (a loop: cheaper per call than all() over a generator)."""
    for v in values:  # noqa: SIM110
        if type(v) is not np.ndarray:
            return False
    return True


def rows(values: tuple[Scalar | bool, ...], batch: int) -> Vec:
    """(len(values), B) float64: each value one per scenario, or one for all."""
    if batch == 1:  # a live node's batch: the values as numbers (an array of any other size still raises)
        if _all_arrays(values):
            try:
                out = np.array(values, dtype=float)  # (n, 1) from arrays of one value each
                if out.size == len(values):
                    return out.reshape(-1, 1)
            except ValueError:  # of unequal shapes: one at a time, below
                pass
        return np.array([v.item() if type(v) is np.ndarray else v for v in values], dtype=float).reshape(-1, 1)
    out = np.empty((len(values), batch))
    for i, value in enumerate(values):
        out[i] = value
    return out


CONTROLLERS = ("pd", "wave", "smc", "aflc1", "aflc2", "tdpa", "aflcp")
ENVIRONMENTS = ("free", "hard", "soft")
TORQUE, HAND = "torque", "hand"  # the operators of compare and sweep: the torque source of 4.1, the hand impedance
OPERATORS = (TORQUE, HAND)


@dataclass(frozen=True)
class PlantParams:
    """One-link arm of appendix B (eq. B.30): D q'' = tau - c q' + G(q).  A parameter may hold one value
    per scenario of a batch (an array of shape (B,))."""

    mass_kg: Scalar = 0.1
    length_m: Scalar = 0.2
    friction_nms_per_rad: Scalar = 0.15
    gravity_m_s2: float = -9.81  # g < 0: gravity acts along -Y (B.13)
    # What the controllers do not know (defaults: the thesis's arm, nothing unknown):
    payload_kg: Scalar = 0.0  # point mass at the tip, carried from payload_time_s on
    payload_time_s: Scalar = 0.0
    coulomb_nm: Scalar = 0.0  # dry friction while sliding, F_c
    stribeck_nm: Scalar = 0.0  # static friction beyond Coulomb at rest, F_s - F_c
    stribeck_velocity_rad_s: Scalar = 0.05  # v_s of F_c + (F_s - F_c) exp(-(q'/v_s)^2)
    actuator_gain: Scalar = 1.0  # torque applied / torque commanded (a torque-constant error)
    attached_inertia_kgm2: Scalar = 0.0  # rigidly attached without weight: a hand that holds the handle

    @property
    def inertia_kgm2(self) -> Scalar:
        """D = m L^2 / 3 (B.28), a slender rod about its end, plus what is attached (without the payload)."""
        return self.mass_kg * self.length_m**2 / 3.0 + self.attached_inertia_kgm2


@dataclass(frozen=True)
class RigidArms:
    """Several arms on one joint, moving as one rigid body (the ideal link, common.reference).

    The first arm's actuator drives it; inertias, frictions and gravity torques add.
    """

    arms: tuple[PlantParams, ...]

    @property
    def inertia_kgm2(self) -> Scalar:
        """Sum of the arms' D = m L^2 / 3 (without payloads)."""
        total: Scalar = 0.0
        for a in self.arms:
            total = total + a.inertia_kgm2
        return total


@dataclass(frozen=True)
class EnvParams:
    """Remote environment (eq. 4.1): a torsional wall at q_contact.

    tau_e = k (q_c - q) while q > q_c, else 0.  Free space is k = 0 (no wall).
    A positive damping turns the wall into a Kelvin-Voigt spring-damper;
    its torque is clipped so the wall only ever pushes (never pulls).
    """

    stiffness_nm_per_rad: Scalar = 0.0
    damping_nms_per_rad: Scalar = 0.0
    contact_rad: float = 0.1
    # A stiffness schedule: from schedule_times_s[i] on, the wall's stiffness is
    # schedule_stiffness_nm_per_rad[i] (before the first time: stiffness_nm_per_rad).
    schedule_times_s: tuple[float, ...] = ()
    schedule_stiffness_nm_per_rad: tuple[float, ...] = ()


SOFT_STIFFNESS_NM_PER_RAD = 1.8  # 45 N/m tissue at L = 0.2 m (4.1)
HARD_STIFFNESS_NM_PER_RAD = 18.0  # 450 N/m (4.1)
# A human arm holding a handle (Sci. Rep. 5, 18004, 2015, fig. 3: K = 135 N/m, B = 6.45 N s/m at the
# hand), at the thesis master's tip L = 0.2 m: k = K L^2, b = B L^2.
HAND_STIFFNESS_NM_PER_RAD = 5.4
HAND_DAMPING_NMS_PER_RAD = 0.258


def env_preset(name: str, damping_nms_per_rad: float = 0.0) -> EnvParams:
    """The thesis's three environments: free, soft (1.8), hard (18 N m/rad)."""
    if name == "free":
        return EnvParams(0.0, 0.0)
    if name == "soft":
        return EnvParams(SOFT_STIFFNESS_NM_PER_RAD, damping_nms_per_rad)
    if name == "hard":
        return EnvParams(HARD_STIFFNESS_NM_PER_RAD, damping_nms_per_rad)
    raise ValueError(f"unknown environment {name!r}; choose one of {', '.join(ENVIRONMENTS)}")


@dataclass(frozen=True)
class HumanParams:
    """Operator torque profile (4.1): sine by default, 0.5 sin(2 pi t) N m.

    kind "sine": A sin(2 pi f t).  "step": A for t >= t0.  "chirp": linear
    sweep f0 -> f1 over chirp_duration_s.  "recorded": piecewise-linear
    through (times_s, torques_nm), held at the ends.  The probe components
    (bias, pulse, multisine) are added to any kind; the stability verdict
    (common.verdict) drives the arms with them.
    "hand": not a torque source but a hand impedance around an intended motion
    q_int = intent_amplitude_rad sin(2 pi f t), tau_h = k_h (q_int - q_m) +
    b_h (q_int' - q_m') + intent_torque_nm sin(2 pi f t) (an intended torque,
    0 by default: pure intended motion; amplitude_nm scales the verdict's
    probes only).  k_h and b_h by default: HAND_STIFFNESS_NM_PER_RAD and
    HAND_DAMPING_NMS_PER_RAD, a measured arm at this master's tip; the same
    arm's inertia M L^2 = 0.022 kg m^2 belongs in
    master_plant.attached_inertia_kgm2 (none by default).
    With k_h = b_h = 0, no intended motion and intent_torque_nm = A it is the
    sine torque source exactly, so one batch may hold both operators.
    """

    kind: Literal["sine", "step", "chirp", "recorded", "hand"] = "sine"
    amplitude_nm: Scalar = 0.5
    frequency_hz: float = 1.0
    step_time_s: float = 0.0
    chirp_f1_hz: float = 5.0
    chirp_duration_s: float = 10.0
    times_s: tuple[float, ...] = ()
    torques_nm: tuple[float, ...] = ()
    # Probe components added to the profile (each broadcasts over the batch; 0 = off):
    bias_nm: Scalar = 0.0  # constant torque
    pulse_nm: Scalar = 0.0  # rectangular pulse of pulse_width_s from pulse_start_s
    pulse_start_s: float = 0.5
    pulse_width_s: float = 0.1
    multisine_nm: Scalar = 0.0  # peak of the broadband multisine of common.human.multisine
    intent_amplitude_rad: Scalar = 0.6
    intent_torque_nm: Scalar = 0.0
    hand_stiffness_nm_per_rad: Scalar = HAND_STIFFNESS_NM_PER_RAD
    hand_damping_nms_per_rad: Scalar = HAND_DAMPING_NMS_PER_RAD


WAVE_HUMAN_AMPLITUDE_NM = 2.5  # 5.2: 0.5 N m never reaches the wall with wave variables


@dataclass(frozen=True)
class PDParams:
    """PD coupling (eq. 4.2): tau_sc = K1 (q_m^dy - q_s) + K2 (q_m'^dy - q_s')."""

    k1_nm_per_rad: float = 100.0
    k2_nms_per_rad: float = 100.0


@dataclass(frozen=True)
class WaveParams:
    """Wave variables (eq. 4.3) on the PD architecture; b is the wave impedance.

    matching "impedance": a damper b at the slave port, in parallel with the
    PD, terminates the channel in its own impedance, so a wave that reaches a
    slave needing no force is absorbed rather than reflected (Niemeyer &
    Slotine's impedance matching); "none" is the thesis run.  filter_hz > 0
    low-passes the wave returning to the master (first order, gain <= 1 at
    every frequency, so the channel stays passive).
    """

    b_nms_per_rad: float = 1.0
    k1_nm_per_rad: float = 100.0
    k2_nms_per_rad: float = 100.0
    matching: Literal["none", "impedance"] = "none"
    filter_hz: float = 0.0


@dataclass(frozen=True)
class SMCParams:
    """Second-order sliding mode (eqs. 4.4-4.9), values listed after eq. 4.9."""

    m_m: float = 0.1
    b_m: float = 0.0
    m_s: float = 0.1
    b_s: float = 0.0
    m_bar_m: float = 0.1
    b_bar_m: float = 0.15
    k_bar_m: float = 0.0
    m_bar_s: float = 0.1
    b_bar_s: float = 0.105
    k_bar_s: float = 1.5
    k_p: float = 1.0
    k_f: float = 1.0
    k_g: float = 25.0
    k_i: float = 0.1


@dataclass(frozen=True)
class RobustAdaptParams:
    """Robust adaptation of the fuzzy output centres (common.controllers.robust_adapt)."""

    theta_max_nm: Scalar = 0.5  # projection bound of every output centre (each may be per scenario)
    sigma: Scalar = 0.1  # leakage gain (0: none)
    modification: Literal["sigma", "e"] = "sigma"
    dead_zone: Scalar = 0.0  # on s (rad/s); 0: none


@dataclass(frozen=True)
class FuzzyParams:
    """Two-input fuzzy block of appendix C: 5 x 5 Gaussian sets, 25 rules."""

    sets_per_input: int = 5
    sigma: float = 0.2
    low: float = -1.0
    high: float = 1.0
    gamma: float = 100.0  # Gamma of eqs. 4.11, 4.13, 4.14 (inf: adaptation off)
    update_period_s: Scalar = 1.0  # h: period of the call that appendix C's step -s xi / Gamma applies to
    input_scale: float = 1.0  # inputs are multiplied by this before fuzzification
    initial_centre: float = 0.0
    # Robust update (common.controllers.fuzzy.robust_update); None: appendix C's law unchanged.
    # h, these and robust's fields broadcast over the batch, so one batch may hold several laws:
    robust: RobustAdaptParams | None = None  # projection, leakage, dead zone (common.controllers.robust_adapt)
    flat_in_acceleration: bool | npt.NDArray[np.bool_] = False  # projection: blocks flat along q'', q_r''


@dataclass(frozen=True)
class AFLCParams:
    """Adaptive fuzzy logic controller (eqs. 4.10-4.14), values of 4.5."""

    lam: float = 2.0  # Lambda
    k_dm: float = 2.0
    k_ds: float = 2.0
    d_hat: float = 0.0
    c_hat: float = 0.0
    g_hat: float = 0.0
    m_hat_bar: float = 0.0
    b_hat_bar: float = 0.0
    g_hat_bar: float = 0.0
    precaution: bool = True  # AFLC1 switch: master output zero while no contact
    precaution_scope: Literal["output", "fuzzy"] = "output"  # what the switch zeroes
    premises: Literal["appendix_c", "xs"] = "appendix_c"  # block inputs: (x, x') pairs, or (x_i, s)
    fuzzy: FuzzyParams = field(default_factory=FuzzyParams)


@dataclass(frozen=True)
class TDPAParams:
    """TDPA on the PD position-force coupling (eq. 4.2 at the slave), PO + PC at each port.

    Softer gains than 4.2's 100/100: the PC's one-period prediction needs a soft
    local loop (K2 dt / D = 0.75), and 100/100 puts coupling torques of several
    hundred N m in the messages, which a receiver's validation drops.
    """

    k1_nm_per_rad: float = 20.0
    k2_nms_per_rad: float = 1.0
    passivity_control: bool = True  # off: observers only (plain PD, energies recorded)
    g_hat_nm: float = 0.5 * 0.2 * 0.1 * 9.81  # local gravity compensation G0^ cos q, (L/2) m |g| (B.30)
    max_damping_nms_per_rad: float = 2.0  # cap of the PC's variable damper; beyond it the PC clips the torque
    inertia_hat_kgm2: float = 0.1 * 0.2**2 / 3.0  # D^ of the PC's one-period prediction (B.28)
    friction_hat_nms_per_rad: float = 0.15  # c_f^ of that prediction (B.30)
    friction_credit_nms_per_rad: float = 0.0  # c^ <= the arm's viscous friction (B.30), credited to its port


@dataclass(frozen=True)
class AFLCPParams:
    """Passive AFLC without the precaution switch (common.controllers.aflcp).

    Slave: eq. 4.10 with appendix-C premises and the robust law, model
    estimates of the arm (D^ = m L^2 / 3, C^ = the viscous friction, G^ of
    B.30), under a TDPA passivity controller at its port.  Master: tau_e^dy
    through a TDPA passivity controller.
    """

    lam: float = 2.0  # Lambda
    k_ds: float = 2.0
    d_hat: float = 0.1 * 0.2**2 / 3.0
    c_hat: float = 0.15
    g_hat_nm: float = 0.5 * 0.2 * 0.1 * 9.81  # G^(q) = -g_hat cos q
    tau_e_cancel: float = 1.0  # c_e of -c_e tau_e in eq. 4.10 (1: the thesis)
    fuzzy: FuzzyParams = field(default_factory=lambda: FuzzyParams(update_period_s=0.01))
    robust: RobustAdaptParams = field(default_factory=RobustAdaptParams)
    max_damping_nms_per_rad: float = 2.0  # PC damper cap at each port
    friction_hat_nms_per_rad: float = 0.15  # c_f^ of the PC's prediction
    slave_friction_credit_nms_per_rad: float = 0.15  # the slave arm's friction dissipation credited to its port
    initial_energy_j: float = 0.01  # E0 each port may give out before the far side sent any
    master_damping_nms_per_rad: float = 0.005  # b_m: the operator funds the channel through it
    master_weight_compensation: bool = False  # off: the operator feels the master's weight, as in 4.12


ControllerParams = PDParams | WaveParams | SMCParams | AFLCParams | TDPAParams | AFLCPParams


def controller_preset(name: str) -> ControllerParams:
    """Parameters for a controller name: the thesis's (pd, wave, smc, aflc1, aflc2), or ours (tdpa, aflcp)."""
    if name == "pd":
        return PDParams()
    if name == "wave":
        return WaveParams()
    if name == "smc":
        return SMCParams()
    if name == "aflc1":
        return AFLCParams(precaution=True)
    if name == "aflc2":
        return AFLCParams(precaution=False)
    if name == "tdpa":
        return TDPAParams()
    if name == "aflcp":
        return AFLCPParams()
    raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")


@dataclass(frozen=True)
class SimParams:
    """Timing of the in-process simulator and of the live loops."""

    period_s: float = 0.001  # message and control period
    plant_substeps: int = 1  # plant integration steps per control period
    duration_s: float = 20.0
    delay_s: Scalar = 0.25  # one way, each direction (5.1)


def with_overrides(params: Any, overrides: dict[str, Any]) -> Any:
    """Return a copy of a parameter dataclass with fields replaced, checking names."""
    names = {f.name for f in dataclasses.fields(params)}
    unknown = set(overrides) - names
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {', '.join(sorted(unknown))} for {type(params).__name__}; "
            f"known: {', '.join(sorted(names))}"
        )
    return dataclasses.replace(params, **overrides)
