"""The exact plant against the rotor-augmented model, closed forms, finite differences and energy."""

from __future__ import annotations

import warnings
from functools import cache

import numpy as np
import pinocchio as pin
import pytest

import jtfdi
from jtfdi.simulation.plant import AugmentedModel, Plant

#: Gear ratios mixed in sign and size, N = 1 included.
RATIOS = (1.0, -50.0, 100.0, -1.0, 7.0, -160.0, 1.0)


@cache
def geared(base: jtfdi.Robot) -> jtfdi.Robot:
    """`base`'s chain with its rotor inertias and the mixed gear ratios of RATIOS."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", jtfdi.ModelWarning)
        return jtfdi.from_urdf(
            base.urdf_path,
            tip=base.tip,
            base=base.base,
            rotor_inertia=base.rotor_inertia,
            gear_ratio=list(RATIOS[: base.n]),
        )


def full(M: np.ndarray) -> np.ndarray:
    return np.triu(M) + np.triu(M, 1).T


def link_mass_matrix(r: jtfdi.Robot, q: np.ndarray) -> np.ndarray:
    """M_links of the URDF model alone (no rotor terms)."""
    return full(pin.crba(r.model, r.model.createData(), r.configuration(q)))


def states(r: jtfdi.Robot, seed: int, count: int = 3):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield r.random_q(rng), rng.normal(size=r.n), rng.normal(size=r.n) * 5.0


def spin_rates(aug: AugmentedModel, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotor spin rates read from Pinocchio's body velocities of the augmented model."""
    data = aug.model.createData()
    pin.forwardKinematics(aug.model, data, aug.configuration(q), aug.G @ v)
    out = []
    for k in range(aug.robot.n):
        jid = 2 * k + 1
        J = pin.computeJointJacobian(aug.model, data, aug.configuration(q), jid)
        axis = J[3:6, aug.rotor_v[k]]  # the rotor's own axis (LOCAL frame)
        out.append(float(data.v[jid].angular @ axis))
    return np.array(out)


def test_augmented_model_rotor_spin_is_errata_formula(robot, arm_name: str) -> None:
    """The reference itself: rotor i spins at N_i qd_i + sum_{j<i} (z_i . z_j) qd_j (ERRATA 1)."""
    r = geared(robot(arm_name))
    aug = AugmentedModel(r)
    for q, v, _ in states(r, 1, 2):
        Z = r.axes(q)
        expected = r.gear_ratio * v + np.array(
            [sum(Z[:, i] @ Z[:, j] * v[j] for j in range(i)) for i in range(r.n)]
        )
        np.testing.assert_allclose(spin_rates(aug, q, v), expected, atol=1e-12 * (1 + np.abs(expected).max()))


def test_exact_plant_matches_augmented_model(robot, arm_name: str) -> None:
    """M, bias, qdd and tau_J of the fast plant equal the rotor-augmented reference (1e-10)."""
    r = geared(robot(arm_name))
    plant, aug = Plant(r), AugmentedModel(r)
    for q, v, tau in states(r, 2):
        M = plant.mass_matrix(q)
        np.testing.assert_allclose(M, aug.mass_matrix(q), rtol=0, atol=1e-10 * np.abs(M).max())
        b = plant.bias(q, v)
        np.testing.assert_allclose(b, aug.bias(q, v), rtol=0, atol=1e-10 * (1 + np.abs(b).max()))
        qdd = plant.forward_dynamics(q, v, tau)
        np.testing.assert_allclose(qdd, aug.forward_dynamics(q, v, tau), rtol=1e-10, atol=1e-10)
        # tau_J by eq. (6) against the link rows of the augmented inverse dynamics.
        tau_J = plant.joint_torque(q, v, tau)
        tau_aug = aug.inverse_dynamics(q, v, aug.forward_dynamics(q, v, tau))
        np.testing.assert_allclose(tau_J, tau_aug[aug.joint_v], rtol=0, atol=1e-10 * (1 + np.abs(tau).max()))
        # Rotor rows: N times the rotor torque is J d/dt(T qd) = J (T qdd + Td qd), eq. (5).
        T, Td = r.T(q), r.Tdot(q, v)
        np.testing.assert_allclose(
            r.gear_ratio * tau_aug[aug.rotor_v], r.J * (T @ qdd + Td @ v), rtol=1e-9, atol=1e-12
        )
        # and the joint-side torques add up: tau = tau_J + N tau_rotor.
        np.testing.assert_allclose(aug.G.T @ tau_aug, tau, atol=1e-10 * (1 + np.abs(tau).max()))


def test_exact_mass_matrix_is_links_plus_TtJT(robot, arm_name: str) -> None:
    r = geared(robot(arm_name))
    plant = Plant(r)
    for q, _, _ in states(r, 3):
        T = r.T(q)
        expected = link_mass_matrix(r, q) + T.T @ np.diag(r.J) @ T
        np.testing.assert_allclose(
            plant.mass_matrix(q), expected, rtol=0, atol=1e-10 * np.abs(expected).max()
        )


@pytest.mark.parametrize("name", ["wrist3", "panda", "kinova"])
def test_coriolis_from_the_lagrangian_by_finite_differences(robot, name: str) -> None:
    """C qd = Mdot qd - d/dq (1/2 qd^T M qd) with M = M_links + T^T J T, central differences."""
    r = geared(robot(name))
    plant = Plant(r)
    eps = 1e-6
    for q, v, _ in states(r, 4, 2):

        def M(x: np.ndarray) -> np.ndarray:
            T = r.T(x)
            return link_mass_matrix(r, x) + T.T @ np.diag(r.J) @ T

        Mdot = (M(q + eps * v) - M(q - eps * v)) / (2 * eps)
        dK = np.array([(v @ M(q + eps * e) @ v - v @ M(q - eps * e) @ v) / (4 * eps) for e in np.eye(r.n)])
        expected = Mdot @ v - dK
        Cv = plant.bias(q, v) - plant.bias(q, np.zeros(r.n))
        np.testing.assert_allclose(Cv, expected, rtol=0, atol=1e-6 * (1 + np.abs(expected).max()))


@pytest.mark.parametrize("name", ["wrist3", "panda"])
def test_printed_eq6_is_wrong_corrected_eq6_is_right(robot, name: str) -> None:
    """Printed (6): tau_m + f + J T M^-1 (tau - C qd - g); ERRATA: tau - J (T qdd + Td qd)."""
    r = geared(robot(name))
    plant, aug = Plant(r), AugmentedModel(r)
    for q, v, tau in states(r, 9, 2):
        truth = aug.joint_torque(q, v, tau)
        qdd = aug.forward_dynamics(q, v, tau)
        T, Td = r.T(q), r.Tdot(q, v)
        printed = tau + r.J * (T @ qdd)
        corrected = tau - r.J * (T @ qdd + Td @ v)
        np.testing.assert_allclose(corrected, truth, rtol=0, atol=1e-10 * (1 + np.abs(tau).max()))
        np.testing.assert_allclose(
            plant.joint_torque(q, v, tau), truth, rtol=0, atol=1e-10 * (1 + np.abs(tau).max())
        )
        assert np.abs(printed - truth).max() > 1e-3 * np.abs(r.J * (T @ qdd)).max()


def test_armature_plant_drops_the_coupling(wrist: jtfdi.Robot) -> None:
    plant = Plant(wrist, "armature")
    q = np.array([0.3, 0.7, -0.2])
    T = wrist.T(q)
    M_links = link_mass_matrix(wrist, q)
    np.testing.assert_allclose(plant.mass_matrix(q), M_links + np.diag(wrist.J), atol=1e-14)
    exact = M_links + T.T @ np.diag(wrist.J) @ T
    diff = plant.mass_matrix(q) - exact
    # The coupling J_3 cos(q2) sits off the diagonal (entry (3, 1)) and adds to M_11.
    assert abs(diff[2, 0]) == pytest.approx(1e-3 * np.cos(0.7), rel=1e-9)
    assert abs(diff[0, 0]) == pytest.approx(1e-3 * np.cos(0.7) ** 2, rel=1e-9)
    # Its sensed torque is tau - J qdd; with the paper's T it breaks eq. (5).
    v, tau = np.array([0.1, -0.2, 0.05]), np.array([0.01, -0.02, 0.03])
    qdd = plant.forward_dynamics(q, v, tau)
    tau_J = plant.joint_torque(q, v, tau)
    np.testing.assert_allclose(tau - tau_J, wrist.J * qdd, atol=1e-15)
    residual = wrist.J * (T @ qdd + wrist.Tdot(q, v) @ v) - (tau - tau_J)
    assert np.abs(residual).max() > 1e-5


def test_wrist_rotor_torque_closed_form(wrist: jtfdi.Robot) -> None:
    """Wrist, N = 1: J d/dt(T qd)_3 = J (qdd3 + cos q2 qdd1 - sin q2 qd2 qd1), by hand."""
    plant = Plant(wrist)
    q, v, tau = np.array([0.2, 0.9, -0.4]), np.array([0.3, -0.5, 0.2]), np.array([0.05, -0.1, 0.02])
    qdd = plant.forward_dynamics(q, v, tau)
    expected = 1e-3 * np.array([qdd[0], qdd[1], qdd[2] + np.cos(q[1]) * qdd[0] - np.sin(q[1]) * v[1] * v[0]])
    np.testing.assert_allclose(tau - plant.joint_torque(q, v, tau), expected, rtol=1e-12, atol=1e-16)


def link_plus_rotor_energy(r: jtfdi.Robot, q: np.ndarray, v: np.ndarray) -> float:
    """Kinetic energy by an independent route: Pinocchio's link energy plus 1/2 sum J (T v)^2."""
    model = r.model
    ke_links = pin.computeKineticEnergy(model, model.createData(), r.configuration(q), v)
    return float(ke_links + 0.5 * np.sum(r.J * (r.T(q) @ v) ** 2))


def test_kinetic_energy_conserved_without_gravity_and_torque(robot, arm_name: str) -> None:
    r = geared(robot(arm_name))
    rng = np.random.default_rng(5)
    v0 = rng.normal(size=r.n)
    v0 *= 1.0 / np.linalg.norm(v0)
    log = jtfdi.simulate(
        r, 1.0, controller=lambda t, q, v: np.zeros(r.n), gravity=False, q0=r.neutral(), v0=v0
    )
    assert log.q_true is not None and log.v_true is not None
    E0 = link_plus_rotor_energy(r, log.q_true[0], log.v_true[0])
    E1 = link_plus_rotor_energy(r, log.q_true[-1], log.v_true[-1])
    assert abs(E1 / E0 - 1) < 1e-8
    assert Plant(r).kinetic_energy(log.q_true[0], log.v_true[0]) == pytest.approx(E0, rel=1e-12)


@pytest.mark.parametrize("name", ["wrist3", "panda", "ur5", "kinova"])
def test_power_balance_with_torque(robot, name: str) -> None:
    """With gravity and the default controller: E(T) - E(0) = sum_k (tau_m + f)_k . (q_k+1 - q_k).

    The torque is held over each sample, so its work over a sample is exactly
    tau_k . (q_k+1 - q_k); the energy is links (Pinocchio) plus rotors (1/2 J (T v)^2).
    """
    r = geared(robot(name))
    log = jtfdi.simulate(r, 0.5, faults=[jtfdi.StepFault(1, 0.5, 0.2)])
    assert log.q_true is not None and log.v_true is not None and log.f is not None
    model, data = r.model, r.model.createData()

    def energy(k: int) -> float:
        q = log.q_true[k]
        pe = pin.computePotentialEnergy(model, data, r.configuration(q))
        return link_plus_rotor_energy(r, q, log.v_true[k]) + float(pe)

    work = np.sum((log.tau_m + log.f)[:-1] * np.diff(log.q_true, axis=0))
    change = energy(len(log) - 1) - energy(0)
    scale = np.sum(np.abs((log.tau_m + log.f)[:-1] * np.diff(log.q_true, axis=0)))
    assert abs(change - work) < 1e-8 * scale


@pytest.mark.parametrize("name", ["wrist3", "kinova", "talos_left_arm"])
def test_batched_rotor_torques_match_robot_T_and_Tdot(robot, name: str) -> None:
    r = geared(robot(name))
    rng = np.random.default_rng(8)
    Q = np.stack([r.random_q(rng) for _ in range(10)])
    V, A = rng.normal(size=(10, r.n)), rng.normal(size=(10, r.n))
    expected = np.stack([r.J * (r.T(q) @ a + r.Tdot(q, v) @ v) for q, v, a in zip(Q, V, A, strict=True)])
    for block in (3, 4096):
        np.testing.assert_allclose(
            Plant(r).rotor_torques(Q, V, A, block=block), expected, rtol=1e-12, atol=1e-15
        )
    np.testing.assert_array_equal(Plant(r, "armature").rotor_torques(Q, V, A), r.J * A)


def test_gravity_switch(wrist: jtfdi.Robot) -> None:
    q = np.array([0.1, 0.4, 0.2])
    assert np.abs(Plant(wrist).bias(q, np.zeros(3))).max() > 0.01
    np.testing.assert_array_equal(Plant(wrist, gravity=False).bias(q, np.zeros(3)), 0.0)
    assert Plant(wrist, gravity=False).potential_energy(q) == 0.0


def test_inverse_dynamics_inverts_forward(robot, wrist: jtfdi.Robot) -> None:
    plant = Plant(robot("panda"))
    for q, v, tau in states(robot("panda"), 7, 2):
        np.testing.assert_allclose(
            plant.inverse_dynamics(q, v, plant.forward_dynamics(q, v, tau)), tau, atol=1e-10
        )


BAD = [
    ("forward_dynamics", (np.zeros(2), np.zeros(3), np.zeros(3)), r"`q` must have shape \(3,\), got \(2,\)"),
    ("forward_dynamics", (np.zeros(3), [0, np.nan, 0], np.zeros(3)), r"`v` must be finite"),
    ("forward_dynamics", (np.zeros(3), np.zeros(3), [0, 0, np.inf]), r"`tau` must be finite"),
    ("joint_torque", (np.zeros(3), np.zeros(3), np.zeros((3, 1))), r"`tau` must have shape \(3,\)"),
    ("inverse_dynamics", (np.zeros(3), np.zeros(3), np.zeros(4)), r"`qdd` must have shape \(3,\)"),
    ("mass_matrix", (np.array([0.0, np.nan, 0.0]),), r"`q` must be finite"),
]


@pytest.mark.parametrize(("method", "args", "match"), BAD)
def test_plant_rejects_bad_inputs(wrist: jtfdi.Robot, method: str, args: tuple, match: str) -> None:
    with pytest.raises(jtfdi.InputError, match=match):
        getattr(Plant(wrist), method)(*args)


def test_plant_rejects_bad_construction(wrist: jtfdi.Robot) -> None:
    with pytest.raises(jtfdi.InputError, match=r"`rotor_model` must be one of exact, armature; got 'rigid'"):
        Plant(wrist, "rigid")  # type: ignore[arg-type]
    with pytest.raises(jtfdi.InputError, match=r"`robot` must be a jtfdi.Robot"):
        Plant("wrist3")  # type: ignore[arg-type]
