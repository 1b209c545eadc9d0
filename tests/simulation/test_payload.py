"""`Payload` and `with_payload`: a load the model lacks, against independent formulations."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import jtfdi
from jtfdi.simulation import Payload, with_payload

ARMS = ["panda", "ur5", "iiwa14"]


def _point(robot: jtfdi.Robot, payload: Payload, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World position of the payload's centre of mass and the world rotation of its link."""
    model = robot.model
    data = model.createData()
    fid = model.getFrameId(payload.link_name(robot))
    pin.framesForwardKinematics(model, data, robot.configuration(q))
    M = data.oMf[fid]
    return M.act(payload.com), M.rotation.copy()


def _jacobian(f, q: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    cols = [(f(q + eps * e) - f(q - eps * e)) / (2 * eps) for e in np.eye(q.size)]
    return np.column_stack(cols)


@pytest.mark.parametrize("name", ARMS)
def test_static_torque_is_the_gradient_of_the_payload_s_potential_energy(name: str) -> None:
    """tau = dU/dq with U = m g z of its centre of mass (finite differences of the kinematics)."""
    r = jtfdi.load(name)
    rng = np.random.default_rng(1)
    p = Payload(1.7, (0.01, -0.02, 0.06), inertia=np.diag([0.01, 0.02, 0.015]))
    g = -float(r.model.gravity.linear[2])
    for _ in range(3):
        q = r.random_q(rng)
        tau = p.torque(r, q, np.zeros(r.n), np.zeros(r.n))
        grad = _jacobian(lambda x: np.array([p.mass * g * _point(r, p, x)[0][2]]), q)[0]
        np.testing.assert_allclose(tau, grad, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("name", ARMS)
def test_moving_torque_is_newton_euler_of_the_payload_alone(name: str) -> None:
    """tau = J_p^T m (a_p - g) + J_w^T (I_w wdot + w x I_w w), every term by finite differences."""
    r = jtfdi.load(name)
    rng = np.random.default_rng(2)
    inertia = np.array([[0.02, 0.003, 0.0], [0.003, 0.01, -0.002], [0.0, -0.002, 0.015]])
    p = Payload(2.3, (0.02, 0.0, 0.08), inertia=inertia)
    q0, amp = r.random_q(rng), rng.uniform(0.2, 0.5, r.n)
    omega = rng.uniform(1.0, 3.0, r.n)

    def q_of(t: float) -> np.ndarray:
        return q0 + amp * np.sin(omega * t)

    t0, h = 0.3, 1e-4
    q = q_of(t0)
    qd = amp * omega * np.cos(omega * t0)
    qdd = -amp * omega**2 * np.sin(omega * t0)
    pos = [_point(r, p, q_of(t0 + k * h))[0] for k in (-1, 0, 1)]
    acc = (pos[2] - 2 * pos[1] + pos[0]) / h**2
    rot = [_point(r, p, q_of(t0 + k * h))[1] for k in (-2, -1, 0, 1, 2)]

    def w_at(i: int) -> np.ndarray:
        W = (rot[i + 1] - rot[i - 1]) / (2 * h) @ rot[i].T
        return np.array([W[2, 1], W[0, 2], W[1, 0]])

    w, wdot = w_at(2), (w_at(3) - w_at(1)) / (2 * h)
    R = rot[2]
    Iw = R @ inertia @ R.T
    Jp = _jacobian(lambda x: _point(r, p, x)[0], q)

    def w_dir(i: int) -> np.ndarray:
        e = np.eye(r.n)[i] * 1e-6
        dR = (_point(r, p, q + e)[1] - _point(r, p, q - e)[1]) / 2e-6
        W = dR @ R.T
        return np.array([W[2, 1], W[0, 2], W[1, 0]])

    Jw = np.column_stack([w_dir(i) for i in range(r.n)])
    gravity = np.asarray(r.model.gravity.linear)
    expected = Jp.T @ (p.mass * (acc - gravity)) + Jw.T @ (Iw @ wdot + np.cross(w, Iw @ w))
    np.testing.assert_allclose(p.torque(r, q, qd, qdd), expected, rtol=2e-4, atol=2e-4)


def test_with_payload_adds_it_to_both_torques_and_the_link_side_flags_it() -> None:
    """The rotors' equation is unchanged (tau_m - tau_J stays): no rotor fault, a link-side contact."""
    r = jtfdi.load("panda")
    log = jtfdi.simulate(r, 2.0, 1e-3, noise=jtfdi.Noise(torque_bound=0.02), seed=5)
    p = Payload(2.0, (0.0, 0.0, 0.05))
    loaded = with_payload(r, log, p)
    assert loaded.metadata["payload"]["mass"] == 2.0 and loaded.metadata["payload"]["link"] == "panda_hand"
    np.testing.assert_allclose(loaded.tau_m - loaded.tau_J, log.tau_m - log.tau_J, rtol=0, atol=1e-9)
    # The torque added is the payload's along the motion (here qd, qdd by central differences).
    qd = np.gradient(log.q, log.t, axis=0)
    truth = p.torque(r, log.q, qd, np.gradient(qd, log.t, axis=0))
    inner = slice(100, -100)
    err = np.abs((loaded.tau_J - log.tau_J) - truth)[inner]
    assert err.max() < 0.01 * np.abs(truth[inner]).max()
    quiet = jtfdi.diagnose(r, log, link=True, noise_bound=0.05)
    heavy = jtfdi.diagnose(r, loaded, link=True, noise_bound=0.05)
    assert not quiet.contacts and not quiet.events
    assert heavy.contacts and not heavy.events


def test_bad_payloads_and_logs_are_named() -> None:
    r = jtfdi.load("panda")
    for mass in (0.0, -1.0, float("nan"), True, "1"):
        with pytest.raises(jtfdi.InputError, match="`mass`"):
            Payload(mass)  # type: ignore[arg-type]
    with pytest.raises(jtfdi.InputError, match="`com` must be 3 finite"):
        Payload(1.0, (0.0, 0.1))
    with pytest.raises(jtfdi.InputError, match="symmetric"):
        Payload(1.0, inertia=[[1, 0.5, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(jtfdi.InputError, match="positive semi-definite"):
        Payload(1.0, inertia=np.diag([1.0, -0.1, 1.0]))
    with pytest.raises(jtfdi.InputError, match=r"has no link 'gripper'"):
        Payload(1.0, link="gripper").torque(r, np.zeros(7), np.zeros(7), np.zeros(7))
    with pytest.raises(jtfdi.InputError, match=r"must all be \(7,\) or \(T, 7\)"):
        Payload(1.0).torque(r, np.zeros(6), np.zeros(6), np.zeros(6))
    with pytest.raises(jtfdi.InputError, match="finite"):
        Payload(1.0).torque(r, np.full(7, np.nan), np.zeros(7), np.zeros(7))
    log = jtfdi.simulate(jtfdi.load("ur5"), 0.05, 1e-3, seed=1)
    with pytest.raises(jtfdi.InputError, match="differ from robot 'panda'"):
        with_payload(r, log, Payload(1.0))
    with pytest.raises(jtfdi.InputError, match="`window` must be > 0"):
        with_payload(jtfdi.load("ur5"), log, Payload(1.0), window=0.0)
