"""Rotor-side friction as a known input of the observer: eq. (5) with f_fric, streaming, batch, compiled."""

from __future__ import annotations

import numpy as np
import pytest

import jtfdi
from jtfdi.detection import _kernel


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
        det = jtfdi.Detector(
            r, friction=f, friction_velocity=where, noise_bound=0.02, sample_period=1e-3, kernel=kernel
        )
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
        jtfdi.Detector(r, k=10.0, noise_bound=0.0, sample_period=1e-3, friction=steep)
    det = jtfdi.Detector(
        r, k=10.0, noise_bound=0.0, sample_period=1e-3, friction=steep, friction_velocity="measured"
    )
    with pytest.raises(jtfdi.InputError, match=r"`qd` is required with friction_velocity='measured'"):
        det.update(0.0, np.zeros(r.n), np.zeros(r.n), np.zeros(r.n))
    with pytest.raises(jtfdi.InputError, match=r"`friction` has 3 joints, the robot 7"):
        jtfdi.Detector(r, k=10.0, noise_bound=0.0, friction=jtfdi.FrictionModel.zeros(3))
