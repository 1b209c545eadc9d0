"""Workspace bounds of ERRATA section 4 against closed forms and brute force."""

from __future__ import annotations

import numpy as np
import pytest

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


# ------------------------------------------------------------------ the O(n^3) forms
def stack_of(robot: jtfdi.Robot, count: int, seed: int) -> tuple[np.ndarray, ...]:
    """Axes, T, and the (S, n, n, n) stack A[s, m] = T^T J Td(q_s, e_m) at random configurations."""
    from jtfdi.model.kinematics import T_from_axes, Tdot_basis, lower_mask

    rng = np.random.default_rng(seed)
    Q = np.array([robot.random_q(rng) for _ in range(count)])
    Z = robot.axes_batch(Q)
    T = T_from_axes(Z, lower_mask(robot.gear_ratio))
    A = np.einsum("ski,k,smkj->smij", T, robot.J, Tdot_basis(Z, 1.0 / robot.gear_ratio))
    return Z, T, A


def test_direction_norms_equal_the_svd_of_the_stack() -> None:
    from jtfdi.model.bounds import _direction_norms

    for n in (3, 9, 14):
        arm = jtfdi.model.random_chain(n, seed=2)
        Z, T, A = stack_of(arm, 40, n)
        exact = np.linalg.norm(A, ord=2, axis=(2, 3))
        fast = _direction_norms(Z, T, arm.J / arm.gear_ratio)
        # Gram matrices square the small norms' rounding: absolute, relative to the largest.
        np.testing.assert_allclose(fast, exact, rtol=0, atol=1e-7 * exact.max())


def test_top_pair_by_subspace_iteration_is_the_svd_pair() -> None:
    from jtfdi.model.bounds import _top_pair

    rng = np.random.default_rng(3)
    M = rng.normal(size=(64, 20, 20))
    near = M + 1e-3 * rng.normal(size=M.shape)  # the previous ascent step's matrix
    _, _, Vt = np.linalg.svd(near)
    u, w, V = _top_pair(M, Vt[:, :2, :].transpose(0, 2, 1).copy())
    U, _, Vt = np.linalg.svd(M)
    sign = np.sign(np.sum(w * Vt[:, 0, :], axis=1))[:, None]  # a pair is defined up to a joint sign
    np.testing.assert_allclose(w * sign, Vt[:, 0, :], atol=1e-10)
    np.testing.assert_allclose(u * sign, U[:, :, 0], atol=1e-10)
    assert V.shape == (64, 20, 2)


def test_c_prime_forms_agree() -> None:
    """The direct (S, n, n, n) ascent and the O(n^3) one give the same values, to rounding."""
    from jtfdi.model.bounds import _c_prime_batch, _c_prime_direct

    for n, seed in ((5, 0), (10, 1), (13, 2), (17, 3)):
        arm = jtfdi.model.random_chain(n, seed=seed)
        Z, T, A = stack_of(arm, 48, seed)
        direct = _c_prime_direct(A)
        fast, y = _c_prime_batch(Z, T, arm.J, arm.gear_ratio, direct=False)
        np.testing.assert_allclose(fast, direct, rtol=1e-9)
        # Each direction reached gives its value: sigma_max(sum_m y_m A[m]) >= the value.
        M = np.einsum("sm,smij->sij", y, A)
        assert np.all(np.linalg.norm(M, ord=2, axis=(1, 2)) >= fast * (1 - 1e-12))


def test_bounds_report_progress_once() -> None:
    arm = jtfdi.model.random_chain(5, seed=4)
    seen: list[float] = []
    arm.bounds(samples=256, progress=seen.append)
    assert seen[0] == 0.0 and seen[-1] == 1.0 and seen == sorted(seen) and len(seen) > 10
    arm.bounds(samples=256, progress=seen.append)  # cached: no work, no progress
    assert seen.count(0.0) == 1


@pytest.mark.slow
def test_large_chain_bounds_enclose_random_configurations() -> None:
    """Above DIRECT_MAX_N (the O(n^3) path, warm-started local searches): brute force stays inside."""
    from jtfdi.model.bounds import DIRECT_MAX_N, WARM_REFINE_N

    arm = jtfdi.model.random_chain(max(DIRECT_MAX_N, WARM_REFINE_N) + 1, seed=5)
    b = arm.bounds(samples=512)
    rng = np.random.default_rng(12)
    for _ in range(150):
        q = arm.random_q(rng)
        T = arm.T(q)
        y = rng.normal(size=arm.n)
        y /= np.linalg.norm(y)
        assert np.linalg.norm(T.T @ (arm.J[:, None] * arm.Tdot(q, y)), 2) <= b.c_prime * (1 + 1e-9)
        eig = np.linalg.eigvalsh(T.T @ (arm.J[:, None] * T))
        assert b.lam_lo * (1 - 1e-9) <= eig[0] and eig[-1] <= b.lam_hi * (1 + 1e-9)


def test_one_joint_chain_bounds_closed_form() -> None:
    """T = [[1]]: lam_lo = lam_hi = J, T_max = 1, c' = 0 (its axes once failed: a (6,) Jacobian)."""
    arm = jtfdi.model.random_chain(1, seed=0)
    b = arm.bounds()
    assert (b.lam_lo, b.lam_hi, b.T_max, b.c_prime) == (arm.J[0], arm.J[0], 1.0, 0.0)
    np.testing.assert_allclose(arm.axes_batch(np.zeros((2, 1)))[:, :, 0], [arm.axes(np.zeros(1))[:, 0]] * 2)
