"""The link-side residual: against known external torques, the rotor-augmented model and the rotor side."""

from __future__ import annotations

import math
import warnings
from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from scipy.signal import lsim

import jtfdi
from jtfdi.detection.hysteresis import episodes
from jtfdi.detection.link import (
    LinkObserver,
    SlowBias,
    calibrate_link,
    calibrate_residuals,
    difference_velocity,
    find_contacts,
    residual_from_signal,
)
from jtfdi.detection.link.bias import BiasTracker, track_bias
from jtfdi.detection.masks import exclusion_mask
from jtfdi.evaluation.baselines.momentum import observer_model, scaled_model
from jtfdi.simulation.contacts import link_joint

DATA = Path(__file__).resolve().parent.parent / "data" / "franka"
RATIOS = (1.0, -50.0, 100.0, -1.0, 7.0, -160.0, 1.0)
PUSH = (12.0, -7.0, 4.0, 0.3, -0.2, 0.5)
K = 50.0


@cache
def geared(name: str) -> jtfdi.Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        base = jtfdi.load(name)
        return jtfdi.from_urdf(
            base.urdf_path,
            tip=base.tip,
            base=base.base,
            rotor_inertia=base.rotor_inertia,
            gear_ratio=list(RATIOS[: base.n]),
        )


def filtered(x: np.ndarray, t: np.ndarray, gain: float | np.ndarray) -> np.ndarray:
    """`gain / (s + gain)` applied to each column of `x`, held over the samples (scipy's lsim)."""
    gains = np.broadcast_to(np.asarray(gain, dtype=float), (x.shape[1],))
    return np.column_stack([lsim(([g], [1.0, g]), x[:, i], t, interp=False)[1] for i, g in enumerate(gains)])


def rotor_residual(robot: jtfdi.Robot, log: jtfdi.Log, gain: float) -> np.ndarray:
    """Rotor-side momentum residual from eq. (5), `p = J T qd`, written out here: it follows `f + b`."""
    p = np.array([robot.J * (robot.T(q) @ v) for q, v in zip(log.q, log.v_true, strict=True)])
    r = np.zeros_like(p)
    for k in range(1, len(log)):
        h = log.t[k] - log.t[k - 1]
        a = math.exp(-gain * h)
        r[k] = a * r[k - 1] + (1 - a) * ((p[k] - p[k - 1]) / h - log.tau_m[k - 1] + log.tau_J[k - 1])
    return r


# ------------------------------------------------------------------------------ the physics
@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_link_side_momentum_identity_against_augmented_model(name: str) -> None:
    """d/dt[(M - J T) qd] = tau_J + tau_ext + C^T qd - g, with qdd and tau_J from the augmented model.

    `p` and `C^T qd - g` are the observer's (`LinkObserver.terms`); the motion (qdd under a torque
    and a wrench) and the sensed torque come from the rotor-augmented model, and d/dt p from a
    central difference along (qd, qdd).
    """
    r = geared(name)
    obs = LinkObserver(r, velocity="true")
    aug = jtfdi.simulation.AugmentedModel(r)
    m, d = aug.model, aug.model.createData()
    rng = np.random.default_rng(5)
    link = [f.name for f in r.model.frames if f.type == pin.FrameType.BODY][-2]
    jid = link_joint(r, link) + 1
    for _ in range(3):
        q, v, tau = r.random_q(rng), rng.normal(size=r.n), rng.normal(size=r.n) * 5
        w = np.array(PUSH)
        sd = r.model.createData()
        pin.forwardKinematics(r.model, sd, r.configuration(q))
        FO = pin.Force(w[:3], w[3:] + np.cross(sd.oMi[jid].translation, w[:3]))
        fext = pin.StdVec_Force()
        for _ in range(m.njoints):
            fext.append(pin.Force.Zero())
        fext[2 * jid] = sd.oMi[jid].actInv(FO)
        cfg, G = aug.configuration(q), aug.G
        qdd = np.linalg.solve(
            aug.mass_matrix(q), tau - G.T @ pin.rnea(m, d, cfg, G @ v, np.zeros(m.nv), fext)
        )
        tau_J = pin.rnea(m, d, cfg, G @ v, G @ qdd, fext)[aug.joint_v]
        pin.computeJointJacobians(r.model, sd, r.configuration(q))
        tau_ext = pin.getJointJacobian(r.model, sd, jid, pin.ReferenceFrame.WORLD).T @ FO.vector
        eps = 1e-6
        p_plus = obs.terms(q + eps * v, v + eps * qdd)[0]
        p_minus = obs.terms(q - eps * v, v - eps * qdd)[0]
        pdot = (p_plus - p_minus) / (2 * eps)
        beta = obs.terms(q, v)[1]
        rhs = tau_J + tau_ext + beta
        np.testing.assert_allclose(pdot, rhs, rtol=0, atol=1e-6 * (1 + np.abs(rhs).max()))


def push_log(robot: jtfdi.Robot, *, faults=(), noise=None, duration=1.2, seed=1) -> jtfdi.Log:
    contacts = [
        jtfdi.ExternalForce("panda_link5", PUSH, t0=0.3, t1=0.8, point=(0.0, 0.05, 0.1)),
        jtfdi.ExternalForce("panda_hand", lambda t: [0.0, 3.0 * math.sin(8 * t), -2.0, 0, 0, 0.1], 0.5, 1.0),
    ]
    return jtfdi.simulate(robot, duration, 1e-3, contacts=contacts, faults=faults, noise=noise, seed=seed)


def test_residual_is_the_filtered_external_torque(robot) -> None:
    """r = K / (s + K) tau_ext_true (per-joint gains), to 1e-3 of the push's peak torque."""
    r = robot("panda")
    log = push_log(r)
    assert log.tau_ext_true is not None
    gains = np.linspace(30.0, 80.0, r.n)
    res = LinkObserver(r, gains, velocity="true", sampling="held").residual(log)
    expected = filtered(log.tau_ext_true, log.t, gains)
    peak = np.abs(log.tau_ext_true).max()
    assert peak > 2.0
    np.testing.assert_allclose(res.r, expected, rtol=0, atol=1e-3 * peak)
    # The trapezoidal rule (for a real sensor) smears the torque's jumps at the samples: within 2 %.
    cont = LinkObserver(r, gains, velocity="true").residual(log)
    np.testing.assert_allclose(cont.r, expected, rtol=0, atol=2e-2 * peak)


def test_streaming_update_equals_batch(robot) -> None:
    r = robot("panda")
    log = push_log(r, noise=jtfdi.Noise(torque_std=0.01), duration=0.7)
    settings = dict(velocity="true", bias=SlowBias(init_time=0.05), threshold=0.3, model_error=0.05)
    obs = LinkObserver(r, 40.0, **settings)
    res = obs.residual(log)
    steps = [obs.update(t, q, v, tj) for t, q, v, tj in zip(log.t, log.q, log.v_true, log.tau_J, strict=True)]
    np.testing.assert_array_equal(np.array([s.r for s in steps]), res.r)
    np.testing.assert_array_equal(np.array([s.bias for s in steps]), res.bias)
    np.testing.assert_array_equal(np.array([s.frozen for s in steps]), res.frozen)
    np.testing.assert_array_equal(np.array([s.ready for s in steps]), res.ready)
    np.testing.assert_array_equal(np.array([s.bound for s in steps]), res.bound)
    alarm = np.array([s.alarm for s in steps])
    np.testing.assert_array_equal(alarm.any(axis=1), res.alarm())
    assert res.frozen.any() and alarm.any()
    obs.reset()
    again = obs.update(log.t[0], log.q[0], log.v_true[0], log.tau_J[0])
    np.testing.assert_array_equal(again.r, res.r[0])
    with pytest.raises(jtfdi.InputError, match="`t` must increase"):
        obs.update(log.t[0], log.q[0], log.v_true[0], log.tau_J[0])


def check_model_error(robot: jtfdi.Robot, obs: LinkObserver, log: jtfdi.Log, eps: float) -> None:
    """The assumption of the guaranteed bound, on the samples: the observer's P, C, g within eps."""
    true = jtfdi.simulation.Plant(robot).model
    data = true.createData()
    for k in range(0, len(log), 50):
        q, v = log.q[k], log.v_true[k]
        M = pin.crba(true, data, q).copy()
        M = np.triu(M) + np.triu(M, 1).T
        P = M - robot.J[:, None] * robot.T(q)
        C = pin.computeCoriolisMatrix(true, data, q, v).copy()
        g = pin.computeGeneralizedGravity(true, data, q).copy()
        Mh = pin.crba(obs.model, obs.data, q).copy()
        Mh = np.triu(Mh) + np.triu(Mh, 1).T
        Ph = Mh - robot.J[:, None] * robot.T(q)
        Ch = pin.computeCoriolisMatrix(obs.model, obs.data, q, v).copy()
        gh = pin.computeGeneralizedGravity(obs.model, obs.data, q).copy()
        assert np.linalg.norm(P - Ph, 2) <= eps * np.linalg.norm(Ph, 2)
        assert np.linalg.norm(C - Ch, 2) <= eps * np.linalg.norm(Ch, 2)
        assert np.linalg.norm(g - gh) <= eps * np.linalg.norm(gh)


def test_guaranteed_bound_holds_with_model_error_and_noise(robot) -> None:
    """|r - F[tau_ext]| <= bound, links 3 % heavier in the observer, eps = 0.05, sensor noise bounded."""
    r = robot("panda")
    noise = jtfdi.Noise(torque_bound=0.02)
    log = push_log(r, faults=[jtfdi.StepFault(1, 4.0, 0.4)], noise=noise)
    model = observer_model(r, scaled_model(r.model, 0.03))
    obs = LinkObserver(
        r, K, velocity="true", sampling="held", model=model, model_error=0.05, tau_J_noise=0.02
    )
    check_model_error(r, obs, log, 0.05)
    res = obs.residual(log)
    assert log.tau_ext_true is not None and res.bound is not None
    err = np.abs(res.r - filtered(log.tau_ext_true, log.t, K))
    assert np.all(err <= res.bound)
    assert err.max() > 0.1  # the model error shows, and the bound still covers it


def test_actuator_fault_does_not_fire_the_link_side(robot) -> None:
    """Actuator faults act on the rotor side: the link residual stays within both thresholds."""
    r = robot("panda")
    noise = jtfdi.Noise(torque_std=0.005)
    faults = [jtfdi.StepFault(1, 4.0, 0.3), jtfdi.StepFault(3, -2.0, 0.5)]
    faulty = jtfdi.simulate(r, 1.0, 1e-3, faults=faults, noise=noise, seed=2)
    clean = jtfdi.simulate(r, 1.0, 1e-3, noise=noise, seed=2)  # the same task without the faults
    model = observer_model(r, scaled_model(r.model, 0.03))
    obs = LinkObserver(
        r, K, velocity="true", sampling="held", model=model, model_error=0.05, tau_J_noise=0.03
    )
    res = obs.residual(faulty)
    assert res.bound is not None
    assert np.all(np.abs(res.r) <= res.bound) and res.contacts() == []
    # Calibrated on the fault-free run of the same task: no contact either.
    cal = calibrate_link(r, [clean], observer=obs, margin=1.5)
    assert (
        LinkObserver(r, K, velocity="true", sampling="held", model=model, threshold=cal)
        .residual(faulty)
        .contacts()
        == []
    )
    # The rotor side sees the faults.
    assert faulty.f is not None
    np.testing.assert_allclose(rotor_residual(r, faulty, K), filtered(faulty.f, faulty.t, K), atol=0.05)


def test_sensor_bias_shows_on_both_sides_with_opposite_signs(robot) -> None:
    r = robot("panda")
    b = 0.7
    log = jtfdi.simulate(r, 1.0, 1e-3, seed=1, faults=[jtfdi.StepFault(3, b, 0.3, kind="sensor")])
    link = LinkObserver(r, K, velocity="true", sampling="held").residual(log).r
    step = np.zeros((len(log), r.n))
    step[log.t >= 0.3 - 1e-12, 3] = b
    np.testing.assert_allclose(link, filtered(-step, log.t, K), atol=1e-3)
    np.testing.assert_allclose(rotor_residual(r, log, K), filtered(step, log.t, K), atol=1e-3)


def test_a_log_without_tau_m_runs_the_link_side_only(robot) -> None:
    r = robot("panda")
    sim = push_log(r, duration=0.6)
    log = jtfdi.Log(
        t=sim.t,
        q=sim.q,
        tau_m=None,
        tau_J=sim.tau_J,
        qd=sim.v_true,
        robot=r.name,
        joint_names=r.joint_names,
        dt=sim.dt,
    )
    a = LinkObserver(r, velocity="measured", sampling="held").residual(log)
    b = LinkObserver(r, velocity="true", sampling="held").residual(sim)
    np.testing.assert_array_equal(a.r, b.r)
    with pytest.raises(jtfdi.LogError, match="tau_m"):
        jtfdi.diagnose(r, log, link=False)
    assert jtfdi.diagnose(r, log).sides == ("link",)
    with pytest.raises(jtfdi.LogError, match="needs the log's `qd`"):
        LinkObserver(r, velocity="measured").residual(sim)


def test_start_at_rest_has_no_transient(robot) -> None:
    """A static arm with a sensor bias from t = 0: 'rest' starts at -b, 'zero' rises to it."""
    r = robot("panda")
    q0 = r.neutral()
    hold = jtfdi.simulation.Plant(r).inverse_dynamics(q0, np.zeros(r.n), np.zeros(r.n))
    faults = [jtfdi.StepFault(2, 0.5, 0.0, kind="sensor")]
    log = jtfdi.simulate(r, 0.2, 1e-3, controller=lambda t, q, v: hold, faults=faults)
    rest = LinkObserver(r, K, velocity="true", initial="rest").residual(log)
    zero = LinkObserver(r, K, velocity="true").residual(log)
    expected = np.zeros((len(log), r.n))
    expected[:, 2] = -0.5
    np.testing.assert_allclose(rest.r, expected, atol=1e-9)
    np.testing.assert_allclose(zero.r[:, 2], -0.5 * (1 - np.exp(-K * log.t)), atol=1e-9)
    assert rest.ready.all() and not zero.ready[log.t < 5 / K - 1e-9].any()


# ------------------------------------------------------------------------------ contacts
def test_contact_episodes_open_and_close(robot) -> None:
    r = robot("panda")
    noise = jtfdi.Noise(torque_std=0.005)
    pushes = [
        jtfdi.ExternalForce("panda_link4", (0.0, 15.0, 5.0, 0, 0, 0), 0.3, 0.6, point=(0.05, 0.0, 0.05)),
        jtfdi.ExternalForce("panda_link4", (8.0, 0.0, -6.0, 0, 0, 0), 0.9, 1.1, point=(0.0, 0.05, 0.05)),
    ]
    log = jtfdi.simulate(r, 1.4, 1e-3, contacts=pushes, noise=noise, seed=3)
    clean = jtfdi.simulate(r, 1.0, 1e-3, noise=noise, seed=4)
    obs = LinkObserver(r, K, velocity="true", sampling="held")
    cal = calibrate_link(r, [clean], observer=obs)
    contacts = LinkObserver(r, K, velocity="true", sampling="held", threshold=cal).residual(log).contacts()
    assert len(contacts) == 2
    for c, push in zip(contacts, pushes, strict=True):
        assert push.t0 <= c.start < push.t0 + 0.02
        assert push.t1 <= c.end < push.t1 + 0.2
        assert c.closed and c.joint == 3 and c.joint_name == "panda_joint4"
        assert c.start <= c.peak_time <= c.end and c.strength > 10


@pytest.mark.parametrize(
    "link",
    ["panda_link2", "panda_link3", "panda_link4", "panda_link5", "panda_link6", "panda_link7", "panda_hand"],
)
def test_localisation_names_the_joint_that_moves_the_touched_link(robot, link: str) -> None:
    """The last significant joint is at or before the touched link's joint (equal for a generic push)."""
    r = robot("panda")
    push = jtfdi.ExternalForce(link, (3.0, -4.0, 5.0, 0, 0, 0), 0.2, 0.5, point=(0.03, 0.04, 0.05))
    log = jtfdi.simulate(r, 0.7, 1e-3, contacts=[push], seed=5)
    res = LinkObserver(r, K, velocity="true", sampling="held", threshold=0.02).residual(log)
    contacts = res.contacts()
    assert len(contacts) == 1
    (c,) = contacts
    touched = link_joint(r, link)
    assert c.joint is not None and c.joint <= touched
    assert c.joint == touched and c.joint_name == r.joint_names[touched]
    assert log.tau_ext_true is not None
    assert set(c.significant) <= set(np.flatnonzero(np.abs(log.tau_ext_true).max(axis=0) > 0))


def test_a_force_through_the_joint_axis_is_localised_before_it(robot) -> None:
    """A force at panda_link4's origin, on joint 4's axis, has no torque there: the bound is joint 3."""
    r = robot("panda")
    push = jtfdi.ExternalForce("panda_link4", (0.0, 15.0, 5.0, 0, 0, 0), 0.2, 0.5)
    log = jtfdi.simulate(r, 0.7, 1e-3, contacts=[push], seed=5)
    (c,) = LinkObserver(r, K, velocity="true", sampling="held", threshold=0.02).residual(log).contacts()
    assert log.tau_ext_true is not None and np.abs(log.tau_ext_true[:, 3]).max() < 1e-12
    assert c.joint is not None and c.joint < link_joint(r, "panda_link4")


def test_episodes_hysteresis() -> None:
    t = np.arange(20) * 0.1
    alarm = np.zeros(20, bool)
    alarm[[2, 3, 5, 9, 10, 18]] = True
    # Gaps shorter than the hold (0.25 s) merge; the last one has not closed when the log ends.
    assert episodes(t, alarm, 0.25) == [(2, 5, True), (9, 10, True), (18, 18, False)]
    assert episodes(t, alarm, 0.0) == [
        (2, 2, True),
        (3, 3, True),
        (5, 5, True),
        (9, 9, True),
        (10, 10, True),
        (18, 18, True),
    ]
    assert episodes(t, np.zeros(20, bool), 0.1) == []
    x = np.zeros((20, 2))
    x[[2, 3], 0] = [0.5, 2.0]
    x[3, 1] = -0.3
    (c,) = find_contacts(t, x, np.array([0.1, 0.2]), hold=0.25, joint_names=("a", "b"))
    assert (c.start, c.end, c.peak_time) == pytest.approx((0.2, 0.3, 0.3))
    assert (c.significant, c.joint, c.joint_name, c.closed) == ((0, 1), 1, "b", True)
    assert c.strength == pytest.approx(20.0)


# ------------------------------------------------------------------------------ the bias
def test_bias_follows_slowly_and_starts_at_the_initial_mean() -> None:
    s = SlowBias(time_constant=2.0, init_time=0.5, steady_time=None)
    t = np.arange(0, 4.0, 0.01)
    r = np.zeros((t.size, 2))
    r[t < 0.5] = [[1.0, -2.0]]
    r[t < 0.25] = [[0.0, -1.0]]
    r[t >= 0.5] = [[1.5, -1.5]]  # below the threshold: followed, never frozen
    track = track_bias(t, r, np.array([1.0, 1.0]), s)
    init = t < 0.5
    b0 = r[init].mean(axis=0)
    np.testing.assert_allclose(track.bias[init][-1], b0)
    after = ~init
    expected = r[after] + (b0 - r[after]) * np.exp(-(t[after] - t[init][-1]) / 2.0)[:, None]
    np.testing.assert_allclose(track.bias[after], expected, rtol=0, atol=1e-12)
    assert not track.frozen.any() and track.ready[after].all() and not track.ready[init].any()


def bumps(t: np.ndarray, starts, width: float, height: float) -> np.ndarray:
    """Touch-like bumps: half sines of `height` [N m] on joint 0, `width` seconds each."""
    x = np.zeros(t.size)
    for a in starts:
        on = (t >= a) & (t < a + width)
        x[on] += height * np.sin(math.pi * (t[on] - a) / width)
    return x


def test_bias_does_not_learn_back_to_back_touches() -> None:
    """Gaps (0.2 s) shorter than the hold (0.3 s): frozen through all 12 touches, no re-anchoring."""
    t = np.arange(0, 10.0, 0.005)
    r = np.zeros((t.size, 2))
    r[:, 0] = 0.1 + bumps(t, 1.0 + 0.7 * np.arange(12), 0.5, 2.0)
    track = track_bias(t, r, np.array([0.3, 0.3]), SlowBias())
    during = (t > 1.05) & (t < 1.0 + 0.7 * 12)
    assert track.frozen[during].all() and track.releases == 0
    # Only the first rising edge, below threshold, is learnt (about 2 mN m); then nothing.
    assert np.ptp(track.bias[during], axis=0).max() == 0.0
    np.testing.assert_allclose(track.bias[during][0], [0.1, 0.0], atol=5e-3)


def test_offset_step_is_re_anchored_only_with_the_steady_rule() -> None:
    """A torque-sensor offset step above threshold: a pure freeze deadlocks, the steady rule recovers."""
    t = np.arange(0, 8.0, 0.005)
    r = np.zeros((t.size, 1))
    r[:, 0] = bumps(t, [1.0], 0.5, 2.0)
    r[t >= 1.5, 0] += 0.6  # the step stays after the touch
    thr = np.array([0.4])
    stuck = track_bias(t, r, thr, replace(SlowBias(), steady_time=None))
    assert stuck.frozen[t > 1.05].all() and stuck.releases == 0
    track = track_bias(t, r, thr, SlowBias())
    assert track.releases == 1
    k = int(np.argmax(~track.frozen & (t > 1.05)))
    assert 3.5 - 0.01 <= t[k] <= 3.5 + 0.02  # 2 s of steady residual after the touch ended
    np.testing.assert_allclose(track.bias[t > 3.6], 0.6, atol=1e-12)
    assert not track.frozen[t > 3.6].any()


def test_bias_tracker_streams_like_track_bias() -> None:
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.004, 0.012, 800))
    r = rng.normal(0, 0.05, (800, 3)) + bumps(t, [2.0, 4.0], 0.5, 1.0)[:, None]
    thr = np.array([0.2, 0.2, 0.2])
    tracker = BiasTracker(3, SlowBias())
    out = np.array([tracker.update(float(tk), rk, thr) for tk, rk in zip(t, r, strict=True)])
    np.testing.assert_array_equal(out, track_bias(t, r, thr, SlowBias()).bias)


# ------------------------------------------------------------------------------ calibration
def test_calibration_is_margin_times_the_largest_value(robot) -> None:
    r = robot("panda")
    noise = jtfdi.Noise(torque_std=0.01)
    logs = [jtfdi.simulate(r, 0.6, 1e-3, noise=noise, seed=s) for s in (1, 2)]
    obs = LinkObserver(r, K, velocity="true", sampling="held")
    exclude = [[(0.3, 0.4)], np.zeros(len(logs[1]), bool)]
    cal = calibrate_link(r, logs, exclude, observer=obs, margin=1.3, mahalanobis_joints=(0, 1, 2))
    res = [obs.residual(log) for log in logs]
    keep = [x.ready & ~((x.t >= 0.3) & (x.t <= 0.4)) if i == 0 else x.ready for i, x in enumerate(res)]
    X = np.vstack([x.r[k] for x, k in zip(res, keep, strict=True)])
    np.testing.assert_allclose(cal.threshold, 1.3 * np.abs(X).max(axis=0), rtol=1e-15)
    np.testing.assert_allclose(cal.freeze_threshold, cal.threshold, rtol=1e-15)
    assert cal.samples == X.shape[0]
    S = np.cov(X[:, :3].T)
    np.testing.assert_allclose(cal.covariance, S, rtol=1e-12)
    d = np.sqrt(np.einsum("ki,ij,kj->k", X[:, :3], np.linalg.inv(S), X[:, :3]))
    assert cal.mahalanobis_threshold == pytest.approx(1.3 * d.max(), rel=1e-9)
    assert cal.mahalanobis(X).max() * 1.3 == pytest.approx(cal.mahalanobis_threshold, rel=1e-9)


def test_calibration_with_a_slow_bias_freezes_on_the_fixed_bias_pass(robot) -> None:
    r = robot("panda")
    logs = [jtfdi.simulate(r, 0.8, 1e-3, noise=jtfdi.Noise(torque_std=0.01), seed=3, faults=[])]
    bias = SlowBias(init_time=0.1)
    obs = LinkObserver(r, K, velocity="true", sampling="held", bias=bias)
    cal = calibrate_link(r, logs, observer=obs)
    res = LinkObserver(r, K, velocity="true", sampling="held").residual(logs[0])
    settled = res.t >= 5 / K - 1e-12
    init = settled & (res.t - res.t[settled][0] < 0.1 - 1e-12)
    b0 = res.r[init].mean(axis=0)
    np.testing.assert_allclose(
        cal.freeze_threshold, 1.2 * np.abs(res.r[settled & ~init] - b0).max(axis=0), rtol=1e-9
    )
    # The second pass, on the slow bias frozen at those thresholds, by `with_thresholds`:
    again = res.with_thresholds(cal.freeze_threshold, bias)
    np.testing.assert_allclose(
        cal.threshold, 1.2 * np.abs(again.corrected[again.ready]).max(axis=0), rtol=1e-12
    )


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda r, res: calibrate_residuals([]), "is empty"),
        (lambda r, res: calibrate_residuals([res], [None, None]), "one entry per run"),
        (lambda r, res: calibrate_residuals([res], [np.ones(len(res.t), bool)]), "no sample left"),
        (lambda r, res: calibrate_residuals([res], [np.ones(3, bool)]), "must be a mask of shape"),
        (lambda r, res: calibrate_residuals([res], [[(0.1,)]]), "intervals"),
        (lambda r, res: calibrate_residuals([res], mahalanobis_joints=(0, 9)), "distinct joint indices"),
        (lambda r, res: calibrate_residuals([res], mahalanobis_joints=(5, 6)), "singular covariance"),
        (lambda r, res: calibrate_residuals([res], margin=0), "`margin` must be"),
        (lambda r, res: res.alarm("mahalanobis"), "needs a calibration"),
        (lambda r, res: res.alarm("median"), "`statistic` must be"),
        (lambda r, res: res.contacts(), "no thresholds"),
    ],
)
def test_bad_calibrations(robot, call, match: str) -> None:
    r = robot("panda")
    t = np.arange(0, 1.0, 0.01)
    x = np.zeros((t.size, r.n))
    x[:, :5] = np.random.default_rng(0).normal(size=(t.size, 5))  # joints 5, 6 flat: singular
    res = residual_from_signal(t, x, r.joint_names)
    with pytest.raises(jtfdi.InputError, match=match):
        call(r, res)


def test_exclusion_mask() -> None:
    t = np.arange(10.0)
    np.testing.assert_array_equal(exclusion_mask(t, [(2, 3), (7.5, 20)]), np.isin(t, [2, 3, 8, 9]))
    np.testing.assert_array_equal(exclusion_mask(t, None), np.zeros(10, bool))
    np.testing.assert_array_equal(exclusion_mask(t, []), np.zeros(10, bool))


def test_other_estimates_share_the_bias_and_thresholds() -> None:
    t = np.arange(0, 3.0, 0.01)
    x = np.zeros((t.size, 2))
    x[:, 1] = bumps(t, [1.0], 0.5, 1.0) + 0.2
    res = residual_from_signal(t, x, ("a", "b"), bias=SlowBias(), threshold=np.array([0.1, 0.1]))
    (c,) = res.contacts()
    assert c.joint == 1 and 1.0 < c.start < 1.05 and res.frozen[(t > 1.05) & (t < 1.75)].all()
    np.testing.assert_allclose(res.bias[t > 2.5], np.tile([0.0, 0.2], (int((t > 2.5).sum()), 1)), atol=0.01)


# ------------------------------------------------------------------------------ velocities
def test_difference_velocity_skips_stale_samples() -> None:
    t = np.array([0.0, 0.005, 0.010, 0.015, 0.020, 0.025])
    q = np.array([[0.0], [0.0], [0.1], [0.1], [0.1], [0.4]])
    tau = np.array([[1.0], [1.0], [2.0], [2.0], [3.0], [3.0]])  # sample 4: q stale, torque fresh
    v = difference_velocity(t, q, tau)
    # Causal: no difference before the second fresh sample (as a live stream).
    np.testing.assert_allclose(v[:, 0], [0.0, 0.0, 10.0, 10.0, 0.0, 60.0])


def test_difference_velocity_of_fresh_samples_is_the_plain_quotient() -> None:
    """Every sample fresh (the shortcut): exactly `diff(q) / diff(t)` after a zero, as the general
    path computes it (the same log with one stale row agrees off that row)."""
    rng = np.random.default_rng(4)
    t = 0.3 + 1e-3 * np.arange(500) + rng.uniform(0, 1e-5, 500)
    q, tau = np.cumsum(rng.normal(size=(500, 3)), axis=0), rng.normal(size=(500, 3))
    v = difference_velocity(t, q, tau)
    np.testing.assert_array_equal(v[0], 0.0)
    np.testing.assert_array_equal(v[1:], np.diff(q, axis=0) / np.diff(t)[:, None])
    q[200], tau[200] = q[199], tau[199]
    w = difference_velocity(t, q, tau)  # the general path (one stale sample)
    keep = np.r_[0:200, 202:500]
    np.testing.assert_array_equal(
        w[keep], (np.r_[[np.zeros(3)], np.diff(q, axis=0) / np.diff(t)[:, None]])[keep]
    )
    np.testing.assert_array_equal(w[200], w[199])


# ------------------------------------------------------------------------------ real data
#: Per-joint thresholds [N m]: `jtfdi.calibrate` on all 12 franka-touch recordings, labels excluded (its
#: defaults: K = 50, difference velocity, slow bias, labels +-0.2 s out, margin 1.2).
FRANKA_THRESHOLD = np.array([0.46, 0.51, 0.42, 0.40, 0.76, 0.039, 0.049])


@pytest.mark.parametrize(("name", "joint"), [("c3_head", 3), ("f2_head", 1)])
def test_franka_touches_are_found_and_localised(robot, name: str, joint: int) -> None:
    """Both touches of each excerpt, each one episode; forearm (joint 4) in c3, upper arm in f2."""
    r = robot("panda")
    log = jtfdi.load_log(DATA / f"{name}.csv.gz", format="franka")
    obs = LinkObserver(
        r, K, velocity="difference", initial="rest", bias=SlowBias(), threshold=FRANKA_THRESHOLD
    )
    res = obs.residual(log)
    label = log.extra["label"] > 0.5
    edges = np.diff(np.concatenate([[0], label.astype(int), [0]]))
    touches = list(zip(log.t[edges[:-1] == 1], log.t[np.flatnonzero(edges == -1) - 1], strict=True))
    contacts = res.contacts()
    assert len(touches) == len(contacts) == 2
    for (on, off), c in zip(touches, contacts, strict=True):
        assert on - 0.1 <= c.start <= on + 0.1 and c.end <= off + 0.3
        assert c.joint == joint and c.joint_name == f"panda_joint{joint + 1}"
    # The measured velocity runs too (noisier, the notes' reason to prefer differences).
    assert LinkObserver(r, K, velocity="measured", initial="rest").residual(log).r.shape == log.q.shape


# ------------------------------------------------------------------------------ inputs
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"K": 0.0}, "`K` must be finite and > 0"),
        ({"K": [1.0, 2.0]}, r"`K` must be a number or an array of shape \(7,\)"),
        ({"velocity": "tacho"}, "`velocity` must be one of"),
        ({"velocity": np.zeros((5, 3))}, r"shape \(T, 7\)"),
        ({"bias": [0.1] * 3}, "`bias` must be"),
        ({"threshold": -1.0}, "`threshold` must be >= 0"),
        ({"threshold": [1.0, 2.0]}, "`threshold` must be a number"),
        ({"model_error": -0.1}, "`model_error` must be"),
        ({"tau_J_noise": math.nan}, "`tau_J_noise` must be"),
        ({"initial": "warm"}, "`initial` must be"),
        ({"sampling": "foh"}, "`sampling` must be"),
        ({"settle_time": -1.0}, "`settle_time` must be"),
        ({"model": "panda"}, "`model` must be a pinocchio.Model"),
    ],
)
def test_bad_observer_arguments(robot, kwargs: dict, match: str) -> None:
    with pytest.raises(jtfdi.InputError, match=match):
        LinkObserver(robot("panda"), **kwargs)


def test_bad_logs(robot) -> None:
    r = robot("panda")
    with pytest.raises(jtfdi.LogError, match="differ from robot"):
        LinkObserver(robot("ur5"), velocity="true").residual(jtfdi.simulate(r, 0.01, 1e-3))
    log = jtfdi.simulate(r, 0.01, 1e-3)
    with pytest.raises(jtfdi.InputError, match=r"`velocity` must be finite with shape \(10, 7\)"):
        LinkObserver(r).residual(log, velocity=np.zeros((3, 7)))
    with pytest.raises(jtfdi.InputError, match=r"`robot` must be a jtfdi\.Robot"):
        LinkObserver("panda")  # type: ignore[arg-type]
    with pytest.raises(jtfdi.InputError, match="SlowBias"):
        BiasTracker(2, "slow")  # type: ignore[arg-type]
    with pytest.raises(jtfdi.InputError, match="`time_constant` must be"):
        SlowBias(time_constant=0.0)


def test_real_data_study_on_the_excerpts(tmp_path) -> None:
    """studies/real_data.py end to end on the test excerpts (2 Franka files, 2 Gen3 files), --quick."""
    import shutil
    import subprocess
    import sys

    root = tmp_path / "data"
    (root / "franka-touch").mkdir(parents=True)
    for name in ("c3_head", "f2_head"):
        shutil.copy(DATA / f"{name}.csv.gz", root / "franka-touch" / f"{name}.csv.gz")
    shutil.copytree(DATA.parent / "kinova", root / "kinova-gen3")
    script = Path(__file__).resolve().parents[2] / "studies" / "real_data.py"
    out = tmp_path / "REAL_DATA.md"
    args = [sys.executable, str(script), "--data", str(root), "--quick", "--out", str(out)]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = out.read_text()
    assert text.startswith("# Real data") and "2 recordings, 4 labelled touches" in text
    assert "| jtfdi.calibrate + jtfdi.diagnose (link side) |" in text and "| c3_head | 2 |" in text
    assert "## Kinova Gen3" in text and "no false-alarm rate" in text


# ------------------------------------------------------------------------------ absurd samples
@pytest.mark.parametrize("glitch", [3.4e38, 1.7e308])
def test_an_absurd_tau_J_sample_is_skipped_as_on_the_rotor_side(robot, glitch: float) -> None:
    """One glitched tau_J: no phantom contact, r finite, and r is the clean one with that sample held.

    Reference: the clean log's residual on the log without the glitched sample (the trapezoid then
    spans the gap), which is what skipping the sample's input means; the rotor side restarts there.
    """
    r = robot("panda")
    log = jtfdi.simulate(r, 1.0, 1e-3, seed=4)
    k = 400
    tau = log.tau_J.copy()
    tau[k, 2] = glitch
    bad = replace(log, tau_J=tau)
    obs = LinkObserver(r, K, velocity="true", model_error=0.05)
    res = obs.residual(bad)
    assert np.all(np.isfinite(res.r)) and res.contacts() == []
    keep = np.arange(len(log.t)) != k
    cut = {f: getattr(log, f)[keep] for f in ("t", "q", "tau_m", "tau_J", "v_true")}
    ref = obs.residual(jtfdi.Log(robot=log.robot, joint_names=log.joint_names, dt=log.dt, **cut))
    np.testing.assert_allclose(res.r[keep], ref.r, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(res.r[k], res.r[k - 1])
    # The streaming step says so, and agrees with the batch.
    obs.reset()
    rows = zip(bad.t, bad.q, bad.v_true, bad.tau_J, strict=True)
    steps = [obs.update(float(t), q, v, tj) for t, q, v, tj in rows]
    assert [s.absurd for s in steps].count(True) == 1 and steps[k].absurd
    np.testing.assert_allclose([s.r for s in steps], res.r, rtol=1e-12, atol=1e-12)
    # One rule for both sides: the rotor side's absurd_torque is the link side's.
    np.testing.assert_array_equal(obs.absurd_torque, jtfdi.Detector(r, k=50.0, noise_bound=0.0).absurd_torque)
    with pytest.raises(jtfdi.InputError, match="`absurd_torque` must be > 0"):
        LinkObserver(r, absurd_torque=0.0)


# ------------------------------------------------------------------------------ compiled pass
@pytest.mark.parametrize("name", ["panda", "ur5", "kinova"])
def test_compiled_terms_are_pinocchios(robot, name: str) -> None:
    """p = (M - J T) qd and beta = C^T qd - g of the compiled pass against CRBA, Coriolis, gravity, T."""
    r = geared(name)  # gear ratios of both signs and far from 1: the J T term matters
    fast, ref = LinkObserver(r, kernel="numba"), LinkObserver(r, kernel="python")
    rng = np.random.default_rng(7)
    for _ in range(20):
        q, v = rng.uniform(-3, 3, r.n), rng.uniform(-2, 2, r.n)
        p1, b1, *_ = fast.terms(q, v)
        p2, b2, *_ = ref.terms(q, v)
        np.testing.assert_allclose(p1, p2, rtol=1e-12, atol=1e-11)
        np.testing.assert_allclose(b1, b2, rtol=1e-12, atol=1e-11)


def test_compiled_residual_is_the_reference(robot) -> None:
    """The batch residual of the compiled pass equals the Pinocchio one (a real log, and a held one)."""
    r = robot("panda")
    log = jtfdi.load_log(DATA / "c3_head.csv.gz", format="franka")
    for kwargs in ({"initial": "rest"}, {"sampling": "held", "bias": SlowBias(), "threshold": 0.5}):
        fast = LinkObserver(r, K, kernel="numba", **kwargs).residual(log)
        ref = LinkObserver(r, K, kernel="python", **kwargs).residual(log)
        np.testing.assert_allclose(fast.r, ref.r, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(fast.bias, ref.bias, rtol=1e-10, atol=1e-10)
    with pytest.raises(jtfdi.InputError, match="`kernel` must be"):
        LinkObserver(r, kernel="c")
