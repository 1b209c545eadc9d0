"""Rotor-side friction as a known input of the observer: eq. (5) with f_fric, streaming, batch, compiled."""

from __future__ import annotations

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.rotor import _kernel


def friction(r: jtfdi.Robot) -> jtfdi.FrictionModel:
    n = r.n
    return jtfdi.FrictionModel(
        offset=np.linspace(0.05, 0.1, n),
        coulomb_pos=np.full(n, 0.4),
        coulomb_neg=np.full(n, 0.3),
        viscous=np.full(n, 0.8),
        stribeck=np.full(n, 0.05),
        stribeck_velocity=0.1,
        smoothing_velocity=0.2,
        joint_names=r.joint_names,
    )


@pytest.fixture
def setting(robot):
    r = robot("panda")
    f = friction(r)
    noise = jtfdi.Noise(torque_bound=0.02)
    free = jtfdi.simulate(r, 3.0, 1e-3, noise=noise, friction=f, seed=4, v0=np.full(r.n, 0.02))
    return r, f, free


def test_without_the_friction_model_the_residual_false_alarms(setting) -> None:
    r, _, free = setting
    assert jtfdi.diagnose(r, free).events, "friction must matter for these tests to mean anything"


@pytest.mark.parametrize("where", ["measured", "estimated"])
def test_with_it_no_false_alarm_and_small_faults_are_isolated(setting, where: str) -> None:
    r, f, free = setting
    free = jtfdi.Log(**{**_fields(free), "qd": free.v_true})
    d = jtfdi.diagnose(r, free, friction=f, friction_velocity=where)
    assert not d.events, d.events
    if where == "estimated":
        assert np.all(d.constants.friction_gain > 0) and np.all(d.constants.friction_gain < d.constants.k)
    md = d.constants.min_detectable
    for j in (0, 3, 6):
        log = jtfdi.simulate(
            r,
            3.0,
            1e-3,
            noise=jtfdi.Noise(torque_bound=0.02),
            friction=f,
            faults=[jtfdi.StepFault(j, 2 * md[j], 1.5)],
            seed=5 + j,
            v0=np.full(r.n, 0.02),
        )
        log = jtfdi.Log(**{**_fields(log), "qd": log.v_true})
        dj = jtfdi.diagnose(r, log, friction=f, friction_velocity=where)
        assert dj.isolated_joint == j and dj.events[0].t >= 1.5, (where, j, dj.events)


def _fields(log: jtfdi.Log) -> dict:
    import dataclasses

    return {f.name: getattr(log, f.name) for f in dataclasses.fields(log)}


@pytest.mark.parametrize("where", ["measured", "estimated"])
def test_batch_streaming_and_compiled_agree_with_friction(setting, where: str) -> None:
    r, f, free = setting
    log = jtfdi.Log(**{**_fields(free), "qd": free.v_true})
    d = jtfdi.diagnose(r, log, friction=f, friction_velocity=where)
    assert d.iterations > 0
    kernels = ["python", "numba"] if _kernel.AVAILABLE else ["python"]
    for kernel in kernels:
        det = jtfdi.Detector(r, friction=f, friction_velocity=where, noise_bound=0.02, dt=1e-3, kernel=kernel)
        steps = [
            det.update(
                float(log.t[j]),
                log.q[j],
                log.tau_m[j],
                log.tau_J[j],
                log.qd[j] if where == "measured" else None,
            )
            for j in range(len(log.t))
        ]
        np.testing.assert_allclose(
            np.array([s.q_tilde for s in steps]), d.q_tilde, atol=1e-12, err_msg=kernel
        )
        np.testing.assert_allclose(np.array([s.v for s in steps]), d.v, atol=1e-10, err_msg=kernel)


def test_friction_feedback_too_strong_for_the_gain_is_a_clear_error(robot) -> None:
    r = robot("panda")
    steep = jtfdi.FrictionModel(
        coulomb_pos=np.full(r.n, 5.0), coulomb_neg=np.full(r.n, 5.0), viscous=np.zeros(r.n)
    )
    with pytest.raises(jtfdi.GainError, match=r"friction evaluated at the estimated velocity feeds back"):
        jtfdi.Detector(r, k=10.0, noise_bound=0.0, dt=1e-3, friction=steep)
    det = jtfdi.Detector(r, k=10.0, noise_bound=0.0, dt=1e-3, friction=steep, friction_velocity="measured")
    with pytest.raises(jtfdi.InputError, match=r"`qd` is required with friction_velocity='measured'"):
        det.update(0.0, np.zeros(r.n), np.zeros(r.n), np.zeros(r.n))
    with pytest.raises(jtfdi.InputError, match=r"`friction` has 3 joints, the robot 7"):
        jtfdi.Detector(r, k=10.0, noise_bound=0.0, friction=jtfdi.FrictionModel.zeros(3))


ALPHA = 0.8  # fast enough for every joint to pass the identification's 0.05 rad/s


@pytest.fixture(scope="module")
def friction_training():
    r = jtfdi.load("panda")
    f = friction(r)
    noise = jtfdi.Noise(torque_bound=0.02)
    logs = [
        jtfdi.simulate(
            r, 20.0, 1e-3, noise=noise, friction=f, seed=20 + s, q0=r.neutral() + 0.05 * s, alpha=ALPHA
        )
        for s in range(2)
    ]
    return r, f, [jtfdi.Log(**{**_fields(log), "qd": log.v_true}) for log in logs]


def test_calibrate_identifies_friction_and_learns_on_the_compensated_residual(
    friction_training, tmp_path
) -> None:
    """By default `calibrate` identifies the friction (measured velocity: the logs have `qd`), saves
    it, and its thresholds are far below those learned on the uncompensated residual."""
    r, f, logs = friction_training
    full = jtfdi.calibrate(r, logs, false_alarms_per_hour=10.0, alpha=ALPHA, block=0.5, link=False)
    bare = jtfdi.calibrate(
        r, logs, false_alarms_per_hour=10.0, friction=False, alpha=ALPHA, block=0.5, link=False
    ).rotor
    cal = full.rotor
    assert cal is not None and bare is not None
    assert bare.friction is None and cal.friction is not None
    assert cal.friction_velocity == "measured" and "friction identified on" in "\n".join(full.notes)
    model = jtfdi.FrictionModel.from_dict(cal.friction)
    moving = np.abs(np.concatenate([log.qd for log in logs])) > 0.05
    v = np.concatenate([log.qd for log in logs])
    err = np.abs(model.torque(v) - f.torque(v))[moving]
    assert float(np.percentile(err, 99)) < 0.1, "identified friction within 0.1 N m of the plant's"
    held = jtfdi.simulate(
        r, 3.0, 1e-3, noise=jtfdi.Noise(torque_bound=0.02), friction=f, seed=98, alpha=ALPHA
    )
    held = jtfdi.Log(**{**_fields(held), "qd": held.v_true})
    with_f = jtfdi.diagnose(r, held, calibration=cal)
    without = jtfdi.diagnose(r, held, calibration=bare)
    assert not with_f.events and not without.events
    typical = np.median(with_f.threshold[500:], axis=0)
    assert np.all(typical < 0.5 * np.median(without.threshold[500:], axis=0)), typical
    settled = cal.threshold(0.0, 0.0)
    back = jtfdi.Calibration.load(full.save(tmp_path / "cal.json"))
    assert back.rotor is not None
    assert back.rotor.friction == cal.friction and back.rotor.friction_velocity == "measured"
    # Held-out run with a fault of 3x the settled calibrated level: isolated; no alarm before it.
    j = 2
    amp = 3.0 * float(settled[j] * r.J[j] * cal.k * cal.L[j])  # f ~ J k L q_tilde (ERRATA 5)
    log = jtfdi.simulate(
        r,
        3.0,
        1e-3,
        noise=jtfdi.Noise(torque_bound=0.02),
        friction=f,
        faults=[jtfdi.StepFault(j, max(amp, 0.3), 1.5)],
        seed=99,
        alpha=ALPHA,
    )
    log = jtfdi.Log(**{**_fields(log), "qd": log.v_true})
    d = jtfdi.diagnose(r, log, calibration=back)
    assert d.events and d.events[0].t >= 1.5 and d.isolated_joint == j, d.events


def test_calibrate_at_the_estimated_velocity_widens_a_steep_model(friction_training) -> None:
    r, _, logs = friction_training
    no_qd = [jtfdi.Log(**{**_fields(log), "qd": None}) for log in logs]
    full = jtfdi.calibrate(
        r,
        no_qd,
        false_alarms_per_hour=10.0,
        alpha=ALPHA,
        block=0.5,
        identify_options={"smoothing_velocity": 0.001},  # Lip/J in the thousands
        link=False,
    )
    cal = full.rotor
    assert cal is not None and cal.friction is not None
    assert cal.friction_velocity == "estimated"
    model = jtfdi.FrictionModel.from_dict(cal.friction)
    assert np.all(2.0 * model.lipschitz / r.J < 0.1 / 1e-3)
    assert "friction smoothing widened from v_eps = 0.001 to" in "\n".join(full.notes)
    with pytest.raises(jtfdi.CalibrationError, match=r"friction_velocity='measured' needs every log's `qd`"):
        jtfdi.calibrate(r, no_qd, friction_velocity="measured")
    with pytest.raises(jtfdi.InputError, match=r"`friction` must be True, False or a jtfdi.FrictionModel"):
        jtfdi.calibrate(r, logs, friction="yes")


def test_measured_friction_velocity_given_as_qd_equals_the_logs_own(setting) -> None:
    """`diagnose(..., friction_velocity="measured", qd=...)` on a log without `qd` is the
    diagnosis of the same log carrying that `qd` (it used to refuse `qd`); the residual
    stays q_tilde, and a `qd` that serves nothing is still refused."""
    r, f, free = setting
    with_qd = jtfdi.Log(**{**_fields(free), "qd": free.v_true})
    a = jtfdi.diagnose(r, with_qd, friction=f, friction_velocity="measured")
    b = jtfdi.diagnose(r, free, friction=f, friction_velocity="measured", qd=free.v_true)
    assert a.s is None and b.s is None
    np.testing.assert_array_equal(a.q_tilde, b.q_tilde)
    np.testing.assert_array_equal(a.threshold, b.threshold)
    both = jtfdi.diagnose(
        r, free, friction=f, friction_velocity="measured", qd=free.v_true, link=True, link_velocity="measured"
    )
    assert both.link_setup is not None and both.link_setup.velocity == "measured"  # the given qd
    with pytest.raises(jtfdi.InputError, match=r"`qd` must be finite with shape"):
        jtfdi.diagnose(r, free, friction=f, friction_velocity="measured", qd=free.v_true[:-1])
    with pytest.raises(jtfdi.InputError, match="neither velocity nor friction_velocity is 'measured'"):
        jtfdi.diagnose(r, free, friction=f, qd=free.v_true)
