"""Both sides read together: contact vs actuator fault vs torque-sensor fault, on simulated arms.

The facts the tests check against are the simulator's causes (which fault, which
wrench, when) and its truth (`tau_ext_true`), not the classifier's output: a
contact must not fire the rotor side, an actuator fault must not fire the link
side, a bias `b` of the measured `tau_J` shows as `+b` on the rotor side and `-b`
on the link side. Amplitudes are twice each side's minimum detectable: the rotor
side's `min_detectable`, the link side's largest threshold on the fault-free run.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from functools import cache

import numpy as np
import pytest
from scipy.signal import lsim

import jtfdi
from jtfdi.detection.classification import AMBIGUOUS, classify
from jtfdi.detection.link import LinkObserver, calibrate_link, residual_from_signal
from jtfdi.detection.link.setup import LINK_MODEL_ERROR, centred_difference_velocity
from jtfdi.simulation.contacts import link_joint

NOISE = jtfdi.Noise(torque_bound=1e-3, motor_bound=1e-3)
DURATION, DT, ONSET = 3.0, 1e-3, 1.0
TOUCH = (1.0, 1.5)
#: A generic direction of push (not through any joint axis) and its point on the link [m].
DIRECTION = np.array([0.8, -0.45, 0.4])
POINT = (0.02, 0.03, 0.05)


@cache
def arm(name: str) -> jtfdi.Robot:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.model.random_chain(6, seed=3) if name == "random" else jtfdi.load(name)


@cache
def fault_free(name: str) -> tuple[jtfdi.Log, jtfdi.Diagnosis]:
    r = arm(name)
    log = jtfdi.simulate(r, DURATION, DT, noise=NOISE, seed=1)
    return log, jtfdi.diagnose(r, log, link=True)


def minimum_detectable(name: str) -> tuple[np.ndarray, float]:
    """(n,) the rotor side's minimum detectable step [N m], and the link side's largest threshold [N m]."""
    _, d = fault_free(name)
    assert d.link is not None and d.link.bound is not None
    return np.asarray(d.constants.min_detectable), float(d.link.bound[d.link.ready].max())


def link_of(r: jtfdi.Robot, joint: int) -> str:
    """The body the chain joint `joint` moves."""
    import pinocchio as pin

    frames = [f for f in r.model.frames if f.type == pin.FrameType.BODY and f.parentJoint > 0]
    return next(f.name for f in frames if link_joint(r, f.name) == joint)


def touch_run(name: str, joint: int, target: float, windows=(TOUCH,)) -> jtfdi.Log:
    """A push on the link joint `joint` moves, scaled so that the largest |tau_ext_true| is `target`."""
    r = arm(name)

    def run(scale: float) -> jtfdi.Log:
        wrench = (*(scale * DIRECTION), 0.0, 0.0, 0.0)
        pushes = [jtfdi.ExternalForce(link_of(r, joint), wrench, a, b, point=POINT) for a, b in windows]
        return jtfdi.simulate(r, DURATION, DT, noise=NOISE, seed=1, contacts=pushes)

    unit = run(1.0)
    assert unit.tau_ext_true is not None
    return run(target / float(np.abs(unit.tau_ext_true).max()))


def filtered(x: np.ndarray, t: np.ndarray, gain: float) -> np.ndarray:
    """`gain / (s + gain)` on each column, held over the samples (scipy's lsim)."""
    columns = [lsim(([gain], [1.0, gain]), x[:, i], t, interp=False)[1] for i in range(x.shape[1])]
    return np.column_stack(columns)


# ------------------------------------------------------------------------------- the three causes
def check_contact(name: str, joint: int) -> None:
    r = arm(name)
    _, thr = minimum_detectable(name)
    windows = ((1.0, 1.4), (1.8, 2.3))  # two touches: the contact opens, closes, opens again
    log = touch_run(name, joint, 2.0 * thr, windows)
    assert log.tau_ext_true is not None
    assert np.abs(log.tau_ext_true).max() == pytest.approx(2.0 * thr, rel=0.05)
    d = jtfdi.diagnose(r, log, link=True)
    assert d.sides == ("rotor", "link")
    assert d.events == () and not d.h.any(), "a contact never fires the rotor side"
    assert len(d.contacts) == 2 == len(d.link_episodes)
    for c, (t0, t1) in zip(d.contacts, windows, strict=True):
        assert t0 < c.start < t0 + 0.05, "opens with the touch (2x the threshold: ln 2 / K = 14 ms)"
        assert t1 < c.end < t1 + 0.05 and c.closed, "closes after the release"
        assert c.joint is not None and c.joint <= joint, "the touched link is at or after the last joint"
    assert [i.kind for i in d.incidents] == ["contact", "contact"]
    assert [(i.start, i.end) for i in d.incidents] == [(c.start, c.end) for c in d.contacts]


def check_actuator(name: str, joint: int, f: float | None = None) -> None:
    """An actuator fault is never a sensor fault nor a contact; where a sensor bias of its size would
    stay below the link threshold it is `AMBIGUOUS`, else `"actuator"` (decided by the numbers)."""
    r = arm(name)
    md, _ = minimum_detectable(name)
    f = 2.0 * md[joint] if f is None else f
    log = jtfdi.simulate(r, DURATION, DT, noise=NOISE, seed=1, faults=[jtfdi.StepFault(joint, f, ONSET)])
    d = jtfdi.diagnose(r, log, link=True)
    assert d.events and {e.joint for e in d.events} == {joint}
    assert d.link_episodes == () and d.contacts == (), "an actuator fault never fires the link side"
    assert len(d.incidents) == 1 and d.incidents[0].joint == joint
    inc = d.incidents[0]
    ev = inc.evidence
    assert ev.rotor_amplitude is not None and ev.rotor_bound is not None and ev.link_bound is not None
    visible = abs(ev.rotor_amplitude) - ev.rotor_bound > ev.link_bound
    assert inc.kind == ("actuator" if visible else AMBIGUOUS), ev.summary
    assert all(e.kind == inc.kind for e in d.events)
    assert inc.start > ONSET
    assert inc.evidence.rotor_amplitude == pytest.approx(f, abs=inc.evidence.rotor_bound)


def check_sensor(name: str, joint: int) -> None:
    r = arm(name)
    md, thr = minimum_detectable(name)
    b = 2.0 * max(md[joint], thr)
    fault = jtfdi.StepFault(joint, b, ONSET, kind="sensor")
    log = jtfdi.simulate(r, DURATION, DT, noise=NOISE, seed=1, faults=[fault])
    d = jtfdi.diagnose(r, log, link=True)
    assert d.events and all(e.joint == joint and e.kind == "torque_sensor" for e in d.events)
    assert len(d.link_episodes) == 1 and d.contacts == (), "the link episode is the bias, not a contact"
    assert [(i.kind, i.joint) for i in d.incidents] == [("torque_sensor", joint)]
    ev = d.incidents[0].evidence
    assert ev.rotor_amplitude is not None and ev.link_amplitude is not None and ev.link_bound is not None
    # The rotor bound assumes the velocity estimate within its clip; a bias 1000 x the rotor side's
    # minimum detectable drives it out (v lags qd by b / (J k)), and the estimate is off by 0.3 %.
    assert abs(ev.rotor_amplitude - b) <= ev.rotor_bound + 0.01 * b, "rotor side sees +b"
    assert abs(ev.link_amplitude + b) <= ev.link_bound, "link side sees -b"
    assert "torque sensor" in d.events[0].evidence


@pytest.mark.parametrize("joint", [1, 3])
def test_panda_contact_is_link_side_only_and_opens_and_closes(joint: int) -> None:
    check_contact("panda", joint)


@pytest.mark.parametrize("joint", [1, 5])
def test_panda_actuator_fault_is_rotor_side_only(joint: int) -> None:
    check_actuator("panda", joint)


@pytest.mark.parametrize("joint", [1, 5])
def test_panda_tau_J_bias_fires_both_sides_and_is_a_sensor_fault(joint: int) -> None:
    check_sensor("panda", joint)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ur5", "random"])
@pytest.mark.parametrize("cause", ["contact", "actuator", "sensor"])
def test_other_arms_classify_each_cause(name: str, cause: str) -> None:
    check = {"contact": check_contact, "actuator": check_actuator, "sensor": check_sensor}[cause]
    for joint in (0, 2, 4):
        check(name, joint)


def test_fault_free_runs_have_no_incident() -> None:
    for name in ("panda", "ur5", "random"):
        _, d = fault_free(name)
        assert d.incidents == () and d.events == () and d.link_episodes == ()


def test_a_large_actuator_fault_stays_off_the_link_side_with_q_differences() -> None:
    """Why the link side does not take the rotor observer's velocity by default.

    The rotor observer's `v` lags `qd` by about `T^-1 f / (J k)` under a fault `f`, and the
    momentum `(M - J T) v` then moves: with `link_velocity="rotor"` a 1 N m actuator fault
    (200 x the minimum detectable) fires the link side, as a torque-sensor fault would.
    """
    r = arm("panda")
    log = jtfdi.simulate(r, DURATION, DT, noise=NOISE, seed=1, faults=[jtfdi.StepFault(1, 1.0, ONSET)])
    # The gains of the noise rule alone (no delay target): the slower k, the larger the lag.
    d = jtfdi.diagnose(r, log, link=True, max_delay=None)
    assert d.link_setup is not None and d.link_setup.velocity == "difference"
    # Quiet link side; 1 N m is below its guaranteed threshold there, so a sensor bias is not ruled out.
    assert d.link_episodes == () and [i.kind for i in d.incidents] == [AMBIGUOUS]
    rotor_v = jtfdi.diagnose(r, log, link=True, link_velocity="rotor", max_delay=None)
    assert rotor_v.link is not None and rotor_v.link.velocity is not None
    np.testing.assert_array_equal(rotor_v.link.velocity, rotor_v.v)
    assert rotor_v.link_episodes != ()


def test_a_bias_below_the_link_threshold_is_ambiguous_not_an_actuator_fault() -> None:
    """Such a bias shows on the rotor side only, as an actuator fault would: the kind says both."""
    r = arm("panda")
    md, thr = minimum_detectable("panda")
    b = 4.0 * md[2]
    assert b < thr
    fault = jtfdi.StepFault(2, b, ONSET, kind="sensor")
    log = jtfdi.simulate(r, DURATION, DT, noise=NOISE, seed=1, faults=[fault])
    d = jtfdi.diagnose(r, log, link=True)
    assert [(i.kind, i.joint) for i in d.incidents] == [(AMBIGUOUS, 2)]
    assert "would stay below the link threshold" in d.incidents[0].evidence.summary


def test_a_large_actuator_fault_is_called_an_actuator_fault() -> None:
    """Above the link threshold a sensor bias would have shown there: the quiet link side rules it out."""
    _, thr = minimum_detectable("panda")
    check_actuator("panda", 1, f=3.0 * thr)


def test_the_ur5_3_nm_sensor_bias_of_the_issue_is_not_an_actuator_fault() -> None:
    """Issue 23: a 3 N m bias of a UR5 joint's torque sensor was called an actuator fault."""
    r = arm("ur5")
    log = jtfdi.simulate(
        r, DURATION, DT, noise=NOISE, seed=1, faults=[jtfdi.StepFault(1, 3.0, ONSET, kind="sensor")]
    )
    d = jtfdi.diagnose(r, log, link=True)
    assert d.incidents and all(i.kind in ("torque_sensor", AMBIGUOUS) for i in d.incidents)
    assert all(i.joint == 1 for i in d.incidents)


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_faults_at_twice_the_rotor_minimum_are_never_the_wrong_kind(name: str) -> None:
    """Sensor biases and actuator faults of 2x the rotor side's min_detectable on every other joint:
    no incident of the wrong kind (ambiguous allowed and counted)."""
    r = arm(name)
    md, _ = minimum_detectable(name)
    wrong = {"actuator": ("torque_sensor", "contact"), "sensor": ("actuator", "contact")}
    counts = {"right": 0, "ambiguous": 0}
    for joint in range(0, r.n, 2):
        for cause in ("actuator", "sensor"):
            fault = jtfdi.StepFault(joint, 2.0 * md[joint], ONSET, kind=cause)
            log = jtfdi.simulate(r, DURATION, DT, noise=NOISE, seed=5 + joint, faults=[fault])
            d = jtfdi.diagnose(r, log, link=True)
            assert d.incidents, (name, joint, cause)
            for inc in d.incidents:
                assert inc.kind not in wrong[cause], (name, joint, cause, inc.evidence.summary)
                counts["ambiguous" if inc.kind == AMBIGUOUS else "right"] += 1
    # Twice the rotor minimum is far below the link threshold on these arms: all ambiguous.
    assert counts["ambiguous"] > 0


# ------------------------------------------------------------------------------- link side alone
def without(log: jtfdi.Log, **changes) -> jtfdi.Log:
    return dataclasses.replace(log, **changes)


def test_a_log_without_tau_m_runs_the_link_side_only(tmp_path) -> None:
    r = arm("panda")
    _, thr = minimum_detectable("panda")
    sim = touch_run("panda", 3, 2.0 * thr)
    log = without(sim, tau_m=None)
    d = jtfdi.diagnose(r, log)
    assert d.sides == ("link",)
    assert d.q_tilde.shape == d.h.shape == d.v.shape == (0, r.n) and d.events == () and d.constants is None
    with pytest.raises(jtfdi.LogError, match="rotor side did not run"):
        _ = d.ratio
    with pytest.raises(jtfdi.LogError, match="rotor side did not run"):
        _ = d.residual
    assert len(d.contacts) == 1 and d.incidents[0].kind == "contact"
    assert "did not run" in d.incidents[0].evidence.summary
    # The residual is the external torque through K / (s + K) (simulated log: held sampling).
    assert d.link is not None and d.link_setup is not None and d.link_setup.sampling == "held"
    assert sim.tau_ext_true is not None
    expected = filtered(sim.tau_ext_true, sim.t, d.link_setup.K[0])
    assert np.abs(d.link.r - expected).max() <= 0.02 * np.abs(sim.tau_ext_true).max()
    # Its views cope: the figure has the link column only, the replay the link side's level.
    fig = d.plot(tmp_path / "link.png")
    assert len(fig.axes) == r.n and (tmp_path / "link.png").stat().st_size > 10_000
    replay = jtfdi.views.replay_of(log, d)
    assert replay.fired.any() and replay.level.shape == (len(log), r.n)
    # Asking for the rotor side on it is an error that says why.
    with pytest.raises(jtfdi.LogError, match="tau_m"):
        jtfdi.diagnose(r, log, link=False)
    with pytest.raises(jtfdi.InputError, match="needs the rotor side"):
        jtfdi.diagnose(r, log, link_velocity="rotor")


def test_link_velocity_is_qd_else_q_differences() -> None:
    r = arm("panda")
    _, thr = minimum_detectable("panda")
    sim = touch_run("panda", 3, 2.0 * thr)
    assert sim.v_true is not None
    measured = jtfdi.diagnose(r, without(sim, qd=sim.v_true), link=True)
    assert measured.link_setup is not None and measured.link_setup.velocity == "measured"
    assert measured.link is not None and measured.link.velocity is not None
    np.testing.assert_array_equal(measured.link.velocity, sim.v_true)
    diff = jtfdi.diagnose(r, sim, link=True)
    assert diff.link_setup is not None and diff.link_setup.velocity == "difference"
    assert diff.link is not None and diff.link.velocity is not None
    # q differences of an exactly sampled q: the mean velocity over each sample.
    mean_v = np.diff(sim.q, axis=0) / DT
    np.testing.assert_allclose(diff.link.velocity[1:], mean_v, rtol=0, atol=1e-9)
    assert np.abs(diff.link.velocity[1:] - sim.v_true[1:]).max() < 0.01
    # Both see the same touch.
    assert [(round(c.start, 2), c.joint) for c in diff.contacts] == [
        (round(c.start, 2), c.joint) for c in measured.contacts
    ]


def test_sampling_follows_the_log_source() -> None:
    r = arm("panda")
    log, d = fault_free("panda")
    assert d.link_setup is not None and d.link_setup.sampling == "held"
    other = jtfdi.diagnose(r, without(log, metadata={**log.metadata, "source": "recorded"}), link=True)
    assert other.link_setup is not None and other.link_setup.sampling == "continuous"


def test_link_thresholds_guaranteed_by_default_or_calibrated() -> None:
    r = arm("panda")
    log, d = fault_free("panda")
    s = d.link_setup
    assert s is not None and s.thresholds == "guaranteed" and s.model_error == LINK_MODEL_ERROR
    assert s.tau_J_noise == pytest.approx(NOISE.torque_bound + NOISE.motor_bound)  # the declared bound
    # A calibration on the fault-free run: its thresholds, and the touch is still a contact.
    obs = LinkObserver(r, velocity="difference", sampling="held", bias=jtfdi.detection.SlowBias())
    cal = calibrate_link(r, [log], observer=obs, margin=3.0)
    _, thr = minimum_detectable("panda")
    touched = touch_run("panda", 3, 2.0 * thr)
    dc = jtfdi.diagnose(r, touched, link=cal)
    assert dc.link_setup is not None and dc.link_setup.thresholds == "calibrated"
    assert dc.link is not None and dc.link.calibration is cal
    assert len(dc.contacts) == 1 and dc.events == ()
    # A given observer is used as it is.
    given = LinkObserver(r, 40.0, velocity="true", sampling="held", threshold=1.0)
    dg = jtfdi.diagnose(r, touched, link=given)
    assert dg.link_setup is not None and dg.link_setup.velocity == "true" and dg.link_setup.K[0] == 40.0
    assert dg.link_setup.thresholds == "given" and len(dg.contacts) == 1


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"link": "yes"}, jtfdi.InputError, "`link` must be None, True, False"),
        ({"link": True, "link_velocity": "fast"}, jtfdi.InputError, "`link_velocity` must be one of"),
        ({"link": True, "link_velocity": "measured"}, jtfdi.LogError, "needs the log's `qd`"),
    ],
)
def test_bad_link_arguments(kwargs: dict, error: type, match: str) -> None:
    r = arm("panda")
    log, _ = fault_free("panda")
    with pytest.raises(error, match=match):
        jtfdi.diagnose(r, log, **kwargs)


def test_an_observer_without_thresholds_is_refused() -> None:
    r = arm("panda")
    log, _ = fault_free("panda")
    with pytest.raises(jtfdi.InputError, match="no thresholds"):
        jtfdi.diagnose(r, log, link=LinkObserver(r))


def test_classify_rule_on_a_constructed_case() -> None:
    """The rule's four conditions, on a residual made by hand (no dynamics)."""
    names = ("a", "b", "c")
    t = np.arange(0.0, 2.0, 1e-3)
    r = np.zeros((t.size, 3))
    r[t >= 1.0, 1] = -2.0  # the link side sees -b on joint b
    res = residual_from_signal(t, r, names, threshold=np.full(3, 0.5))
    found = tuple(res.contacts())
    assert len(found) == 1

    def event(amplitude: float, settled: bool = True) -> jtfdi.FaultEvent:
        return jtfdi.FaultEvent(1, "b", 1.01, amplitude, math.nan, 0.1, settled, 100)

    episode = jtfdi.detection.Episode(1.01, 1.999, 1, "b", 1, (1,))
    cases = [(2.0, "torque_sensor"), (2.55, "torque_sensor"), (2.7, "actuator"), (-2.0, "actuator")]
    for amplitude, kind in cases:
        events, contacts, incidents = classify(names, (event(amplitude),), (episode,), res, found)
        assert events[0].kind == kind, amplitude
        # In time order: the link episode opened at 1.0 s, the rotor event at 1.01 s.
        assert [i.kind for i in incidents] == ([kind] if kind == "torque_sensor" else ["contact", kind])
        assert len(contacts) == (0 if kind == "torque_sensor" else 1)
    # Not settled: the estimate is still rising towards b, so only its being no larger is tested.
    for amplitude, kind in [(1.0, "torque_sensor"), (2.55, "torque_sensor"), (2.7, "actuator")]:
        events, _, _ = classify(names, (event(amplitude, settled=False),), (episode,), res, found)
        assert events[0].kind == kind, amplitude
    # No link episode: ambiguous while a bias of the event's size would stay below the link
    # threshold (0.5), an actuator fault once it would have crossed it.
    quiet = residual_from_signal(t, np.zeros_like(r), names, threshold=np.full(3, 0.5))
    for amplitude, bound, kind in [(0.4, 0.05, AMBIGUOUS), (0.56, 0.1, AMBIGUOUS), (0.7, 0.1, "actuator")]:
        ev = jtfdi.FaultEvent(1, "b", 1.01, amplitude, math.nan, bound, True, 100)
        events, contacts, incidents = classify(names, (ev,), (episode,), quiet, ())
        assert events[0].kind == kind and [i.kind for i in incidents] == [kind], amplitude
        assert contacts == ()
    # Another joint significant on the link side: not a bias of joint b's sensor.
    r2 = r.copy()
    r2[t >= 1.0, 2] = 1.0
    res2 = residual_from_signal(t, r2, names, threshold=np.full(3, 0.5))
    events, _, _ = classify(names, (event(2.0),), (episode,), res2, tuple(res2.contacts()))
    assert events[0].kind == "actuator" and "other joints significant" in events[0].evidence


def test_plot_with_both_sides_has_a_link_column(tmp_path) -> None:
    _, d = fault_free("ur5")
    fig = d.plot(tmp_path / "both.png")
    assert len(fig.axes) == 3 * len(d.joint_names) and (tmp_path / "both.png").stat().st_size > 10_000


def test_centred_differences_against_the_derivative_and_the_quantisation() -> None:
    t = np.arange(0.0, 1.0, 1e-3)
    q = np.column_stack([np.sin(3 * t), 0.5 * t**2])
    qd = np.column_stack([3 * np.cos(3 * t), t])
    tau_J = np.arange(t.size, dtype=float)[:, None] * np.ones(2)  # every sample fresh
    half = 5e-3
    v = centred_difference_velocity(t, q, tau_J, half)
    inner = (t > half + 1e-9) & (t < t[-1] - half - 1e-9)
    # Exact for a quadratic (a centred difference); for sin(3t) off by |q'''| half^2 / 6 at most.
    assert np.abs(v[inner, 1] - qd[inner, 1]).max() < 1e-9
    assert np.abs(v[inner, 0] - qd[inner, 0]).max() <= 27 * half**2 / 6 * 1.01
    # Angles quantised to dq: the error is at most dq / (2 half) beyond that.
    dq = 2 * np.pi / 2**20
    vq = centred_difference_velocity(t, np.round(q / dq) * dq, tau_J, half)
    assert np.abs(vq[inner] - v[inner]).max() <= dq / (2 * half) * 1.001
    # Stale samples (a repeat of q and tau_J) are skipped, not taken for a stop.
    stale = np.repeat(np.arange(0, t.size, 2), 2)[: t.size]
    vs = centred_difference_velocity(t, q[stale], tau_J[stale], half)
    assert np.abs(vs[inner, 1] - qd[inner, 1]).max() < 2e-3


def test_quantised_angles_use_centred_differences_and_raise_no_false_alarm() -> None:
    """A 2^20-count UR5 (one-sample differences gave a false alarm of 1.15 x its threshold there)."""
    r = arm("ur5")
    noise = jtfdi.Noise(torque_bound=1e-3, motor_bound=1e-3, encoder_counts=2**20)
    log = jtfdi.simulate(r, DURATION, DT, noise=noise, seed=5)
    d = jtfdi.diagnose(r, log, link=True)
    assert d.link_setup is not None and d.link_setup.velocity == "difference"
    assert d.link_setup.velocity_window == pytest.approx(0.25 / d.link_setup.K[0])
    assert d.incidents == () and d.link_ratio.max() < 0.5
    plain = without(log, metadata={**log.metadata, "q_resolution": None, "noise": {}})
    exact = jtfdi.diagnose(r, plain, link=True)
    assert exact.link_setup is not None and exact.link_setup.velocity_window == 0.0
