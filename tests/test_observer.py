"""The observer of eq. (10) (corrected): against a continuous integration, on the exact plant."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ARMS, robot
from scipy.integrate import solve_ivp

import jtfdi
from jtfdi.observer import Detector, signature


def analytic_motion(r: jtfdi.Robot, seed: int = 0, q0: np.ndarray | None = None):
    """q(t) = q0 + sum of sines, with (tau_m - tau_J) from eq. (5) and a fault f(t)."""
    rng = np.random.default_rng(seed)
    n = r.n
    w = rng.uniform(0.5, 1.5, n)
    a = rng.uniform(0.5, 1.0, n)
    a *= 0.08 / np.linalg.norm(a)
    q0 = r.neutral() if q0 is None else q0

    def motion(t):
        return q0 + a / w * np.sin(w * t), a * np.cos(w * t), -a * w * np.sin(w * t)

    return motion


def test_discrete_observer_matches_continuous_eq10(wrist: jtfdi.Robot) -> None:
    """Independent check: eq. (10) in w form, integrated by solve_ivp on continuous signals."""
    r = wrist
    motion = analytic_motion(r, 1)
    f = np.array([0.0, 5e-3, 0.0])

    def u_of(t):
        q, qd, qdd = motion(t)
        T, Td = r.T_and_Tdot(q, qd)
        fault = f if t >= 1.0 else np.zeros(3)
        return (r.J * (T @ qdd + Td @ qd) - fault) / r.J  # J^-1 (tau_m - tau_J)

    k, L = 10.0, 10.0

    def rhs(t, x):
        w, qh = x[:3], x[3:]
        q = motion(t)[0]
        v = w + k * q
        T, Td = r.T_and_Tdot(q, v)
        wd = np.linalg.solve(T, u_of(t) - Td @ v) - k * w - k * k * q
        return np.r_[wd, L * (q - qh) + v]

    q0 = motion(0.0)[0]
    t = np.arange(0, 2.0 + 1e-9, 1e-3)
    sol = solve_ivp(rhs, (0, 2.0), np.r_[-k * q0, q0], t_eval=t, rtol=1e-10, atol=1e-12, max_step=1e-3)
    det = Detector(r, k=k, L=L)
    qt = []
    for ti in t:
        q, qd, qdd = motion(ti)
        T, Td = r.T_and_Tdot(q, qd)
        fault = f if ti >= 1.0 else np.zeros(3)
        qt.append(det.update(ti, q, r.J * (T @ qdd + Td @ qd) - fault, np.zeros(3)).q_tilde)
    qt_cont = np.array([motion(ti)[0] for ti in t]) - sol.y[3:].T
    err = np.abs(np.array(qt) - qt_cont)
    before = t < 1.0
    # Smooth inputs: the first-order hold is second order in dt; the small Td(q, v) v term,
    # taken with the previous sample's v, is first order but scaled by ||Td v|| (~ c' alpha^2).
    assert err[before].max() < 1e-5 * np.abs(qt_cont[before]).max()
    # The step at t = 1 s is interpolated over the sample before it: a shift of at most dt/2
    # of the step response, |q_tilde'| <= f/(J L) e^-1 ... bounded by its slope times dt/2.
    slope = np.abs(np.diff(qt_cont, axis=0)).max() / 1e-3
    assert err.max() < slope * 0.5e-3 * 1.05


def test_error_dynamics_need_Td_s_qd_not_eq16(wrist: jtfdi.Robot) -> None:
    """The error dynamics keep Td(q, s) qd; eq. (16) (built on the false eq. 9) does not hold."""
    r = wrist
    motion = analytic_motion(r, 2, q0=np.array([0.3, np.pi / 2, -0.2]))  # sin q2 ~ 1: Td large
    k = 10.0
    x0 = np.r_[np.array([0.1, -0.15, 0.12]) - k * motion(0.0)[0]]

    def vdot(t, w):
        q, qd, qdd = motion(t)
        v = w + k * q
        T, Td = r.T_and_Tdot(q, v)
        u = T @ qdd + r.Tdot(q, qd) @ qd
        return np.linalg.solve(T, u - Td @ v) - k * w - k * k * q

    sol = solve_ivp(vdot, (0, 1.0), x0, dense_output=True, rtol=1e-11, atol=1e-13)
    worst_correct, worst_eq16 = 0.0, 0.0
    for t in np.linspace(0.01, 0.3, 30):
        q, qd, qdd = motion(t)
        w = sol.sol(t)
        v = w + k * q
        s = qd - v
        sdot = qdd - (vdot(t, w) + k * qd)
        T = r.T(q)
        correct = np.linalg.solve(T, -(r.Tdot(q, qd) @ s + r.Tdot(q, s) @ qd - r.Tdot(q, s) @ s)) - k * s
        eq16 = np.linalg.solve(T, -(r.Tdot(q, qd) @ s + r.Tdot(q, v) @ s)) - k * s
        worst_correct = max(worst_correct, np.abs(sdot - correct).max())
        worst_eq16 = max(worst_eq16, np.abs(sdot - eq16).max())
    assert worst_correct < 1e-8
    assert worst_eq16 > 1e-4 and worst_eq16 > 1e4 * worst_correct


def test_signature_eq27() -> None:
    h = np.array([[0, 1, 1], [1, 1, 0], [0, 0, 1], [0, 0, 0]], dtype=bool)
    expected = np.array([[0, 1, 0], [1, 0, 0], [0, 0, 1], [0, 0, 0]], dtype=bool)
    np.testing.assert_array_equal(signature(h), expected)
    for row_h, row_r in zip(h, expected, strict=True):
        np.testing.assert_array_equal(signature(row_h), row_r)


BAD = [
    (
        "q shape",
        lambda d: d.update(0.0, np.zeros(2), np.zeros(3), np.zeros(3)),
        r"`q` must have shape \(3,\)",
    ),
    (
        "tau_m NaN",
        lambda d: d.update(0.0, np.zeros(3), np.array([0, np.nan, 0]), np.zeros(3)),
        "`tau_m` must be finite",
    ),
    ("tau_J shape", lambda d: d.update(0.0, np.zeros(3), np.zeros(3), np.zeros((3, 1))), "`tau_J` must have"),
    ("t NaN", lambda d: d.update(float("nan"), np.zeros(3), np.zeros(3), np.zeros(3)), "`t` must be finite"),
    (
        "qd without measured",
        lambda d: d.update(0.0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)),
        "`qd` given",
    ),
]


@pytest.mark.filterwarnings("ignore:invalid value encountered in matmul:RuntimeWarning")
@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_update_inputs(wrist: jtfdi.Robot, case) -> None:
    with pytest.raises(jtfdi.InputError, match=case[2]):
        case[1](Detector(wrist))


def test_time_must_increase(wrist: jtfdi.Robot) -> None:
    det = Detector(wrist)
    det.update(0.0, np.zeros(3), np.zeros(3), np.zeros(3))
    det.update(0.001, np.zeros(3), np.zeros(3), np.zeros(3))
    for t in (0.001, 0.0005):
        with pytest.raises(jtfdi.InputError, match="`t` must increase: got"):
            det.update(t, np.zeros(3), np.zeros(3), np.zeros(3))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"k": 0.0}, "`k` must be finite and > 0"),
        ({"k": -1.0}, "`k` must be finite and > 0"),
        ({"L": 0.0}, "`L` must be finite and > 0"),
        ({"L": [10.0, 10.0]}, r"`L` must be a scalar or have shape \(3,\)"),
        ({"L": [10.0, -1.0, 10.0]}, "`L` must be finite and > 0"),
        ({"noise_bound": -1e-4}, "`noise_bound` must be finite and >= 0"),
        ({"noise_bound": float("nan")}, "`noise_bound` must be finite"),
        ({"alpha": 0.0}, "`alpha` must be finite and > 0"),
        ({"velocity": "guessed"}, "`velocity` must be None or 'measured'"),
        ({"k": 0.01}, "raise `k` above"),
    ],
)
def test_bad_detector_settings(wrist: jtfdi.Robot, kwargs, match) -> None:
    with pytest.raises(jtfdi.InputError, match=match):
        Detector(wrist, **kwargs)


def test_measured_velocity_needs_qd(wrist: jtfdi.Robot) -> None:
    det = Detector(wrist, velocity="measured")
    with pytest.raises(jtfdi.InputError, match="`qd` is required"):
        det.update(0.0, np.zeros(3), np.zeros(3), np.zeros(3))


def test_irregular_sampling_matches_regular(wrist: jtfdi.Robot) -> None:
    """Dropping random samples changes the step but not the observer: residuals agree."""
    log = jtfdi.simulate(wrist, 3.0, 1e-3, faults=[jtfdi.StepFault(1, 1e-2, 1.0)], seed=4)
    keep = np.sort(np.r_[0, np.random.default_rng(0).choice(np.arange(1, len(log.t)), 1500, replace=False)])
    det_all, det_some = Detector(wrist), Detector(wrist)
    full = np.array(
        [det_all.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j]).q_tilde for j in range(len(log.t))]
    )
    some = np.array([det_some.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j]).q_tilde for j in keep])
    assert np.abs(some - full[keep]).max() < 2e-3 * np.abs(full).max()
    assert [e.joint for e in det_some.events] == [1]


@pytest.mark.parametrize("name", ARMS)
def test_convergence_at_least_eq29(name: str) -> None:
    """f = 0, no noise, measured velocity: ||s(t)|| <= rho ||s(0)|| e^{-gamma t} (+ the c_d part)."""
    r = robot(name)
    rng = np.random.default_rng(5)
    v0 = rng.normal(size=r.n)
    v0 *= 0.02 / np.linalg.norm(v0)
    log = jtfdi.simulate(r, 1.5, 1e-3, v0=v0, seed=5)
    d = jtfdi.diagnose(r, log, velocity="measured", qd=log.v_true)
    c = d.constants
    s_norm = np.linalg.norm(d.s, axis=1)
    tau = d.t - d.t[0]
    bound = c.rho * s_norm[0] * np.exp(-c.gamma * tau) + c.A * (1 - np.exp(-c.gamma * tau))
    assert np.all(s_norm <= bound * (1 + 1e-9) + 1e-15)
    assert not d.events
