"""Detection and isolation on the exact plant, batch against streaming, and bad logs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import jtfdi
from jtfdi.detection import Detector

K, L, ALPHA = 10.0, 10.0, 0.1
#: The settings these tests were written for: the paper's thresholds (eq. 40) with k = L = 10.
PAPER = {"k": 10.0, "L": 10.0, "thresholds": "paper"}


def noise_for(r: jtfdi.Robot) -> float:
    """A torque noise bound scaled to the arm's rotors (the paper's 1e-4 N m on the wrist)."""
    return 0.1 * float(np.max(r.J))


def fault_time(c: jtfdi.detection.ThresholdConstants) -> float:
    """Onset once the start-up part of l(t) is small next to its settled value."""
    return round(max(1.0, 4.0 / c.gamma), 1)


@pytest.mark.parametrize("joint", [0, 1, 2])
def test_wrist_each_joint_isolated_and_settles(wrist: jtfdi.Robot, joint: int) -> None:
    cn = 1e-4
    v0 = np.array([0.05, -0.04, 0.03])  # qd(0) != v(0) = 0, ||qd(0)|| <= alpha
    log = jtfdi.simulate(
        wrist,
        6.0,
        1e-3,
        faults=[jtfdi.StepFault(joint, 1e-2, 2.0)],
        noise=jtfdi.Noise(torque_bound=cn),
        v0=v0,
        seed=10 + joint,
    )
    d = jtfdi.diagnose(wrist, log, k=K, L=L, alpha=ALPHA, noise_bound=cn, thresholds="paper")
    before = d.t < 2.0
    assert np.linalg.norm(log.v_true[before], axis=1).max() <= ALPHA
    assert not d.h[before].any(), "no threshold crossed before the fault, start-up included"
    assert not d.h[:, :joint].any(), "joints before the faulty one never cross"
    assert [e.joint for e in d.events] == [joint]
    settled = d.t > 3.5
    expected = 1e-2 / (wrist.J[joint] * K * L)
    assert np.mean(d.q_tilde[settled, joint]) == pytest.approx(expected, rel=0.01)
    ev = d.events[0]
    assert ev.settled and abs(ev.amplitude - 1e-2) <= ev.amplitude_bound


@pytest.mark.slow
def test_arms_isolate_twice_min_detectable_and_no_false_alarm(robot, arm_name: str) -> None:
    r = robot(arm_name)
    cn = noise_for(r)
    det = Detector(r, k=K, L=L, alpha=ALPHA, noise_bound=cn, dt=1e-3, thresholds="paper")
    t0 = fault_time(det.constants)
    rng = np.random.default_rng(abs(hash(arm_name)) % 2**32)
    v0 = rng.normal(size=r.n)
    v0 *= 0.015 / np.linalg.norm(v0)
    free = jtfdi.simulate(r, t0 + 1.5, 1e-3, noise=jtfdi.Noise(torque_bound=cn), v0=v0, seed=1)
    assert np.linalg.norm(free.v_true, axis=1).max() <= ALPHA
    d_free = jtfdi.diagnose(r, free, k=K, L=L, alpha=ALPHA, noise_bound=cn, thresholds="paper")
    assert not d_free.events, f"false alarm on {arm_name}: {d_free.events}"
    for joint in range(r.n):
        amp = 2.0 * float(det.constants.min_detectable[joint]) * (-1) ** joint
        log = jtfdi.simulate(
            r,
            t0 + 1.5,
            1e-3,
            faults=[jtfdi.StepFault(joint, amp, t0)],
            noise=jtfdi.Noise(torque_bound=cn),
            v0=v0,
            seed=2 + joint,
        )
        d = jtfdi.diagnose(r, log, k=K, L=L, alpha=ALPHA, noise_bound=cn, thresholds="paper")
        assert d.events, f"{arm_name}: no event for joint {joint}"
        assert d.events[0].joint == joint, f"{arm_name}: fault on {joint} isolated to {d.events[0].joint}"
        assert d.events[0].t >= t0


def test_streaming_and_batch_agree_sample_for_sample(robot) -> None:
    r = robot("panda")
    cn = noise_for(r)
    log = jtfdi.simulate(
        r, 3.0, 1e-3, faults=[jtfdi.StepFault(3, 3.0, 1.0)], noise=jtfdi.Noise(torque_bound=cn), seed=3
    )
    batch = jtfdi.diagnose(r, log, **PAPER, noise_bound=cn)
    assert batch.iterations > 0
    det = Detector(r, **PAPER, noise_bound=cn)
    steps = [det.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j]) for j in range(len(log.t))]
    np.testing.assert_allclose(np.array([s.q_tilde for s in steps]), batch.q_tilde, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array([s.v for s in steps]), batch.v, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.array([s.threshold for s in steps]), batch.threshold, rtol=1e-12)
    np.testing.assert_array_equal(np.array([s.r for s in steps]), batch.r)
    assert len(det.events) == len(batch.events)
    for a, b in zip(det.events, batch.events, strict=True):
        assert (a.joint, a.t, a.settled, a.samples) == (b.joint, b.t, b.settled, b.samples)
        np.testing.assert_allclose(
            [a.amplitude, a.amplitude_std, a.amplitude_bound],
            [b.amplitude, b.amplitude_std, b.amplitude_bound],
            rtol=1e-9,
        )
    assert [e.joint for e in batch.events] == [3]
    first = [s.events for s in steps if s.events]
    assert len(first) == 1 and first[0][0].t == batch.events[0].t


def test_sensor_fault_is_seen_like_an_actuator_fault(wrist: jtfdi.Robot) -> None:
    # A bias b on the measured tau_J makes tau_m - tau_J = J d/dt(T qd) - b, exactly what an
    # actuator fault f = b gives (eq. 5): isolated to its joint, estimate +b.
    log = jtfdi.simulate(wrist, 4.0, 1e-3, faults=[jtfdi.StepFault(2, 1e-2, 1.5, kind="sensor")], seed=6)
    d = jtfdi.diagnose(wrist, log, **PAPER, noise_bound=1e-5)
    assert [e.joint for e in d.events] == [2]
    assert d.events[0].amplitude == pytest.approx(1e-2, rel=0.01)


def test_diagnosis_plot(tmp_path, wrist: jtfdi.Robot) -> None:
    log = jtfdi.simulate(wrist, 1.0, 1e-3, faults=[jtfdi.StepFault(0, 1e-2, 0.5)], seed=7)
    d = jtfdi.diagnose(wrist, log, **PAPER, noise_bound=1e-5)
    fig = d.plot(tmp_path / "d.png", fault_time=0.5)
    assert (tmp_path / "d.png").stat().st_size > 10_000
    assert len(fig.axes) == 2 * wrist.n


def test_log_from_another_robot_is_refused(robot, wrist: jtfdi.Robot) -> None:
    log = jtfdi.simulate(robot("ur5"), 0.1, 1e-3)
    with pytest.raises(jtfdi.LogError, match=r"log has 6 joints .* robot 'wrist3' has 3"):
        jtfdi.diagnose(wrist, log)
    wlog = jtfdi.simulate(wrist, 0.1, 1e-3)
    renamed = dataclasses.replace(wlog, joint_names=("a", "b", "c"))
    with pytest.raises(jtfdi.LogError, match="log joints a, b, c differ from robot 'wrist3' joints"):
        jtfdi.diagnose(wrist, renamed)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda lg: {"t": lg.t[::-1].copy()}, "must increase strictly"),
        (lambda lg: {"q": lg.q[:-1]}, r"log `q` must have shape"),
        (
            lambda lg: {"tau_J": np.where(np.arange(lg.t.size)[:, None] == 5, np.nan, lg.tau_J)},
            r"log `tau_J` has non-finite values at samples \[5\]",
        ),
    ],
)
def test_malformed_logs(wrist: jtfdi.Robot, change, match) -> None:
    log = jtfdi.simulate(wrist, 0.1, 1e-3)
    fields = {f.name: getattr(log, f.name) for f in dataclasses.fields(log)}
    fields.update(change(log))
    bad = type("FakeLog", (), fields)
    with pytest.raises(jtfdi.LogError, match=match):
        jtfdi.diagnose(wrist, bad)


def test_bad_diagnose_options(wrist: jtfdi.Robot) -> None:
    log = jtfdi.simulate(wrist, 0.1, 1e-3)
    with pytest.raises(jtfdi.InputError, match="`noise_bound` must be finite and >= 0"):
        jtfdi.diagnose(wrist, log, noise_bound=-1.0)
    with pytest.raises(jtfdi.InputError, match=r"`qd` .* is required"):
        jtfdi.diagnose(wrist, log, velocity="measured")
    with pytest.raises(jtfdi.InputError, match="`qd` must be finite with shape"):
        jtfdi.diagnose(wrist, log, velocity="measured", qd=np.zeros((3, 3)))


@pytest.mark.parametrize("name", ["wrist3", "panda", "ur5", "so100"])
def test_axes_batch_matches_pinocchio(robot, name: str) -> None:

    r = robot(name)
    rng = np.random.default_rng(12)
    Q = np.array([r.random_q(rng) for _ in range(50)])
    Z = r.axes_batch(Q)
    assert Z.shape == (50, 3, r.n)
    np.testing.assert_allclose(Z, np.array([r.axes(q) for q in Q]), rtol=0, atol=1e-13)


def test_axes_batch_on_a_random_chain_with_continuous_joints() -> None:

    r = jtfdi.model.random_chain(8, seed=3, continuous_fraction=0.5)
    rng = np.random.default_rng(13)
    Q = rng.uniform(-3.0, 3.0, size=(40, r.n))
    np.testing.assert_allclose(r.axes_batch(Q), np.array([r.axes(q) for q in Q]), rtol=0, atol=1e-13)


@pytest.mark.parametrize(
    ("name", "options", "t0"),
    [
        ("wrist3", {}, 1000.0),  # steps jitter by an ulp of t: still a regular log
        ("ur5", {"L": [8.0, 9.0, 10.0, 11.0, 12.0, 10.0]}, 0.0),
        ("wrist3", {"velocity": "measured"}, 0.0),
        ("wrist3", {"dt": 2e-3}, 0.0),  # c_d from the period, not the step
    ],
)
def test_batch_in_blocks_agrees_with_streaming(robot, name: str, options: dict, t0: float) -> None:
    """Logs longer than a block of the batch solve, per-joint gains, measured velocity, late t."""
    from jtfdi.detection.rotor.batch import BLOCK

    r = robot(name)
    cn = noise_for(r)
    amp = 3.0 * float(Detector(r, **PAPER, noise_bound=cn, dt=1e-3).constants.min_detectable[1])
    log = jtfdi.simulate(
        r,
        (BLOCK + 900) * 1e-3,
        1e-3,
        faults=[jtfdi.StepFault(1, amp, 3.0)],
        noise=jtfdi.Noise(torque_bound=cn),
        seed=14,
    )
    log = dataclasses.replace(log, t=log.t + t0)
    qd = log.v_true if options.get("velocity") else None
    batch = jtfdi.diagnose(r, log, qd=qd, noise_bound=cn, **{**PAPER, **options})
    assert batch.iterations > 0, "the batch solve was not used"
    det = Detector(r, noise_bound=cn, **{**PAPER, **options})
    steps = [
        det.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j], None if qd is None else qd[j])
        for j in range(len(log.t))
    ]
    np.testing.assert_allclose(np.array([s.q_tilde for s in steps]), batch.q_tilde, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array([s.v for s in steps]), batch.v, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.array([s.threshold for s in steps]), batch.threshold, rtol=1e-12)
    np.testing.assert_array_equal(np.array([s.r for s in steps]), batch.r)
    assert [(e.joint, e.t, e.samples) for e in det.events] == [
        (e.joint, e.t, e.samples) for e in batch.events
    ]
    assert [e.joint for e in batch.events] == [1]


def test_encoder_quantisation_enters_the_threshold(robot) -> None:
    """A 2^12-count encoder: without q_resolution the Panda false-alarms; with it, none, and a
    step of twice the (larger) minimum detectable amplitude is still isolated."""
    r = robot("panda")
    counts = 2**12
    res = 2 * np.pi / counts
    log = jtfdi.simulate(r, 4.0, 1e-3, noise=jtfdi.Noise(encoder_counts=counts), seed=3)
    # The log declares its encoder resolution; q_resolution=0 ignores it.
    assert jtfdi.diagnose(r, log, **PAPER, q_resolution=0.0).events, (
        "the quantisation must matter for this test to mean anything"
    )
    d = jtfdi.diagnose(r, log, **PAPER, q_resolution=res)
    assert not d.events
    c = d.constants
    np.testing.assert_allclose(c.quantisation_term, 0.5 * res * c.q_gain)
    amp = 2 * float(c.min_detectable[3])
    log = jtfdi.simulate(
        r, 4.0, 1e-3, noise=jtfdi.Noise(encoder_counts=counts), faults=[jtfdi.StepFault(3, amp, 2.0)], seed=3
    )
    assert [e.joint for e in jtfdi.diagnose(r, log, **PAPER, q_resolution=res).events] == [3]


def test_quantisation_gain_against_scipy_impulse() -> None:
    from scipy import signal

    from jtfdi.detection.rotor.thresholds import quantisation_gain

    for k, L in [(10.0, 10.0), (10.0, 3.0), (5.0, 40.0)]:
        t = np.linspace(0, 60 / min(k, L), 200_001)
        _, y = signal.impulse(signal.lti([1, 0, 0], np.polymul([1, k], [1, L])), T=t)
        assert quantisation_gain(k, L) == pytest.approx(1 + np.trapezoid(np.abs(y), t), rel=1e-4)


def _read_before_command(r: jtfdi.Robot, log: jtfdi.Log) -> jtfdi.Log:
    """The same run as a read-then-command loop logs it: tau_J(t_k) under the command of k - 1."""
    plant = jtfdi.simulation.Plant(r)
    applied = log.tau_m + log.f + log.tau_m_noise
    tau_J = log.tau_J.copy()
    for k in range(1, len(log.t)):
        tau_J[k] = plant.joint_torque(log.q_true[k], log.v_true[k], applied[k - 1]) + log.f_sensor[k]
    return dataclasses.replace(log, tau_J=tau_J, metadata={**log.metadata, "torque_timing": "before"})


def test_torque_timing_pairs_each_reading_with_its_command(robot) -> None:
    """Fast motion (5-20 rad/s harmonics within alpha) on the Panda: a log read before each
    command, paired as if read after, false-alarms; with torque_timing='before' it gives the
    same small residual as the simulator's own log."""
    r = robot("panda")
    ref = jtfdi.simulation.SineReference.random(r, alpha=ALPHA, rng=1, omega_range=(5.0, 20.0))
    log = jtfdi.simulate(
        r, 6.0, 1e-3, controller=jtfdi.simulation.ComputedTorque(jtfdi.simulation.Plant(r), ref), seed=1
    )
    assert np.linalg.norm(log.v_true, axis=1).max() <= ALPHA
    before = _read_before_command(r, log)
    good = jtfdi.diagnose(r, log, **PAPER)  # "after", from the metadata
    good_before = jtfdi.diagnose(r, before, **PAPER)  # "before", from the metadata
    wrong = jtfdi.diagnose(r, before, **PAPER, torque_timing="after")
    assert not good.events and not good_before.events
    np.testing.assert_allclose(good_before.ratio[1:].max(), good.ratio[1:].max(), rtol=0.05)
    assert wrong.ratio[1:].max() > 5 * good.ratio[1:].max()
    # Streaming agrees with the batch for "before" too.
    det = Detector(r, **PAPER, noise_bound=0.0, torque_timing="before")
    last = [det.update(before.t[j], before.q[j], before.tau_m[j], before.tau_J[j]) for j in range(300)][-1]
    np.testing.assert_allclose(last.q_tilde, good_before.q_tilde[299], atol=1e-12)
    with pytest.raises(jtfdi.InputError, match="`torque_timing` must be 'after' or 'before'"):
        Detector(r, **PAPER, torque_timing="during")


def test_amplitude_window_closes_when_the_fault_ends(wrist: jtfdi.Robot) -> None:
    """A step on [1, 3) s of 0.02 N m: the estimate averages the faulty interval only,
    streaming and batch alike; a later fault on a lower joint closes the first window."""
    log = jtfdi.simulate(wrist, 5.0, 1e-3, faults=[jtfdi.StepFault(2, 0.02, 1.0, t1=3.0)], seed=12)
    d = jtfdi.diagnose(wrist, log, **PAPER, noise_bound=1e-5)
    (ev,) = d.events
    assert ev.joint == 2 and ev.settled
    assert ev.amplitude == pytest.approx(0.02, rel=0.01) and ev.amplitude_std < 1e-3
    det = Detector(wrist, **PAPER, noise_bound=1e-5)
    for j in range(len(log.t)):
        det.update(log.t[j], log.q[j], log.tau_m[j], log.tau_J[j])
    (sev,) = det.events
    assert (sev.samples, sev.t) == (ev.samples, ev.t)
    assert sev.amplitude == pytest.approx(ev.amplitude, rel=1e-9)
    two = jtfdi.simulate(
        wrist, 5.0, 1e-3, faults=[jtfdi.StepFault(2, 0.02, 1.0), jtfdi.StepFault(0, 0.02, 3.0)], seed=12
    )
    d2 = jtfdi.diagnose(wrist, two, **PAPER, noise_bound=1e-5)
    assert [e.joint for e in d2.events] == [2, 0]
    assert d2.events[0].amplitude == pytest.approx(0.02, rel=0.01)


def _glitched(wrist: jtfdi.Robot, k0: int, joint: int, size: float) -> jtfdi.Log:
    """A fault-free log of the wrist whose angle of `joint` reads `size` [rad] off at sample k0."""
    log = jtfdi.simulate(wrist, 2.0, 1e-3, noise=jtfdi.Noise(torque_bound=1e-5), seed=3)
    q = log.q.copy()
    q[k0, joint] += size
    return dataclasses.replace(log, q=q)


def test_excluded_samples_are_not_tested_and_the_observer_runs_through(wrist: jtfdi.Robot) -> None:
    """One corrupt angle reading raises a false alarm; excluding it and the residual's recovery
    (joint 1 only) removes it, and leaves the residual and every other threshold bit for bit."""
    k0, joint = 1200, 1
    log = _glitched(wrist, k0, joint, 5e-3)
    # The noise rule's gains (no delay target): the recovery of 40 samples is theirs.
    options = {"noise_bound": 1e-5, "sample_period": 1e-3, "max_delay": None}
    plain = jtfdi.diagnose(wrist, log, **options)
    assert [e.joint for e in plain.events] == [joint]
    assert plain.events[0].t == pytest.approx(log.t[k0])
    mask = np.zeros((len(log.t), wrist.n), dtype=bool)
    mask[k0 : k0 + 40, joint] = True
    assert not (np.abs(plain.q_tilde[k0 + 40 :, joint]) > plain.threshold[k0 + 40 :, joint]).any(), (
        "the residual has recovered 40 samples after the glitch"
    )
    d = jtfdi.diagnose(wrist, log, exclude=mask, **options)
    assert d.events == () and not d.h.any()
    np.testing.assert_array_equal(d.q_tilde, plain.q_tilde)
    np.testing.assert_array_equal(d.v, plain.v)
    assert np.all(np.isinf(d.threshold[mask]))
    np.testing.assert_array_equal(d.threshold[~mask], plain.threshold[~mask])
    assert d.restarts == ()
    # A (T,) mask applies to every joint.
    rows = mask.any(axis=1)
    d_rows = jtfdi.diagnose(wrist, log, exclude=rows, **options)
    assert d_rows.events == () and np.all(np.isinf(d_rows.threshold[rows]))


def test_a_fault_inside_an_excluded_window_is_found_when_it_ends(wrist: jtfdi.Robot) -> None:
    """A step starting in an excluded stretch is detected at the first tested sample after it."""
    log = jtfdi.simulate(
        wrist, 2.0, 1e-3, faults=[jtfdi.StepFault(2, 0.05, 1.0)], noise=jtfdi.Noise(torque_bound=1e-5), seed=3
    )
    options = {"noise_bound": 1e-5, "sample_period": 1e-3}
    plain = jtfdi.diagnose(wrist, log, **options)
    assert [e.joint for e in plain.events] == [2]
    hidden = (log.t >= 0.99) & (log.t < 1.2)
    d = jtfdi.diagnose(wrist, log, exclude=hidden, **options)
    assert [e.joint for e in d.events] == [2]
    assert d.events[0].t == pytest.approx(1.2) and plain.events[0].t < 1.2
    # The same samples as 0/1 numbers (a reader's flag column): the same thresholds.
    as_float = jtfdi.diagnose(wrist, log, exclude=hidden.astype(float), **options)
    np.testing.assert_array_equal(as_float.threshold, d.threshold)


@pytest.mark.parametrize(
    ("exclude", "match"),
    [
        (np.zeros(5, dtype=bool), r"`exclude` must be a mask of shape \(2000,\) or \(2000, 3\)"),
        (np.zeros((2000, 2), dtype=bool), r"got \(2000, 2\)"),
        (np.full(2000, 0.5), r"`exclude` as a number mask must hold only 0 and 1, got 0.5"),
    ],
)
def test_bad_exclude(wrist: jtfdi.Robot, exclude: np.ndarray, match: str) -> None:
    log = jtfdi.simulate(wrist, 2.0, 1e-3, seed=3)
    with pytest.raises(jtfdi.InputError, match=match):
        jtfdi.diagnose(wrist, log, exclude=exclude, noise_bound=1e-5)
