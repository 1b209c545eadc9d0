"""Random chains: valid URDF, and T, Td on them against computations independent of jtfdi.

The axes are rebuilt from the URDF text alone (joint origins and axes
composed with numpy, no Pinocchio), so these tests check jtfdi on arms
nobody has looked at.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from functools import cache
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import jtfdi
from jtfdi.model.urdf import read_urdf

CHAINS = [(1, 0), (2, 0), (2, 1), (3, 0), (3, 4), (7, 0), (7, 1), (7, 2), (16, 0), (16, 3)]
IDS = [f"n{n}-seed{s}" for n, s in CHAINS]


@cache
def chain(n: int, seed: int, continuous_fraction: float = 0.0) -> jtfdi.Robot:
    return jtfdi.model.random_chain(n, seed, continuous_fraction=continuous_fraction)


# The chains every check runs on: the table above, plus one with continuous joints.
ALL = [*CHAINS, (7, 5, 1.0)]
ALL_IDS = [*IDS, "n7-seed5-continuous"]


@pytest.fixture(params=ALL, ids=ALL_IDS)
def arm(request: pytest.FixtureRequest) -> jtfdi.Robot:
    return chain(*request.param)


# ----------------------------------------------------------------------------- independent kinematics
def rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    """URDF convention: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def axis_angle(a: np.ndarray, t: float) -> np.ndarray:
    """Rodrigues: rotation by angle t about the unit axis a."""
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


def urdf_joints(text: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """(rpy, unit axis) of the movable joints, base first, read from the XML."""
    root = ET.fromstring(text)
    out = []
    for el in root.findall("joint"):
        if el.attrib["type"] == "fixed":
            continue
        rpy = np.array([float(x) for x in el.find("origin").attrib["rpy"].split()])  # type: ignore[union-attr]
        axis = np.array([float(x) for x in el.find("axis").attrib["xyz"].split()])  # type: ignore[union-attr]
        out.append((rpy, axis / np.linalg.norm(axis)))
    return out


def world_axes(text: str, q: np.ndarray) -> np.ndarray:
    """(3, n) world axes z_k(q): R_k = R_{k-1} R(rpy_k) Rot(a_k, q_k), z_k = R_{k-1} R(rpy_k) a_k."""
    R = np.eye(3)
    cols = []
    for (rpy, a), qk in zip(urdf_joints(text), q, strict=True):
        R = R @ rpy_matrix(*rpy)
        cols.append(R @ a)
        R = R @ axis_angle(a, qk)
    return np.column_stack(cols)


def T_from_axes(Z: np.ndarray, N: np.ndarray) -> np.ndarray:
    """ERRATA section 1 entry by entry: T_ij = z_i . z_j / N_i for i > j."""
    n = Z.shape[1]
    T = np.eye(n)
    for i in range(n):
        for j in range(i):
            T[i, j] = float(np.dot(Z[:, i], Z[:, j])) / N[i]
    return T


def text_of(arm: jtfdi.Robot) -> str:
    return Path(arm.urdf_path).read_text()


# ----------------------------------------------------------------------------- the URDF itself
@pytest.mark.parametrize(("n", "seed"), CHAINS, ids=IDS)
def test_urdf_valid(tmp_path: Path, n: int, seed: int) -> None:
    text = jtfdi.model.random_chain_urdf(n, seed=seed)
    root = ET.fromstring(text)
    assert root.attrib["name"] == f"random_chain_n{n}_seed{seed}"
    links = root.findall("link")
    assert [lk.attrib["name"] for lk in links] == [
        "base_link",
        *[f"link{k}" for k in range(1, n + 1)],
        "tool",
    ]
    for lk in links[1:-1]:
        m = float(lk.find("inertial/mass").attrib["value"])  # type: ignore[union-attr]
        a = {k: float(v) for k, v in lk.find("inertial/inertia").attrib.items()}  # type: ignore[union-attr]
        inertia = np.array(
            [[a["ixx"], a["ixy"], a["ixz"]], [a["ixy"], a["iyy"], a["iyz"]], [a["ixz"], a["iyz"], a["izz"]]]
        )
        principal = np.linalg.eigvalsh(inertia)
        assert 0.05 < m < 20.0
        assert principal[0] > 0.0
        assert principal[0] + principal[1] >= principal[2] * (1 + 1e-9)  # triangle inequality, strict
        assert lk.find("visual/geometry/cylinder") is not None
    joints = [j for j in root.findall("joint") if j.attrib["type"] != "fixed"]
    assert [j.attrib["name"] for j in joints] == [f"joint{k}" for k in range(1, n + 1)]
    for j in joints:
        lim = j.find("limit").attrib  # type: ignore[union-attr]
        assert float(lim["lower"]) < 0.0 < float(lim["upper"])
        assert float(lim["effort"]) > 0 and float(lim["velocity"]) > 0
    # One simple transmission per joint, reductions from the documented set, read by jtfdi's parser.
    (tmp_path / "chain.urdf").write_text(text)
    tree = read_urdf(tmp_path / "chain.urdf")
    assert [t.joints for t in tree.transmissions] == [(f"joint{k}",) for k in range(1, n + 1)]
    assert all(
        t.is_simple and t.reductions[0] in jtfdi.model.synthetic.REDUCTIONS for t in tree.transmissions
    )


@pytest.mark.parametrize(("n", "seed"), CHAINS, ids=IDS)
def test_pinocchio_builds_a_physical_model(n: int, seed: int) -> None:
    model = pin.buildModelFromXML(jtfdi.model.random_chain_urdf(n, seed=seed))
    assert model.njoints == n + 1 and model.nq == n and model.nv == n
    for i in range(1, model.njoints):
        assert np.linalg.eigvalsh(model.inertias[i].inertia)[0] > 0.0
        assert model.inertias[i].mass > 0.0
    data = model.createData()
    rng = np.random.default_rng(seed)
    for _ in range(5):
        M = pin.crba(model, data, rng.uniform(-np.pi, np.pi, n))
        M = np.triu(M) + np.triu(M, 1).T
        assert np.linalg.eigvalsh(M)[0] > 0.0


def test_same_arguments_same_text(tmp_path: Path) -> None:
    a = jtfdi.model.random_chain_urdf(5, seed=3)
    assert a == jtfdi.model.random_chain_urdf(5, seed=3)
    assert a != jtfdi.model.random_chain_urdf(5, seed=4)
    out = tmp_path / "chain.urdf"
    assert jtfdi.model.random_chain_urdf(5, seed=3, path=out) == a
    assert out.read_text() == a
    # random_chain loads that same text, from a file that stays readable.
    arm = jtfdi.model.random_chain(5, 3)
    assert Path(arm.urdf_path).read_text() == a and arm.tip == "tool"


def test_rotor_data_from_transmissions(arm: jtfdi.Robot) -> None:
    root = ET.fromstring(text_of(arm))
    N = np.array([float(t.find("actuator/mechanicalReduction").text) for t in root.findall("transmission")])  # type: ignore[union-attr,arg-type]
    np.testing.assert_array_equal(arm.gear_ratio, N)
    np.testing.assert_allclose(arm.J, N**2 * 5e-5, rtol=1e-15)
    assert all(s.startswith("urdf-transmission:") for s in arm.rotor.ratio_source)
    assert arm.joint_names == tuple(f"joint{k}" for k in range(1, arm.n + 1))


def test_parallel_fraction_controls_parallel_axes() -> None:
    rng = np.random.default_rng(9)
    for frac, expected in ((1.0, True), (0.0, False)):
        arm = jtfdi.model.random_chain(8, 11, parallel_fraction=frac)
        for _ in range(3):
            Z = arm.axes(arm.random_q(rng))
            dots = np.abs(np.sum(Z[:, 1:] * Z[:, :-1], axis=0))
            assert np.all(np.isclose(dots, 1.0, atol=1e-12) == expected), dots


def test_continuous_fraction() -> None:
    assert chain(7, 5, 1.0).continuous.all() and chain(7, 5, 1.0).model.nq == 14
    assert not chain(7, 0).continuous.any()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n": 0}, "`n` must be an integer >= 1, got 0"),
        ({"n": 2.5}, "`n` must be an integer >= 1"),
        ({"n": 3, "parallel_fraction": 1.5}, r"`parallel_fraction` must be in \[0, 1\], got 1.5"),
        ({"n": 3, "continuous_fraction": -0.1}, r"`continuous_fraction` must be in \[0, 1\]"),
    ],
)
def test_bad_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(jtfdi.InputError, match=match):
        jtfdi.model.random_chain_urdf(**kwargs)


# ----------------------------------------------------------------------------- T and Td (ERRATA 1)
def test_axes_from_urdf_text(arm: jtfdi.Robot) -> None:
    rng = np.random.default_rng(1)
    text = text_of(arm)
    for _ in range(5):
        q = arm.random_q(rng)
        np.testing.assert_allclose(arm.axes(q), world_axes(text, q), atol=1e-12)


def test_T_from_axes(arm: jtfdi.Robot) -> None:
    rng = np.random.default_rng(2)
    text = text_of(arm)
    for _ in range(10):
        q = arm.random_q(rng)
        T = arm.T(q)
        np.testing.assert_allclose(T, T_from_axes(world_axes(text, q), arm.gear_ratio), atol=1e-12)
        np.testing.assert_allclose(T, T_from_axes(arm.axes(q), arm.gear_ratio), atol=1e-14)
        assert np.all(np.triu(T, 1) == 0.0) and np.all(np.diag(T) == 1.0)


def test_Tdot_finite_difference(arm: jtfdi.Robot) -> None:
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(5):
        q = arm.random_q(rng)
        v = rng.normal(size=arm.n)
        fd = (arm.T(q + h * v) - arm.T(q - h * v)) / (2 * h)
        Td = arm.Tdot(q, v)
        scale = max(np.abs(fd).max(), 1e-300)
        # Floor: rounding noise of the central difference, eps |T| / h ~ 1e-10, seen on constant
        # entries (parallel axes), which test_robot's arms do not have.
        assert np.abs(Td - fd).max() <= 1e-6 * scale + 1e-9, (Td, fd)


def test_Tdot_closed_form_sum(arm: jtfdi.Robot) -> None:
    """Td_ij = (1/N_i) sum_{m=j+1}^{i-1} v_m z_m . (z_i x z_j), axes from the URDF text."""
    rng = np.random.default_rng(4)
    q, v = arm.random_q(rng), rng.normal(size=arm.n)
    Z = world_axes(text_of(arm), q)
    expected = np.zeros((arm.n, arm.n))
    for i in range(arm.n):
        for j in range(i):
            cross = np.cross(Z[:, i], Z[:, j])
            expected[i, j] = sum(v[m] * Z[:, m] @ cross for m in range(j + 1, i)) / arm.gear_ratio[i]
    np.testing.assert_allclose(arm.Tdot(q, v), expected, atol=1e-12)
    T, Td = arm.T_and_Tdot(q, v)
    np.testing.assert_allclose(T, arm.T(q), atol=1e-14)
    np.testing.assert_allclose(Td, expected, atol=1e-12)


def test_T_dependence_structure(arm: jtfdi.Robot) -> None:
    """T_ij (i > j) depends only on q_{j+1} .. q_{i-1} (0-based)."""
    rng = np.random.default_rng(6)
    n = arm.n
    q = arm.random_q(rng)
    T0 = arm.T(q)
    for m in range(n):
        q2 = q.copy()
        q2[m] = arm.random_q(rng)[m]
        changed = np.abs(arm.T(q2) - T0) > 1e-12
        outside = np.array([[i > j and not (j < m < i) for j in range(n)] for i in range(n)])
        assert not (changed & outside).any(), (m, np.argwhere(changed & outside))


def test_single_joint_shapes() -> None:
    """n = 1: eigenpy returns a 6 x 1 Jacobian as a vector; axes must still be (3, 1)."""
    arm = chain(1, 0)
    q, v = np.array([0.4]), np.array([1.0])
    assert arm.axes(q).shape == (3, 1)
    assert arm.T(q).shape == (1, 1) and arm.T(q)[0, 0] == 1.0
    assert arm.Tdot(q, v).shape == (1, 1) and arm.Tdot(q, v)[0, 0] == 0.0


def test_copies_do_not_share_kinematics_buffers() -> None:
    """A deep copy or an unpickled Robot (as sent to a process pool) computes from its own buffers."""
    import copy
    import pickle

    arm = chain(7, 1)
    rng = np.random.default_rng(12)
    q1, q2, v = arm.random_q(rng), arm.random_q(rng), rng.normal(size=7)
    text = text_of(arm)
    for other in (copy.deepcopy(arm), pickle.loads(pickle.dumps(arm))):
        T_other = other.T(q1)
        arm.T(q2)  # must not disturb `other`
        np.testing.assert_allclose(T_other, T_from_axes(world_axes(text, q1), arm.gear_ratio), atol=1e-12)
        np.testing.assert_allclose(other.T(q2), arm.T(q2), atol=0)
        np.testing.assert_allclose(other.Tdot(q1, v), arm.Tdot(q1, v), atol=0)
    # Returned arrays are fresh: a later call does not overwrite them.
    A = arm.T(q1)
    A_copy = A.copy()
    arm.T(q2)
    arm.T_and_Tdot(q2, v)
    np.testing.assert_array_equal(A, A_copy)
