"""Rotor-side friction in the plant and in simulated runs, and its identification from them.

References: the rotor-augmented model (each rotor its own body) driven by the motor
torque minus friction, and the friction law written out by hand.
"""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

import jtfdi
from jtfdi.detection.friction import FrictionModel, identify
from jtfdi.simulation.plant import AugmentedModel, Plant

#: Sensor noise on tau_J and measurement noise on the logged motor torque [N m].
SENSOR_STD = 0.02
CURRENT_STD = 0.05


def law(n: int) -> FrictionModel:
    """Gen3-like friction: Coulomb 1-2.5 N m, different per direction, offsets, viscous, Stribeck."""
    return FrictionModel(
        offset=np.linspace(-0.3, 0.3, n),
        coulomb_pos=np.linspace(2.0, 1.0, n),
        coulomb_neg=np.linspace(2.5, 1.2, n),
        viscous=np.linspace(2.0, 0.5, n),
        stribeck=np.linspace(0.5, 0.2, n),
        stribeck_velocity=0.1,
        smoothing_velocity=0.01,
    )


def test_plant_with_friction_against_the_augmented_model(robot) -> None:
    for name in ("wrist3", "gen3"):
        r = robot(name)
        fr = law(r.n)
        plant, aug = Plant(r, friction=fr), AugmentedModel(r)
        rng = np.random.default_rng(4)
        for _ in range(3):
            q, v, tau = r.random_q(rng), rng.normal(size=r.n), rng.normal(size=r.n) * 3
            driving = tau - fr.torque(v)
            qdd = aug.forward_dynamics(q, v, driving)
            np.testing.assert_allclose(plant.forward_dynamics(q, v, tau), qdd, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(
                plant.joint_torque(q, v, tau), aug.joint_torque(q, v, driving), atol=1e-9
            )
            np.testing.assert_allclose(plant.inverse_dynamics(q, v, qdd), tau, atol=1e-8)
            # Eq. (5) with friction.
            lhs = r.J * (r.T(q) @ qdd + r.Tdot(q, v) @ v)
            np.testing.assert_allclose(lhs, tau - fr.torque(v) - plant.joint_torque(q, v, tau), atol=1e-9)
        np.testing.assert_array_equal(plant.friction_torque(np.ones(r.n)), fr.torque(np.ones(r.n)))
        np.testing.assert_array_equal(Plant(r).friction_torque(np.ones((2, r.n))), np.zeros((2, r.n)))
        assert "friction" in repr(plant)


def test_bad_friction_objects(robot) -> None:
    wrist = robot("wrist3")
    with pytest.raises(jtfdi.InputError, match="`friction` must have"):
        Plant(wrist, friction=3.0)  # type: ignore[arg-type]
    with pytest.raises(jtfdi.InputError, match=r"`friction.torque` must map"):
        Plant(wrist, friction=FrictionModel.zeros(2))
    with pytest.raises(jtfdi.InputError, match="`friction` must have"):
        jtfdi.simulate(wrist, 0.01, friction="coulomb")  # type: ignore[arg-type]


def test_zero_friction_changes_no_bit_of_the_run(robot) -> None:
    panda = robot("panda")
    noise = jtfdi.Noise(torque_std=1e-3, motor_std=1e-3)
    a = jtfdi.simulate(panda, 0.2, noise=noise, seed=3)
    b = jtfdi.simulate(panda, 0.2, noise=noise, seed=3, friction=FrictionModel.zeros(panda.n))
    for name, x in a.signals().items():
        assert x.tobytes() == b.signals()[name].tobytes(), name
    assert "friction" not in a.metadata and a.extra == {}
    assert b.metadata["friction"]["type"] == "FrictionModel"


@cache
def run(seed: int, duration: float = 4.0) -> jtfdi.Log:
    gen3 = jtfdi.load("gen3")
    return jtfdi.simulate(
        gen3, duration, friction=law(gen3.n), noise=jtfdi.Noise(torque_std=SENSOR_STD), seed=seed, alpha=0.8
    )


def test_simulated_runs_obey_the_rotor_equation_with_friction(robot) -> None:
    gen3 = robot("gen3")
    log = run(0)
    fr = FrictionModel.from_dict(log.metadata["friction"])
    assert log.v_true is not None and log.q_true is not None and log.tau_J_true is not None
    np.testing.assert_array_equal(log.extra["friction_true"], fr.torque(log.v_true))
    assert np.abs(log.extra["friction_true"]).max() > 1.0  # the law matters in this run
    aug = AugmentedModel(gen3)
    for k in range(0, len(log), 500):
        q, v = log.q_true[k], log.v_true[k]
        driving = log.tau_m[k] - fr.torque(v)
        np.testing.assert_allclose(log.tau_J_true[k], aug.joint_torque(q, v, driving), atol=1e-8)


def recorded(log: jtfdi.Log, seed: int, *, with_qd: bool = True) -> jtfdi.Log:
    """What a Gen3-like robot logs: the measured motor torque (with current noise) and, if given, qd."""
    assert log.tau_m_noise is not None
    rng = np.random.default_rng(1000 + seed)
    tau_m = log.tau_m + log.tau_m_noise + CURRENT_STD * rng.standard_normal(log.tau_m.shape)
    return dataclasses.replace(log, tau_m=tau_m, qd=log.v_true if with_qd else None)


@pytest.mark.parametrize("inertia", [False, True])
def test_identify_recovers_the_plant_friction(robot, inertia: bool) -> None:
    """|estimate - truth| < 3 sigma for every fitted parameter on four seeds; RMS at the noise level."""
    gen3 = robot("gen3")
    fr = law(gen3.n)
    truth = np.column_stack([fr.parameters, gen3.J, fr.load, fr.scale])  # no load term, no scale
    noise_level = float(np.hypot(SENSOR_STD, CURRENT_STD))
    for seed in range(4):
        log = recorded(run(seed), seed)
        # The law's own terms only: with `terms="auto"` the scale G tau_J is kept, since the sensor's
        # noise is in both `tau_m - tau_J` and the regressor `tau_J` (errors in variables: a real
        # predictor of the residual, not a physical G).
        fit = identify(gen3, log, inertia=inertia, stribeck_velocity=0.1, terms=())
        assert fit.fitted[:, 4].all() == inertia
        z = (fit.estimate - truth)[fit.fitted] / fit.std[fit.fitted]
        assert np.abs(z).max() < 3, (seed, z)
        # A direction a joint never took is reported, not guessed silently.
        unseen = ~fit.fitted[:, 1]
        assert sum("level_neg fixed" in s for s in fit.notes) == unseen.sum()
        assert np.all(fit.fit.rms_after / noise_level < 1.1) and np.all(fit.fit.rms_after / noise_level > 0.9)
        assert np.all(fit.fit.rms_before > 10 * noise_level)
        if inertia:
            np.testing.assert_array_less(np.abs(fit.J - gen3.J), 3 * fit.std[:, 4])


def test_identify_without_measured_velocity(robot) -> None:
    gen3 = robot("gen3")
    fr = law(gen3.n)
    fit = identify(gen3, recorded(run(1), 1, with_qd=False), stribeck_velocity=0.1)
    assert fit.settings["velocity_source"][0].startswith("Savitzky-Golay")
    z = (fit.estimate[:, :4] - fr.parameters)[fit.fitted[:, :4]] / fit.std[:, :4][fit.fitted[:, :4]]
    assert np.abs(z).max() < 3
