"""Baselines: the momentum observer and the direct residual against closed-form responses and bounds."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pinocchio as pin
import pytest

import jtfdi
from jtfdi.evaluation.baselines import DirectResidual, MomentumObserver, observer_model, scaled_model

T_FAULT = 1.0
AMPLITUDE = 0.05


@cache
def faulty_log(r: jtfdi.Robot, joint: int) -> jtfdi.Log:
    """Noise-free run with a step fault on `joint` at T_FAULT."""
    return jtfdi.simulate(r, 3.0, 1e-3, faults=[jtfdi.StepFault(joint, AMPLITUDE, T_FAULT)], seed=3)


@cache
def noisy_log(r: jtfdi.Robot, seed: int) -> jtfdi.Log:
    """Fault-free run with bounded sensor and motor noise of 1e-3 N m each."""
    noise = jtfdi.Noise(torque_bound=1e-3, motor_bound=1e-3)
    return jtfdi.simulate(r, 3.0, 1e-3, noise=noise, seed=seed)


def first_order_step(t: np.ndarray, K: float) -> np.ndarray:
    """Step response of K / (s + K) to a unit step at T_FAULT."""
    tau = np.maximum(t - T_FAULT, 0.0)
    return np.where(t >= T_FAULT, 1.0 - np.exp(-K * tau), 0.0)


def second_order_step(t: np.ndarray, w: float) -> np.ndarray:
    """Step response of w^2 / (s + w)^2 to a unit step at T_FAULT."""
    tau = np.maximum(t - T_FAULT, 0.0)
    return np.where(t >= T_FAULT, 1.0 - np.exp(-w * tau) * (1.0 + w * tau), 0.0)


# ------------------------------------------------------------- momentum observer
@pytest.mark.parametrize(("name", "joint"), [("wrist3", 1), ("ur5", 2), ("panda", 4)])
def test_momentum_residual_is_the_fault_through_a_first_order_lag(robot, name: str, joint: int) -> None:
    log = faulty_log(robot(name), joint)
    K = 25.0
    r = MomentumObserver(robot(name), K).residual(log)
    expected = np.zeros_like(r)
    expected[:, joint] = AMPLITUDE * first_order_step(log.t, K)
    # Also equal to the true fault torque filtered by the same lag (log.f is the truth).
    assert np.allclose(log.f[:, joint], AMPLITUDE * (log.t >= T_FAULT))
    assert np.max(np.abs(r - expected)) < 1e-4 * AMPLITUDE


def test_momentum_with_differenced_encoders_needs_no_velocity(robot) -> None:
    log = faulty_log(robot("wrist3"), 1)
    no_truth = dataclasses.replace(log, q_true=None, v_true=None)
    r_diff = MomentumObserver(robot("wrist3"), velocity="difference").residual(no_truth)
    r_true = MomentumObserver(robot("wrist3"), velocity="true").residual(log)
    settled = log.t > T_FAULT + 0.5
    assert np.max(np.abs(r_diff[settled] - r_true[settled])) < 0.02 * AMPLITUDE
    with pytest.raises(jtfdi.LogError, match="v_true"):
        MomentumObserver(robot("wrist3"), velocity="true").residual(no_truth)


@pytest.mark.parametrize("scale", [-0.3, 0.1])
def test_scaled_model_scales_the_link_inertia_only(robot, scale: float) -> None:
    # M of the observer's model = M of the exact plant + scale * M of the links alone (M is linear in them).
    r = robot("panda")
    q = np.random.default_rng(1).uniform(-1.0, 1.0, r.n)
    model = observer_model(r, scaled_model(r.model, scale))
    M_obs = pin.crba(model, model.createData(), q)
    M_links = pin.crba(r.model, r.model.createData(), q)
    sym = lambda M: np.triu(M) + np.triu(M, 1).T  # noqa: E731
    assert np.allclose(
        sym(M_obs), jtfdi.simulation.Plant(r).mass_matrix(q) + scale * sym(M_links), atol=1e-12
    )
    masses = [scaled_model(r.model, scale).inertias[i].mass for i in range(1, r.model.njoints)]
    assert np.allclose(masses, [(1 + scale) * r.model.inertias[i].mass for i in range(1, r.model.njoints)])


def test_momentum_with_the_exact_model_stays_within_the_motor_noise_bound(robot) -> None:
    # r = K/(s+K) (motor noise): a positive unit-gain filter keeps |r_i| <= ||n_m|| <= motor_bound.
    for name in ("wrist3", "panda"):
        res = MomentumObserver(robot(name), threshold=1e-3).run(noisy_log(robot(name), 5))
        assert res.events == ()
        assert res.alarm is None


def test_momentum_calibrated_and_isolates(robot) -> None:
    r = robot("ur5")
    obs = MomentumObserver(r)
    thr = obs.calibrate(noisy_log(r, 6))
    assert thr.shape == (6,) and np.all(thr > 0)
    assert obs.run(noisy_log(r, 7)).events == ()
    res = obs.run(faulty_log(r, 2))
    assert res.alarm is not None and res.alarm.joint == 2 and res.isolated_joint == 2
    assert res.events[0].joint == 2 and res.alarm.t >= T_FAULT
    assert res.alarm_after(2.9) is not None and res.alarm_after(10.0) is None


def test_momentum_with_a_link_model_error_sees_a_fault_free_residual(robot) -> None:
    # 30 % heavier links: the gravity error alone gives a residual far above the noise.
    r = robot("ur5")
    res = MomentumObserver(r, model=scaled_model(r.model, 0.3), threshold=1e-3).run(noisy_log(r, 5))
    assert res.alarm is not None


# --------------------------------------------------------------- direct residual
@pytest.mark.parametrize(("name", "joint"), [("wrist3", 0), ("ur5", 1), ("panda", 6)])
def test_direct_residual_is_the_fault_through_its_filter(robot, name: str, joint: int) -> None:
    log = faulty_log(robot(name), joint)
    w = 30.0
    r = DirectResidual(robot(name), w).residual(log)
    expected = np.zeros_like(r)
    expected[:, joint] = AMPLITUDE * second_order_step(log.t, w)
    assert np.max(np.abs(r - expected)) < 5e-3 * AMPLITUDE


def test_direct_residual_stays_within_the_noise_bounds(robot) -> None:
    # r = F (n_m + n_J) with F = w^2/(s+w)^2 >= 0 of unit gain: |r_i| <= 2e-3 (plus filter commutation).
    for name in ("wrist3", "panda"):
        res = DirectResidual(robot(name), threshold=2e-3).run(noisy_log(robot(name), 5))
        assert res.events == () and res.alarm is None


def test_direct_calibrated_no_false_alarm_and_isolation(robot) -> None:
    r = robot("wrist3")
    det = DirectResidual(r)
    det.calibrate(noisy_log(r, 6))
    assert det.run(noisy_log(r, 7)).alarm is None
    res = det.run(faulty_log(r, 2))
    assert res.isolated_joint == 2 and res.alarm is not None and T_FAULT <= res.alarm.t < T_FAULT + 0.1
    assert res.h.shape == res.residual.shape == (len(res.t), 3)


# -------------------------------------------------------------------- bad inputs
def test_bad_inputs_raise_jtfdi_errors(robot) -> None:
    r = robot("wrist3")
    log = noisy_log(r, 5)
    cases = [
        (lambda: MomentumObserver(r, 0.0), "`K`"),
        (lambda: MomentumObserver(r, velocity="tacho"), "`velocity`"),  # type: ignore[arg-type]
        (lambda: MomentumObserver(r, rotor_model="none"), "`rotor_model`"),
        (lambda: MomentumObserver(r, model=robot("ur5").model), "structure"),
        (lambda: MomentumObserver(r, threshold=[1.0, 2.0]), "shape"),
        (lambda: MomentumObserver(r, threshold=-1.0), "> 0"),
        (lambda: MomentumObserver("wrist3"), "jtfdi.Robot"),  # type: ignore[arg-type]
        (lambda: MomentumObserver(r).run(log), "no thresholds"),
        (lambda: DirectResidual(r, -1.0), "`bandwidth`"),
        (lambda: DirectResidual(r, 5000.0).residual(log), "too high"),
        (lambda: DirectResidual(r).run(log), "no thresholds"),
        (lambda: DirectResidual(r, blanking=float("nan")), "`blanking`"),
        (lambda: scaled_model(r.model, -1.0), "> -1"),
        (lambda: scaled_model(r.model, float("inf")), "> -1"),
        (lambda: scaled_model("model", 0.1), "pinocchio.Model"),  # type: ignore[arg-type]
        (lambda: DirectResidual(r).calibrate(log, margin=0.0), "`margin`"),
    ]
    for make, match in cases:
        with pytest.raises(jtfdi.InputError, match=match):
            make()
    with pytest.raises(jtfdi.LogError, match="joints"):
        MomentumObserver(robot("ur5"), threshold=1.0).run(log)
    t = np.array(log.t)
    t[5:] += 1e-4
    irregular = dataclasses.replace(log, t=t)
    with pytest.raises(jtfdi.LogError, match="regularly sampled"):
        DirectResidual(r, threshold=1.0).run(irregular)
