"""Simulated contacts: J_c^T F by finite differences, the sensed torque against the rotor-augmented model."""

from __future__ import annotations

import math
import warnings
from functools import cache

import numpy as np
import pinocchio as pin
import pytest

import jtfdi
from jtfdi.io.log import logs_equal
from jtfdi.simulation.contacts import link_joint

#: Gear ratios mixed in sign and size (as in test_plant), so the rotor coupling is strong.
RATIOS = (1.0, -50.0, 100.0, -1.0, 7.0, -160.0, 1.0)
PUSH = (12.0, -7.0, 4.0, 0.3, -0.2, 0.5)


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


def point_pose(r: jtfdi.Robot, link: str, point: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World position of a point of `link` and the link's rotation, by forward kinematics."""
    model = r.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, r.configuration(q))
    oMf = data.oMf[model.getFrameId(link, pin.FrameType.BODY)]
    return oMf.act(point), oMf.rotation.copy()


def virtual_work_torque(r: jtfdi.Robot, link: str, point: np.ndarray, q: np.ndarray, w: np.ndarray):
    """tau_i = f . dp/dq_i + m . omega_i, the Jacobian by central differences of forward kinematics."""
    eps = 1e-6
    out = np.zeros(r.n)
    for i in range(r.n):
        dq = np.zeros(r.n)
        dq[i] = eps
        p1, R1 = point_pose(r, link, point, q + dq)
        p0, R0 = point_pose(r, link, point, q - dq)
        dR = (R1 - R0) / (2 * eps)
        _, R = point_pose(r, link, point, q)
        W = dR @ R.T  # skew(omega_i)
        omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
        out[i] = w[:3] @ ((p1 - p0) / (2 * eps)) + w[3:] @ omega
    return out


@pytest.mark.parametrize(
    ("name", "link"), [("panda", "panda_link5"), ("panda", "panda_hand"), ("ur5", "forearm_link")]
)
def test_tau_ext_true_is_virtual_work_of_the_wrench(name: str, link: str) -> None:
    r = geared(name)
    point = np.array([0.03, -0.05, 0.08])
    c = jtfdi.ExternalForce(link, PUSH, t0=0.01, t1=0.05, point=point)
    log = jtfdi.simulate(r, 0.06, 1e-3, contacts=[c], seed=2)
    assert log.tau_ext_true is not None
    on = (log.t >= 0.01 - 1e-12) & (log.t < 0.05 - 1e-12)
    np.testing.assert_array_equal(log.tau_ext_true[~on], 0.0)
    for k in (10, 30, 49):
        expected = virtual_work_torque(r, link, point, log.q_true[k], np.array(PUSH))
        np.testing.assert_allclose(log.tau_ext_true[k], expected, rtol=0, atol=1e-7 * np.abs(expected).max())
    # Joints after the one that moves the link feel nothing.
    j = link_joint(r, link)
    np.testing.assert_array_equal(log.tau_ext_true[:, j + 1 :], 0.0)
    assert np.all(np.abs(log.tau_ext_true[on, j]) > 0)


def augmented_joint_torque(r: jtfdi.Robot, contact: jtfdi.ExternalForce, q, v, tau, w) -> np.ndarray:
    """Link-side joint torques of the rotor-augmented model under `tau` and the world wrench `w`.

    Independent of the plant: the reduced dynamics G^T M_aug G qdd = tau - G^T b_aug(fext), solved
    densely, then the joint rows of the augmented model's RNEA with the same fext.
    """
    aug = jtfdi.simulation.AugmentedModel(r)
    m, d = aug.model, aug.model.createData()
    src, sd = r.model, r.model.createData()
    pin.framesForwardKinematics(src, sd, r.configuration(q))
    frame = src.frames[src.getFrameId(contact.link, pin.FrameType.BODY)]
    jid = frame.parentJoint
    p = sd.oMi[jid].act(frame.placement.act(np.array(contact.point)))
    FO = pin.Force(w[:3], w[3:] + np.cross(p, w[:3]))
    fext = pin.StdVec_Force()
    for _ in range(m.njoints):
        fext.append(pin.Force.Zero())
    fext[2 * jid] = sd.oMi[jid].actInv(FO)  # augmented joint ids: rotor 2i-1, joint 2i
    cfg, G = aug.configuration(q), aug.G
    b = G.T @ pin.rnea(m, d, cfg, G @ v, np.zeros(m.nv), fext)
    qdd = np.linalg.solve(aug.mass_matrix(q), tau - b)
    return pin.rnea(m, d, cfg, G @ v, G @ qdd, fext)[aug.joint_v]


@pytest.mark.parametrize(
    ("name", "link"), [("panda", "panda_link4"), ("ur5", "wrist_2_link"), ("wrist3", None)]
)
def test_sensed_torque_with_contact_matches_augmented_model(name: str, link: str | None) -> None:
    """Corrected eq. (6) with the contact: tau_J_true equals the augmented model's joint torques."""
    r = geared(name)
    link = link or [f.name for f in r.model.frames if f.type == pin.FrameType.BODY][-1]
    c = jtfdi.ExternalForce(link, PUSH, t0=0.0, point=(0.02, 0.01, -0.03))
    faults = [jtfdi.StepFault(0, 0.4, 0.0)]
    log = jtfdi.simulate(r, 0.05, 1e-3, contacts=[c], faults=faults, seed=4)
    assert log.f is not None and log.tau_J_true is not None
    for k in (0, 20, 49):
        tau = log.tau_m[k] + log.f[k]
        expected = augmented_joint_torque(r, c, log.q_true[k], log.v_true[k], tau, np.array(PUSH))
        scale = 1 + np.abs(expected).max()
        np.testing.assert_allclose(log.tau_J_true[k], expected, rtol=0, atol=1e-10 * scale)


def test_without_contacts_the_run_is_unchanged(robot) -> None:
    r = robot("panda")
    a = jtfdi.simulate(r, 0.05, 1e-3, seed=3)
    b = jtfdi.simulate(r, 0.05, 1e-3, seed=3, contacts=[])
    assert logs_equal(a, b)
    assert b.tau_ext_true is None and "contacts" not in b.metadata
    zero = jtfdi.simulate(r, 0.05, 1e-3, seed=3, contacts=[jtfdi.ExternalForce("panda_link3", [0.0] * 6)])
    np.testing.assert_allclose(zero.q_true, a.q_true, rtol=0, atol=1e-14)
    np.testing.assert_allclose(zero.tau_J, a.tau_J, rtol=0, atol=1e-10)
    assert zero.tau_ext_true is not None and not zero.tau_ext_true.any()


def test_callable_wrench_is_sampled_and_held(robot) -> None:
    r = robot("panda")
    c = jtfdi.ExternalForce("panda_link6", lambda t: [0.0, 0.0, -20.0 * t, 0.0, 0.0, 0.0], 0.01, 0.03)
    two = [c, jtfdi.ExternalForce("panda_link6", [0.0, 0.0, 1.0, 0.0, 0.0, 0.0], 0.02)]
    log = jtfdi.simulate(r, 0.04, 1e-3, contacts=two)
    assert log.tau_ext_true is not None
    assert log.metadata["contacts"][0]["wrench"] == "callable"
    assert log.metadata["contacts"][1]["t1"] == "inf"
    k = 15  # only the ramp acts: tau_ext scales with its value at t_k
    lone = jtfdi.ExternalForce("panda_link6", [0.0, 0.0, -20.0 * log.t[k], 0.0, 0.0, 0.0])
    expected = virtual_work_torque(r, "panda_link6", np.zeros(3), log.q_true[k], np.array(lone.wrench))
    np.testing.assert_allclose(log.tau_ext_true[k], expected, atol=1e-7)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"link": "nowhere", "wrench": PUSH}, "not in the model"),
        ({"link": "panda_link0", "wrench": PUSH}, "fixed to the base"),
        ({"link": "panda_link2", "wrench": (1.0, 2.0)}, r"`wrench` must have shape \(6,\)"),
        ({"link": "panda_link2", "wrench": (*PUSH[:5], math.nan)}, "`wrench` must be finite"),
        ({"link": "panda_link2", "wrench": PUSH, "point": (0.0, 1.0)}, r"`point` must have shape \(3,\)"),
        ({"link": "panda_link2", "wrench": PUSH, "t0": 1.0, "t1": 0.5}, "`t1` must be greater"),
        ({"link": "", "wrench": PUSH}, "`link` must be a link name"),
        ({"link": "panda_link2", "wrench": lambda t: [1.0]}, "must return 6 finite numbers"),
    ],
)
def test_bad_contacts(robot, kwargs: dict, match: str) -> None:
    with pytest.raises(jtfdi.InputError, match=match):
        jtfdi.simulate(robot("panda"), 0.01, 1e-3, contacts=[jtfdi.ExternalForce(**kwargs)])


def test_contacts_must_be_external_forces(robot) -> None:
    with pytest.raises(jtfdi.InputError, match=r"`contacts\[0\]` is StepFault"):
        jtfdi.simulate(robot("panda"), 0.01, 1e-3, contacts=[jtfdi.StepFault(0, 1.0)])  # type: ignore[list-item]
