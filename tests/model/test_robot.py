"""Robot model: axes, T(q), Td(q, v) against independent computations (ERRATA section 1)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

import jtfdi


def T_from_axes(Z: np.ndarray, N: np.ndarray) -> np.ndarray:
    """ERRATA section 1, written out entry by entry: T_ij = z_i . z_j / N_i for i > j."""
    n = Z.shape[1]
    T = np.eye(n)
    for i in range(n):
        for j in range(i):
            T[i, j] = float(np.dot(Z[:, i], Z[:, j])) / N[i]
    return T


def test_wrist_T_closed_form(wrist: jtfdi.Robot) -> None:
    rng = np.random.default_rng(0)
    for _ in range(1000):
        q = rng.uniform(-np.pi, np.pi, 3)
        expected = np.array([[1, 0, 0], [0, 1, 0], [np.cos(q[1]), 0, 1]])
        np.testing.assert_allclose(wrist.T(q), expected, atol=1e-12, rtol=0)


def test_wrist_rotor_data(wrist: jtfdi.Robot) -> None:
    np.testing.assert_array_equal(wrist.J, [1e-3] * 3)
    np.testing.assert_array_equal(wrist.gear_ratio, [1.0] * 3)
    assert wrist.n == 3 and wrist.joint_names == ("joint1", "joint2", "joint3")


def test_axes_match_frame_rotation(arm: jtfdi.Robot) -> None:
    """z_k is the rotation axis of frame k: log3(R(q + eps e_k) R(q)^T) / eps."""
    rng = np.random.default_rng(1)
    eps = 1e-6
    for _ in range(5):
        q = arm.random_q(rng)
        Z = arm.axes(q)
        np.testing.assert_allclose(np.linalg.norm(Z, axis=0), 1.0, atol=1e-12)
        data = arm.model.createData()
        for k in range(arm.n):
            qp, qm = q.copy(), q.copy()
            qp[k] += eps
            qm[k] -= eps
            pin.forwardKinematics(arm.model, data, arm.configuration(qp))
            Rp = data.oMi[k + 1].rotation.copy()
            pin.forwardKinematics(arm.model, data, arm.configuration(qm))
            Rm = data.oMi[k + 1].rotation.copy()
            np.testing.assert_allclose(pin.log3(Rp @ Rm.T) / (2 * eps), Z[:, k], atol=1e-7)


def test_T_from_axes(arm: jtfdi.Robot) -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = arm.random_q(rng)
        T = arm.T(q)
        np.testing.assert_allclose(T, T_from_axes(arm.axes(q), arm.gear_ratio), atol=1e-13)
        assert np.allclose(np.triu(T, 1), 0) and np.all(np.diag(T) == 1.0)


def test_Tdot_finite_difference(arm: jtfdi.Robot) -> None:
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(10):
        q = arm.random_q(rng)
        v = rng.normal(size=arm.n)
        fd = (arm.T(q + h * v) - arm.T(q - h * v)) / (2 * h)
        Td = arm.Tdot(q, v)
        scale = max(np.abs(fd).max(), 1e-300)
        assert np.abs(Td - fd).max() <= 1e-6 * scale + 1e-12, (Td, fd)


def test_Tdot_closed_form_sum(arm: jtfdi.Robot) -> None:
    """Td_ij = (1/N_i) sum_{m=j+1}^{i-1} v_m z_m . (z_i x z_j) (ERRATA section 1)."""
    rng = np.random.default_rng(4)
    q, v = arm.random_q(rng), rng.normal(size=arm.n)
    Z = arm.axes(q)
    expected = np.zeros((arm.n, arm.n))
    for i in range(arm.n):
        for j in range(i):
            cross = np.cross(Z[:, i], Z[:, j])
            expected[i, j] = sum(v[m] * Z[:, m] @ cross for m in range(j + 1, i)) / arm.gear_ratio[i]
    np.testing.assert_allclose(arm.Tdot(q, v), expected, atol=1e-12)


def test_Tdot_property_7_and_structure(arm: jtfdi.Robot) -> None:
    rng = np.random.default_rng(5)
    q = arm.random_q(rng)
    y, z = rng.normal(size=arm.n), rng.normal(size=arm.n)
    # (7): linear in the velocity argument.
    np.testing.assert_allclose(arm.Tdot(q, y + z), arm.Tdot(q, y) + arm.Tdot(q, z), atol=1e-12)
    np.testing.assert_allclose(arm.Tdot(q, 2.5 * y), 2.5 * arm.Tdot(q, y), atol=1e-12)
    # What the isolation argument needs instead of (9): (Td(q, y) z)_i depends only on
    # y_{j+1..i-1} and z_j for j < i, so on y_1..y_{i-1} and z_1..z_{i-2}.
    base = arm.Tdot(q, y) @ z
    for m in range(arm.n):
        y2, z2 = y.copy(), z.copy()
        y2[m] += 1.0
        z2[m] += 1.0
        dy = np.abs(arm.Tdot(q, y2) @ z - base) > 1e-12
        dz = np.abs(arm.Tdot(q, y) @ z2 - base) > 1e-12
        assert not dy[: m + 1].any() and not dz[: m + 2].any()
    T, Td = arm.T_and_Tdot(q, y)
    np.testing.assert_allclose(T, arm.T(q), atol=1e-14)
    np.testing.assert_allclose(Td, arm.Tdot(q, y), atol=1e-14)


def test_property_9_is_false_in_general(wrist: jtfdi.Robot) -> None:
    """Eq. (9), Td(x, y) z = Td(x, z) y, does not hold: a counterexample in closed form.

    On the wrist Td(q, y) has the single entry Td_31 = -sin(q2) y2, so
    Td(q, e2) e1 = (0, 0, -sin q2) while Td(q, e1) e2 = 0. The error dynamics
    must keep Td(q, s) qd (see `test_observer`), not Td(q, qd) s.
    """
    q = np.array([0.3, np.pi / 2, -0.2])
    e1, e2 = np.eye(3)[0], np.eye(3)[1]
    np.testing.assert_allclose(wrist.Tdot(q, e2) @ e1, [0, 0, -1.0], atol=1e-12)
    np.testing.assert_allclose(wrist.Tdot(q, e1) @ e2, [0, 0, 0.0], atol=1e-12)
    assert not np.allclose(wrist.Tdot(q, e2) @ e1, wrist.Tdot(q, e1) @ e2)


def test_T_dependence_structure(arm: jtfdi.Robot) -> None:
    """T_ij (i > j) depends only on q_{j+1} .. q_{i-1} (0-based: j+1 .. i-1)."""
    rng = np.random.default_rng(6)
    n = arm.n
    for _ in range(3):
        q = arm.random_q(rng)
        T0 = arm.T(q)
        for m in range(n):
            q2 = q.copy()
            q2[m] = arm.random_q(rng)[m]
            changed = np.abs(arm.T(q2) - T0) > 1e-12
            for i in range(n):
                for j in range(i):
                    if not (j < m < i):
                        assert not changed[i, j], (i, j, m)


def test_gear_ratios_scale_rows(robot) -> None:
    """Mixed signed gear ratios: J = N^2 Jr and row i of the strict lower part scaled by 1/N_i."""
    base = robot("panda")
    N = np.array([1.0, -50.0, 100.0, -100.0, 50.0, 1.0, -1.0])
    Jr = np.linspace(1e-5, 7e-5, 7)
    geared = jtfdi.from_urdf(base.urdf_path, tip=base.tip, rotor_inertia=Jr, gear_ratio=N)
    np.testing.assert_allclose(geared.J, N**2 * Jr, rtol=1e-15)
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = geared.random_q(rng)
        np.testing.assert_allclose(geared.T(q), T_from_axes(geared.axes(q), N), atol=1e-14)
    assert geared.rotor.ratio_source == ("argument",) * 7


def test_continuous_joints_round_trip(robot) -> None:
    kinova = robot("kinova")
    assert kinova.continuous.tolist() == [True, False, False, True, False, True]
    assert kinova.model.nq == 9
    q = np.array([3.0, 1.0, 2.0, -3.0, 1.5, 0.5])
    cfg = kinova.configuration(q)
    assert cfg.shape == (9,)
    np.testing.assert_allclose(kinova.angles(cfg), q, atol=1e-15)
    assert np.isinf(kinova.limits.lower[0]) and np.isfinite(kinova.limits.lower[1])


def test_chain_and_locking(robot) -> None:
    panda = robot("panda")
    assert panda.n == 7 and panda.tip == "panda_hand"
    assert set(panda.locked) == {"panda_finger_joint1", "panda_finger_joint2"}
    # Locking a chain joint removes it from the chain, at the given value.
    arm = jtfdi.from_urdf(
        panda.urdf_path,
        tip="panda_hand",
        rotor_inertia=1e-5,
        gear_ratio=100,
        lock={"panda_joint7": 0.3},
    )
    assert arm.n == 6 and arm.locked["panda_joint7"] == 0.3
    # The tip orientation reflects the locked angle: the hand frame of the reduced model
    # equals the full model's at q7 = 0.3.
    q = np.zeros(6)
    pin.framesForwardKinematics(arm.model, arm.data, arm.configuration(q))
    full = panda.model.createData()
    pin.framesForwardKinematics(panda.model, full, panda.configuration(np.r_[q, 0.3]))
    fid_a = arm.model.getFrameId("panda_hand")
    fid_f = panda.model.getFrameId("panda_hand")
    np.testing.assert_allclose(arm.data.oMf[fid_a].homogeneous, full.oMf[fid_f].homogeneous, atol=1e-12)


def test_base_link_shortens_chain(robot) -> None:
    panda = robot("panda")
    sub = jtfdi.from_urdf(
        panda.urdf_path, base="panda_link2", tip="panda_hand", rotor_inertia=1e-5, gear_ratio=100
    )
    assert sub.joint_names == tuple(f"panda_joint{i}" for i in range(3, 8))
    assert "panda_joint1" in sub.locked and "panda_joint2" in sub.locked


def test_serial_default_tip_ignores_fixed_branches(robot) -> None:
    ur5 = robot("ur5")
    # UR5's URDF has fixed tool frames (ee_link, tool0, base) beside the chain: still serial.
    auto = jtfdi.from_urdf(ur5.urdf_path, rotor_inertia=1e-5, gear_ratio=101)
    assert auto.joint_names == ur5.joint_names


def test_unaligned_axis_finger_edu() -> None:
    path = jtfdi.model.example_robot_data_dir() / "finger_edu_description/robots/finger_edu.urdf"
    finger = jtfdi.from_urdf(path, rotor_inertia=1e-5, gear_ratio=9)
    rng = np.random.default_rng(8)
    q = finger.random_q(rng)
    np.testing.assert_allclose(finger.T(q), T_from_axes(finger.axes(q), finger.gear_ratio), atol=1e-14)


def test_known_robots_all_load(robot) -> None:
    names = jtfdi.known_robots()
    for required in [
        "panda",
        "ur5",
        "ur10",
        "ur3",
        "kinova",
        "xarm7",
        "z1",
        "so100",
        "talos_left_arm",
        "wrist3",
    ]:
        assert required in names
        assert robot(required).n >= 5 or required == "wrist3"


def test_example_robot_data_dir_from_metadata() -> None:
    root = jtfdi.model.example_robot_data_dir()
    assert root.name == "robots" and (root / "panda_description").is_dir()
    assert "cmeel.prefix" in root.parts
