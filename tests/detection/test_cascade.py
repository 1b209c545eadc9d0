"""The per-joint (cascade) thresholds: the error dynamics they rest on, and the bound itself."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jtfdi
from jtfdi.detection.rotor.thresholds import cascade_constants


def analytic_motion(r: jtfdi.Robot, seed: int, q0: np.ndarray, speed: float = 0.08):
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.5, 1.5, r.n)
    a = rng.uniform(0.5, 1.0, r.n)
    a *= speed / np.linalg.norm(a)

    def motion(t):
        return q0 + a / w * np.sin(w * t), a * np.cos(w * t), -a * w * np.sin(w * t)

    return motion


@pytest.mark.parametrize("name", ["wrist3", "panda"])
def test_error_dynamics_in_p_are_a_cascade(robot, name: str) -> None:
    """pd = -k p - Td(q, s) v + J^-1 f with p = T s (C1), against the observer integrated by solve_ivp."""
    r = robot(name)
    q0 = r.neutral() + 0.3
    motion = analytic_motion(r, 3, q0)
    k = 7.0
    f = np.linspace(1.0, 2.0, r.n) * 1e-3 * np.max(r.J)

    def u_of(t):  # J^-1 (tau_m - tau_J): the plant J d/dt(T qd) = u + f
        q, qd, qdd = motion(t)
        T, Td = r.T_and_Tdot(q, qd)
        return T @ qdd + Td @ qd - f / r.J

    def wdot(t, w):
        q = motion(t)[0]
        v = w + k * q
        T, Td = r.T_and_Tdot(q, v)
        return np.linalg.solve(T, u_of(t) - Td @ v) - k * w - k * k * q

    w0 = 0.05 * np.sin(np.arange(r.n) + 1.0) - k * q0
    sol = solve_ivp(wdot, (0, 0.6), w0, dense_output=True, rtol=1e-11, atol=1e-13)
    worst, scale = 0.0, 0.0
    for t in np.linspace(0.02, 0.5, 25):
        q, qd, qdd = motion(t)
        w = sol.sol(t)
        v = w + k * q
        s = qd - v
        sdot = qdd - (wdot(t, w) + k * qd)
        T = r.T(q)
        pdot = r.Tdot(q, qd) @ s + T @ sdot  # d/dt (T(q) s)
        predicted = -k * (T @ s) - r.Tdot(q, s) @ v + f / r.J
        worst = max(worst, float(np.abs(pdot - predicted).max()))
        scale = max(scale, float(np.abs(pdot).max()))
    assert worst < 1e-7 * scale


def _worst_case_log(r: jtfdi.Robot, c_n: float, seed: int, duration: float = 3.0) -> jtfdi.Log:
    """A fault-free run whose torque-sensor error sits at the bound: n_i = -c_n sign(...) per joint."""
    log = jtfdi.simulate(r, duration, 1e-3, seed=seed, v0=np.full(r.n, 0.05 / np.sqrt(r.n)))
    signs = np.where(np.arange(r.n) % 2 == 0, 1.0, -1.0)
    # A constant error of +-c_n on each joint: the worst a bounded noise can do to a settled residual.
    import dataclasses

    return dataclasses.replace(
        log, tau_J=log.tau_J + signs * c_n, metadata={**log.metadata, "noise_bound": c_n}
    )


@pytest.mark.parametrize("name", ["wrist3", "ur5", "panda"])
def test_fault_free_residual_never_leaves_the_bound_and_the_bound_is_tight(robot, name: str) -> None:
    r = robot(name)
    c_n = 0.05 * float(np.max(r.J))
    log = _worst_case_log(r, c_n, seed=4)
    d = jtfdi.diagnose(r, log, k=10.0, L=10.0)
    assert d.constants.kind == "cascade"
    assert not d.h.any(), f"the residual left its bound at {np.argwhere(d.h)[:3]}"
    c = d.constants
    ratio = np.abs(d.q_tilde[-1]) / c.settled
    # Joint 0 has no coupling and no leak: its settled residual is c_n / (J k L), its bound
    # (c_n + c_d) / (J k L): the bound is attained up to the discretisation allowance.
    assert ratio[0] == pytest.approx(c_n / c.torque_bound[0], rel=0.01)
    assert np.all(ratio <= 1.0)


def test_start_up_transient_stays_inside_the_bound(robot) -> None:
    """qd(0) at the velocity bound and v(0) = 0: the start-up of every joint stays under Q_i(t)."""
    r = robot("panda")
    v0 = np.full(r.n, 0.1 / np.sqrt(r.n))
    log = jtfdi.simulate(r, 1.0, 1e-3, v0=v0, seed=9)
    d = jtfdi.diagnose(r, log, k=10.0, L=10.0, noise_bound=0.0)
    assert not d.h.any()
    # The start-up part is what the bound is made of here: it must be used, not vacuous.
    assert np.max(np.abs(d.q_tilde) / np.maximum(d.threshold, 1e-300)) > 0.05


def test_schedule_is_the_comparison_system(robot) -> None:
    """The tabulated Q_i(t), S_i(t) against solve_ivp of the comparison system written out."""
    r = robot("ur5")
    c = cascade_constants(
        r.bounds(),
        r.coupling(),
        r.J,
        r.gear_ratio,
        k=8.0,
        L=np.full(r.n, 12.0),
        alpha=0.1,
        noise_bound=0.02,
        dt=1e-3,
    )
    n = r.n
    N = np.abs(r.gear_ratio)

    def rhs(t, x):
        P, Q = x[:n], x[n:]
        S = np.zeros(n)
        dP = np.zeros(n)
        for i in range(n):
            g = 0.0
            for m in range(1, i):
                G = c.G[i, m, :m]
                g += S[m] * (c.alpha * np.linalg.norm(G) + G @ S[:m])
            dP[i] = -c.k * P[i] + g / N[i] + c.torque_bound[i] / c.J[i]
            S[i] = P[i] + c.A[i, :i] @ S[:i]
        return np.r_[dP, -c.L * Q + S]

    P0 = np.array([c.s0[i] + c.A[i, :i] @ c.s0[:i] for i in range(n)])
    t = np.linspace(0, 2.0, 201)
    sol = solve_ivp(rhs, (0, 2.0), np.r_[P0, np.zeros(n)], t_eval=t, rtol=1e-10, atol=1e-14)
    Q_ode = sol.y[n:].T
    Q_tab = c.schedule.residual(t) - c.quantisation_term
    assert np.all(Q_tab >= Q_ode * (1 - 1e-9))
    np.testing.assert_allclose(Q_tab, Q_ode, rtol=0.02, atol=1e-9)
    np.testing.assert_allclose(c.schedule.residual(1e3), c.settled, rtol=1e-12)


def test_cascade_holds_where_the_paper_bound_needs_a_huge_gain() -> None:
    """Baxter's arm with N = 100 on four joints and 10 on three: eq. (40) needs k of order 18 and
    then detects only tens of N m; the per-joint bound works at any k, near the noise level."""
    erd = jtfdi.model.example_robot_data_dir()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        baxter = jtfdi.from_urdf(
            erd / "baxter_description/urdf/baxter.urdf",
            base="right_arm_mount",
            tip="right_hand_link",
            rotor_inertia=5e-5,
            gear_ratio=[100] * 4 + [10] * 3,
        )
    cn = 0.05
    with pytest.raises(jtfdi.GainError):
        jtfdi.Detector(baxter, k=10.0, L=10.0, noise_bound=cn, dt=1e-3, thresholds="paper")
    paper = jtfdi.design(baxter, 1e-3, noise_bound=cn, thresholds="paper").constants
    cascade = jtfdi.Detector(baxter, k=10.0, L=10.0, noise_bound=cn, dt=1e-3).constants
    assert np.all(cascade.min_detectable < 0.15)
    assert np.all(paper.min_detectable > 50 * cascade.min_detectable)
