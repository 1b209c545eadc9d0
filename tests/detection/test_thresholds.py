"""Thresholds of ERRATA section 4 against numerical integration and the paper's numbers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jtfdi
from jtfdi.detection.rotor.thresholds import threshold_constants


def constants(w: jtfdi.Robot, noise: float, k: float = 10.0, L: float | np.ndarray = 10.0, cd: float = 0.0):
    return threshold_constants(
        w.bounds(),
        w.J,
        k=k,
        L=np.broadcast_to(L, (3,)).astype(float),
        alpha=0.1,
        noise_bound=noise,
        sample_torque_bound=cd,
    )


def test_wrist_settled_threshold_matches_errata(wrist: jtfdi.Robot) -> None:
    c = constants(wrist, 1e-4)
    # ERRATA section 4: "With c_n = 1e-4 N m the threshold settles near 0.040 rad".
    assert c.settled[0] == pytest.approx(0.040, rel=0.02)
    np.testing.assert_allclose(c.residual_threshold(1e6), c.settled, rtol=1e-12)
    assert c.gamma == pytest.approx(c.beta / c.lam_hi)
    np.testing.assert_allclose(c.amplitude_error, c.J * c.T_max * 1e-4 / c.lam_lo)
    np.testing.assert_allclose(c.min_detectable, c.J * c.k * c.A + c.amplitude_error)


def test_beta_is_self_consistent_and_in_the_region(wrist: jtfdi.Robot) -> None:
    c = constants(wrist, 1e-4)
    # beta = k lam_lo - c' (alpha + rho s0 + A(beta)): the predicted ||s|| stays in the region (21).
    rhs = c.k * c.lam_lo - c.c_prime * (c.alpha + c.rho * c.s0 + c.A)
    assert c.beta == pytest.approx(rhs, rel=1e-10)
    assert c.rho * c.s0 + c.A <= c.region * (1 + 1e-9)
    assert 0 < c.beta < c.k * c.lam_lo - c.c_prime * c.alpha


@pytest.mark.parametrize("L", [10.0, 3.0, np.array([2.0, 10.0, 40.0])])
def test_eq40_equals_integrated_bound(wrist: jtfdi.Robot, L) -> None:
    """l_i(t) is the response of q_tilde' = -L q_tilde + S(t) to S = bound of ||s|| (eq. 39)."""
    c = constants(wrist, 1e-4, L=L)
    t_eval = np.linspace(0.0, 8.0, 161)

    def rhs(t, nu):
        S = c.rho * c.s0 * np.exp(-c.gamma * t) + c.A * (1 - np.exp(-c.gamma * t))
        return -c.L * nu + S

    sol = solve_ivp(rhs, (0, 8), np.zeros(3), t_eval=t_eval, rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(c.residual_threshold(t_eval), sol.y.T, rtol=1e-7, atol=1e-12)
    # eq. (39) itself: the velocity threshold.
    np.testing.assert_allclose(c.velocity_threshold(0.0), c.rho * c.s0)
    np.testing.assert_allclose(c.velocity_threshold(1e3), c.A)


def test_L_equal_gamma_limit(robot) -> None:
    c = constants(robot("wrist3"), 1e-4)
    near = threshold_constants(
        robot("wrist3").bounds(),
        c.J,
        k=10,
        L=np.full(3, c.gamma),
        alpha=0.1,
        noise_bound=1e-4,
        sample_torque_bound=0.0,
    )
    off = threshold_constants(
        robot("wrist3").bounds(),
        c.J,
        k=10,
        L=np.full(3, c.gamma * (1 + 1e-6)),
        alpha=0.1,
        noise_bound=1e-4,
        sample_torque_bound=0.0,
    )
    t = np.linspace(0, 5, 11)
    np.testing.assert_allclose(near.residual_threshold(t), off.residual_threshold(t), rtol=1e-5)


def test_noise_free_threshold_is_eq32(wrist: jtfdi.Robot) -> None:
    c = constants(wrist, 0.0)
    t = np.linspace(0, 3, 7)
    expected = c.rho * 2 * 0.1 / (10 - c.gamma) * (np.exp(-c.gamma * t) - np.exp(-10 * t))
    np.testing.assert_allclose(c.residual_threshold(t)[:, 0], expected, rtol=1e-12)


def test_gains_too_low_name_the_gain(wrist: jtfdi.Robot) -> None:
    with pytest.raises(jtfdi.GainError, match=r"raise `k` above ([0-9.e-]+)") as info:
        constants(wrist, 1e-4, k=0.5)
    k_min = float(info.value.args[0].split("raise `k` above ")[1].split()[0])
    constants(wrist, 1e-4, k=k_min * 1.001)  # just above works
    with pytest.raises(jtfdi.GainError):
        constants(wrist, 1e-4, k=k_min * 0.99)


def test_amplitude_error_bounds_the_inverse_of_JT(robot) -> None:
    """||(J T)^-1|| <= T_max / lam_lo on random wrist configurations (the bound behind amplitude_error)."""
    w = robot("wrist3")
    c = constants(w, 1e-4)
    rng = np.random.default_rng(9)
    for _ in range(200):
        T = w.T(w.random_q(rng))
        assert np.linalg.norm(np.linalg.inv(w.J[:, None] * T), 2) <= c.T_max / c.lam_lo * (1 + 1e-9)
