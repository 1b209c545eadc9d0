"""Simulated runs: eq. (5) on the data, the velocity bound, noise, seeding, sampling and bad inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

import jtfdi
from jtfdi.simulation.noise import uniform_ball
from jtfdi.simulation.plant import AugmentedModel
from jtfdi.simulation.simulate import sample_count


def five_point(p: np.ndarray, dt: float) -> np.ndarray:
    """Fourth-order central difference of the rows of p (drops two samples at each end)."""
    return (p[:-4] - 8 * p[1:-3] + 8 * p[3:-1] - p[4:]) / (12 * dt)


def test_rotor_equation_holds_on_simulated_samples(robot, arm_name: str) -> None:
    """J (T qdd + Td qd) = tau_m + f - tau_J at every sample, qdd from the augmented reference."""
    r = robot(arm_name)
    log = jtfdi.simulate(r, 0.05, faults=[jtfdi.StepFault(r.n - 1, 0.3, 0.02)])
    assert log.q_true is not None and log.v_true is not None and log.f is not None
    aug = AugmentedModel(r)
    for k in range(0, len(log), 10):
        q, v = log.q_true[k], log.v_true[k]
        tau = log.tau_m[k] + log.f[k]
        qdd = aug.forward_dynamics(q, v, tau)
        lhs = r.J * (r.T(q) @ qdd + r.Tdot(q, v) @ v)
        np.testing.assert_allclose(lhs, tau - log.tau_J[k], rtol=0, atol=1e-9 * (1 + np.abs(tau).max()))


@pytest.mark.parametrize("name", ["wrist3", "panda", "kinova", "so100", "z1"])
def test_rotor_equation_by_finite_differences_along_trajectory(robot, name: str) -> None:
    """Five-point differences of p = T(q) qd along a run with a constant torque match (tau_m - tau_J)/J."""
    r = robot(name)
    rng = np.random.default_rng(3)
    tau_c = rng.normal(size=r.n) * r.J * 20  # constant: no zero-order-hold jumps
    dt = 1e-3
    log = jtfdi.simulate(r, 0.2, dt=dt, controller=lambda t, q, v: tau_c, v0=0.3 * rng.normal(size=r.n))
    assert log.q_true is not None and log.v_true is not None
    p = np.stack([r.T(q) @ v for q, v in zip(log.q_true, log.v_true, strict=True)])
    dp = five_point(p, dt)
    rhs = (log.tau_m - log.tau_J)[2:-2] / r.J
    err = np.abs(dp - rhs).max() / np.abs(rhs).max()
    assert err < 1e-7, err


def test_default_controller_keeps_velocity_bound(robot, arm_name: str) -> None:
    r = robot(arm_name)
    for alpha in (0.1, 0.03):
        log = jtfdi.simulate(r, 2.0, dt=2e-3, alpha=alpha, seed=4)
        assert log.v_true is not None and log.q_true is not None
        speed = np.linalg.norm(log.v_true, axis=1)
        assert speed.max() <= alpha
        assert speed.max() > 0.3 * alpha  # it does move
        lo, hi = r.limits.lower, r.limits.upper
        assert np.all(log.q_true >= lo) and np.all(log.q_true <= hi)


def test_default_controller_tracks_with_noise_and_a_given_start(robot) -> None:
    panda = robot("panda")
    q0 = panda.neutral() + 0.3
    noise = jtfdi.Noise(torque_bound=1e-2, motor_bound=1e-2, encoder_counts=2**16)
    log = jtfdi.simulate(panda, 1.0, q0=q0, noise=noise, seed=2)
    assert log.q_true is not None and log.v_true is not None
    np.testing.assert_array_equal(log.q_true[0], q0)
    assert np.linalg.norm(log.v_true, axis=1).max() <= 0.1


def test_same_seed_same_log_other_seed_other_noise(robot) -> None:
    wrist = robot("wrist3")
    noise = jtfdi.Noise(torque_bound=1e-4, torque_std=1e-5, encoder_counts=4096, motor_bound=1e-4)
    a = jtfdi.simulate(wrist, 0.2, noise=noise, seed=7)
    b = jtfdi.simulate(wrist, 0.2, noise=noise, seed=7)
    c = jtfdi.simulate(wrist, 0.2, noise=noise, seed=8)
    for name, x in a.signals().items():
        np.testing.assert_array_equal(x, b.signals()[name])
    assert not np.array_equal(a.tau_J, c.tau_J)
    assert a.metadata == b.metadata
    # A user controller is described without memory addresses: equal runs, equal metadata.
    x = jtfdi.simulate(wrist, 0.01, controller=lambda t, q, v: np.zeros(3))
    y = jtfdi.simulate(wrist, 0.01, controller=lambda t, q, v: np.zeros(3))
    assert x.metadata == y.metadata and "0x" not in x.metadata["controller"]


def test_bounded_noise_stays_in_the_ball_and_fills_it(robot) -> None:
    panda = robot("panda")
    c_n = 1e-3
    noise = jtfdi.Noise(torque_bound=c_n, motor_bound=2e-3)
    log = jtfdi.simulate(panda, 1.0, noise=noise, seed=1)
    assert log.tau_J_true is not None and log.f_sensor is not None and log.tau_m_noise is not None
    n = np.linalg.norm(log.tau_J - log.tau_J_true - log.f_sensor, axis=1)
    assert n.max() <= c_n
    assert n.max() > 0.95 * c_n
    # Uniform in the 7-ball: P(||x|| <= r c_n) = r^7; the median norm is 2^(-1/7) c_n.
    assert np.median(n) == pytest.approx(2 ** (-1 / 7) * c_n, rel=0.02)
    m = np.linalg.norm(log.tau_m_noise, axis=1)
    assert m.max() <= 2e-3 and m.max() > 0.95 * 2e-3
    # The motor noise reaches the joints: tau_J_true obeys eq. (5) with it, not without.
    assert log.q_true is not None and log.v_true is not None and log.f is not None
    aug = AugmentedModel(panda)
    k = 123
    q, v = log.q_true[k], log.v_true[k]
    tau = log.tau_m[k] + log.f[k] + log.tau_m_noise[k]
    np.testing.assert_allclose(
        tau - log.tau_J_true[k],
        panda.J * (panda.T(q) @ aug.forward_dynamics(q, v, tau) + panda.Tdot(q, v) @ v),
        atol=1e-10,
    )


@pytest.mark.parametrize("n", [1, 3, 7])
def test_uniform_ball_statistics(n: int) -> None:
    x = uniform_ball(np.random.default_rng(0), 20000, n, 2.0)
    r = np.linalg.norm(x, axis=1)
    assert r.max() <= 2.0
    # P(||x|| <= s) = (s / 2)^n; mean direction zero; each quantile within sampling error.
    for p in (0.1, 0.5, 0.9):
        assert np.quantile(r, p) == pytest.approx(2.0 * p ** (1 / n), rel=0.03)
    assert np.abs(x.mean(axis=0)).max() < 0.05


def test_encoder_quantisation(robot) -> None:
    wrist = robot("wrist3")
    counts = (1000, 2000, 4096)
    log = jtfdi.simulate(wrist, 0.5, noise=jtfdi.Noise(encoder_counts=counts))
    assert log.q_true is not None
    step = 2 * math.pi / np.array(counts)
    assert np.all(np.abs(log.q - log.q_true) <= step / 2 * (1 + 1e-12))
    np.testing.assert_allclose(log.q / step, np.round(log.q / step), atol=1e-9)
    with pytest.raises(jtfdi.InputError, match=r"`encoder_counts` must have 3 entries, got 2"):
        jtfdi.simulate(wrist, 0.01, noise=jtfdi.Noise(encoder_counts=(10, 20)))


def test_armature_model_breaks_eq5_exact_does_not(robot) -> None:
    """On armature-plant data the paper's eq. (5) sees a 'fault' that is modelling error.

    Constant torque (no zero-order-hold jumps), five-point differences of p = T(q) qd.
    """
    wrist = robot("wrist3")
    tau_c = np.array([0.02, -0.01, 0.015])
    residual = {}
    for model in ("exact", "armature"):
        log = jtfdi.simulate(
            wrist, 0.5, rotor_model=model, controller=lambda t, q, v: tau_c, v0=[0.3, -0.2, 0.1]
        )
        assert log.q_true is not None and log.v_true is not None
        p = np.stack([wrist.T(q) @ v for q, v in zip(log.q_true, log.v_true, strict=True)])
        dp = five_point(p, log.dt)
        rhs = (log.tau_m - log.tau_J)[2:-2] / wrist.J
        residual[model] = np.abs(dp - rhs).max() / np.abs(rhs).max()
    assert residual["exact"] < 1e-7
    assert residual["armature"] > 1e-2


def test_sampling_and_duration_rule(robot) -> None:
    assert sample_count(10.0, 1e-3) == 10000
    assert sample_count(0.3, 0.1) == 3
    log = jtfdi.simulate(robot("wrist3"), 0.3, dt=0.1)
    np.testing.assert_array_equal(log.t, np.arange(3) * 0.1)
    log = jtfdi.simulate(robot("wrist3"), 0.01, dt=1e-3, substeps=4)
    assert len(log) == 10 and log.dt == 1e-3 and log.metadata["substeps"] == 4


def test_substeps_converge(robot) -> None:
    """RK4 at 1 ms is converged: 4 substeps change the state by less than 1e-12 rad."""
    panda = robot("panda")
    a = jtfdi.simulate(panda, 0.5)
    b = jtfdi.simulate(panda, 0.5, substeps=4)
    assert a.q_true is not None and b.q_true is not None
    assert np.abs(a.q_true - b.q_true).max() < 1e-12


def test_continuous_joints_integrate_as_angles(robot) -> None:
    kinova = robot("kinova")
    log = jtfdi.simulate(
        kinova, 0.2, controller=lambda t, q, v: np.zeros(6), v0=np.full(6, 0.5), gravity=False
    )
    assert log.q_true is not None
    assert np.all(np.isfinite(log.q_true))


def test_divergence_stops_with_an_error_not_nans(robot) -> None:
    wrist = robot("wrist3")
    plant = jtfdi.simulation.Plant(wrist)
    ref = jtfdi.simulation.SineReference.random(wrist)
    stiff = jtfdi.simulation.ComputedTorque(plant, ref, kp=1e9, kd=1e6)
    with pytest.raises(
        jtfdi.exceptions.SimulationError,
        match=r"simulation diverged at t = .* s \(sample \d+ of 1000\).*unstable",
    ):
        jtfdi.simulate(wrist, 1.0, controller=stiff, q0=ref.q0 + 0.01)
    with pytest.raises(jtfdi.exceptions.SimulationError, match=r"exceeds max_speed = 5.0 rad/s"):
        jtfdi.simulate(wrist, 1.0, controller=lambda t, q, v: 1.0 * v, max_speed=5.0, v0=np.full(3, 0.1))


BAD = [
    ({"dt": 0.0}, r"`dt` must be finite and > 0, got 0.0"),
    ({"dt": -1e-3}, r"`dt` must be finite and > 0"),
    ({"dt": math.nan}, r"`dt` must be finite and > 0, got nan"),
    ({"duration": math.inf}, r"`duration` must be finite and > 0, got inf"),
    ({"duration": 0.0105}, r"`duration` = 0.0105 s is not a whole number of samples of `dt` = 0.001 s"),
    ({"duration": 1e-4}, r"not a whole number of samples"),
    ({"duration": "1"}, r"`duration` must be a number"),
    ({"q0": np.zeros(4)}, r"`q0` must have shape \(3,\), got \(4,\)"),
    ({"q0": [0.0, math.nan, 0.0]}, r"`q0` must be finite"),
    ({"v0": [0.0, math.inf, 0.0]}, r"`v0` must be finite"),
    ({"q0": [0.0, 0.0, 10.0]}, r"`q0` is outside the joint limits at joint3"),
    ({"rotor_model": "rigid"}, r"`rotor_model` must be one of exact, armature; got 'rigid'"),
    ({"substeps": 0}, r"`substeps` must be an int >= 1, got 0"),
    ({"seed": -1}, r"`seed` must be an int >= 0"),
    ({"alpha": 0.0}, r"`alpha` must be finite and > 0"),
    ({"max_speed": -1.0}, r"`max_speed` must be a number > 0"),
    ({"noise": {"torque_bound": 1e-3}}, r"`noise` must be a jtfdi.Noise, got dict"),
    ({"controller": 3.0}, r"`controller` must be callable"),
    (
        {"controller": lambda t, q, v: np.zeros(2)},
        r"`controller\(t, q, v\)` must have shape \(3,\), got \(2,\) \(at t = 0.0 s\)",
    ),
    ({"controller": lambda t, q, v: np.full(3, math.nan)}, r"`controller\(t, q, v\)` must be finite"),
    ({"faults": [jtfdi.StepFault(5, 1.0)]}, r"joint index 5 out of range 0..2"),
]


@pytest.mark.parametrize(("kwargs", "match"), BAD)
def test_simulate_rejects_bad_inputs(robot, kwargs: dict, match: str) -> None:
    args = {"duration": 0.01, **kwargs}
    with pytest.raises(jtfdi.InputError, match=match):
        jtfdi.simulate(robot("wrist3"), **args)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"torque_bound": -1.0}, r"`torque_bound` must be finite and >= 0"),
        ({"torque_std": math.nan}, r"`torque_std` must be finite and >= 0"),
        ({"motor_bound": "x"}, r"`motor_bound` must be a number"),
        ({"encoder_counts": 0}, r"`encoder_counts` must be a positive integer"),
        ({"encoder_counts": 100.5}, r"`encoder_counts` must be a positive integer"),
    ],
)
def test_noise_rejects_bad_settings(kwargs: dict, match: str) -> None:
    with pytest.raises(jtfdi.InputError, match=match):
        jtfdi.Noise(**kwargs)
