"""The remote wall (eq. 4.1) and the operator torque profiles."""

import numpy as np
import pytest

from common import environment, human
from common.params import EnvParams, HumanParams, env_preset


def test_wall_pushes_back_only_past_the_contact_position():
    """tau_e = k (q_c - q) for q > q_c = 0.1 rad, else nothing."""
    env = env_preset("hard")
    tau = environment.torque(env, np.array([0.05, 0.1, 0.2]), np.zeros(3))
    np.testing.assert_allclose(tau, [0.0, 0.0, 18.0 * (0.1 - 0.2)])


def test_free_space_never_reports_contact():
    """k = 0 is free space: no wall, no contact flag even past 0.1 rad."""
    assert not environment.in_contact(env_preset("free"), np.array([0.5]))[0]


def test_kelvin_voigt_wall_damps_but_never_pulls():
    """A spring-damper wall adds -c q' while pressed, clipped so it cannot pull the slave in."""
    env = EnvParams(1.8, 0.5)
    pressing = environment.torque(env, np.array([0.2]), np.array([1.0]))[0]
    leaving = environment.torque(env, np.array([0.11]), np.array([-10.0]))[0]
    assert pressing == pytest.approx(-1.8 * 0.1 - 0.5)
    assert leaving == 0.0


def test_thesis_sine_is_half_a_newton_metre_at_one_hertz():
    """tau_h = 0.5 sin(2 pi t)."""
    assert float(human.torque(HumanParams(), 0.25)) == pytest.approx(0.5)


def test_step_chirp_and_recorded_profiles():
    """Step switches at t0; chirp starts at f0; a recording is interpolated linearly."""
    assert float(human.torque(HumanParams(kind="step", amplitude_nm=1.0, step_time_s=1.0), 0.5)) == 0.0
    assert float(human.torque(HumanParams(kind="step", amplitude_nm=1.0, step_time_s=1.0), 1.5)) == 1.0
    assert float(human.torque(HumanParams(kind="chirp", amplitude_nm=1.0), 0.25)) == pytest.approx(
        np.sin(2 * np.pi * (0.25 + 0.5 * 0.4 * 0.0625))
    )
    rec = human.recorded([0.0, 1.0], [0.0, 2.0])
    assert float(human.torque(rec, 0.5)) == pytest.approx(1.0)


def test_recorded_profile_rejects_unordered_times():
    """Times must increase, else interpolation is meaningless."""
    with pytest.raises(ValueError):
        human.recorded([0.0, 0.0], [1.0, 2.0])


def test_the_compiled_wall_is_eq_4_1_exactly_even_at_nan_inf_and_signed_zero():
    """`environment.sense` against eq. 4.1 written with numpy: a diverged slave must read the same torque."""
    rng = np.random.default_rng(1)
    special = np.array([np.nan, np.inf, -np.inf, -0.0, 0.0, 0.1, 0.1000001, 1e300, -1e300])
    walls = [
        EnvParams(18.0), EnvParams(0.0), EnvParams(1.8, damping_nms_per_rad=0.3),
        EnvParams(rng.choice([0.0, 18.0, 1.8], 9), damping_nms_per_rad=rng.choice([0.0, 0.2], 9)),
        EnvParams(rng.choice([0.0, 18.0, 1.8], 9), contact_rad=rng.choice([0.1, -0.2, np.inf], 9)),
    ]  # fmt: skip
    with np.errstate(all="ignore"):
        for trial in range(500):
            env = walls[trial % len(walls)]
            q = rng.choice(np.concatenate([special, rng.normal(0.1, 0.2, 20)]), 9)
            dq = rng.choice(np.concatenate([special, rng.normal(0.0, 5.0, 20)]), 9)
            penetration = q - env.contact_rad
            push = -env.stiffness_nm_per_rad * penetration
            if not (isinstance(env.damping_nms_per_rad, float) and env.damping_nms_per_rad == 0.0):
                push = push - env.damping_nms_per_rad * dq
            expected = np.where(penetration > 0.0, np.minimum(push, 0.0), 0.0)
            walled = (np.asarray(env.stiffness_nm_per_rad) > 0) | (np.asarray(env.damping_nms_per_rad) > 0)
            tau, contact = environment.sense(env, q, dq)
            np.testing.assert_array_equal(tau, expected)
            np.testing.assert_array_equal(np.signbit(tau), np.signbit(expected))
            np.testing.assert_array_equal(contact, (q > env.contact_rad) & walled)
