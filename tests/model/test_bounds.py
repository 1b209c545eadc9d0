"""Workspace bounds of ERRATA section 4 against closed forms and brute force."""

from __future__ import annotations

import numpy as np

import jtfdi


def test_wrist_bounds_closed_form(wrist: jtfdi.Robot) -> None:
    b = wrist.bounds()
    # eig([[1 + c^2, c], [c, 1]]) J at c = 1: J (3 -+ sqrt 5) / 2; ||T|| = golden ratio.
    np.testing.assert_allclose(b.lam_lo, 1e-3 * (3 - np.sqrt(5)) / 2, rtol=1e-6)
    np.testing.assert_allclose(b.lam_hi, 1e-3 * (3 + np.sqrt(5)) / 2, rtol=1e-6)
    np.testing.assert_allclose(b.T_max, (1 + np.sqrt(5)) / 2, rtol=1e-6)
    # ||T^T J Td(q, y)|| = J |sin q2 y2| sqrt(1 + cos^2 q2), largest at q2 = pi/2: c' = J.
    np.testing.assert_allclose(b.c_prime, 1e-3, rtol=1e-6)
    # The closed forms of ERRATA section 4 (wrist), within 1%.
    assert abs(b.lam_lo / 3.82e-4 - 1) < 0.01
    assert abs(b.lam_hi / 2.618e-3 - 1) < 0.01
    assert abs(b.T_max / 1.618 - 1) < 0.01
    assert b.samples > 1000 and "Sobol" in b.method and b.seed == 0


def test_bounds_cached_and_seeded(wrist: jtfdi.Robot) -> None:
    assert wrist.bounds() is wrist.bounds()
    other = wrist.bounds(seed=3)
    assert other is not wrist.bounds()
    np.testing.assert_allclose(other.lam_lo, wrist.bounds().lam_lo, rtol=1e-6)


def test_ur5_bounds_enclose_random_configurations(robot) -> None:
    """Brute force on fresh random q (another seed, all joints moving) stays inside."""
    ur5 = robot("ur5")
    b = ur5.bounds()
    rng = np.random.default_rng(11)
    J = ur5.J
    for _ in range(300):
        q = ur5.random_q(rng)
        T = ur5.T(q)
        eig = np.linalg.eigvalsh(T.T @ (J[:, None] * T))
        assert eig[0] >= b.lam_lo * (1 - 1e-6)
        assert eig[-1] <= b.lam_hi * (1 + 1e-6)
        assert np.linalg.norm(T, 2) <= b.T_max * (1 + 1e-6)
        y = rng.normal(size=ur5.n)
        y /= np.linalg.norm(y)
        assert np.linalg.norm(T.T @ (J[:, None] * ur5.Tdot(q, y)), 2) <= b.c_prime * (1 + 1e-6)


def test_c_prime_at_least_single_direction_norms(robot) -> None:
    panda = robot("panda")
    b = panda.bounds()
    q = b.q_extreme["c_prime"]
    T = panda.T(q)
    J = panda.J
    for m in range(panda.n):
        e = np.eye(panda.n)[m]
        assert np.linalg.norm(T.T @ (J[:, None] * panda.Tdot(q, e)), 2) <= b.c_prime * (1 + 1e-9)
