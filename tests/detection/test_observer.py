"""The observer of eq. (10) (corrected): against a continuous integration, on the exact plant."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jtfdi
from jtfdi.detection import Detector, signature

#: The settings these tests were written for: the paper's thresholds (eq. 40) with k = L = 10.
PAPER = {"k": 10.0, "L": 10.0, "thresholds": "paper"}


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
    det = Detector(r, k=k, L=L, noise_bound=0.0, thresholds="paper")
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
        "qd NaN",
        lambda d: d.update(0.0, np.zeros(3), np.zeros(3), np.zeros(3), np.full(3, np.nan)),
        "`qd`",
    ),
    (
        "qd shape",
        lambda d: d.update(0.0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(2)),
        "`qd`",
    ),
]


@pytest.mark.filterwarnings("ignore:invalid value encountered in matmul:RuntimeWarning")
@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_update_inputs(wrist: jtfdi.Robot, case) -> None:
    with pytest.raises(jtfdi.InputError, match=case[2]):
        case[1](Detector(wrist, **PAPER, noise_bound=0.0))


def test_time_must_increase(wrist: jtfdi.Robot) -> None:
    det = Detector(wrist, **PAPER, noise_bound=0.0)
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
        Detector(wrist, **{**PAPER, "noise_bound": 0.0, **kwargs})


def test_measured_velocity_needs_qd(wrist: jtfdi.Robot) -> None:
    det = Detector(wrist, **PAPER, noise_bound=0.0, velocity="measured")
    with pytest.raises(jtfdi.InputError, match="`qd` is required"):
        det.update(0.0, np.zeros(3), np.zeros(3), np.zeros(3))


def test_irregular_sampling_matches_regular(wrist: jtfdi.Robot) -> None:
    """Dropping random samples changes the step but not the observer: residuals agree."""
    log = jtfdi.simulate(wrist, 3.0, 1e-3, faults=[jtfdi.StepFault(1, 1e-2, 1.0)], seed=4)
    keep = np.sort(np.r_[0, np.random.default_rng(0).choice(np.arange(1, len(log.t)), 1500, replace=False)])
    # Steps of up to several samples here are irregular sampling, not gaps in the data.
    det_all, det_some = (Detector(wrist, **PAPER, noise_bound=0.0, max_gap=0.1) for _ in range(2))
    full = np.array(
        [det_all.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j]).q_tilde for j in range(len(log.t))]
    )
    some = np.array([det_some.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j]).q_tilde for j in keep])
    assert np.abs(some - full[keep]).max() < 2e-3 * np.abs(full).max()
    assert [e.joint for e in det_some.events] == [1]


def test_convergence_at_least_eq29(robot, arm_name: str) -> None:
    """f = 0, no noise, measured velocity: ||s(t)|| <= rho ||s(0)|| e^{-gamma t} (+ the c_d part)."""
    r = robot(arm_name)
    rng = np.random.default_rng(5)
    v0 = rng.normal(size=r.n)
    v0 *= 0.02 / np.linalg.norm(v0)
    log = jtfdi.simulate(r, 1.5, 1e-3, v0=v0, seed=5)
    d = jtfdi.diagnose(r, log, **PAPER, velocity="measured", qd=log.v_true)
    c = d.constants
    s_norm = np.linalg.norm(d.s, axis=1)
    tau = d.t - d.t[0]
    bound = c.rho * s_norm[0] * np.exp(-c.gamma * tau) + c.A * (1 - np.exp(-c.gamma * tau))
    assert np.all(s_norm <= bound * (1 + 1e-9) + 1e-15)
    assert not d.events


def test_step_arrays_are_fresh(wrist: jtfdi.Robot) -> None:
    """Writing into a returned Step changes neither the detector nor earlier or later Steps."""
    log = jtfdi.simulate(wrist, 0.5, 1e-3, faults=[jtfdi.StepFault(0, 1e-2, 0.2)], seed=8)
    clean, scribbled = Detector(wrist, **PAPER, noise_bound=1e-5), Detector(wrist, **PAPER, noise_bound=1e-5)
    kept, copies = [], []
    for j in range(len(log.t)):
        a = clean.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j])
        b = scribbled.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j])
        kept.append(a)
        copies.append({f: getattr(a, f).copy() for f in ("q_tilde", "threshold", "h", "r", "v")})
        for f in ("q_tilde", "threshold", "v"):
            np.testing.assert_array_equal(getattr(b, f), getattr(a, f))
            getattr(b, f)[:] = np.nan
        b.h[:] = True
        b.r[:] = True
    for step, saved in zip(kept, copies, strict=True):
        for f, value in saved.items():
            np.testing.assert_array_equal(getattr(step, f), value)
    assert [e.joint for e in clean.events] == [e.joint for e in scribbled.events] == [0]
    state = clean.state
    state["v"][:] = np.nan
    assert np.all(np.isfinite(clean.state["v"]))


def test_inputs_other_than_float64_arrays_give_the_same_steps(wrist: jtfdi.Robot) -> None:
    """Lists and float32 arrays take the checked slow path; the results are those of float64 arrays."""
    log = jtfdi.simulate(wrist, 0.05, 1e-3, seed=9)
    fast, slow = Detector(wrist, **PAPER, noise_bound=0.0), Detector(wrist, **PAPER, noise_bound=0.0)
    for j in range(len(log.t)):
        a = fast.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j])
        b = slow.update(log.t[j], log.q[j].tolist(), log.tau_m[j].tolist(), log.tau_J[j].tolist())
        np.testing.assert_array_equal(a.q_tilde, b.q_tilde)
        np.testing.assert_array_equal(a.v, b.v)
    with pytest.raises(jtfdi.InputError, match="`tau_J` must be finite"):
        fast.update(1.0, log.q[0], log.tau_m[0], np.array([0.0, np.inf, -np.inf]))
    with pytest.raises(jtfdi.InputError, match=r"`q` must have shape \(3,\)"):
        fast.update(1.0, log.q[0].astype(np.float32)[:2], log.tau_m[0], log.tau_J[0])


def test_one_step_matches_its_definition(wrist: jtfdi.Robot) -> None:
    """A step from a known state, against eq. (10) written out: expm of the FOH system."""
    from scipy.linalg import expm

    r = wrist
    rng = np.random.default_rng(11)
    k, L, h = 10.0, np.array([8.0, 10.0, 13.0]), 2e-3
    q0, q1 = r.neutral() + 0.1 * rng.normal(size=3), r.neutral() + 0.1 * rng.normal(size=3)
    v0 = 0.05 * rng.normal(size=3)
    u0, u1 = 1e-3 * rng.normal(size=3), 1e-3 * rng.normal(size=3)  # J^-1 (tau_m - tau_J)
    det = Detector(r, k=k, L=L, noise_bound=0.0, thresholds="paper")
    det.reset(0.0, q0, v0)
    det.update(0.0, q0, r.J * u0, np.zeros(3))
    step = det.update(h, q1, r.J * u1, np.zeros(3))

    def e_of(q: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        T, Td = r.T_and_Tdot(q, v)
        return np.linalg.solve(T, u - Td @ v) - k * k * q

    e0 = e_of(q0, u0, v0)
    e1 = e_of(q1, u1, v0)  # the previous sample's velocity estimate in the Td term
    for i in range(3):
        # Augmented state (w, q_hat, e, q, de/dt, dq/dt): inputs linear over the step.
        M = np.zeros((6, 6))
        M[0, 0], M[0, 2] = -k, 1.0
        M[1, 0], M[1, 1], M[1, 3] = 1.0, -L[i], k + L[i]
        M[2, 4] = M[3, 5] = 1.0
        x0 = np.array([v0[i] - k * q0[i], q0[i], e0[i], q0[i], (e1[i] - e0[i]) / h, (q1[i] - q0[i]) / h])
        w1, qh1 = (expm(M * h) @ x0)[:2]
        assert step.v[i] == pytest.approx(w1 + k * q1[i], abs=1e-14)
        assert step.q_tilde[i] == pytest.approx(q1[i] - qh1, abs=1e-15)


def test_gain_error_hint_accounts_for_the_sample_period(wrist: jtfdi.Robot) -> None:
    """c_d grows with k: the k the message proposes must work, and a little less must not."""
    with pytest.raises(jtfdi.GainError, match=r"raise `k` to about ([0-9.e+]+)") as info:
        Detector(wrist, k=0.5, noise_bound=1e-4, dt=1e-3, thresholds="paper")
    k_ok = float(info.value.args[0].split("raise `k` to about ")[1].split()[0])
    Detector(wrist, k=k_ok * 1.01, noise_bound=1e-4, dt=1e-3, thresholds="paper")
    with pytest.raises(jtfdi.GainError):
        Detector(wrist, k=k_ok * 0.9, noise_bound=1e-4, dt=1e-3, thresholds="paper")
